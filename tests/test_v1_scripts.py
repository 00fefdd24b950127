"""scripts/v1_failure_analysis.py and scripts/v1_learning_experiments.py run and agree with the evaluation."""

import json
from pathlib import Path

import numpy as np
import pytest

from fourws.rl.evaluation import evaluate, make_policy
from loading import load_file

ROOT = Path(__file__).resolve().parents[1]


def _load(name: str):
    return load_file(ROOT / "scripts" / f"{name}.py")


def test_failure_analysis_counts_the_episodes_the_evaluation_counts(tmp_path, capsys):
    fa = _load("v1_failure_analysis")
    out = tmp_path / "f.json"
    assert fa.main(["--episodes", "24", "--seed", "10000", "--json", str(out)]) == 0
    result = json.loads(out.read_text())
    policy, reset = make_policy("pd", env_id=fa.ENV)
    episodes = evaluate(policy, 24, 10_000, env_id=fa.ENV, reset_policy=reset).episodes
    damaged = [10_000 + i for i, e in enumerate(episodes) if e["plants_damaged"] > 0]
    assert sorted(c["seed"] for c in result["contacts"]) == damaged
    assert sum(w["episodes"] for w in result["where"]) == len(damaged)
    assert set(result["forced"]) <= set(result["early"]) <= set(damaged)
    # The default tolerance's row is the evaluation's safe success.
    safe = sum(e["success"] and e["plants_damaged"] == 0 for e in episodes) / 24
    assert result["pd_safe_success_by_waypoint_tolerance"]["0.3"] == pytest.approx(safe)
    assert "| configuration | where | when | episodes |" in capsys.readouterr().out


def test_the_action_search_makes_progress_where_there_is_a_way_and_none_in_a_trap():
    fa = _load("v1_failure_analysis")
    # The PD follower finishes episode 10000: sequences that pass waypoints without touching a
    # plant are found at once. Episode 10255 starts turning in place next to plants, and no
    # sequence found gets away from them untouched (docs/results.md, section 6).
    assert fa.search(10_000, rounds=2, samples=64, steps=60)["most_waypoints"] >= 1
    trap = fa.search(10_255, rounds=2, samples=64, steps=40)
    assert trap == {"seed": 10_255, "sequences": 128, "safe_successes": 0, "most_waypoints": 0, "waypoints": 13}


@pytest.mark.parametrize("knob", [["--residual", "0.5"], ["--proximity", "1"], ["--imitate", "512"]])
def test_learning_experiments_run_write_their_curve_and_never_overwrite(tmp_path, capsys, knob):
    le = _load("v1_learning_experiments")
    out = tmp_path / "run"
    args = [*knob, "--timesteps", "2048", "--eval-every", "2048", "--episodes", "3", "--out", str(out)]
    assert le.main(args) == 0
    result = json.loads((out / "experiment.json").read_text())
    # A warm start is evaluated before PPO's first step too.
    assert [c["timesteps"] for c in result["curve"]] == ([0, 2048] if knob[0] == "--imitate" else [2048])
    assert 0.0 <= result["curve"][0]["safe_success_rate"] <= 1.0
    # The last evaluation's episodes, as `fourws eval --out` writes them.
    summary = json.loads((out / "summary.json").read_text())
    assert summary["episodes"] == 3 and summary["safe_success_rate"] == result["curve"][-1]["safe_success_rate"]
    assert summary["policy"] == str(out) and summary["ablate"] == []
    assert len((out / "episodes.csv").read_text().splitlines()) == 1 + 3
    assert (out / "model.zip").is_file() and (out / "vecnormalize.pkl").is_file()
    assert "| 2k | last, 95 % CI |" in le.table([str(out)])
    with pytest.raises(SystemExit):
        le.main(args)  # --out exists: refused
    assert "exists" in capsys.readouterr().err


def test_imitation_targets_are_each_steps_discounted_return_and_episode_outcome():
    le = _load("v1_learning_experiments")
    # One robot: an episode of two steps that succeeds, one of one step that fails, and one
    # still running; gamma 0.5. By hand: G = r_t + 0.5 G_{t+1} within an episode.
    rewards = np.array([[1.0], [2.0], [-4.0], [8.0], [16.0]])
    dones = np.array([[False], [True], [True], [False], [False]])
    wins = np.array([[False], [True], [False], [False], [False]])
    ret, win, finished = le.episode_targets(rewards, dones, wins, 0.5)
    assert ret[:, 0].tolist() == [2.0, 2.0, -4.0, 16.0, 16.0]
    assert win[:, 0].tolist() == [True, True, False, False, False]
    assert finished[:, 0].tolist() == [True, True, True, False, False]


def test_imitation_fits_ppos_action_mean_to_the_pd_follower():
    le = _load("v1_learning_experiments")
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    from fourws.rl.sb3 import BatchedVecEnv

    venv = VecNormalize(VecMonitor(BatchedVecEnv(4, seed=3, env_id=le.ENV)))
    model = PPO("MlpPolicy", venv, seed=3, device="cpu", n_steps=64)

    def gap(model: PPO) -> float:
        """Mean squared gap (action units) of the action mean to the PD follower on fresh PD-driven states."""
        pd = le.WaypointPD(le.get_spec(le.ENV).make_config())
        venv.training = False
        venv.reset()
        gaps = []
        for _ in range(50):
            raw = venv.get_original_obs()
            a = np.clip(pd(raw), -1.0, 1.0)
            mean = model.policy.get_distribution(torch.as_tensor(venv.normalize_obs(raw))).distribution.mean
            gaps.append(float(((mean.detach().numpy() - a) ** 2).mean()))
            venv.step(a)
        venv.training = True
        return float(np.mean(gaps))

    untrained = PPO("MlpPolicy", venv, seed=3, device="cpu", n_steps=64)
    info = le.imitate_pd(model, venv, 2000, 20, seed=0)
    assert info["steps"] == 2000 and 0 <= info["safe_episodes"] <= info["episodes"]
    assert gap(model) < 0.2 * gap(untrained)


@pytest.mark.parametrize("args, message", [
    (["--imitate", "512", "--residual", "0.5"], "does not combine with --residual"),
    (["--robots", "0"], "--robots must be >= 1, got 0")])
def test_bad_experiment_options_are_refused_before_any_work(tmp_path, capsys, args, message):
    le = _load("v1_learning_experiments")
    with pytest.raises(SystemExit):
        le.main([*args, "--out", str(tmp_path / "run")])
    assert message in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


def test_near_miss_clearance_is_the_disc_gap(tmp_path):
    le = _load("v1_learning_experiments")
    from fourws.envs.spec import get_spec
    from fourws.sim.robot import wheel_contact_points

    env = get_spec(le.ENV).make_vector(1)
    env.reset(seed=10_000)
    task = env.task
    field, g = task.episodes[0].field, task.world.robot.geometry
    # Every wheel-plant pair, one at a time: the gap between the wheel's contact disc and
    # the plant's bounding disc; the clearance is the smallest.
    wheels = wheel_contact_points(task.world.pose[:1], g)[0]
    gaps = [float(((w - xy) ** 2).sum() ** 0.5 - r - g.wheel_width / 2)
            for w in wheels for xy, r in zip(field.plant_xy, field.plant_radius)]
    assert le.clearance(task, 0) == pytest.approx(min(gaps), abs=1e-12)


@pytest.mark.parametrize("recipe", ["paper", "v1"])
def test_learning_experiments_decay_the_v1_learning_rate_once_over_the_whole_run(tmp_path, recipe):
    le = _load("v1_learning_experiments")
    out = tmp_path / recipe
    # Three rollouts of 8 x 256 steps, evaluated after each.
    assert le.main(["--recipe", recipe, "--robots", "8", "--residual", "0.5", "--timesteps", "6144",
                    "--eval-every", "2048", "--episodes", "2", "--out", str(out)]) == 0
    experiment = json.loads((out / "experiment.json").read_text())
    curve = experiment["curve"]
    assert experiment["n_envs"] == 8
    assert [c["timesteps"] for c in curve] == [2048, 4096, 6144]
    # SB3 sets the rate after each rollout from the progress left, 1 - t / 6144: the v1 section's
    # lin_3e-4 gives 2e-4, 1e-4 and 0 (successive learn(2048) calls would give 0 every time);
    # the paper's rate is constant.
    expected = [2e-4, 1e-4, 0.0] if recipe == "v1" else [3e-4] * 3
    assert [c["learning_rate"] for c in curve] == pytest.approx(expected, abs=1e-12)


def _fake_eval(root: Path, name: str, policy: str, outcomes: list[tuple[bool, int]], seed: int = 10_000,
               **ablation: object) -> None:
    """An eval directory as `fourws eval --out` writes it, reduced to what the tables read."""
    d = root / name
    d.mkdir(parents=True)
    (d / "summary.json").write_text(json.dumps({"policy": policy, "layout": "potato_v1", "camera": "geometric",
                                                "ablate": [], **ablation}))
    rows = ["episode,seed,success,plants_damaged"] + [
        f"{i},{seed + i},{success},{damaged}" for i, (success, damaged) in enumerate(outcomes)]
    (d / "episodes.csv").write_text("\n".join(rows) + "\n")


def test_paired_table_counts_each_episode_once_and_tests_the_discordant_ones(tmp_path):
    rt = _load("results_table_v1")
    # Episode by episode (safe = success with no plant damaged): the policy alone solves 3
    # (one of PD's successes damaged a plant), PD alone 1, both 2, neither 1.
    ppo = [(True, 0), (True, 0), (True, 0), (True, 0), (True, 0), (False, 0), (False, 1)]
    pd = [(True, 0), (True, 0), (False, 1), (True, 1), (False, 0), (True, 0), (False, 0)]
    _fake_eval(tmp_path, "a", "/runs/v1-envs64-seed1", ppo)
    _fake_eval(tmp_path, "b", "pd", pd)
    _fake_eval(tmp_path, "c", "heuristic", [(False, 1)] * 6 + [(True, 0)])
    _fake_eval(tmp_path, "e", "/runs/v1-linlr-seed1", ppo)  # not a paired group
    _fake_eval(tmp_path, "f", "/runs/v1-ent-seed1", ppo)  # the 8-robot group is paired too
    _fake_eval(tmp_path, "g", "/runs/v1-residual-envs64-seed0", ppo)  # and the residual with 64 robots
    _fake_eval(tmp_path, "h", "/runs/v2ft-image-seed2", ppo)  # and v2's seeds fine-tuned with images
    summaries = rt.rows(tmp_path)
    paired = rt.paired_table(summaries).splitlines()
    assert [row.split("|")[1].strip() for row in paired[2:]] == [
        "PPO fine-tuned with images (200k steps) seed 2",
        "PPO+VecNormalize, linear lr, entropy 0.01, 8 robots seed 1",
        "PPO+VecNormalize, linear lr, entropy 0.01, 64 robots seed 1",  # robot counts in order
        "residual PPO on the PD follower, shipped hyperparameters, 64 robots seed 0"]  # nothing else
    cells = [c.strip() for c in paired[2].strip("|").split("|")]
    assert cells[3:7] == ["2", "3", "1", "1"]
    assert cells[7] == f"+{100 * 2 / 7:.1f} points"
    assert float(cells[8]) == pytest.approx(0.625, abs=0.01)  # 2 * (1 + 4) / 16, to 2 digits
    # Every episode is solved by someone: 10005 by PD alone, 10006 by the heuristic alone.
    assert rt.solved_by_any(summaries) == ("* potato_v1, geometric: 7 of 7 episodes solved safely by at least one "
                                           "of 7 policies")
    _fake_eval(tmp_path, "d", "/runs/v1-envs64-seed2", ppo, seed=20_000)
    with pytest.raises(ValueError, match="same episodes"):
        rt.paired_table(rt.rows(tmp_path))


def test_table_rows_order_robot_counts_by_value():
    rt = _load("results_table_v1")
    labels = ["PPO, 128 robots seed 0", "PPO, 32 robots seed 1", "PPO, 8 robots seed 2", "PPO, 32 robots seed 0"]
    assert sorted(labels, key=rt._natural) == ["PPO, 8 robots seed 2", "PPO, 32 robots seed 0",
                                               "PPO, 32 robots seed 1", "PPO, 128 robots seed 0"]


def test_ablated_rows_say_what_was_blinded_and_stay_out_of_the_comparisons(tmp_path):
    rt = _load("results_table_v1")
    outcomes = [(True, 0), (False, 0)]
    _fake_eval(tmp_path, "plain", "pd", outcomes)
    _fake_eval(tmp_path, "sensor", "pd", [(True, 0), (True, 0)], ablate=["track_error"], ablate_scope="sensor")
    _fake_eval(tmp_path, "input", "pd", outcomes, ablate=["track_error"], ablate_scope="input")
    # Written before the scope was recorded: an input-only ablation.
    _fake_eval(tmp_path, "old", "/runs/v1-envs64-seed0", outcomes, ablate=["track_error"])
    summaries = {s["dir"].name: s["label"] for s in rt.rows(tmp_path)}
    assert summaries == {"plain": "PD waypoint follower", "sensor": "PD waypoint follower (blind)",
                         "input": "PD waypoint follower (input blind)",
                         "old": "PPO+VecNormalize, linear lr, entropy 0.01, 64 robots seed 0 (input blind)"}
    # The blinded PD follower solves episode 10001, which no unblinded policy does.
    assert rt.solved_by_any(rt.rows(tmp_path)) == ("* potato_v1, geometric: 1 of 2 episodes solved safely by at "
                                                   "least one of 1 policy; by none: 10001")


def test_pair_compares_two_evaluations_episode_by_episode(tmp_path, monkeypatch, capsys):
    rt = _load("results_table_v1")
    _fake_eval(tmp_path, "a", "/runs/v2-envs64-seed1", [(True, 0), (True, 0), (True, 1), (False, 0)])
    _fake_eval(tmp_path, "b", "pd", [(True, 0), (False, 0), (True, 0), (True, 0)])
    monkeypatch.setattr("sys.argv", ["results_table_v1.py", str(tmp_path), "--pair", "a", "b"])
    assert rt.main() == 0
    # a alone solves the second episode; b alone the third (a damaged a plant) and the fourth.
    assert capsys.readouterr().out == "a alone 1, b alone 2, of 4 episodes: exact McNemar p = 1\n"
