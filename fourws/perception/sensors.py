"""Camera sensors for N robots behind one batched interface.

A sensor is told when a robot starts on a field (:meth:`~GeometricCameras.set_field`)
and measures all robots, or some of them, at their poses
(:meth:`~GeometricCameras.measure`). Two implementations give the same readings
(:class:`CameraReadings`) from the same cameras and detector:

* :class:`GeometricCameras`: the track error from the true row geometry
  (:func:`fourws.perception.detector.geometric_track_error`), pure NumPy over all robots.
* :class:`ImageCameras`: the paper's pipeline, each camera image rendered from a top-down
  raster of the field by homography and run through the OpenCV detector
  (:func:`fourws.perception.detector.render_and_detect`); a loop over robots and
  cameras of C-backed OpenCV calls.

Per-episode work is done once, in ``set_field``: the prepared row segments (geometric)
and the top-down raster (image). Each robot's image sensor draws its raster texture and
photometric noise from its own random stream, given to ``set_field``, never from the
episode's stream: turning the image cameras on, or rendering, changes no episode.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from statistics import NormalDist
from typing import NamedTuple, cast

import numpy as np

from fourws.perception.camera import CameraConfig, Photometric
from fourws.perception.detector import (
    DetectorConfig,
    RowSegments,
    check_crop,
    geometric_track_error,
    prepare_rows,
    render_and_detect,
)
from fourws.sim.cache import PerFieldCache
from fourws.sim.conditions import ConditionState, NoiseStreams
from fourws.sim.field import Field, TopDown, render_topdown
from fourws.sim.validation import ConfigError, check_real

__all__ = ["IMAGE_MATCHED_NOISE", "IMAGE_MATCHED_RUNS", "CameraNoise", "CameraReadings", "GeometricCameras", "ImageCameras", "RowAnchors",
           "make_cameras"]


class CameraReadings(NamedTuple):
    """What the cameras of some robots see, one column per camera.

    Attributes:
        error: (N, C) crop-row track error, px (the detector's default error where no
            row is detected).
        detected: (N, C) whether a row was detected.
        centre_u: (N, C) column of the detected row's centre in the crop, px (NaN where
            none); only filled when the sensor was built with ``lines=True``.
    """

    error: np.ndarray
    detected: np.ndarray
    centre_u: np.ndarray

    def blinded(self, default_error: float) -> CameraReadings:
        """The readings of cameras that see nothing: ``default_error`` px everywhere, no row."""
        return CameraReadings(np.full_like(self.error, default_error), np.zeros_like(self.detected),
                              np.full_like(self.centre_u, np.nan))


@dataclass(frozen=True)
class CameraNoise:
    """Error model of the geometric cameras: what the image pipeline gets wrong.

    Per camera and step, a row the geometry says is visible is missed with probability
    ``dropout`` (the reading is then the detector's "nothing seen" default), and a
    detected row's centre column gets Gaussian noise of ``offset_std`` px, which the
    track error (``|centre - camera centre|``, capped at the default error) inherits.
    With probability ``outlier`` a detected row's centre is instead a column drawn
    uniformly over the crop (the detector took a weed patch or the neighbouring row),
    and where the geometry sees no row the detector reports one with probability
    ``false_detection``, its centre uniform over the crop too. The detector's errors come
    in runs (it keeps a wrong line for a few frames): with probability ``persistence`` a
    camera whose previous reading was wrong repeats that error, a missed row staying
    missed and a gross reading staying at its column (with the core noise), whatever
    the geometry sees now; ``dropout``, ``outlier`` and ``false_detection`` are then the
    rates at which errors start. Noise comes from each robot's sensor stream
    (``set_field``'s ``rng``).

    Attributes:
        dropout: probability of missing a visible row, in [0, 1).
        offset_std: standard deviation of the detected centre column, px of the crop.
        outlier: probability that a detection's centre is anywhere in the crop, in [0, 1].
        false_detection: probability of a detection where no row is visible, in [0, 1).
        persistence: probability that a camera repeats its previous step's error, in [0, 1).
    """

    dropout: float = 0.1
    offset_std: float = 5.0
    outlier: float = 0.0
    false_detection: float = 0.0
    persistence: float = 0.0

    def __post_init__(self) -> None:
        check_real("CameraNoise.dropout", self.dropout, low=0.0, high=1.0, high_open=True)
        check_real("CameraNoise.offset_std", self.offset_std, low=0.0)
        check_real("CameraNoise.outlier", self.outlier, low=0.0, high=1.0)
        check_real("CameraNoise.false_detection", self.false_detection, low=0.0, high=1.0, high_open=True)
        check_real("CameraNoise.persistence", self.persistence, low=0.0, high=1.0, high_open=True)

    @property
    def gross(self) -> bool:
        """Whether the model makes gross errors (outliers or false detections)."""
        return self.outlier > 0.0 or self.false_detection > 0.0


# The image detector's errors on potato_v1, measured against the exact geometry on the
# PD follower's paths (100 episodes from seed 60000, apart from the test and validation
# episodes; `python examples/camera_error_model.py`, docs/conditions.md): 2.6 % of
# visible rows missed, 9.4 % of frames without a visible row reporting one, and
# detection offsets of a 3.3 px core with 13 % anywhere in the crop. These values were
# rounded from a first measurement of the same episodes before any v2 training, and kept.
IMAGE_MATCHED_NOISE = CameraNoise(dropout=0.025, offset_std=3.0, outlier=0.14, false_detection=0.09)

# The same errors in runs, as the detector makes them (CropRowNav-v3): on the same frames a
# gross reading (beyond 15 px, or a row where none is visible) follows another 53 % of the
# time and a correct reading 5.5 %, which makes persistence 0.5; the rates at which
# errors start were then chosen so that the errors' overall rates stay
# IMAGE_MATCHED_NOISE's (its fit gives it back: docs/conditions.md). Fixed before any v3 training.
IMAGE_MATCHED_RUNS = CameraNoise(dropout=0.014, offset_std=3.0, outlier=0.075, false_detection=0.05, persistence=0.5)


def _checked_cameras(cameras: tuple[CameraConfig, ...], detector: DetectorConfig) -> tuple[CameraConfig, ...]:
    """``cameras`` as a tuple, after checking there is one and that each sees the detector's crop."""
    cameras = tuple(cameras)
    if not cameras:
        raise ValueError("cameras must name at least one camera")
    for cam in cameras:
        check_crop(cam, detector)
    return cameras


class GeometricCameras:
    """Track errors of N robots' cameras from the row geometry (see the module docstring).

    Args:
        cameras: the cameras, front first.
        detector: detector parameters (crop, default error, ...).
        n: number of robots.
        lines: also report where the row is (``centre_u``).
        cache_size: fields whose prepared rows are kept (reused by pooled fields).
        noise: the error model (:class:`CameraNoise`), or None for exact readings.
    """

    def __init__(self, cameras: tuple[CameraConfig, ...], detector: DetectorConfig, n: int, lines: bool = False,
                 cache_size: int = 64, noise: CameraNoise | None = None) -> None:
        self.cameras = _checked_cameras(cameras, detector)
        self.detector = detector
        self.n = n
        self.noise = noise
        # Noise moves the row centre, from which the error is recomputed.
        self.lines = lines or noise is not None
        if noise is not None:
            # Gross errors take two more numbers per camera (an event and a column), and
            # persistence one more (whether an error repeats); models without them read
            # the numbers they always read.
            width = (2 + 2 * noise.gross + (noise.persistence > 0)) * len(self.cameras)
            self._noise = NoiseStreams(n, width, "camera noise (set_field(..., rng=Generator))")
            self._dropout_z = _below(noise.dropout)
            self._outlier_z, self._false_z = _below(noise.outlier), _below(noise.false_detection)
            self._repeat_z = _below(noise.persistence)
            # Each camera's previous error (persistence): a missed row, or a gross reading
            # at column _last_u.
            self._last_miss = np.zeros((n, len(self.cameras)), dtype=bool)
            self._last_wild = np.zeros((n, len(self.cameras)), dtype=bool)
            self._last_u = np.zeros((n, len(self.cameras)))
        front = self.cameras[0]
        # A rear camera mounted as the front one turned by pi sees what the front camera
        # would see from the same spot with the heading turned by pi: one call for both
        # halves the per-step cost.
        self._mirrored = len(self.cameras) == 2 and self.cameras[1] == dataclasses.replace(
            front, x=-front.x, y=-front.y, yaw=front.yaw + math.pi)
        self._prepared = PerFieldCache(lambda f: prepare_rows(f.rows), max(cache_size, 2 * n + 16))
        # Row centreline segments of every robot's field, (N, rows, segments, 2);
        # _rows is their prepared form for all robots, updated in place by set_field.
        self._row_start: np.ndarray | None = None
        self._row_end: np.ndarray | None = None
        self._rows: RowSegments | None = None

    def set_field(self, i: int, field: Field, rng: np.random.Generator | None = None) -> None:
        """Robot ``i`` starts an episode on ``field``; ``rng``, its sensor stream, gives
        the readings' noise (needed only with a :class:`CameraNoise`)."""
        if self.noise is not None:
            if rng is None:
                raise ConfigError("GeometricCameras.set_field: camera noise needs rng=numpy.random.Generator")
            self._noise.seed(i, rng)
            self._last_miss[i] = self._last_wild[i] = False
        seg = self._prepared(field)
        _, r, k, _ = seg.start.shape
        if self._row_start is None or r > self._row_start.shape[1] or k > self._row_start.shape[2]:
            self._grow_rows(r, k)
        # Set here or by _grow_rows (which sets both, as the only place besides __init__).
        assert self._row_start is not None and self._row_end is not None
        # Unused rows and segments are zero-length at a far point, so they are never seen.
        self._row_start[i] = self._row_end[i] = 1e6
        self._row_start[i, :r, :k] = seg.start[0]
        self._row_end[i, :r, :k] = seg.end[0]
        self._row_start[i, :r, k:] = self._row_end[i, :r, k:] = seg.end[0, :, -1:]
        if self._rows is not None:
            for b in (i, i + self.n) if self._rows.n_fields == 2 * self.n else (i,):
                self._rows.set_field(b, self._row_start[i], self._row_end[i])

    def _grow_rows(self, r: int, k: int) -> None:
        self._rows = None  # rebuilt at the next measurement of all robots
        old_s, old_e = self._row_start, self._row_end
        if old_s is not None:
            r, k = max(r, old_s.shape[1]), max(k, old_s.shape[2])
        self._row_start = np.full((self.n, r, k, 2), 1e6)
        self._row_end = np.full((self.n, r, k, 2), 1e6)
        if old_s is not None:
            ro, ko = old_s.shape[1:3]
            self._row_start[:, :ro, :ko] = old_s
            self._row_end[:, :ro, :ko] = old_e
            self._row_start[:, :ro, ko:] = self._row_end[:, :ro, ko:] = cast(np.ndarray, old_e)[:, :, -1:]

    def measure(self, pose: np.ndarray, idx: np.ndarray | None = None) -> CameraReadings:
        """Readings of all robots (``pose`` (N, 3)) or of robots ``idx`` (``pose`` (len(idx), 3))."""
        n = len(pose)
        # The detector's sums over row segments run along a contiguous axis when there is
        # a single pose, where NumPy sums pairwise, and sequentially otherwise: measuring
        # one robot as two (the mirrored rear camera, or a copy) keeps every robot's
        # reading the same bit for bit whatever the number of robots.
        twice = self._mirrored or n == 1
        if self._mirrored:
            pose = np.concatenate((pose, pose + np.array([0.0, 0.0, math.pi])))
        elif twice:
            pose = np.concatenate((pose, pose))
        if idx is None and self._rows is not None:
            rows = self._rows
        else:
            # (The rows are set: set_field comes first.)
            start, end = cast(
                "tuple[np.ndarray, np.ndarray]",
                (self._row_start, self._row_end)
                if idx is None
                else (cast(np.ndarray, self._row_start)[idx], cast(np.ndarray, self._row_end)[idx]),
            )
            if twice:
                start, end = np.concatenate((start, start)), np.concatenate((end, end))
            rows = RowSegments(start=start, end=end)
            if idx is None:
                self._rows = rows
        cams = self.cameras[:1] if self._mirrored else self.cameras
        out: list[tuple[np.ndarray, ...]] = [
            geometric_track_error(rows, cam, pose, self.detector, return_lines=self.lines) for cam in cams
        ]
        if self._mirrored:
            out = [tuple(a[:n] for a in out[0]), tuple(a[n:] for a in out[0])]
        elif twice:
            out = [tuple(a[:n] for a in o) for o in out]
        error = np.stack([o[0] for o in out], axis=1)
        detected = np.stack([o[1] for o in out], axis=1)
        centre_u = (np.stack([o[2][:, 0] for o in out], axis=1) if self.lines
                    else np.full(error.shape, np.nan))
        if self.noise is not None:
            error, detected, centre_u = self._noisy(error, detected, centre_u, idx)
        return CameraReadings(error, detected, centre_u)

    def _noisy(self, error: np.ndarray, detected: np.ndarray, centre_u: np.ndarray,
               idx: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        c = len(self.cameras)
        noise = cast(CameraNoise, self.noise)  # (called only with a noise model)
        e = self._noise.draw(idx)
        det = self.detector
        # A standard normal below the quantile of p is an event of probability p.
        visible = detected
        detected = visible & (e[:, :c] >= self._dropout_z)
        core = noise.offset_std * e[:, c:2 * c]
        centre_u = np.where(detected, centre_u + core, np.nan)
        wild = np.zeros_like(detected)
        if noise.gross:
            event = e[:, 2 * c:3 * c]
            wild = np.where(visible, detected & (event < self._outlier_z), event < self._false_z)
            if wild.any():
                detected = detected | wild
                centre_u = np.where(wild, det.crop_width * _normal_cdf(e[:, 3 * c:4 * c]), centre_u)
        if noise.persistence > 0.0:
            rows = slice(None) if idx is None else idx
            repeat = e[:, -c:] < self._repeat_z
            miss, held = repeat & self._last_miss[rows], repeat & self._last_wild[rows]
            detected = (detected & ~miss) | held
            centre_u = np.where(held, np.clip(self._last_u[rows] + core, 0.0, det.crop_width),
                                np.where(miss, np.nan, centre_u))
            wild = (wild & ~miss) | held
            self._last_miss[rows] = visible & ~detected
            self._last_wild[rows] = wild
            self._last_u[rows] = centre_u  # read only where _last_wild
        error = np.where(detected, np.minimum(np.abs(centre_u - det.centre_u), det.default_error), det.default_error)
        return error, detected, centre_u


def _below(p: float) -> float:
    """The standard normal quantile of probability ``p`` (-inf for 0, +inf for 1)."""
    return -math.inf if p <= 0.0 else math.inf if p >= 1.0 else NormalDist().inv_cdf(p)


# The standard normal CDF tabulated for np.interp: vectorised, and within 1e-6 of exact.
_CDF_Z = np.linspace(-9.0, 9.0, 8193)
_CDF = np.array([NormalDist().cdf(z) for z in _CDF_Z])


def _normal_cdf(z: np.ndarray) -> np.ndarray:
    """The standard normal CDF of ``z``, elementwise: standard normals to uniforms on [0, 1]."""
    return np.interp(z, _CDF_Z, _CDF)


class ImageCameras:
    """The paper's image pipeline for N robots' cameras (see the module docstring).

    Args:
        cameras: the cameras, front first.
        detector: detector parameters.
        n: number of robots.
        px_per_m: resolution of the top-down raster, px/m.
        photometric: photometric randomisation of every frame, or None.
    """

    def __init__(self, cameras: tuple[CameraConfig, ...], detector: DetectorConfig, n: int,
                 px_per_m: float = 100.0, photometric: Photometric | None = None) -> None:
        self.cameras = _checked_cameras(cameras, detector)
        self.detector = detector
        self.n = n
        self.px_per_m = px_per_m
        self.photometric = photometric
        self.topdowns: list[TopDown | None] = [None] * n
        self._rngs: list[np.random.Generator | None] = [None] * n

    def set_field(self, i: int, field: Field, rng: np.random.Generator | None = None) -> None:
        """Robot ``i`` starts an episode on ``field``: its raster is drawn from ``rng``,
        the robot's sensor stream, which also gives the frames' photometric noise."""
        rng = rng if rng is not None else np.random.default_rng()
        self._rngs[i] = rng
        self.topdowns[i] = render_topdown(field, rng, self.px_per_m)

    def measure(self, pose: np.ndarray, idx: np.ndarray | None = None) -> CameraReadings:
        """Readings of all robots (``pose`` (N, 3)) or of robots ``idx`` (``pose`` (len(idx), 3))."""
        robots = range(self.n) if idx is None else idx
        shape = (len(pose), len(self.cameras))
        error, detected, centre_u = np.empty(shape), np.zeros(shape, dtype=bool), np.full(shape, np.nan)
        for j, i in enumerate(robots):
            for c, cam in enumerate(self.cameras):
                det = render_and_detect(self.topdowns[i], cam, pose[j], self.detector, rng=self._rngs[i],
                                        photometric=self.photometric)
                error[j, c] = det.error
                if det.detected:
                    detected[j, c] = True
                    centre_u[j, c] = cast(np.ndarray, det.centre)[0]  # a detection has a line
        return CameraReadings(error, detected, centre_u)


def make_cameras(mode: str, cameras: tuple[CameraConfig, ...], detector: DetectorConfig, n: int, *,
                 lines: bool = False, px_per_m: float = 100.0, photometric: bool = False,
                 cache_size: int = 64, noise: CameraNoise | None = None) -> GeometricCameras | ImageCameras:
    """The camera sensor of ``mode`` (``"geometric"`` or ``"image"``) for ``n`` robots.

    ``noise`` is the geometric cameras' error model; image cameras make their own errors.
    """
    if mode == "geometric":
        return GeometricCameras(cameras, detector, n, lines=lines, cache_size=cache_size, noise=noise)
    if mode == "image":
        return ImageCameras(cameras, detector, n, px_per_m, Photometric() if photometric else None)
    raise ValueError(f"camera mode must be 'geometric' or 'image', got {mode!r}")


def _row_segments(field: Field) -> tuple[np.ndarray, np.ndarray]:
    """The crop-row centrelines of ``field`` as segments: (M, 2) starts and ends, m."""
    starts = np.concatenate([xy[:-1] for xy in field.row_coords])
    ends = np.concatenate([xy[1:] for xy in field.row_coords])
    return starts, ends


# (lateral, heading) gains of the re-anchoring filter: a sighting carries 3 cm of
# detector noise (CameraNoise), so each one removes 30 % of the lateral error and 10 % of
# the heading error, which averages the noise over a few steps (0.6-2 s) while dead
# reckoning drifts by millimetres per step. Chosen on the PD follower's episodes:
# `python examples/localisation_error.py` measures the estimate's error with these gains,
# with full gains and without anchoring (docs/conditions.md has the figures).
GAIN = (0.3, 0.1)


class RowAnchors:
    """Re-anchors N robots' drifting odometry to the crop rows their cameras see.

    A detected row's centre on the crop's middle image row is a ground point of that
    row; the inverse of the camera's ground homography puts it in the body frame, and
    :meth:`fourws.sim.conditions.ConditionState.anchor` corrects the estimate across the
    mapped row nearest to where the estimate puts it, and its heading too where the
    front and the rear camera both see a row.

    Args:
        cameras: the cameras, as given to the sensor, front first.
        detector: the detector (its crop).
        n: number of robots.
        cache_size: fields whose row segments are kept.
        gain: (lateral, heading) fractions of each error a sighting removes (:data:`GAIN`).
        gate: sightings farther than this (m) across from the nearest row are rejected
            (infinite: every sighting is used).
    """

    def __init__(self, cameras: tuple[CameraConfig, ...], detector: DetectorConfig, n: int,
                 cache_size: int = 64, gain: tuple[float, float] = GAIN, gate: float = math.inf) -> None:
        self.n = n
        self.gain = gain
        self.gate = gate
        self._inverse = [np.linalg.inv(cam.body_homography) for cam in cameras]
        self._u0 = float(detector.crop[0])
        self._v = detector.crop[1] + 0.5 * (detector.crop_height - 1)
        self._segments = PerFieldCache(_row_segments, max(cache_size, 2 * n + 16))
        # Each robot's row segments, padded with zero-length ones (ignored by anchor).
        self.start = np.full((n, 1, 2), 1e6)
        self.end = np.full((n, 1, 2), 1e6)

    def set_field(self, i: int, field: Field) -> None:
        """Robot ``i`` starts an episode on ``field``."""
        starts, ends = self._segments(field)
        m = len(starts)
        if m > self.start.shape[1]:
            grow = np.full((self.n, m - self.start.shape[1], 2), 1e6)
            self.start = np.concatenate((self.start, grow), axis=1)
            self.end = np.concatenate((self.end, grow), axis=1)
        self.start[i] = self.end[i] = 1e6
        self.start[i, :m], self.end[i, :m] = starts, ends

    def anchor(self, state: ConditionState, readings: CameraReadings, idx: np.ndarray | None = None) -> None:
        """Re-anchor the estimates in ``state`` to ``readings`` of all robots, or of robots ``idx``."""
        seen = readings.detected
        any_seen = seen.any(axis=1)
        if not any_seen.any():
            return
        robots = (np.arange(self.n) if idx is None else np.asarray(idx))[any_seen]
        seen = seen[any_seen]
        u = self._u0 + np.where(seen, readings.centre_u[any_seen], 0.0)
        body = np.empty((len(robots), len(self._inverse), 2))
        for c, inverse in enumerate(self._inverse):
            h = inverse[:, 0:1] * u[:, c] + inverse[:, 1:2] * self._v + inverse[:, 2:3]  # (3, k)
            body[:, c] = (h[:2] / h[2]).T
        state.anchor(robots, body, seen, self.start[robots], self.end[robots], self.gain, self.gate)
