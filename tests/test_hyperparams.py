"""Hyperparameter files in rl-zoo's format, overrides, VecNormalize and the periodic evaluation."""

import json
import pickle

import numpy as np
import pytest

from fourws.apps.cli import main
from fourws.rl import hyperparams as hpf
from fourws.rl.policies import ObsNormalization, load_model, make_policy
from fourws.rl.training import DEFAULT_N_ENVS, HYPERPARAMS, ship, train
from fourws.sim.validation import ConfigError, UntrustedFileError

NAV = "fourws/CropRowNav-v0"

USER_FILE = """\
fourws/CropRowNav-v0:
  n_envs: 2
  n_timesteps: 128
  policy: 'MlpPolicy'
  normalize: "{'norm_obs': True, 'norm_reward': False}"
  policy_kwargs: "dict(net_arch=[16, 16], activation_fn=nn.ReLU)"
  learning_rate: lin_1e-3
  n_steps: 32
  batch_size: 32
  n_epochs: 1
"""


@pytest.mark.parametrize("algo", list(HYPERPARAMS))
def test_shipped_files_hold_the_documented_hyperparameters(algo):
    # `fourws train` without a file trains exactly with HYPERPARAMS (the paper's PPO table).
    for env_id in (NAV, "fourws/RowTracking-v0", "Pendulum-v1"):
        hp = hpf.resolve(algo, env_id)
        assert hp.n_envs == DEFAULT_N_ENVS[algo] and hp.policy == "MlpPolicy" and hp.normalize is None
        expected = dict(HYPERPARAMS[algo])
        if algo == "ppo":
            expected["n_steps"] //= hp.n_envs  # the file's n_steps is per robot, as in rl-zoo
        if algo == "td3":
            expected["noise_type"], expected["noise_std"] = "normal", expected.pop("action_noise_sigma")
        assert hp.to_json() == expected
    assert hpf.resolve("ppo", NAV).n_timesteps == 1_000_000
    # --n-envs keeps PPO's 2048 steps per update; --set n_envs does not (rl-zoo's meaning).
    assert hpf.resolve("ppo", NAV, n_envs=4).kwargs["n_steps"] == 512
    assert hpf.resolve("ppo", NAV, overrides={"n_envs": 4}).kwargs["n_steps"] == 256
    with pytest.raises(ConfigError, match="n_envs=3 must divide PPO's 2048 steps per update"):
        hpf.resolve("ppo", NAV, n_envs=3)


def test_the_v1_section_is_the_v0_one_with_vecnormalize_a_decayed_rate_an_entropy_bonus_and_64_robots():
    v0, v1 = hpf.resolve("ppo", NAV), hpf.resolve("ppo", "fourws/CropRowNav-v1")
    assert v1.n_envs == 64 and v1.kwargs["n_steps"] == 256  # 16384 steps per update
    assert {k: v for k, v in v1.to_json().items() if v0.to_json().get(k) != v} == {
        "learning_rate": "lin_3e-4", "ent_coef": 0.01}
    assert v1.normalize is not None and v0.normalize is None
    # The paper's 8 robots with rl-zoo's meaning of n_envs: 256 steps each, 2048 per update.
    eight = hpf.resolve("ppo", "fourws/CropRowNav-v1", overrides={"n_envs": 8})
    assert eight.n_envs == 8 and eight.kwargs["n_steps"] == 256
    # v2 and v3 change only the cameras' errors, so they train with v1's hyperparameters.
    for later in ("fourws/CropRowNav-v2", "fourws/CropRowNav-v3"):
        hp = hpf.resolve("ppo", later)
        assert hp.to_json() == v1.to_json() and (hp.n_envs, hp.n_timesteps, hp.normalize) == (64, 1_000_000, v1.normalize)


def test_the_announced_training_time_scales_ppo_rollouts_with_the_robots():
    # 750 PPO steps per second with 8 robots: 1000 s; with 64, the rollout share (0.76) costs
    # an eighth as much: 1000 * (0.24 + 0.76 / 8) = 335 s. Off-policy training does not scale.
    assert hpf.expected_seconds("ppo", 750_000) == pytest.approx(1000.0)
    assert hpf.expected_seconds("ppo", 750_000, n_envs=64) == pytest.approx(335.0)
    assert hpf.expected_seconds("sac", 26_000, n_envs=4) == pytest.approx(1000.0)


def test_overrides_are_typed_as_yaml_scalars():
    over = hpf.parse_overrides(["learning_rate=1e-4", "normalize=true", "n_epochs=3", "clip_range=lin_0.2"])
    assert over == {"learning_rate": "1e-4", "normalize": True, "n_epochs": 3, "clip_range": "lin_0.2"}
    hp = hpf.resolve("ppo", NAV, overrides=over)
    assert hp.kwargs["learning_rate"] == 1e-4 and hp.kwargs["n_epochs"] == 3 and hp.normalize == {}
    import torch

    schedule = hp.build(torch)["clip_range"]
    assert schedule(1.0) == pytest.approx(0.2) and schedule(0.0) == pytest.approx(0.0)
    with pytest.raises(ConfigError, match="--set takes key=value"):
        hpf.parse_overrides(["learning_rate"])


@pytest.mark.parametrize("section, message", [
    ({"lerning_rate": 1e-3}, r"unknown PPO hyperparameter\(s\) \['lerning_rate'\]"),
    ({"batch_size": "big"}, "batch_size must be a number, got 'big'"),
    ({"n_epochs": 2.5}, "n_epochs must be an integer"),
    ({"normalize_advantage": 1}, "must be true or false"),
    ({"learning_rate": "lin_fast"}, "is not lin_NUMBER"),
    ({"frame_stack": 4}, "rl-zoo's frame_stack is not supported"),
    ({"seed": 3}, "is set by fourws train itself"),
    ({"policy": "CnnPolicy"}, "policy must be one of MlpPolicy"),
    ({"normalize": "{'norm_obs': True, 'nrm_reward': False}"}, r"unknown VecNormalize option\(s\) \['nrm_reward'\]"),
    ({"policy_kwargs": "__import__('os').system('true')"}, "is not allowed"),
    ({"policy_kwargs": "dict(activation_fn=os.system)"}, "is not allowed|not a torch.nn"),
    ({"noise_type": "pink"}, "noise_type must be one of"),
])
def test_bad_hyperparameters_are_one_line_errors(section, message):
    base = {"n_envs": 8, "n_steps": 256}
    with pytest.raises(ConfigError, match=message) as info:
        hpf.resolve("ppo", NAV, section={**base, **section})
    assert "\n" not in str(info.value)


def test_files_are_read_safely_and_need_a_section(tmp_path):
    evil = tmp_path / "evil.yml"
    evil.write_text("fourws/CropRowNav-v0: !!python/object/apply:os.system ['echo hacked']\n")
    with pytest.raises(ConfigError, match="is not a YAML file"):
        hpf.resolve("ppo", NAV, evil)
    other = tmp_path / "other.yml"
    other.write_text("CartPole-v1:\n  n_envs: 1\n")
    with pytest.raises(ConfigError, match="has no section for fourws/CropRowNav-v0"):
        hpf.resolve("ppo", NAV, other)
    with pytest.raises(FileNotFoundError, match="no hyperparameter file"):
        hpf.resolve("ppo", NAV, tmp_path / "none.yml")
    assert hpf.parse_policy_kwargs("dict(net_arch=dict(pi=[8], vf=[8]), ortho_init=False)") == {
        "net_arch": {"pi": [8], "vf": [8]}, "ortho_init": False}


def test_a_user_file_trains_with_vecnormalize_and_periodic_evaluation(tmp_path, monkeypatch):
    path = tmp_path / "ppo.yml"
    path.write_text(USER_FILE)
    out = tmp_path / "run"
    train("ppo", NAV, None, seed=0, out=out, hyperparams=path, progress_bar=False, eval_every=64, eval_episodes=2,
          env_kwargs={"episode_pool": 4})
    meta = json.loads((out / "run.json").read_text())
    assert meta["timesteps"] == 128 and meta["n_envs"] == 2 and meta["steps_per_update"] == 64
    assert meta["hyperparams"]["learning_rate"] == "lin_1e-3" and meta["hyperparams_file"] == str(path)
    assert meta["normalize"] == {"norm_obs": True, "norm_reward": False} and meta["vecnormalize"] == "vecnormalize.pkl"
    assert f"--hyperparams {path}" in meta["command"]
    assert (out / "vecnormalize.pkl").is_file()
    rows = (out / "evaluations.csv").read_text().splitlines()
    assert rows[0] == "timesteps,episodes,success_rate,safe_success_rate,mean_plants_damaged" and len(rows) == 3
    assert [int(r.split(",")[0]) for r in rows[1:]] == [64, 128]
    assert 0.0 <= meta["last_evaluation"]["success_rate"] <= 1.0
    events = b"".join(p.read_bytes() for p in (out / "tb").rglob("events.out.tfevents*"))
    assert b"eval/success_rate" in events and b"eval/mean_plants_damaged" in events
    model = load_model(out)
    assert model.predict(np.zeros((1, 25), dtype=np.float32))[0].shape == (1, 1)
    # Its statistics are a pickle: resuming such a run is refused rather than unpickling them,
    # and so is evaluating it, unless trusted; trusted, the policy sees normalised observations.
    with pytest.raises(ConfigError, match="trained with normalize"):
        train(out=out, resume=True, timesteps=256, progress_bar=False)
    with pytest.raises(UntrustedFileError, match="--trust"):
        make_policy(out)
    policy, _ = make_policy(out, trusted=True)
    obs = np.full((3, 25), 0.5, dtype=np.float32)
    stats = ObsNormalization.from_vecnormalize(out / "vecnormalize.pkl", trusted=True)
    np.testing.assert_array_equal(policy(obs), model.predict(stats(obs), deterministic=True)[0])
    # Shipped, the statistics become plain numbers in the policy's JSON: the shipped policy
    # acts the same without any trust, because nothing is unpickled any more.
    import fourws.rl.policies as policies

    shipped = tmp_path / "policies"
    shipped.mkdir()
    monkeypatch.setattr(policies, "_policies_dir", lambda: shipped)
    with pytest.raises(UntrustedFileError, match="--trust"):
        ship(out, "ppo_normalised")
    meta_path = ship(out, "ppo_normalised", trusted=True)
    assert json.loads(meta_path.read_text())["obs_normalization"]["mean"] == stats.mean.tolist()
    from_json, _ = make_policy("ppo_normalised")
    np.testing.assert_array_equal(from_json(obs), policy(obs))


def test_cli_hyperparams_set_and_the_announced_default_length(tmp_path, capsys):
    path = tmp_path / "ppo.yml"
    path.write_text(USER_FILE.replace("normalize: \"{'norm_obs': True, 'norm_reward': False}\"", "normalize: false"))
    out = tmp_path / "run"
    assert main(["train", "--hyperparams", str(path), "--set", "n_timesteps=64", "--set", "gamma=0.9",
                 "--out", str(out), "--no-progress", "--env-kwargs", '{"episode_pool": 4}']) == 0
    err = capsys.readouterr().err
    assert "no --timesteps: training 64 timesteps (n_timesteps of" in err and "pass --timesteps" in err
    meta = json.loads((out / "run.json").read_text())
    assert meta["timesteps"] == 64 and meta["hyperparams"]["gamma"] == 0.9
    assert meta["hyperparams_set"] == {"n_timesteps": 64, "gamma": 0.9} and "--set gamma=0.9" in meta["command"]
    # Resuming rebuilds the run's own hyperparameters (not the shipped ones).
    assert main(["train", "--resume", "--timesteps", "128", "--out", str(out), "--no-progress"]) == 0
    meta = json.loads((out / "run.json").read_text())
    assert meta["timesteps_done"] == 128 and meta["hyperparams"]["gamma"] == 0.9 and meta["n_envs"] == 2
    for args, message in ((["--set", "lerning_rate=1"], "unknown PPO hyperparameter(s) ['lerning_rate']"),
                          (["--set", "batch_size=big"], "batch_size must be a number"),
                          (["--hyperparams", str(tmp_path / "none.yml")], "no hyperparameter file")):
        assert main(["train", *args, "--out", str(tmp_path / "bad"), "--no-progress"]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and message in err, err
    assert not (tmp_path / "bad").exists()


def _weights(model_zip):
    return {k: v.numpy() for k, v in load_model(model_zip).policy.state_dict().items()}


def test_fine_tuning_starts_from_the_policys_weights_and_statistics(tmp_path):
    path = tmp_path / "ppo.yml"
    path.write_text(USER_FILE)
    source, tuned = tmp_path / "source", tmp_path / "tuned"
    kwargs = {"hyperparams": path, "progress_bar": False, "env_kwargs": {"episode_pool": 4}}
    train("ppo", NAV, 128, seed=0, out=source, **kwargs)
    # At learning rate 0 the updates change nothing: the run ends with the weights it started from.
    train("ppo", NAV, 64, seed=1, out=tuned, init=source, trusted=True, overrides={"learning_rate": 0.0}, **kwargs)
    before, after = _weights(source / "model.zip"), _weights(tuned / "model.zip")
    assert before.keys() == after.keys()
    for key in before:
        np.testing.assert_array_equal(after[key], before[key], err_msg=key)
    # The observation statistics carry on, weighted as the source's 128 timesteps, instead of
    # restarting: the 64 new steps and 2 resets are added to them.
    stats = pickle.loads((tuned / "vecnormalize.pkl").read_bytes()).obs_rms
    assert stats.count == 128 + 64 + 2
    meta = json.loads((tuned / "run.json").read_text())
    assert meta["timesteps_done"] == 64 and meta["init"]["policy"] == str(source)
    assert meta["init"]["model_sha256"] == json.loads((source / "run.json").read_text())["model_sha256"]
    assert f"--init {source} --trust" in meta["command"]


def test_fine_tuning_refuses_a_policy_that_does_not_fit(tmp_path, capsys):
    path = tmp_path / "ppo.yml"
    path.write_text(USER_FILE)
    source = tmp_path / "source"
    train("ppo", NAV, 64, seed=0, out=source, hyperparams=path, progress_bar=False, env_kwargs={"episode_pool": 4})
    bad = tmp_path / "bad"
    for kwargs, error, message in (
            ({"init": source}, UntrustedFileError, "--trust"),  # its statistics are a pickle
            ({"init": "pd"}, ConfigError, "must be a trained stable-baselines3 policy"),
            ({"init": source, "trusted": True, "algo": "a2c", "hyperparams": None}, ConfigError, "is a PPO policy"),
            ({"init": source, "trusted": True, "hyperparams": None}, ConfigError, "observation normalisation"),
            ({"init": source, "out": source, "resume": True}, ConfigError, "pass one of them"),
            ({"init": tmp_path / "none"}, FileNotFoundError, "no policy file")):
        args = {"algo": "ppo", "env_id": NAV, "timesteps": 64, "out": bad, "hyperparams": path, "progress_bar": False,
                **kwargs}
        with pytest.raises(error, match=message):
            train(**args)
        assert not bad.exists()
    # Another environment's observations, or another network, do not fit: refused, and nothing is left behind.
    row = tmp_path / "row.yml"
    row.write_text(USER_FILE.replace(NAV, "fourws/RowTracking-v0"))
    wider = tmp_path / "wider.yml"
    wider.write_text(USER_FILE.replace("net_arch=[16, 16]", "net_arch=[32, 32]"))
    for args, message in ((["--env", "fourws/RowTracking-v0", "--hyperparams", str(row)], "observes [25] entries"),
                          (["--hyperparams", str(wider)], "does not fit this run's network")):
        assert main(["train", *args, "--init", str(source), "--trust", "--timesteps", "64", "--out", str(bad),
                     "--no-progress"]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and message in err, err
        assert not bad.exists()
