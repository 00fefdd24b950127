"""examples/sim_to_real.py: the statistics are sane, v1 frames differ from v0 where v1 randomises, main runs."""

import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from fourws.perception.crbd import GroundTruth
from loading import load_file

ROOT = Path(__file__).resolve().parents[1]
s2r = load_file(ROOT / "examples" / "sim_to_real.py")


def _crbd_root():
    try:
        return s2r.resolve_crbd_dir()
    except FileNotFoundError:
        return None


CRBD = _crbd_root()
needs_crbd = pytest.mark.skipif(CRBD is None, reason="CRBD not on this machine (set FOURWS_CRBD)")


@pytest.fixture(scope="module")
def frames():
    """12 frames per layout, photometric randomisation off, so the layouts' own randomisation shows."""
    return {lay: s2r.synthetic_frames(lay, 12, seed=3, photometric=None) for lay in s2r.LAYOUTS}


@pytest.fixture(scope="module")
def tables(frames):
    return {lay: s2r.per_image_table(f) for lay, f in frames.items()}


def _check_ranges(stats: dict) -> None:
    assert set(stats) >= set(s2r.PER_IMAGE)
    for key in ("plant_fraction", "off_row_fraction"):
        assert 0.0 <= stats[key] <= 1.0, (key, stats[key])
    assert 0.0 <= stats["brightness"] <= 255.0
    for cls in ("plant", "soil"):
        assert 0.0 <= stats[f"{cls}_H"] <= 179.0
        assert 0.0 <= stats[f"{cls}_V"] <= 255.0
        assert -1.0 <= stats[f"{cls}_ExG"] <= 2.0
    # The mask puts plants above soil in ExG.
    assert stats["plant_ExG"] > stats["soil_ExG"]
    assert abs(stats["contrast"]) <= 255.0


def test_synthetic_statistics_are_finite_and_in_range(frames, tables):
    for lay, fr in frames.items():
        assert len(fr) == 12
        for frame in fr:
            assert frame.image.shape == (240, 320, 3) and frame.image.dtype == np.uint8
            assert frame.row_distance.shape == (240 - s2r.Y0, 320)
            assert np.isfinite(frame.row_distance).all() and (frame.row_distance >= 0).all()
            stats = s2r.image_statistics(frame.image, frame.row_distance)
            assert all(math.isfinite(v) for v in stats.values()), stats
            _check_ranges(stats)
            # The camera looks at a row: some pixel lies on a row centre, and the spacing is known.
            assert frame.row_distance.min() < 0.05
            # (No row crosses the crop's top or bottom image row where a row ends inside the view.)
            top, bottom = frame.spacing_top, frame.spacing_bottom
            assert math.isfinite(top) or math.isfinite(bottom)
            assert math.isnan(top) or 20 < top < 400
            assert math.isnan(bottom) or 20 < bottom < 400
            assert not (math.isfinite(top) and math.isfinite(bottom)) or top < bottom
            assert math.isnan(frame.crda) or 0.0 <= frame.crda <= 1.0
        assert np.mean([math.isfinite(f.spacing_top) for f in fr]) >= 0.5
        assert np.mean([math.isfinite(f.spacing_bottom) for f in fr]) >= 0.5
        crda = [f.crda for f in fr if math.isfinite(f.crda)]
        assert len(crda) >= 10 and np.mean(crda) > 0.6, (lay, crda)


def test_v1_frames_differ_from_v0_where_v1_randomises(tables):
    v0, v1 = tables["potato"], tables["potato_v1"]
    # Lighting (a gain of 0.7 to 1.3 per field) spreads the brightness.
    assert np.std(v1["brightness"]) > 2.0 * np.std(v0["brightness"])
    # Weeds: v0 has no vegetation between the rows at all, v1 some in every frame or nearly.
    assert np.all(v0["off_row_fraction"] == 0.0)
    assert np.mean(v1["off_row_fraction"]) > 0.003
    assert np.mean(v1["off_row_fraction"] > 0) >= 0.75
    # Colour cast (white balance per field): the soil's colour varies more from frame to frame.
    assert np.std(v1["soil_H"]) > np.std(v0["soil_H"]) + 0.5
    assert np.std(v1["soil_ExG"]) > 3.0 * np.std(v0["soil_ExG"])


def test_photometric_is_on_by_default_and_seeded():
    a = s2r.synthetic_frames("potato_v1", 2, seed=5)
    b = s2r.synthetic_frames("potato_v1", 2, seed=5)
    c = s2r.synthetic_frames("potato_v1", 2, seed=5, photometric=None)
    assert all(np.array_equal(x.image, y.image) for x, y in zip(a, b))
    assert not np.array_equal(a[0].image, c[0].image)


def test_wasserstein():
    x = np.arange(100.0)
    assert s2r.wasserstein(x, x) == 0.0
    assert s2r.wasserstein(x, x + 3.0) == pytest.approx(3.0)
    assert math.isnan(s2r.wasserstein(np.array([np.nan]), x))


def test_crbd_row_distance_is_zero_on_the_rows():
    gt = GroundTruth(v=np.arange(100.0, 240.0), c=np.full(140, -10.0), d=np.linspace(50.0, 110.0, 140))
    dist = s2r.crbd_row_distance(gt)
    assert np.isnan(dist[: 100 - s2r.Y0]).all()
    known = dist[100 - s2r.Y0 :]
    assert np.isfinite(known).all() and (known >= 0).all() and (known <= 0.5).all()
    assert known[:, 150] == pytest.approx(0.0, abs=1e-12)  # u = c + 160 = 150: row 0


@needs_crbd
def test_per_image_mask_matches_appearance_statistics():
    frames = s2r.crbd_frames(CRBD)
    table = s2r.per_image_table(frames)
    pooled = s2r.appearance_statistics(CRBD)
    assert len(frames) == pooled["images"]
    assert np.mean(table["plant_fraction"]) == pytest.approx(pooled["plant_fraction"]["mean"], abs=1e-12)
    for key in s2r.PER_IMAGE:
        vals = table[key]
        assert np.isfinite(vals).mean() > 0.95, key
    assert 0.0 <= np.nanmax(table["off_row_fraction"]) <= 1.0


def test_the_crbd_calibrated_layout_changes_only_the_appearance():
    from fourws.sim.field import load_layout, sample_field

    for seed in range(5):
        a = sample_field(load_layout("potato_v1"), np.random.default_rng(seed))
        b = sample_field(load_layout("potato_crbd"), np.random.default_rng(seed))
        assert np.array_equal(a.plant_xy, b.plant_xy) and np.array_equal(a.plant_radius, b.plant_radius)
        assert a.bounds == b.bounds


@needs_crbd
def test_the_crbd_calibrated_layout_is_closer_to_crbd_than_potato_v1():
    # potato_crbd changes only colours and lighting: those statistics must move towards
    # the photographs' (earth mover's distance per image), and the field detector must
    # score about as on CRBD (the perception's sim-to-real gap).
    real = s2r.per_image_table(s2r.crbd_frames(CRBD))
    crbd_crda = s2r.detect_folder(CRBD, "field")["summary"]["mean_crda"]
    frames = {lay: s2r.synthetic_frames(lay, 24, seed=11) for lay in ("potato_v1", "potato_crbd")}
    tables = {lay: s2r.per_image_table(f) for lay, f in frames.items()}
    for key in ("brightness", "contrast", "plant_H", "soil_H", "plant_ExG", "soil_ExG"):
        v1, calibrated = (s2r.wasserstein(tables[lay][key], real[key]) for lay in ("potato_v1", "potato_crbd"))
        assert calibrated < 0.6 * v1, (key, v1, calibrated)
    crda = np.mean([f.crda for f in frames["potato_crbd"] if math.isfinite(f.crda)])
    assert abs(crda - crbd_crda) < 0.08, (crda, crbd_crda)


def test_main_writes_both_figures(tmp_path, capsys):
    assert s2r.main(["--frames", "4", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "| statistic |" in out and "field detector: mean CRDA" in out
    assert "potato_v1" in out
    for name in ("sim_to_real_examples.png", "sim_to_real_stats.png"):
        image = cv2.imread(str(tmp_path / name))
        assert image is not None and min(image.shape[:2]) >= 100 and image.std() > 10, name
        assert f"wrote {tmp_path / name}" in out
