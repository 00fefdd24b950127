"""The ``fourws eval`` command-line contract: ``--env``, ``--ablate``, ``summary.json`` and the 95 % intervals.

The CLI runs in-process (:func:`fourws.apps.cli.main`) on a few episodes. The
navigation tests run on every navigation environment that can be built: ``CropRowNav-v1``
joins once it is registered and constructible, ``CropRowNav-v0`` is never skipped.
"""

from __future__ import annotations

import csv
import itertools
import json
import math
from pathlib import Path

import gymnasium
import numpy as np
import pytest

from fourws.apps.cli import main
from fourws.envs.spec import get_spec
from fourws.rl.evaluation import ablation_env_kwargs, ablation_mask, evaluate, make_policy, mcnemar_exact, wilson_interval
from fourws.sim.validation import ConfigError

EPISODES = 6
KEYS = {"episodes", "success_rate", "safe_success_rate", "mean_plants_damaged", "mean_distance_m",
        "mean_manhattan_m", "mean_time_s", "success_rate_ci95", "safe_success_rate_ci95",
        "env", "policy", "camera", "seed", "ablate", "ablate_scope", "layout"}


def buildable(env_id: str) -> object:
    """``env_id`` as a parameter, skipped while the environment cannot be built (never CropRowNav-v0)."""
    if env_id == "fourws/CropRowNav-v0":
        return env_id
    try:
        gymnasium.make(env_id).close()
    except (ImportError, AttributeError, gymnasium.error.Error) as exc:
        return pytest.param(env_id, marks=pytest.mark.skip(reason=f"{env_id} cannot be built yet: {exc}"))
    return env_id


NAV_ENVS = [buildable(e) for e in ("fourws/CropRowNav-v0", "fourws/CropRowNav-v1")]


def run_eval(tmp_path: Path, env_id: str, policy: str, *extra: str, name: str = "e") -> tuple[dict, list[dict]]:
    """``fourws eval`` on ``env_id``; its summary.json and episodes.csv rows."""
    out = tmp_path / name
    assert main(["eval", "--env", env_id, "--policy", policy, "--episodes", str(EPISODES), "--seed", "10000",
                 "--camera", "geometric", "--workers", "1", "--out", str(out), *extra]) == 0
    with open(out / "episodes.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    return json.loads((out / "summary.json").read_text()), rows


def check_summary(summary: dict, rows: list[dict], env_id: str, policy: str, ablate: list[str]) -> None:
    assert KEYS <= set(summary)
    assert summary["episodes"] == len(rows) == EPISODES
    success = [r["success"] == "True" for r in rows]
    safe = [s and int(r["plants_damaged"]) == 0 for s, r in zip(success, rows)]
    assert summary["success_rate"] == pytest.approx(sum(success) / EPISODES)
    assert summary["safe_success_rate"] == pytest.approx(sum(safe) / EPISODES)
    assert 0 <= summary["safe_success_rate"] <= summary["success_rate"] <= 1
    for key, count in (("success_rate_ci95", sum(success)), ("safe_success_rate_ci95", sum(safe))):
        low, high = summary[key]
        assert 0 <= low <= count / EPISODES <= high <= 1
        assert [low, high] == pytest.approx(list(wilson_interval(count, EPISODES)))
    assert summary["mean_plants_damaged"] == pytest.approx(np.mean([int(r["plants_damaged"]) for r in rows]))
    ok = [r for r, s in zip(rows, success) if s]
    for key, column in (("mean_distance_m", "distance_travelled"), ("mean_manhattan_m", "manhattan_distance"),
                        ("mean_time_s", "time")):
        # The paper's means: over the successful episodes only.
        expected = np.mean([float(r[column]) for r in ok]) if ok else None
        assert summary[key] == (None if expected is None else pytest.approx(expected))
    assert summary["env"] == env_id and summary["policy"] == policy and summary["camera"] == "geometric"
    assert summary["seed"] == 10000 and summary["ablate"] == ablate and isinstance(summary["layout"], str)
    assert summary["ablate_scope"] == ("sensor" if ablate else None)


@pytest.mark.parametrize("env_id", NAV_ENVS)
def test_heuristic_summary_json_matches_the_episodes(tmp_path, env_id, capsys):
    summary, rows = run_eval(tmp_path, env_id, "heuristic")
    check_summary(summary, rows, env_id, "heuristic", [])
    table = capsys.readouterr().out
    assert "Safe Success Percentage" in table and "95 % CI" in table


@pytest.mark.parametrize("env_id", NAV_ENVS)
def test_random_baseline_is_reproducible(tmp_path, env_id):
    first, rows = run_eval(tmp_path, env_id, "random", name="a")
    second, _ = run_eval(tmp_path, env_id, "random", name="b")
    check_summary(first, rows, env_id, "random", [])
    assert first == second
    # Another seed is another stream of random actions.
    p1, _ = make_policy("random", env_id=env_id, seed=1)
    p2, _ = make_policy("random", env_id=env_id, seed=2)
    obs = np.zeros((4, 25), dtype=np.float32)
    assert not np.array_equal(p1(obs), p2(obs))


@pytest.mark.parametrize("env_id", NAV_ENVS)
def test_pd_with_track_error_ablated(tmp_path, env_id):
    summary, rows = run_eval(tmp_path, env_id, "pd", "--ablate", "track_error")
    check_summary(summary, rows, env_id, "pd", ["track_error"])


@pytest.mark.parametrize("env_id", NAV_ENVS)
def test_ablation_changes_what_the_policy_sees(env_id):
    config = get_spec(env_id).make_config()
    mask, values = ablation_mask(env_id, config, ["track_error"])
    block = next(b for b in get_spec(env_id).obs_blocks(config) if b.name == "track_error")
    assert block.blind == 1.0 and mask.sum() == block.size and np.all(values[mask] == 1.0)
    pd, reset = make_policy("pd", config, env_id=env_id)
    seen: dict[str, list[np.ndarray]] = {"plain": [], "ablated": []}

    def spy(key: str):
        def policy(obs: np.ndarray) -> np.ndarray:
            seen[key].append(np.array(obs))
            return pd(obs)
        return policy

    plain = evaluate(spy("plain"), 2, 10_000, env_id, reset_policy=reset)
    ablated = evaluate(spy("ablated"), 2, 10_000, env_id, reset_policy=reset, ablate=["track_error"],
                       ablate_scope="input")
    first_plain, first_ablated = seen["plain"][0], seen["ablated"][0]
    # Same episodes; the blocked entries read "nothing seen", the others are untouched.
    assert np.all(np.concatenate(seen["ablated"])[:, mask] == 1.0)
    assert not np.all(np.concatenate(seen["plain"])[:, mask] == 1.0)
    np.testing.assert_array_equal(first_plain[:, ~mask], first_ablated[:, ~mask])
    assert len(plain.episodes) == len(ablated.episodes) == 2


OUTCOME = ("success", "steps", "distance_travelled", "manhattan_distance", "time", "plants_damaged")
"""What an episode did; the camera reward and the mean track error follow what the cameras saw."""


def outcomes(result) -> list[tuple]:
    return [tuple(e[k] for k in OUTCOME) for e in result.episodes]


@pytest.mark.parametrize("env_id", NAV_ENVS)
def test_sensor_ablation_blinds_the_cameras_for_the_policy_and_the_localisation(env_id):
    # Blinding the cameras is the environment with cameras that see nothing, and the policy
    # sees their "nothing seen"; in v1 it also takes the cameras' re-anchoring of the odometry
    # away, which is what the environment does without anchoring (its own option).
    assert ablation_env_kwargs(env_id, {}, ["track_error"]) == {"blind_cameras": True}
    assert ablation_env_kwargs(env_id, {"layout": "maize"}, ["track_error"], "input") == {"layout": "maize"}
    pd, reset = make_policy("pd", env_id=env_id)
    n = 12
    sensor = evaluate(pd, n, 10_000, env_id, reset_policy=reset, ablate=["track_error"])
    assert sensor.episodes == evaluate(pd, n, 10_000, env_id, {"blind_cameras": True}, reset_policy=reset).episodes
    assert all(e["mean_track_error"] == 120.0 and e["return_cam"] == 0.0 for e in sensor.episodes)
    unanchored = evaluate(pd, n, 10_000, env_id, {"row_anchoring": False}, reset_policy=reset,
                          ablate=["track_error"], ablate_scope="input")
    assert outcomes(sensor) == outcomes(unanchored)
    # The PD follower does not read the track errors: blinding its input only changes nothing...
    plain = evaluate(pd, n, 10_000, env_id, reset_policy=reset)
    assert outcomes(evaluate(pd, n, 10_000, env_id, reset_policy=reset, ablate=["track_error"],
                             ablate_scope="input")) == outcomes(plain)
    # ... but in v1 it follows the cameras through the re-anchored pose; v0 has no drift to anchor.
    if env_id.endswith("-v1"):
        assert outcomes(sensor) != outcomes(plain)
    else:
        assert outcomes(sensor) == outcomes(plain)


def test_blinded_cameras_make_the_camera_mode_irrelevant():
    # What an image camera sees differs from the geometric one; blinded, they see the same nothing.
    env_id = "fourws/CropRowNav-v1"
    pd, reset = make_policy("pd", env_id=env_id)
    runs = [evaluate(pd, 2, 10_000, env_id, {"camera_mode": mode}, reset_policy=reset, ablate=["track_error"]).episodes
            for mode in ("geometric", "image")]
    assert runs[0] == runs[1]


def test_ablation_scope_and_blocks_are_checked():
    with pytest.raises(ConfigError, match="ablate scope must be one of 'sensor', 'input', got 'world'"):
        ablation_env_kwargs("fourws/CropRowNav-v1", {}, ["track_error"], "world")
    with pytest.raises(ConfigError, match="unknown observation block"):
        ablation_env_kwargs("fourws/CropRowNav-v1", {}, ["nosuchblock"])
    with pytest.raises(ConfigError, match="ablate scope"):
        evaluate(lambda obs: np.zeros((len(obs), 1)), 1, 10_000, "fourws/CropRowNav-v0", ablate_scope="world")
    # A block with no sensor behind it but the (estimated) pose: only the policy's input is blinded.
    assert ablation_env_kwargs("fourws/CropRowNav-v1", {}, ["goal_body"]) == {}


def test_input_scope_is_recorded(tmp_path):
    summary, rows = run_eval(tmp_path, "fourws/CropRowNav-v0", "pd", "--ablate", "track_error",
                             "--ablate-scope", "input")
    assert summary["ablate"] == ["track_error"] and summary["ablate_scope"] == "input"


@pytest.mark.parametrize(("argv", "message"), [
    (["--ablate", "nosuchblock"], "--ablate: unknown observation block(s) 'nosuchblock'"),
    (["--ablate", "track_error,"], "--ablate 'track_error,': give observation block names"),
    (["--ablate-scope", "input"], "--ablate-scope input needs --ablate NAME"),
    (["--env", "fourws/NoSuch-v0"], "--env 'fourws/NoSuch-v0' is not a fourws environment"),
    (["--env", "fourws/CropRowNav-v0", "--policy", "ppo_rowtracking"], "--env fourws/CropRowNav-v0: the policy was "
                                                                        "trained on fourws/RowTracking-v0"),
])
def test_bad_ablate_and_env_are_one_line_errors(tmp_path, capsys, argv, message):
    argv = ["--policy", "pd", *argv] if "--policy" not in argv else argv
    assert main(["eval", *argv, "--episodes", "1", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(f"fourws eval: error: {message}")
    if "--ablate" in argv and "nosuchblock" in argv:
        assert "valid: " in err and "track_error" in err
    assert not (tmp_path / "summary.json").exists()


def test_baseline_p_picks_row_tracking_and_summary_has_nulls(tmp_path):
    out = tmp_path / "p"
    assert main(["eval", "--policy", "p", "--episodes", "2", "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["env"] == "fourws/RowTracking-v0" and summary["episodes"] == 2
    # RowTracking has no Manhattan route: null, not a guess; its safe success comes from
    # the episodes' success and plants damaged.
    assert summary["mean_manhattan_m"] is None
    episodes = json.loads((out / "results.json").read_text())["episodes"]
    assert summary["safe_success_rate"] == sum(e["success"] and not e["plants_damaged"] for e in episodes) / 2
    assert 0 <= summary["success_rate"] <= 1 and summary["success_rate_ci95"] is not None


@pytest.mark.parametrize(("successes", "n"), [(0, 10), (10, 10), (5, 10), (84, 100), (1, 3)])
def test_wilson_interval_matches_the_formula(successes, n):
    z = 1.959963984540054
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z / (1 + z * z / n) * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    assert wilson_interval(successes, n) == pytest.approx((max(0.0, centre - half), min(1.0, centre + half)))


def test_wilson_interval_hand_values():
    # Worked by hand from the formula with z = 1.96 (to 4 decimals).
    assert wilson_interval(0, 10) == (0.0, pytest.approx(0.2775, abs=1e-4))
    assert wilson_interval(10, 10) == (pytest.approx(0.7225, abs=1e-4), 1.0)
    assert wilson_interval(5, 10) == pytest.approx((0.2366, 0.7634), abs=1e-4)
    assert wilson_interval(84, 100) == pytest.approx((0.7558, 0.8990), abs=1e-4)
    for bad in ((1, 0), (-1, 10), (11, 10)):
        with pytest.raises(ValueError):
            wilson_interval(*bad)


def test_mcnemar_exact_is_the_chance_of_a_split_as_uneven_under_fair_coins():
    # Every way n discordant episodes can fall to A or B, equally likely under the null: the
    # p-value is the share of them at least as uneven as the one observed.
    for n in range(0, 11):
        splits = [sum(bits) for bits in itertools.product((0, 1), repeat=n)]
        for only_a in range(n + 1):
            observed = min(only_a, n - only_a)
            share = sum(min(k, n - k) <= observed for k in splits) / len(splits)
            assert mcnemar_exact(only_a, n - only_a) == pytest.approx(share), (only_a, n)
    assert mcnemar_exact(5, 0) == 0.0625 and mcnemar_exact(0, 5) == 0.0625  # 2 / 32
    assert mcnemar_exact(9, 1) == pytest.approx(22 / 1024)
    for bad in ((-1, 3), (2.5, 1)):
        with pytest.raises(ValueError, match="only_a"):
            mcnemar_exact(*bad)


def test_camera_defaults_to_the_runs_then_geometric(tmp_path):
    # A run trained with image cameras is evaluated with them unless --camera says otherwise;
    # --env-kwargs can choose them too, and the summary records the cameras actually used.
    from fourws.rl.policies import shipped_policy_path

    run = tmp_path / "run"
    run.mkdir()
    (run / "model.zip").write_bytes(shipped_policy_path("ppo_croprownav").read_bytes())
    (run / "run.json").write_text(json.dumps({"algo": "ppo", "env_id": "fourws/CropRowNav-v0",
                                              "env_kwargs": {"camera_mode": "image"}}))
    cases = [([str(run)], "image"), ([str(run), "--camera", "geometric"], "geometric"),
             (["pd"], "geometric"), (["pd", "--env-kwargs", '{"camera_mode": "image"}'], "image")]
    for k, (argv, camera) in enumerate(cases):
        out = tmp_path / f"e{k}"
        assert main(["eval", "--env", "fourws/CropRowNav-v0", "--policy", *argv, "--episodes", "1",
                     "--out", str(out), "--quiet"]) == 0
        summary = json.loads((out / "summary.json").read_text())
        assert summary["camera"] == camera, argv
