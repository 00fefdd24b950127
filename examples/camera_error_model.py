"""What the image detector gets wrong on CropRowNav-v1's field, and the geometric error model fitted to it.

The PD follower drives ``fourws/CropRowNav-v1`` episodes; at every step a second camera
sensor looks from the robot's true pose, and so does the exact geometry (the cameras
without errors). Compared frame by frame, per camera:

* missed rows: the geometry sees a row, the sensor reports none;
* false detections: the geometry sees no row, the sensor reports one;
* offsets: the detected row's centre column minus the geometry's, px of the crop.

The offsets are then fitted by the model of :class:`fourws.perception.sensors.CameraNoise`:
a Gaussian core of ``offset_std`` px, and a fraction ``outlier`` of detections anywhere
in the crop (weighted least squares on the fractions of offsets beyond 3-100 px). How the
errors follow one another at a camera's consecutive steps (:func:`runs`) gives
``persistence``. Printed: the measured rates, fractions and runs, and the fitted
``CameraNoise`` beside the ones CropRowNav-v2 and v3 use
(:data:`fourws.perception.sensors.IMAGE_MATCHED_NOISE`, ``IMAGE_MATCHED_RUNS``).

    python examples/camera_error_model.py [--episodes 100] [--seed 60000] [--sensor image] [--quick]

``--sensor v2`` (``v3``) measures CropRowNav-v2's (v3's) geometric cameras instead: the fit
should give back the model they draw from (for v3, its overall rates, which are v2's). Seeds from 60000 keep the calibration apart from the
test (10000+) and validation (50000+) episodes.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass

import gymnasium as gym
import numpy as np

import fourws  # noqa: F401
from fourws.perception.sensors import IMAGE_MATCHED_NOISE, IMAGE_MATCHED_RUNS, CameraNoise, GeometricCameras, make_cameras
from fourws.rl.controllers import WaypointPD

#: Offsets (px) whose exceedance fractions the fit matches.
THRESHOLDS = np.array([3.0, 5.0, 10.0, 15.0, 30.0, 60.0, 100.0])


@dataclass(frozen=True)
class Frames:
    """Per frame (a camera at a step): whether the geometry and the sensor see a row, and
    where (px); frames are in step order, both cameras per step, ``episode`` numbering them.
    ``width`` is the detector's crop width, px."""

    visible: np.ndarray
    detected: np.ndarray
    true_u: np.ndarray
    centre_u: np.ndarray
    episode: np.ndarray
    width: float


#: The geometric cameras' error models, by the environment that uses them.
MODELS = {"v2": IMAGE_MATCHED_NOISE, "v3": IMAGE_MATCHED_RUNS}


def measure(episodes: int, seed: int, sensor: str = "image") -> Frames:
    """The frames of ``episodes`` PD episodes of CropRowNav-v1 from ``seed``, seen by ``sensor``
    (``"image"``: the image pipeline; ``"v2"``, ``"v3"``: the geometric cameras with
    CropRowNav-v2's or v3's errors, :data:`MODELS`)."""
    env = gym.make("fourws/CropRowNav-v1").unwrapped
    task = env.task
    cams, det = task.cameras.cameras, task.detector
    exact = GeometricCameras(cams, det, 1, lines=True)
    probe = (make_cameras("image", cams, det, 1, photometric=True) if sensor == "image"
             else make_cameras("geometric", cams, det, 1, noise=MODELS[sensor]))
    pd = WaypointPD(env.config)
    out: list[tuple[np.ndarray, ...]] = []
    for k in range(episodes):
        obs, _ = env.reset(seed=seed + k)
        pd.reset()
        field = task.world.fields[0]
        exact.set_field(0, field)
        # The probe's own stream: looking again changes nothing in the episode.
        probe.set_field(0, field, np.random.default_rng([seed + k, 1]))
        while True:
            obs, _, terminated, truncated, _ = env.step(pd(obs)[0])
            a, b = exact.measure(task.world.pose), probe.measure(task.world.pose)
            out.append((a.detected[0], b.detected[0], a.centre_u[0], b.centre_u[0], np.full(2, k)))
            if terminated or truncated:
                break
    return Frames(*(np.concatenate(x) for x in zip(*out)), width=float(det.crop_width))


def exceedance(frames: Frames) -> np.ndarray:
    """Fractions of the offsets of rows both see beyond each of :data:`THRESHOLDS`."""
    both = frames.visible & frames.detected
    offset = np.abs(frames.centre_u[both] - frames.true_u[both])
    return (offset[:, None] > THRESHOLDS).mean(axis=0)


@dataclass(frozen=True)
class Runs:
    """How errors follow one another at the same camera's consecutive steps: the chance of
    each kind of error after an error of that kind and after a correct reading.

    A *gross* reading is a detection more than ``threshold`` px off the true row, or a
    row reported where none is visible; a *miss* is a visible row not detected."""

    gross: float
    gross_after_gross: float
    gross_after_clean: float
    miss_after_miss: float
    miss_after_clean: float
    #: Median change of the column between consecutive gross readings, px.
    gross_shift: float
    #: 10th and 90th percentiles of the episodes' shares of gross readings.
    episode_spread: tuple[float, float]

    @property
    def persistence(self) -> float:
        """``CameraNoise.persistence`` from the gross readings: after one, the chance of
        another is ``rho + (1 - rho) q``, ``q`` the chance after a correct reading."""
        q = self.gross_after_clean
        return (self.gross_after_gross - q) / (1.0 - q)


def _rate(events: np.ndarray) -> float:
    """The fraction of ``events`` that are True (NaN for none, as in a two-episode run)."""
    return float(events.mean()) if events.size else math.nan


def runs(frames: Frames, threshold: float = 15.0) -> Runs:
    """The :class:`Runs` of ``frames``."""
    far = frames.visible & frames.detected & (np.abs(np.nan_to_num(frames.centre_u - frames.true_u)) > threshold)
    gross = far | (~frames.visible & frames.detected)
    miss = frames.visible & ~frames.detected
    # Frame j and frame j + 2 are the same camera at consecutive steps of one episode.
    same = frames.episode[2:] == frames.episode[:-2]
    clean = same & ~gross[:-2] & ~miss[:-2]
    visible = frames.visible[2:]
    pairs = same & gross[:-2] & gross[2:]
    shift = np.abs(frames.centre_u[2:][pairs] - frames.centre_u[:-2][pairs])
    episode = frames.episode.astype(np.int64)
    share = np.bincount(episode, weights=gross) / np.maximum(np.bincount(episode), 1)
    return Runs(gross=_rate(gross), gross_after_gross=_rate(gross[2:][same & gross[:-2]]),
                gross_after_clean=_rate(gross[2:][clean]), miss_after_miss=_rate(miss[2:][same & miss[:-2] & visible]),
                miss_after_clean=_rate(miss[2:][clean & visible]),
                gross_shift=float(np.median(shift)) if shift.size else math.nan,
                episode_spread=(float(np.percentile(share, 10)), float(np.percentile(share, 90))))


def model_exceedance(offset_std: float, outlier: float, true_u: np.ndarray, width: float) -> np.ndarray:
    """:func:`exceedance` under the model: a Gaussian core, and a fraction ``outlier`` uniform over the crop."""
    t = THRESHOLDS
    z = t / max(offset_std, 1e-9)
    core = np.array([1.0 - math.erf(v / math.sqrt(2.0)) for v in z])
    # A column uniform on [0, width] lies within t of the true one with the crop's share of [u - t, u + t].
    near = (np.minimum(true_u[:, None] + t, width) - np.maximum(true_u[:, None] - t, 0.0)) / width
    return (1.0 - outlier) * core + outlier * (1.0 - near.mean(axis=0))


def fit(frames: Frames) -> CameraNoise:
    """The :class:`CameraNoise` whose offsets match ``frames``' exceedance fractions best (grid search)."""
    data = exceedance(frames)
    both = frames.visible & frames.detected
    true_u = frames.true_u[both]
    # Each fraction weighted by its binomial variance, so the rare far offsets count as much as the near ones.
    weight = 1.0 / np.maximum(data * (1.0 - data), 1e-4)
    best = min((float(np.sum(weight * (model_exceedance(s, p, true_u, frames.width) - data) ** 2)), s, p)
               for s in np.arange(1.0, 8.01, 0.1) for p in np.arange(0.0, 0.4001, 0.005))
    return CameraNoise(dropout=float(np.mean(~frames.detected[frames.visible])),
                       offset_std=round(float(best[1]), 1), outlier=round(float(best[2]), 3),
                       false_detection=float(np.mean(frames.detected[~frames.visible])))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--seed", type=int, default=60_000)
    parser.add_argument("--sensor", choices=("image", *MODELS), default="image",
                        help="the image pipeline, or CropRowNav-v2's or v3's geometric cameras")
    parser.add_argument("--quick", action="store_true", help="2 episodes (for the tests)")
    args = parser.parse_args()
    episodes = 2 if args.quick else args.episodes
    frames = measure(episodes, args.seed, args.sensor)
    print(f"{len(frames.visible)} frames ({episodes} episodes from seed {args.seed}, {args.sensor} sensor); "
          f"the geometry sees a row in {frames.visible.mean():.1%}")
    print(f"missed rows {np.mean(~frames.detected[frames.visible]):.1%}, "
          f"false detections {np.mean(frames.detected[~frames.visible]):.1%}")
    print("offsets beyond " + ", ".join(f"{t:g} px {f:.1%}" for t, f in zip(THRESHOLDS, exceedance(frames))))
    r = runs(frames)
    print(f"gross readings (beyond 15 px, or a row where none is visible) {r.gross:.1%}: "
          f"{r.gross_after_gross:.1%} after one, {r.gross_after_clean:.1%} after a correct reading "
          f"(persistence {r.persistence:.2f}); missed rows {r.miss_after_miss:.1%} after a miss, "
          f"{r.miss_after_clean:.1%} after a correct reading")
    print(f"consecutive gross readings' columns {r.gross_shift:.1f} px apart (median; two independent uniform "
          f"columns: {frames.width * (1 - 2 ** -0.5):.0f} px); an episode's share of gross readings "
          f"{r.episode_spread[0]:.1%}-{r.episode_spread[1]:.1%} (10th-90th percentile)")
    print(f"fitted   {fit(frames)}")
    print(f"v2 uses  {IMAGE_MATCHED_NOISE}")
    print(f"v3 uses  {IMAGE_MATCHED_RUNS}")


if __name__ == "__main__":
    main()
