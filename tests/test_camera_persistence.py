"""CameraNoise.persistence: the geometric cameras' errors come in runs, as the detector's do."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fourws.perception.camera import default_cameras
from fourws.perception.detector import DetectorConfig
from fourws.perception.sensors import CameraNoise, GeometricCameras
from fourws.sim.field import load_layout, sample_field
from fourws.sim.validation import ConfigError


@pytest.fixture(scope="module")
def field():
    return sample_field(load_layout("potato"), np.random.default_rng(0))


def on_row(field, n: int) -> np.ndarray:
    """Poses of ``n`` robots straddling the middle row halfway along it: both cameras see it."""
    x = field.section_bounds[2, [0, 2]].mean()
    return np.column_stack((np.full(n, x), np.full(n, field.row_y[2]), np.zeros(n)))


def sensor(noise: CameraNoise, n: int, field, seed: int = 0) -> GeometricCameras:
    cams = GeometricCameras(default_cameras(), DetectorConfig(), n, noise=noise)
    for i in range(n):
        cams.set_field(i, field, np.random.default_rng([seed, i]))
    return cams


def readings(cams: GeometricCameras, pose: np.ndarray, steps: int) -> tuple[np.ndarray, np.ndarray]:
    """(steps, N, C) detections and centre columns at fixed poses."""
    out = [cams.measure(pose) for _ in range(steps)]
    return np.stack([r.detected for r in out]), np.stack([r.centre_u for r in out])


def rate_ok(observed: float, p: float, n: int) -> bool:
    return abs(observed - p) < 4.0 * math.sqrt(p * (1.0 - p) / n)


def test_gross_readings_repeat_at_their_column_with_the_stated_probability(field):
    # Exact cameras but for the gross errors: a fresh one is a uniform column, a repeated
    # one the previous column, so P(wild | wild before) = rho + (1 - rho) p.
    p, rho, steps, n = 0.3, 0.6, 60, 200
    cams = sensor(CameraNoise(dropout=0.0, offset_std=0.0, outlier=p, persistence=rho), n, field)
    exact = GeometricCameras(default_cameras(), DetectorConfig(), n, lines=True)
    for i in range(n):
        exact.set_field(i, field)
    true_u = exact.measure(on_row(field, n)).centre_u
    det, u = readings(cams, on_row(field, n), steps)
    assert det.all()
    wild = u != true_u
    after = wild[1:][wild[:-1]]
    assert rate_ok(after.mean(), rho + (1 - rho) * p, after.size)
    assert rate_ok(wild[1:][~wild[:-1]].mean(), p, int((~wild[:-1]).sum()))
    # Of the consecutive gross readings, the repeated ones (and only they, as fresh columns
    # are continuous) keep the column exactly.
    both = wild[1:] & wild[:-1]
    same = (u[1:] == u[:-1])[both]
    assert rate_ok(same.mean(), rho / (rho + (1 - rho) * p), both.sum())


def test_missed_rows_stay_missed_with_the_stated_probability(field):
    p, rho, steps, n = 0.2, 0.5, 60, 200
    cams = sensor(CameraNoise(dropout=p, offset_std=2.0, persistence=rho), n, field)
    det, _ = readings(cams, on_row(field, n), steps)
    miss = ~det
    assert rate_ok(miss[1:][miss[:-1]].mean(), rho + (1 - rho) * p, int(miss[:-1].sum()))
    assert rate_ok(miss[1:][~miss[:-1]].mean(), p, int((~miss[:-1]).sum()))


def test_a_held_gross_reading_outlives_the_row(field):
    # The detector keeps a wrong line whatever the geometry sees: a gross reading repeats
    # even where no row is visible any more, and with no false detections only then.
    n, rho = 4000, 0.4
    cams = sensor(CameraNoise(dropout=0.0, offset_std=0.0, outlier=0.5, persistence=rho), n, field)
    first = cams.measure(on_row(field, n))
    far = np.column_stack((np.full(n, -50.0), np.full(n, -50.0), np.zeros(n)))
    then = cams.measure(far)
    exact = GeometricCameras(default_cameras(), DetectorConfig(), n, lines=True)
    for i in range(n):
        exact.set_field(i, field)
    wild = first.centre_u != exact.measure(on_row(field, n)).centre_u
    assert not then.detected[~wild].any()
    assert rate_ok(then.detected[wild].mean(), rho, int(wild.sum()))
    np.testing.assert_array_equal(then.centre_u[then.detected], first.centre_u[then.detected])


def test_each_robot_keeps_its_own_errors_whatever_the_batch(field):
    # Measuring some robots advances only their streams and their memories: robot i's
    # readings are the same measured with all the others or in two halves.
    noise = CameraNoise(dropout=0.1, offset_std=3.0, outlier=0.2, false_detection=0.1, persistence=0.5)
    n, steps = 16, 30
    pose = on_row(field, n)
    pose[::3, 1] += 2.0  # some robots between the rows, where false detections occur
    whole, split = sensor(noise, n, field), sensor(noise, n, field)
    a, b = np.arange(0, n, 2), np.arange(1, n, 2)
    for _ in range(steps):
        all_ = whole.measure(pose)
        ra, rb = split.measure(pose[a], a), split.measure(pose[b], b)
        for idx, part in ((a, ra), (b, rb)):
            np.testing.assert_array_equal(part.detected, all_.detected[idx])
            np.testing.assert_array_equal(part.centre_u, all_.centre_u[idx])


def test_a_new_episode_forgets_the_previous_errors(field):
    # After set_field, a robot reads exactly what a fresh sensor seeded alike reads.
    noise = CameraNoise(dropout=0.2, offset_std=3.0, outlier=0.5, persistence=0.9)
    used = sensor(noise, 8, field)
    readings(used, on_row(field, 8), 10)
    for i in range(8):
        used.set_field(i, field, np.random.default_rng([1, i]))
    fresh = sensor(noise, 8, field, seed=1)
    for x, y in zip(readings(used, on_row(field, 8), 5), readings(fresh, on_row(field, 8), 5)):
        np.testing.assert_array_equal(x, y)


def test_persistence_is_validated_with_its_name():
    with pytest.raises(ConfigError, match="CameraNoise.persistence"):
        CameraNoise(persistence=1.0)
    with pytest.raises(ConfigError, match="CameraNoise.persistence"):
        CameraNoise(persistence=-0.1)
