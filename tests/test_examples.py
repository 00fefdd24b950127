"""Every example runs headless with ``--quick`` and writes exactly the files it says it writes."""

import io
import os
import subprocess
import sys
from pathlib import Path

import cv2
import pytest
from loading import load_file

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = sorted(p.name for p in (ROOT / "examples").glob("*.py"))


@pytest.mark.parametrize("script", EXAMPLES)
def test_example_runs_quick_and_writes_what_it_announces(tmp_path, script):
    # Run from an empty folder so that every file the script creates can be found.
    out = subprocess.run([sys.executable, str(ROOT / "examples" / script), "--quick"], cwd=tmp_path,
                         capture_output=True, text=True, timeout=300, env={**os.environ, "MPLBACKEND": "Agg"})
    assert out.returncode == 0, out.stderr
    announced = {(tmp_path / line.removeprefix("wrote ").strip()).resolve()
                 for line in out.stdout.splitlines() if line.startswith("wrote ")}
    created = {p.resolve() for p in tmp_path.rglob("*") if p.is_file() and "__pycache__" not in p.parts}
    assert created == announced
    for path in announced:
        if path.suffix == ".png":
            image = cv2.imread(str(path))
            assert image is not None and min(image.shape[:2]) >= 100 and image.std() > 10, path
        else:
            assert path.stat().st_size > 0, path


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


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


@pytest.mark.parametrize("quiet", [False, True])
def test_localisation_example_shows_progress_on_a_terminal_unless_quiet(monkeypatch, quiet):
    module = load_file(ROOT / "examples" / "localisation_error.py")
    err = _Terminal()
    monkeypatch.setattr(sys, "stderr", err)
    result = module.measure(2, 10_000, anchoring=False, gain=(0.3, 0.1), quiet=quiet, label="dead reckoning")
    assert 0.0 <= result["safe_success"] <= 1.0
    # tqdm draws the bar when it starts (later redraws depend on the clock).
    shown = "dead reckoning" in err.getvalue() and "0/2" in err.getvalue()
    assert shown != quiet
