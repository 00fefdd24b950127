"""Training, evaluation and the experiment commands (fast versions of the real runs)."""

import argparse
import json
import pickle
import subprocess
import sys
import zipfile

import numpy as np
import pytest

from fourws.apps.cli import COMMANDS, main
from fourws.envs.nav import NavTask
from fourws.rl.evaluation import evaluate, evaluate_parallel, make_policy, shipped_policy_path
from fourws.rl.training import load_policy, train


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    train("ppo", timesteps=2048, seed=0, out=out, progress_bar=False)
    return out


def test_short_training_writes_a_model_that_loads_and_acts(tiny_run):
    meta = json.loads((tiny_run / "run.json").read_text())
    assert meta["algo"] == "ppo" and meta["seed"] == 0 and meta["timesteps"] == 2048
    assert "fourws train" in meta["command"]
    model = load_policy(tiny_run)
    action, _ = model.predict(np.zeros((3, model.observation_space.shape[0]), dtype=np.float32), deterministic=True)
    assert action.shape == (3, 1)
    assert (tiny_run / "monitor.csv").read_text().count("\n") > 2


def test_training_on_the_cpu_is_deterministic_given_the_seed(tmp_path):
    # docs/reproduce.md rests on this: a seed's run, repeated, gives the same weights and
    # the same VecNormalize statistics (the v1 section normalises).
    eight = {"n_envs": 8}  # one update of 8 x 256 steps instead of the section's 64 x 256
    runs = [train("ppo", env_id="fourws/CropRowNav-v1", timesteps=2048, seed=4, out=tmp_path / name,
                  progress_bar=False, overrides=eight) for name in ("a", "b")]
    with zipfile.ZipFile(runs[0]) as a, zipfile.ZipFile(runs[1]) as b:
        assert a.read("policy.pth") == b.read("policy.pth")
    other = train("ppo", env_id="fourws/CropRowNav-v1", timesteps=2048, seed=5, out=tmp_path / "c",
                  progress_bar=False, overrides=eight)
    with zipfile.ZipFile(runs[0]) as a, zipfile.ZipFile(other) as c:
        assert a.read("policy.pth") != c.read("policy.pth")  # the comparison can tell runs apart
    stats = [pickle.loads(  # the test's own files
        (r.parent / "vecnormalize.pkl").read_bytes()).obs_rms for r in runs]
    assert stats[0].count == stats[1].count > 0
    np.testing.assert_array_equal(stats[0].mean, stats[1].mean)
    np.testing.assert_array_equal(stats[0].var, stats[1].var)


def test_missing_or_corrupted_policy_gives_clear_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="no policy file"):
        load_policy(tmp_path / "nothing.zip")
    bad = tmp_path / "model.zip"
    bad.write_bytes(b"this is not a zip file")
    with pytest.raises(ValueError, match="not a readable"):
        load_policy(bad)


def test_other_algorithms_train_briefly(tmp_path):
    for algo in ("sac", "td3", "a2c"):
        path = train(algo, timesteps=300, seed=1, out=tmp_path / algo, progress_bar=False)
        assert load_policy(path.parent).predict(np.zeros((1, 25), dtype=np.float32))[0].shape == (1, 1)


@pytest.mark.parametrize("env_id", ["fourws/CropRowNav-v0", "fourws/CropRowNav-v1", "fourws/CropRowNav-v2",
                                    "fourws/CropRowNav-v3",
                                    "fourws/RowTracking-v1"])
def test_shipped_policy_reaches_documented_success(env_id):
    # docs/results.md documents each shipped policy's success on its evaluation protocol
    # (recorded in the policy's JSON); 40 other episodes must not fall below it by more
    # than statistical error allows.
    from fourws.envs.spec import get_spec

    path = shipped_policy_path(get_spec(env_id).default_policy)
    documented = json.loads(path.with_suffix(".json").read_text())["eval"]["success_rate"]
    policy, reset = make_policy("default", env_id=env_id)
    result = evaluate(policy, episodes=40, seed=50_000, env_id=env_id, reset_policy=reset)
    p = documented
    sigma = np.sqrt(max(p * (1 - p), 0.02) / 40)
    assert result.summary["success_rate"] >= p - 3 * sigma


def test_summary_means_are_over_successes():
    eps = [
        {"success": True, "distance_travelled": 4.0, "manhattan_distance": 5.0, "time": 10.0, "plants_damaged": 0,
         "mean_track_error": 10.0},
        {"success": False, "distance_travelled": 100.0, "manhattan_distance": 7.0, "time": 100.0,
         "plants_damaged": 2, "mean_track_error": 30.0},
    ]
    s = NavTask.summarise(eps)
    assert s["success_rate"] == 0.5
    assert s["mean_distance_travelled"] == 4.0 and s["mean_time"] == 10.0 and s["mean_manhattan_distance"] == 5.0
    assert s["mean_plants_damaged"] == 1.0 and s["mean_track_error"] == 20.0


def test_eval_results_do_not_depend_on_batching():
    policy, reset = make_policy("pd")
    a = evaluate(policy, episodes=5, seed=7, reset_policy=reset, batch=1)
    b = evaluate(policy, episodes=5, seed=7, reset_policy=reset, batch=5)
    assert a.episodes == b.episodes


def test_parallel_eval_equals_the_serial_one():
    # The shipped PPO policy through the image detector, in lockstep groups of 3 split
    # over two processes (episodes 0-2 and 3-4), gives the serial run's episodes bit for
    # bit, numbered as in it.
    kwargs = {"camera_mode": "image"}
    serial = evaluate(make_policy("default")[0], episodes=5, seed=11, env_kwargs=kwargs, batch=3, keep_paths=4)
    parallel = evaluate_parallel("default", episodes=5, seed=11, env_kwargs=kwargs, workers=2, batch=3,
                                 keep_paths=4)
    assert parallel.episodes == serial.episodes and parallel.summary == serial.summary
    assert len(parallel.paths) == 4 and all(np.array_equal(p, q) for p, q in zip(parallel.paths, serial.paths))
    with pytest.raises(ValueError, match="workers"):
        evaluate_parallel("pd", episodes=2, workers=0)


def test_eval_workers_from_the_command_line(tmp_path):
    # Two spawned workers, one table, the episodes numbered and seeded as in a serial run.
    out = subprocess.run([sys.executable, "-m", "fourws", "eval", "--policy", "pd", "--episodes", "20",
                          "--workers", "2", "--out", str(tmp_path)], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert sum(line.startswith("Success Percentage") for line in out.stdout.splitlines()) == 1
    episodes = json.loads((tmp_path / "results.json").read_text())["episodes"]
    assert [e["episode"] for e in episodes] == list(range(20))
    assert [e["seed"] for e in episodes] == list(range(10_000, 10_020))


def test_eval_bad_input_is_a_clear_error_not_a_traceback(tmp_path, capsys):
    for args, message in ((["--workers", "0"], "--workers must be >= 1"),
                          (["--episodes", "0"], "--episodes must be >= 1"),
                          (["--layout", "nosuch"], "nosuch: no shipped layout"),
                          (["--policy", str(tmp_path / "nothing")], "no policy file")):
        assert main(["eval", "--policy", "pd", *args, "--out", str(tmp_path)]) == 2
        assert f"fourws eval: error: {message}" in capsys.readouterr().err
    for kwargs in ({"batch": 0}, {"episodes": 0}):
        with pytest.raises(ValueError, match="must be a positive int"):
            evaluate(make_policy("pd")[0], **{"episodes": 2, **kwargs})
    with pytest.raises(ValueError, match="batch must be a positive int"):
        evaluate_parallel("pd", episodes=2, batch=0)


def test_demo_runs_headless_and_writes_figure(tmp_path, capsys):
    out = tmp_path / "demo.png"
    assert main(["demo", "--episodes", "2", "--out", str(out)]) == 0
    assert out.stat().st_size > 10_000
    assert "Success Percentage" in capsys.readouterr().out


def test_eval_writes_json_and_csv(tmp_path):
    assert main(["eval", "--policy", "pd", "--episodes", "3", "--out", str(tmp_path)]) == 0
    data = json.loads((tmp_path / "results.json").read_text())
    assert data["summary"]["episodes"] == 3 and len(data["episodes"]) == 3
    assert (tmp_path / "episodes.csv").read_text().count("\n") == 4


def test_curves_track_row_and_compare_skid(tiny_run, tmp_path):
    assert main(["curves", str(tiny_run), "--out", str(tmp_path / "c.png"), "--window", "5"]) == 0
    assert (tmp_path / "c_reward.png").exists() and (tmp_path / "c_length.png").exists()
    assert main(["track-row", "--policy", "p", "--iterations", "2", "--camera", "geometric",
                 "--out", str(tmp_path / "t.png")]) == 0
    summary = json.loads((tmp_path / "t.json").read_text())
    assert summary["iterations"] == 2 and 8.5 < summary["path_length"] < 10
    assert (tmp_path / "t_path.png").exists() and (tmp_path / "t_error.png").exists()
    assert main(["compare-skid", "--policy", "pd", "--out", str(tmp_path / "s.png")]) == 0
    res = json.loads((tmp_path / "s.json").read_text())
    skid, wis = res["PD controller (skid steer)"], res["PD waypoint follower (4WIS4WID)"]
    assert skid["reached"] and wis["reached"]
    # The paper's finding: rotating in place makes the skid-steer robot slower.
    assert wis["time"] < skid["time"]


@pytest.mark.parametrize("command", [None, *COMMANDS])
def test_every_command_help_works(command):
    args = [sys.executable, "-m", "fourws", *([command] if command else []), "--help"]
    out = subprocess.run(args, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and "usage" in out.stdout


@pytest.mark.parametrize("command", COMMANDS)
def test_every_option_says_what_it_means(command):
    from fourws.apps.cli import build_parser

    parser = build_parser(command)
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    for action in sub.choices[command]._actions:
        if action.dest == "help":
            continue
        # Not only "(default: ...)": a line of meaning first.
        assert action.help and not action.help.startswith("(default"), (command, action.option_strings or action.dest)


def test_curves_clamp_the_window_and_say_so(tiny_run, tmp_path, capsys, monkeypatch):
    import fourws.rl.experiments as experiments
    from fourws.rl.experiments import read_monitor

    titles = []
    original = experiments.save_figure
    monkeypatch.setattr(experiments, "save_figure",
                        lambda fig, path: (titles.append(fig.axes[0].get_title()), original(fig, path))[1])
    n = len(read_monitor(tiny_run)["reward"])
    assert 1 <= n < 100
    assert main(["curves", str(tiny_run), "--out", str(tmp_path / "c.png")]) == 0
    err = capsys.readouterr().err
    assert f"has only {n} episodes, fewer than the 100-episode window" in err
    assert titles == [f"mean episode reward (rolling mean over {n} episodes)",
                      f"mean episode length (steps) (rolling mean over {n} episodes)"]
    # A run that has not finished an episode yet: one clear line, no empty plot.
    empty = tmp_path / "empty"
    empty.mkdir()
    (empty / "monitor.csv").write_text('#{"t_start": 0, "env_id": "x"}\nr,l,t,is_success\n')
    assert main(["curves", str(empty), "--out", str(tmp_path / "e.png")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "records no finished episode: the run is too short to plot" in err


def test_smoothing_is_stable_baselines3s_window_func():
    from stable_baselines3.common.results_plotter import window_func

    from fourws.rl.experiments import smooth

    t, y = np.cumsum(np.arange(1, 31)), np.random.default_rng(0).normal(size=30)
    for window in (1, 7, 30):
        ours, theirs = smooth(t, y, window), window_func(t, y, window, np.mean)
        assert np.array_equal(ours[0], theirs[0]) and np.allclose(ours[1], theirs[1])


def test_a_resumed_runs_episodes_stay_after_the_first_runs_in_load_results(tmp_path):
    # The resumed log starts 1000 s later; its own episode times restart near 0.
    from fourws.rl.experiments import read_monitor
    from fourws.rl.training import append_monitor

    run = tmp_path / "run"
    run.mkdir()
    (run / "monitor.csv").write_text('#{"t_start": 5000.0, "env_id": "x"}\nr,l,t,is_success\n'
                                     "1.0,10,50.0,False\n2.0,20,90.0,True\n")
    resumed = run / "resume.monitor.csv"
    resumed.write_text('#{"t_start": 6000.0, "env_id": "x"}\nr,l,t,is_success\n3.0,30,1.5,False\n4.0,40,2.5,True\n')
    append_monitor(run / "monitor.csv", resumed)
    resumed.unlink()
    m = read_monitor(run)
    assert m["reward"].tolist() == [1.0, 2.0, 3.0, 4.0]
    assert m["timesteps"].tolist() == [10, 30, 60, 100]
    assert m["success"].tolist() == [False, True, False, True]
    assert (run / "monitor.csv").read_text().splitlines()[-1] == "4.0,40,1002.500000,True"


def test_evaluation_reports_its_progress_after_every_group():
    policy, reset = make_policy("pd")
    seen = []
    evaluate(policy, episodes=5, seed=7, reset_policy=reset, batch=2, progress=seen.append)
    assert seen == [2, 4, 5]
