"""What the image detector gets wrong on CropRowNav-v1's field, and the geometric error model fitted to it.

The PD follower drives ``fourws/CropRowNav-v1`` episodes; at every step a second camera
sensor looks from the robot's true pose, and so does the exact geometry (the cameras
without errors). Compared frame by frame, per camera:

* missed rows: the geometry sees a row, the sensor reports none;
* false detections: the geometry sees no row, the sensor reports one;
* offsets: the detected row's centre column minus the geometry's, px of the crop.

The offsets are then fitted by the model of :class:`fourws.perception.sensors.CameraNoise`:
a Gaussian core of ``offset_std`` px, and a fraction ``outlier`` of detections anywhere
in the crop (weighted least squares on the fractions of offsets beyond 3-100 px). Printed: the
measured rates and fractions, and the fitted ``CameraNoise`` beside the one CropRowNav-v2
uses (:data:`fourws.perception.sensors.IMAGE_MATCHED_NOISE`).

    python examples/camera_error_model.py [--episodes 100] [--seed 60000] [--sensor image] [--quick]

``--sensor v2`` measures CropRowNav-v2's geometric cameras instead: the fit should give
back the model they draw from. Seeds from 60000 keep the calibration apart from the
test (10000+) and validation (50000+) episodes.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass

import gymnasium as gym
import numpy as np

import fourws  # noqa: F401
from fourws.perception.sensors import IMAGE_MATCHED_NOISE, CameraNoise, GeometricCameras, make_cameras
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


def measure(episodes: int, seed: int, sensor: str = "image") -> Frames:
    """The frames of ``episodes`` PD episodes of CropRowNav-v1 from ``seed``, seen by ``sensor``
    (``"image"``: the image pipeline; ``"v2"``: the geometric cameras with CropRowNav-v2's errors)."""
    env = gym.make("fourws/CropRowNav-v1").unwrapped
    task = env.task
    cams, det = task.cameras.cameras, task.detector
    exact = GeometricCameras(cams, det, 1, lines=True)
    probe = (make_cameras("image", cams, det, 1, photometric=True) if sensor == "image"
             else make_cameras("geometric", cams, det, 1, noise=IMAGE_MATCHED_NOISE))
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


def persistence(frames: Frames, threshold: float = 15.0) -> tuple[float, float]:
    """How often an offset beyond ``threshold`` px follows one at the same camera's previous
    step, and how often it occurs at all (of the frames in which both see the row)."""
    both = frames.visible & frames.detected
    far = both & (np.abs(np.nan_to_num(frames.centre_u - frames.true_u)) > threshold)
    # Frame j and frame j + 2 are the same camera at consecutive steps of one episode.
    pair = both[2:] & far[:-2] & (frames.episode[2:] == frames.episode[:-2])
    return float(far[2:][pair].mean()), float(far[both].mean())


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
    parser.add_argument("--sensor", choices=("image", "v2"), default="image",
                        help="the image pipeline, or CropRowNav-v2's geometric cameras")
    parser.add_argument("--quick", action="store_true", help="2 episodes (for the tests)")
    args = parser.parse_args()
    episodes = 2 if args.quick else args.episodes
    frames = measure(episodes, args.seed, args.sensor)
    print(f"{len(frames.visible)} frames ({episodes} episodes from seed {args.seed}, {args.sensor} sensor); "
          f"the geometry sees a row in {frames.visible.mean():.1%}")
    print(f"missed rows {np.mean(~frames.detected[frames.visible]):.1%}, "
          f"false detections {np.mean(frames.detected[~frames.visible]):.1%}")
    print("offsets beyond " + ", ".join(f"{t:g} px {f:.1%}" for t, f in zip(THRESHOLDS, exceedance(frames))))
    after, overall = persistence(frames)
    print(f"an offset beyond 15 px follows one at the previous step {after:.0%} of the time ({overall:.0%} overall)")
    print(f"fitted   {fit(frames)}")
    print(f"v2 uses  {IMAGE_MATCHED_NOISE}")


if __name__ == "__main__":
    main()
