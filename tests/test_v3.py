"""CropRowNav-v3: v2 whose camera errors come in runs, at v2's overall rates."""

from __future__ import annotations

import math
from pathlib import Path

import gymnasium as gym
import numpy as np

import fourws  # noqa: F401
from fourws.envs.config import NavConfig, NavV2Config, NavV3Config
from fourws.perception.sensors import IMAGE_MATCHED_NOISE, IMAGE_MATCHED_RUNS
from loading import load_file

ROOT = Path(__file__).resolve().parents[1]


def test_v3_is_v2_with_errors_in_runs():
    v2, v3 = NavV2Config(), NavV3Config()
    changed = {f for f in NavConfig.__dataclass_fields__ if getattr(v2, f) != getattr(v3, f)}
    assert changed == {"camera_noise"} and v3.camera_noise == IMAGE_MATCHED_RUNS
    assert IMAGE_MATCHED_RUNS.persistence == 0.5 and IMAGE_MATCHED_NOISE.persistence == 0.0
    assert gym.make("fourws/CropRowNav-v3").unwrapped.config == v3


def test_v3_cameras_keep_v2s_rates_and_make_the_detectors_runs():
    # The calibration of examples/camera_error_model.py on v3's own cameras: the marginal
    # fit gives back v2's model (the overall rates did not change), and the runs give back
    # the persistence v3 draws from.
    module = load_file(ROOT / "examples" / "camera_error_model.py")
    frames = module.measure(12, 61_000, "v3")
    fitted, runs = module.fit(frames), module.runs(frames)
    visible, invisible = int(frames.visible.sum()), int((~frames.visible).sum())

    def near(observed: float, p: float, n: int, sigmas: float = 4.0) -> bool:
        # Errors in runs of about two steps: half as many independent trials as frames.
        return abs(observed - p) < sigmas * math.sqrt(p * (1 - p) / (n / 2))

    truth = IMAGE_MATCHED_NOISE
    assert near(fitted.dropout, truth.dropout, visible)
    assert near(fitted.false_detection, truth.false_detection, invisible)
    assert near(fitted.outlier, truth.outlier, visible)
    assert abs(fitted.offset_std - truth.offset_std) <= 0.5
    assert abs(runs.persistence - IMAGE_MATCHED_RUNS.persistence) < 0.12
    # v2's cameras draw their errors independently: no runs.
    assert abs(module.runs(module.measure(12, 61_000, "v2")).persistence) < 0.08


def test_v3_episodes_are_v2s_with_the_model_passed_as_an_option():
    # A version is its config's defaults: v2 given v3's error model is v3, step for step.
    a = gym.make("fourws/CropRowNav-v3").unwrapped
    b = gym.make("fourws/CropRowNav-v2", camera_noise=IMAGE_MATCHED_RUNS).unwrapped
    oa, _ = a.reset(seed=7)
    ob, _ = b.reset(seed=7)
    rng = np.random.default_rng(0)
    for _ in range(60):
        action = rng.uniform(-1, 1, 1).astype(np.float32)
        oa, ra, ta, *_ = a.step(action)
        ob, rb, tb, *_ = b.step(action)
        np.testing.assert_array_equal(oa, ob)
        assert ra == rb and ta == tb
        if ta:
            break
