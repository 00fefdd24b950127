"""Examples not covered elsewhere run headless and write what they promise."""

import subprocess
import sys
from pathlib import Path

import cv2

ROOT = Path(__file__).resolve().parents[1]


def run(script: str, *args: str) -> str:
    out = subprocess.run([sys.executable, str(ROOT / "examples" / script), *args], cwd=ROOT,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    return out.stdout


def test_show_fields_draws_every_layout(tmp_path):
    png = tmp_path / "fields.png"
    run("show_fields.py", "--out", str(png))
    image = cv2.imread(str(png))
    assert image is not None and image.shape[0] > 300 and image.shape[1] > 300
    assert image.std() > 10  # not a blank canvas


def test_steering_condition_prints_lhs_two_for_the_paper_robot():
    lines = [line for line in run("steering_condition.py", "--quick").splitlines() if line.startswith("paper")]
    assert lines and all(abs(float(line.split()[-4]) - 2.0) < 1e-9 for line in lines)
