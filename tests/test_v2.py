"""CropRowNav-v2: v1 with the image pipeline's camera errors (outliers and false detections)
and gated re-anchoring."""

from __future__ import annotations

import math
from pathlib import Path
from statistics import NormalDist

import gymnasium as gym
import numpy as np
import pytest

import fourws  # noqa: F401
from fourws.envs.config import NavConfig, NavV1Config, NavV2Config
from fourws.perception.camera import default_cameras
from fourws.perception.detector import DetectorConfig
from fourws.perception.sensors import IMAGE_MATCHED_NOISE, CameraNoise, GeometricCameras
from fourws.sim.field import load_layout, sample_field
from fourws.sim.validation import ConfigError
from loading import load_file

ROOT = Path(__file__).resolve().parents[1]


def sensors(noise: CameraNoise, pose: np.ndarray, field) -> tuple:
    """Exact and noisy readings of len(pose) robots on ``field``, robot i's noise from seed i."""
    cams, det = default_cameras(), DetectorConfig()
    exact = GeometricCameras(cams, det, len(pose), lines=True)
    noisy = GeometricCameras(cams, det, len(pose), noise=noise)
    for i in range(len(pose)):
        exact.set_field(i, field)
        noisy.set_field(i, field, np.random.default_rng(i))
    return exact.measure(pose), noisy.measure(pose), det


def _example(name: str):
    """The module of ``examples/NAME.py``."""
    return load_file(ROOT / "examples" / f"{name}.py")


def binomial_ok(observed: float, p: float, n: int) -> bool:
    """``observed`` is within 4 sigma of a binomial rate ``p`` over ``n`` trials."""
    return abs(observed - p) < 4.0 * math.sqrt(p * (1.0 - p) / n)


def uniform_ok(u: np.ndarray, width: float) -> bool:
    """Each quarter of [0, width] holds a quarter of ``u``, within 4 sigma."""
    counts = np.histogram(u, bins=4, range=(0.0, width))[0]
    return counts.sum() == len(u) and all(binomial_ok(c / len(u), 0.25, len(u)) for c in counts)


@pytest.fixture(scope="module")
def field():
    return sample_field(load_layout("potato"), np.random.default_rng(0))


def test_v2_is_v1_with_the_image_matched_camera_errors_and_a_gate():
    v0, v1, v2 = NavConfig(), NavV1Config(), NavV2Config()
    changed = {f for f in NavConfig.__dataclass_fields__ if getattr(v1, f) != getattr(v2, f)}
    assert changed == {"camera_noise", "anchor_gate"} and v2.camera_noise == IMAGE_MATCHED_NOISE
    assert v2.anchor_gate == 0.2 and v1.anchor_gate is None
    # v1 keeps the error model it was evaluated with: no gross errors.
    assert v1.camera_noise == CameraNoise(dropout=0.1, offset_std=5.0) and not v1.camera_noise.gross
    assert v0.camera_noise is None
    env = gym.make("fourws/CropRowNav-v2").unwrapped
    assert env.config == v2


def test_outliers_are_detections_anywhere_in_the_crop_at_the_stated_rate(field):
    n = 2000
    # Robots straddling the middle row halfway along it: both cameras see it.
    x = field.section_bounds[2, [0, 2]].mean()
    pose = np.column_stack((np.full(n, x), np.full(n, field.row_y[2]), np.zeros(n)))
    a, b, det = sensors(CameraNoise(dropout=0.0, offset_std=0.0, outlier=0.3), pose, field)
    assert a.detected.all() and b.detected.all()
    moved = b.centre_u != a.centre_u
    assert binomial_ok(moved.mean(), 0.3, moved.size)
    assert uniform_ok(b.centre_u[moved], det.crop_width)
    np.testing.assert_array_equal(b.error, np.minimum(np.abs(b.centre_u - det.centre_u), det.default_error))


def test_false_detections_report_a_row_anywhere_where_none_is_visible(field):
    n = 2000
    # Far outside the field: no camera sees a row.
    pose = np.column_stack((np.full(n, -50.0), np.full(n, -50.0), np.zeros(n)))
    a, b, det = sensors(CameraNoise(dropout=0.1, offset_std=5.0, false_detection=0.2), pose, field)
    assert not a.detected.any()
    assert binomial_ok(b.detected.mean(), 0.2, b.detected.size)
    assert uniform_ok(b.centre_u[b.detected], det.crop_width)
    assert np.all(b.error[~b.detected] == det.default_error) and np.isnan(b.centre_u[~b.detected]).all()


def test_without_gross_errors_the_noise_streams_are_v1s(field):
    # v1's model (no gross errors) draws what it always drew: per step, two standard
    # normals per camera, the dropouts' first, so v1's episodes are unchanged.
    n = 50
    x = field.section_bounds[2, [0, 2]].mean()
    pose = np.column_stack((np.full(n, x), np.full(n, field.row_y[2]), np.zeros(n)))
    a, b, _ = sensors(CameraNoise(dropout=0.2, offset_std=4.0), pose, field)
    z = np.stack([np.random.default_rng(i).standard_normal(4) for i in range(n)])
    keep = z[:, :2] >= NormalDist().inv_cdf(0.2)
    np.testing.assert_array_equal(b.detected, keep)
    np.testing.assert_allclose(b.centre_u[keep], (a.centre_u + 4.0 * z[:, 2:])[keep], rtol=0, atol=1e-9)


def test_gross_error_rates_are_validated_with_their_names():
    with pytest.raises(ConfigError, match="CameraNoise.outlier"):
        CameraNoise(outlier=1.5)
    with pytest.raises(ConfigError, match="CameraNoise.false_detection"):
        CameraNoise(false_detection=1.0)
    with pytest.raises(ValueError, match="outlier"):
        gym.make("fourws/CropRowNav-v2", camera_noise={"outlier": -0.1})
    with pytest.raises(ConfigError, match="NavConfig.anchor_gate"):
        NavV2Config(anchor_gate=0.0)


def test_the_calibration_fit_gives_back_the_model_it_is_applied_to():
    # The fit of examples/camera_error_model.py, run on CropRowNav-v2's own cameras, must
    # recover IMAGE_MATCHED_NOISE: the estimator agrees with the model it estimates.
    module = _example("camera_error_model")
    frames = module.measure(12, 61_000, "v2")
    fitted = module.fit(frames)
    visible, invisible = frames.visible.sum(), (~frames.visible).sum()
    truth = IMAGE_MATCHED_NOISE
    assert binomial_ok(fitted.dropout, truth.dropout, visible)
    assert binomial_ok(fitted.false_detection, truth.false_detection, invisible)
    assert abs(fitted.offset_std - truth.offset_std) <= 0.5
    assert abs(fitted.outlier - truth.outlier) <= 4.0 * math.sqrt(truth.outlier * (1 - truth.outlier) / visible)


def test_image_mode_is_v1s_with_the_gate():
    # camera_noise applies to the geometric cameras only, so v2's image episodes are v1's
    # with its anchor gate.
    def episode(env_id: str, **kwargs) -> list:
        env = gym.make(env_id, camera_mode="image", max_steps=12, **kwargs).unwrapped
        obs, _ = env.reset(seed=3)
        out = [obs]
        for k in range(12):
            obs, reward, terminated, truncated, _ = env.step(np.array([0.3 * math.sin(k)], dtype=np.float32))
            out += [obs, reward]
            if terminated or truncated:
                break
        return out

    v1, v2 = episode("fourws/CropRowNav-v1", anchor_gate=0.2), episode("fourws/CropRowNav-v2")
    assert len(v1) == len(v2) and all(np.array_equal(a, b) for a, b in zip(v1, v2))


def test_the_gate_keeps_the_estimate_closer_to_the_truth_under_gross_errors():
    # The same PD episodes on v2's cameras with and without the gate: gross readings
    # re-anchored pull the estimate off; rejected, they do not.
    from fourws.perception.sensors import GAIN

    module = _example("localisation_error")

    def lateral_error(gate) -> float:
        return module.measure(4, 0, True, GAIN, quiet=True, env_id="fourws/CropRowNav-v2",
                              anchor_gate=gate)["lateral_mean_m"]

    assert lateral_error(0.2) < 0.7 * lateral_error(None)


def test_v2_cameras_err_where_v1s_do_not():
    # On the same episode and true poses, v2's cameras report rows v1's cannot: where the
    # geometry sees none (false detections), and far from the true row (outliers).
    env = gym.make("fourws/CropRowNav-v2").unwrapped
    v1 = GeometricCameras(env.task.cameras.cameras, env.task.detector, 1, noise=NavV1Config().camera_noise)
    exact = GeometricCameras(env.task.cameras.cameras, env.task.detector, 1, lines=True)
    far = {"v1": 0, "v2": 0}
    phantom = {"v1": 0, "v2": 0}
    for seed in range(3):
        env.reset(seed=seed)
        exact.set_field(0, env.task.world.fields[0])
        v1.set_field(0, env.task.world.fields[0], np.random.default_rng(seed))
        for _ in range(80):
            _, _, terminated, truncated, _ = env.step(np.zeros(1, dtype=np.float32))
            pose = env.task.world.pose
            a = exact.measure(pose)
            for name, r in (("v1", v1.measure(pose)), ("v2", env.task.cameras.measure(pose))):
                phantom[name] += int((r.detected & ~a.detected).sum())
                far[name] += int((r.detected & a.detected & (np.abs(r.centre_u - a.centre_u) > 30)).sum())
            if terminated or truncated:
                break
    assert phantom["v1"] == far["v1"] == 0
    assert phantom["v2"] > 0 and far["v2"] > 0
