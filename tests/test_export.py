"""`fourws export`: ONNX graphs that reproduce model.predict, their JSON, and OnnxPolicy."""

import contextlib
import hashlib
import io
import json
import logging
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest

import fourws
from fourws.apps.cli import main
from fourws.envs.config import NavConfig
from fourws.envs.nav import CropRowNavEnv, CropRowNavVectorEnv, NavTask
from fourws.rl.evaluation import evaluate, make_policy, shipped_policy_path
from fourws.rl.export import (
    ObsNormalization,
    action_description,
    export_policy,
    observation_layout,
    resolve_policy,
)
from fourws.rl.onnx_policy import OnnxPolicy
from fourws.rl.policies import SafeModel, detect_algo, load_model
from fourws.sim.validation import UntrustedFileError
from fourws.rl.training import load_policy

TOL = 1e-5


def _sha256(path):
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _predict(model, obs):
    return model.predict(obs, deterministic=True)[0].reshape(len(obs), -1)


@pytest.fixture(scope="module")
def observations():
    """1000 CropRowNav observations: 800 from robots driven by random actions, 200 uniform."""
    venv = CropRowNavVectorEnv(num_envs=40)
    obs, _ = venv.reset(seed=3)
    rng = np.random.default_rng(3)
    collected = [obs]
    for _ in range(19):
        obs, *_ = venv.step(rng.uniform(-1, 1, (40, 1)).astype(np.float32))
        collected.append(obs)
    uniform = rng.uniform(-1, 1, (200, obs.shape[1])).astype(np.float32)
    return np.concatenate(collected + [uniform])


class _Records(logging.Handler):
    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.records: list[logging.LogRecord] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.records.append(record)


@pytest.fixture(scope="module")
def shipped(tmp_path_factory):
    """The shipped PPO policy exported by the command line.

    Returns the ONNX path, what the command printed (stdout, stderr) and the warnings
    and log records of level WARNING or above that the export raised.
    """
    out = tmp_path_factory.mktemp("export") / "policy.onnx"
    stdout, stderr, records = io.StringIO(), io.StringIO(), _Records()
    logging.getLogger("torch.onnx").addHandler(records)
    try:
        with warnings.catch_warnings(record=True) as caught, contextlib.redirect_stdout(stdout), \
                contextlib.redirect_stderr(stderr):
            warnings.simplefilter("always")
            assert main(["export", "default", "--onnx", str(out)]) == 0
    finally:
        logging.getLogger("torch.onnx").removeHandler(records)
    noise = [str(w.message) for w in caught] + [r.getMessage() for r in records.records]
    return out, (stdout.getvalue(), stderr.getvalue()), noise


@pytest.fixture(scope="module")
def shipped_model():
    return load_policy(shipped_policy_path())


def test_shipped_ppo_matches_predict_on_1000_observations(shipped, shipped_model, observations):
    import onnxruntime as ort

    out, (stdout, _), _ = shipped
    assert f"wrote {out}" in stdout and "PPO" in stdout
    reference = _predict(shipped_model, observations)
    # Real behaviour, not a flat output: the policy steers both ways and saturates often.
    assert reference.std() > 0.3 and (np.abs(reference) == 1.0).mean() > 0.1
    session = ort.InferenceSession(str(out), providers=["CPUExecutionProvider"])
    (inp,), (outp,) = session.get_inputs(), session.get_outputs()
    assert (inp.name, inp.shape, inp.type) == ("obs", ["batch", 25], "tensor(float)")
    assert (outp.name, outp.shape) == ("action", ["batch", 1])
    got = session.run(None, {"obs": observations})[0]
    assert got.shape == (1000, 1) and got.dtype == np.float32
    assert np.abs(got - reference).max() <= TOL
    # The batch axis is dynamic: one observation at a time gives the same actions.
    one = session.run(None, {"obs": observations[:1]})[0]
    assert one.shape == (1, 1) and np.abs(one - reference[:1]).max() <= TOL
    assert np.abs(OnnxPolicy(out)(observations) - reference).max() <= TOL


def test_graph_is_valid_minimal_deterministic_and_quiet(shipped, tmp_path):
    import onnx

    out, (_, stderr), noise = shipped
    assert stderr == "" and noise == []  # a clean export warns about nothing
    proto = onnx.load(out)
    onnx.checker.check_model(proto, full_check=True)
    assert [(o.domain, o.version) for o in proto.opset_import] == [("", 18)]
    # Only the actor: the value network and the log-std are not in the graph.
    assert {n.op_type for n in proto.graph.node} == {"Gemm", "Tanh", "Clip"}
    again = export_policy("ppo_croprownav", tmp_path / "again.onnx")
    # The same model always gives the same file.
    assert again.onnx_path.read_bytes() == out.read_bytes()


def test_json_describes_source_graph_observations_and_actions(shipped):
    out, *_ = shipped
    meta = json.loads(out.with_suffix(".json").read_text())
    assert meta["algo"] == "ppo" and meta["fourws_version"] == fourws.__version__ and meta["opset"] == 18
    assert meta["source"]["sha256"] == _sha256(shipped_policy_path())
    assert meta["source"]["policy_class"] == "ActorCriticPolicy"
    assert meta["env"] == {"id": "fourws/CropRowNav-v0", "options": {}, "options_from": "run metadata"}
    assert meta["onnx"]["sha256"] == _sha256(out) and meta["onnx"]["file"] == "policy.onnx"
    assert meta["onnx"]["inputs"] == [{"name": "obs", "dtype": "float32", "shape": ["batch", 25]}]
    assert meta["onnx"]["outputs"] == [{"name": "action", "dtype": "float32", "shape": ["batch", 1]}]
    layout = meta["observation"]["layout"]
    assert [b["name"] for b in layout] == [b.name for b in NavTask.obs_blocks(NavConfig())]
    offsets = np.cumsum([0] + [b["size"] for b in layout])
    assert [b["offset"] for b in layout] == offsets[:-1].tolist()
    assert offsets[-1] == meta["observation"]["dim"] == 25
    assert meta["observation"]["normalization"] is None
    assert meta["observation"]["low"] == [-1.0] * 25 and meta["observation"]["high"] == [1.0] * 25
    action = meta["action"]
    assert action["dim"] == 1 and action["low"] == [-1.0] and action["high"] == [1.0]
    assert "clipped" in action["deterministic"]
    cfg = NavConfig()
    assert action["control_period_s"] == cfg.dt
    assert action["modes"]["symmetric"]["forward_speed_m_per_s"] == pytest.approx(0.3)
    assert action["modes"]["symmetric"]["yaw_rate_rad_per_s_per_unit"] == cfg.omega_symmetric
    assert action["modes"]["zero_turn"]["yaw_rate_rad_per_s_per_unit"] == cfg.omega_other
    assert action["modes"]["lateral"]["lateral_speed_m_per_s_per_unit"] == pytest.approx(
        cfg.omega_other * cfg.robot.geometry.wheel_radius)
    assert meta["verification"]["max_abs_diff"] <= TOL


def test_layout_scales_turn_observations_back_into_physical_units():
    env = CropRowNavEnv()
    env.reset(seed=5)
    for a in (0.4, -0.7, 0.2):
        obs, *_ = env.step(np.array([a], dtype=np.float32))
    t, w = env.unwrapped.task, env.unwrapped.world
    blocks = {blk["name"]: blk for blk in observation_layout("fourws/CropRowNav-v0")}

    def physical(name):
        blk = blocks[name]
        return obs[blk["offset"]: blk["offset"] + blk["size"]].astype(np.float64) * blk["scale"]

    np.testing.assert_allclose(physical("robot_xy"), w.pose[0, :2] - t.centre[0], atol=1e-5)
    np.testing.assert_allclose(physical("steer"), w.cmd_angles[0], atol=1e-5)
    np.testing.assert_allclose(physical("wheel_speed"), w.cmd_speeds[0], atol=1e-4)
    np.testing.assert_allclose(physical("track_error"), np.minimum(t.track_error[0], 120.0), atol=1e-4)
    hist = blocks["prev_actions"]
    np.testing.assert_allclose(obs[hist["offset"]: hist["offset"] + 3], [0.2, -0.7, 0.4], atol=1e-6)


def test_row_tracking_layout_matches_the_environment():
    layout = observation_layout("fourws/RowTracking-v0")
    assert [b["offset"] for b in layout] == [0, 1, 2, 5, 8, 12] and sum(b["size"] for b in layout) == 13
    env = gym.make("fourws/RowTracking-v0")
    env.reset(seed=2)
    for a in (0.3, -0.5, 0.1):
        obs, *_ = env.step(np.array([a], dtype=np.float32))
    u = env.unwrapped
    blocks = {b["name"]: b for b in layout}
    steer, goal, hist = blocks["steer"], blocks["goal_remaining"], blocks["prev_actions"]
    np.testing.assert_allclose(obs[steer["offset"]: steer["offset"] + 4] * steer["scale"], u.world.cmd_angles[0], atol=1e-5)
    assert obs[goal["offset"]] * goal["scale"] == pytest.approx(u.task.goal[0, 0] - u.world.pose[0, 0], abs=1e-5)
    np.testing.assert_allclose(obs[hist["offset"]: hist["offset"] + 3], [0.1, -0.5, 0.3], atol=1e-6)
    assert action_description("fourws/RowTracking-v0", {"omega_max": 0.4})["yaw_rate_rad_per_s_per_unit"] == 0.4


# --- other algorithms and VecNormalize ------------------------------------------------------------


def _spread(linear, std):
    """Redraw a layer's weights so that an untrained policy's actions cover the action range."""
    import torch

    gen = torch.Generator().manual_seed(0)
    with torch.no_grad():
        linear.weight.copy_(torch.randn(linear.weight.shape, generator=gen) * std)
        linear.bias.zero_()


def _sac(env):
    from stable_baselines3 import SAC

    model = SAC("MlpPolicy", env, buffer_size=10, seed=0, device="cpu")
    _spread(model.actor.mu, 1.0)
    return model


def _td3(env):
    from stable_baselines3 import TD3

    model = TD3("MlpPolicy", env, buffer_size=10, seed=0, device="cpu")
    _spread(model.actor.mu[-2], 1.0)  # mu is [..., Linear, Tanh]
    return model


@pytest.mark.parametrize(("algo", "build", "bounds"), [("sac", _sac, (-2.0, 0.5)), ("td3", _td3, (-0.5, 3.0))])
def test_sac_and_td3_match_predict(algo, build, bounds, tmp_path, observations):
    # Asymmetric bounds check the rescaling from [-1, 1] that predict() applies to
    # squashed actions; with no run.json the algorithm is read from the model file.
    low, high = np.float32([bounds[0]]), np.float32([bounds[1]])
    model = build(gym.wrappers.RescaleAction(gym.make("fourws/CropRowNav-v0"), low, high))
    model.save(tmp_path / "model.zip")
    result = export_policy(tmp_path / "model.zip", tmp_path / f"{algo}.onnx")
    meta = result.metadata
    assert meta["algo"] == algo and meta["env"]["options_from"] == "default"
    assert meta["action"]["low"] == [bounds[0]] and meta["action"]["high"] == [bounds[1]]
    assert "rescaled" in meta["action"]["deterministic"]
    reference = _predict(model, observations)
    assert reference.min() >= bounds[0] and reference.max() <= bounds[1]
    assert reference.max() - reference.min() > 0.5 * (bounds[1] - bounds[0])
    policy = OnnxPolicy(result.onnx_path)
    got = policy(observations)
    assert got.shape == (1000, 1) and np.abs(got - reference).max() <= TOL
    assert np.abs(policy(observations[:1]) - reference[:1]).max() <= TOL


def test_a2c_with_vecnormalize_statistics_folded_into_the_graph(tmp_path, observations):
    from stable_baselines3 import A2C
    from stable_baselines3.common.vec_env import VecNormalize

    from fourws.rl.sb3 import BatchedVecEnv

    model = A2C("MlpPolicy", BatchedVecEnv(8, seed=0), n_steps=5, seed=0, device="cpu")
    model.learn(total_timesteps=200)
    # The Gaussian mean then leaves the bounds often, so predict()'s clipping matters.
    _spread(model.policy.action_net, 2.0)
    # Synthetic statistics, far enough from (0, 1) to change every action, and a
    # clip_obs that the test observations reach.
    rng = np.random.default_rng(7)
    vn = VecNormalize(BatchedVecEnv(2, seed=0), norm_reward=False, clip_obs=2.0)
    vn.obs_rms.mean = rng.uniform(-0.5, 0.5, 25)
    vn.obs_rms.var = rng.uniform(0.01, 0.4, 25)
    run = tmp_path / "run"
    run.mkdir()
    model.save(run / "model.zip")
    vn.save(str(run / "vecnormalize.pkl"))

    # VecNormalize statistics are a pickle: refused without trust, before anything is written.
    with pytest.raises(UntrustedFileError, match="vecnormalize.pkl holds pickled VecNormalize statistics.*--trust"):
        export_policy(run, tmp_path / "a2c.onnx")
    assert not (tmp_path / "a2c.onnx").exists()
    # The A2C archive itself (RMSprop in its policy_kwargs) loads without unpickling.
    safe = load_model(run)
    assert isinstance(safe, SafeModel) and safe.algo == "a2c"
    assert np.abs(_predict(safe, observations) - _predict(model, observations)).max() == 0.0
    result = export_policy(run, tmp_path / "a2c.onnx", trusted=True)
    assert result.metadata["algo"] == "a2c"  # told apart from PPO without run.json
    normalised = vn.normalize_obs(observations)
    assert (np.abs(normalised) == 2.0).any(), "the test data must reach VecNormalize's clipping"
    reference = _predict(model, normalised)
    assert (np.abs(reference) == 1.0).mean() > 0.1 and reference.std() > 0.3
    got = OnnxPolicy(result.onnx_path)(observations)
    assert np.abs(got - reference).max() <= TOL
    # Folding matters: the same network on raw observations acts differently.
    assert np.abs(_predict(model, observations) - reference).max() > 0.1
    norm = result.metadata["observation"]["normalization"]
    assert norm["folded_into_graph"] and norm["clip"] == 2.0 and norm["epsilon"] == vn.epsilon
    np.testing.assert_array_equal(norm["mean"], vn.obs_rms.mean)
    np.testing.assert_array_equal(norm["var"], vn.obs_rms.var)
    assert result.metadata["source"]["vecnormalize"] == {"file": "vecnormalize.pkl",
                                                         "sha256": _sha256(run / "vecnormalize.pkl")}
    np.testing.assert_array_equal(ObsNormalization.from_vecnormalize(vn)(observations), normalised)
    vn.norm_obs = False
    assert ObsNormalization.from_vecnormalize(vn) is None


# --- OnnxPolicy ---------------------------------------------------------------------------------


def test_onnx_policy_shapes_and_clear_errors(shipped, shipped_model, observations, tmp_path):
    out, *_ = shipped
    policy = OnnxPolicy(out)
    assert (policy.obs_dim, policy.act_dim) == (25, 1)
    single = policy(observations[0])
    assert single.shape == (1,)
    assert np.abs(single - _predict(shipped_model, observations[:1])[0]).max() <= TOL
    assert policy.predict(observations[:4])[0].shape == (4, 1)
    with pytest.raises(ValueError, match=r"expects \(25,\) or \(N, 25\).*robot_xy\[0:2\]"):
        policy(observations[:, :24])
    with pytest.raises(ValueError, match="shape"):
        policy(observations[None])
    bad = observations[:3].copy()
    bad[1, 6] = np.nan
    with pytest.raises(ValueError, match=r"NaN or inf at entries \[6\]"):
        policy(bad)
    with pytest.raises(ValueError, match="deterministic"):
        policy.predict(observations[:2], deterministic=False)
    with pytest.raises(FileNotFoundError, match="JSON"):
        OnnxPolicy(out, metadata=tmp_path / "missing.json")
    meta = json.loads(out.with_suffix(".json").read_text())
    meta["onnx"]["sha256"] = "0" * 64
    (tmp_path / "other.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="sha256 differs"):
        OnnxPolicy(out, metadata=tmp_path / "other.json")


def test_onnx_policy_drives_the_evaluation_like_the_torch_policy(shipped):
    out, *_ = shipped
    # Through make_policy, as `fourws eval --policy OUT.onnx` loads it.
    onnx_run = evaluate(make_policy(str(out))[0], episodes=3, seed=321)
    torch_run = evaluate(make_policy("default")[0], episodes=3, seed=321)
    assert len(onnx_run.episodes) == len(torch_run.episodes) == 3
    for a, b in zip(onnx_run.episodes, torch_run.episodes):
        assert (a["success"], a["steps"], a["plants_damaged"]) == (b["success"], b["steps"], b["plants_damaged"])
        assert a["distance_travelled"] == pytest.approx(b["distance_travelled"], rel=1e-5)


# --- errors and packaging -----------------------------------------------------------------------


def test_bad_inputs_give_clear_errors(tmp_path, capsys, monkeypatch):
    with pytest.raises(FileNotFoundError, match="no policy file at .*nothing.zip"):
        export_policy(tmp_path / "nothing.zip", tmp_path / "p.onnx")
    with pytest.raises(FileNotFoundError, match="no model.zip in run directory"):
        export_policy(tmp_path, tmp_path / "p.onnx")
    with pytest.raises(ValueError, match=r"must be an \.onnx file"):
        export_policy("default", tmp_path / "p.txt")
    with pytest.raises(ValueError, match="opset"):
        export_policy("default", tmp_path / "p.onnx", opset=11)
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "model.zip").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="not a readable stable-baselines3 model"):
        export_policy(broken, tmp_path / "p.onnx", algo="ppo")
    with pytest.raises(ValueError, match="not a readable stable-baselines3 model"):
        export_policy(broken, tmp_path / "p.onnx")
    with pytest.raises(ValueError, match="unknown algo 'dqn'"):
        export_policy(shipped_policy_path(), tmp_path / "p.onnx", algo="dqn")
    run = tmp_path / "run"
    run.mkdir()
    (run / "model.zip").write_bytes(shipped_policy_path().read_bytes())
    assert detect_algo(run / "model.zip") == "ppo"
    (run / "run.json").write_text(json.dumps({"algo": "dqn"}))
    with pytest.raises(ValueError, match="unknown algo 'dqn'"):
        export_policy(run, tmp_path / "p.onnx")
    (run / "run.json").write_text(json.dumps({"algo": "ppo", "env_kwargs": {"action_history": 5}}))
    with pytest.raises(ValueError, match="observes 25 values.*has 27"):
        export_policy(run, tmp_path / "p.onnx")
    with pytest.raises(ValueError, match="not valid for fourws/CropRowNav-v0"):
        export_policy("default", tmp_path / "p.onnx", env_kwargs={"no_such_option": 1})
    with pytest.raises(FileNotFoundError, match="no VecNormalize statistics"):
        export_policy("default", tmp_path / "p.onnx", vecnormalize=tmp_path / "vn.pkl")
    two = tmp_path / "two"
    two.mkdir()
    (two / "model.zip").write_bytes(shipped_policy_path().read_bytes())
    (two / "vecnormalize.pkl").write_bytes(b"")
    (two / "vec_normalize.pkl").write_bytes(b"")
    with pytest.raises(ValueError, match="both vecnormalize.pkl and vec_normalize.pkl"):
        export_policy(two, tmp_path / "p.onnx")

    # A graph that fails verification is deleted with its JSON, also over an earlier export.
    monkeypatch.setattr("fourws.rl.export.VERIFY_TOLERANCE", -1.0)
    (tmp_path / "p.onnx").write_bytes(b"old")
    with pytest.raises(RuntimeError, match="not fit to deploy"):
        export_policy("default", tmp_path / "p.onnx")
    assert not (tmp_path / "p.onnx").exists() and not (tmp_path / "p.json").exists()
    monkeypatch.undo()

    from stable_baselines3 import PPO

    discrete = PPO("MlpPolicy", gym.make("CartPole-v1"), n_steps=64, batch_size=64, device="cpu")
    discrete.save(tmp_path / "cartpole.zip")
    with pytest.raises(ValueError, match="only Box"):
        export_policy(tmp_path / "cartpole.zip", tmp_path / "p.onnx", env_id="CartPole-v1")

    assert main(["export", str(tmp_path / "nothing.zip"), "--onnx", str(tmp_path / "p.onnx")]) == 2
    assert "fourws export: error: no policy file at" in capsys.readouterr().err
    assert main(["export", "default", "--onnx", str(tmp_path / "p.onnx"), "--env-kwargs", "{bad"]) == 2
    assert "not valid JSON" in capsys.readouterr().err

    monkeypatch.setitem(sys.modules, "onnxscript", None)
    with pytest.raises(ImportError, match=r'onnxscript, which is not installed: pip install "fourws\[export\]"'):
        export_policy("default", tmp_path / "p.onnx")


def test_policy_specs_resolve_to_model_files(tmp_path):
    assert resolve_policy("default") == shipped_policy_path()
    assert resolve_policy("ppo_rowtracking") == shipped_policy_path("ppo_rowtracking")
    (tmp_path / "model.zip").write_bytes(b"")
    assert resolve_policy(tmp_path) == tmp_path / "model.zip"


def test_unknown_environments_get_one_block():
    layout = observation_layout("CartPole-v1", obs_dim=4)
    assert [(b["name"], b["offset"], b["size"]) for b in layout] == [("obs", 0, 4)]
    assert sum(b["size"] for b in observation_layout("fourws/CropRowNav-v0", {"action_history": 5})) == 27


def test_default_is_the_shipped_policy_of_the_environment(tmp_path):
    # "default" names the environment's shipped policy, as in eval and demo, not always v0's.
    result = export_policy("default", tmp_path / "rt.onnx", env_id="fourws/RowTracking-v0")
    assert result.metadata["source"]["sha256"] == _sha256(shipped_policy_path("ppo_rowtracking"))
    assert result.metadata["env"]["id"] == "fourws/RowTracking-v0"
