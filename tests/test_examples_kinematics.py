"""The kinematics examples run, write real PNGs and drive where hand calculation says."""

import math
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from loading import load_file

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def load_example(name: str):
    """Import examples/<name>.py as a module without running its main()."""
    return load_file(EXAMPLES / f"{name}.py", f"example_{name}")


def run_example(name: str, out: Path) -> str:
    result = subprocess.run(
        [sys.executable, str(EXAMPLES / f"{name}.py"), "--out", str(out), "--quick"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 0, result.stderr
    return result.stdout


def assert_real_png(path: Path, min_size: tuple[int, int]) -> None:
    assert path.read_bytes()[:8] == PNG_SIGNATURE
    image = cv2.imread(str(path))
    assert image is not None
    assert image.shape[0] >= min_size[0] and image.shape[1] >= min_size[1]
    # A plot with paths, wheels and text has many colours and ink on a good part of it.
    assert len(np.unique(image.reshape(-1, 3), axis=0)) > 50
    assert 0.02 < (image.min(axis=2) < 200).mean() < 0.8


@pytest.mark.parametrize("name", ["steering_modes", "wheel_configs"])
def test_example_writes_png(tmp_path, name):
    out = tmp_path / "sub" / f"{name}.png"  # the example creates missing folders
    stdout = run_example(name, out)
    assert_real_png(out, (400, 400))
    assert str(out) in stdout
    if name == "steering_modes":
        for seg in load_example(name).default_segments():
            assert seg.label in stdout
        for mode in ("symmetric", "zero_turn", "lateral"):
            assert mode in stdout


def test_drive_ends_where_hand_calculation_says():
    example = load_example("steering_modes")
    from fourws.sim.robot import RobotConfig

    config = RobotConfig()
    segments = example.default_segments()
    trace = example.drive(segments, config)
    ends = [trace.pose[np.flatnonzero(trace.segment == i)[-1]] for i in range(len(segments))]
    radius = 1.0 / (math.pi / 8)  # v_x / omega of the arc, m
    expected = [
        (2.0, 0.0, 0.0),  # 2 s at 1 m/s
        (2.0 + radius, radius, math.pi / 2),  # quarter circle turning left
        (2.0 + radius, radius, math.pi / 2),  # stop
        (2.0 + radius, radius, 0.0),  # -pi/4 rad/s for 2 s on the spot
        (2.0 + radius, radius + 2.0, 0.0),  # 5 rad/s x 0.1 m = 0.5 m/s to the left for 4 s
    ]
    for end, want in zip(ends, expected):
        np.testing.assert_allclose(end, want, atol=1e-9)

    # Waiting time: the largest joint move at pi rad/s in whole 0.05 s steps. The arc's
    # wheel 2 angle is atan(w l / (2 v_x - w t)) (paper eq. 6).
    w, t, l = math.pi / 8, 0.75, 0.75
    arc_fl = math.atan(w * l / (2.0 - w * t))
    per_step = math.pi * example.DT
    expected_wait = [0.0, math.ceil(arc_fl / per_step), 0.0, math.ceil((arc_fl + math.pi / 4) / per_step), 15, 0.0]
    np.testing.assert_allclose(trace.wait_time, np.array(expected_wait) * example.DT, atol=1e-12)

    # Waiting keeps the wheels in agreement; the last segment slips only while its
    # joints turn from +90 deg to the curve's angles, the farthest (front right, eq. 5
    # with w < 0) to -atan(|w| l / (2 v_x + |w| t)) = -arc_fl.
    last = np.flatnonzero(trace.segment == len(segments) - 1)
    turning = math.ceil((math.pi / 2 + arc_fl) / per_step)
    assert trace.slip[: last[0]].max() < 1e-12
    assert trace.slip[last[: turning - 1]].min() > 1e-3
    assert trace.slip[last[turning - 1 :]].max() < 1e-12
    assert np.abs(trace.steer).max() <= math.pi / 2
