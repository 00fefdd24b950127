"""How far CropRowNav-v1's and -v2's estimated pose is from the truth, with and without the cameras' re-anchoring.

The PD follower drives held-out episodes of ``fourws/CropRowNav-v1`` (geometric cameras
with their noise) three times: without re-anchoring (dead reckoning), with every sighting
applied in full, and with the shipped filter gains (``fourws.perception.sensors.GAIN``);
then twice on ``fourws/CropRowNav-v2``, whose cameras also make gross errors: with every
sighting used, and with those farther than its ``anchor_gate`` from a row rejected.
Printed: the mean and 95th percentile of the estimate's error across the rows (|y|, m)
and its mean heading error (rad) over every step, and the PD follower's safe success.

    python examples/localisation_error.py [--episodes 100] [--seed 10000] [--quick] [--quiet]

A progress bar (tqdm, the ``rl`` extra) shows the episodes on a terminal; ``--quiet`` hides it.
"""

from __future__ import annotations

import argparse
import math

import gymnasium as gym
import numpy as np
from tqdm import tqdm

import fourws  # noqa: F401
import fourws.perception.sensors as sensors
from fourws.rl.controllers import WaypointPD


def measure(episodes: int, seed: int, anchoring: bool, gain: tuple[float, float], quiet: bool = False,
            label: str = "", env_id: str = "fourws/CropRowNav-v1", **options: object) -> dict[str, float]:
    """Errors of the estimate over every step of ``episodes`` PD episodes of ``env_id`` from ``seed``."""
    env = gym.make(env_id, row_anchoring=anchoring, **options).unwrapped
    if anchoring:
        env.task.anchors.gain = gain
    pd = WaypointPD(env.config)
    lateral, heading, safe = [], [], 0
    # disable=None: no bar when stderr is not a terminal.
    for k in tqdm(range(episodes), desc=label, unit="ep", leave=False, disable=True if quiet else None):
        obs, _ = env.reset(seed=seed + k)
        pd.reset()
        while True:
            obs, _, term, trunc, info = env.step(pd(obs)[0])
            w = env.task.world
            lateral.append(abs(w.estimated_pose[0, 1] - w.pose[0, 1]))
            heading.append(abs(math.remainder(w.estimated_pose[0, 2] - w.pose[0, 2], 2 * math.pi)))
            if term or trunc:
                m = info["episode_metrics"]
                safe += m["success"] and not m["plants_damaged"]
                break
    return {"lateral_mean_m": float(np.mean(lateral)), "lateral_p95_m": float(np.percentile(lateral, 95)),
            "heading_mean_rad": float(np.mean(heading)), "safe_success": safe / episodes}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--seed", type=int, default=10_000)
    parser.add_argument("--quick", action="store_true", help="3 episodes (for the tests)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    args = parser.parse_args()
    episodes = 3 if args.quick else args.episodes
    print(f"CropRowNav-v1 and -v2, PD follower, {episodes} episodes from seed {args.seed}")
    print("| localisation | lateral error, mean (m) | lateral error, p95 (m) | heading error, mean (rad) | safe success |")
    print("|---|---|---|---|---|")
    v1, v2 = "fourws/CropRowNav-v1", "fourws/CropRowNav-v2"
    rows: tuple[tuple[str, str, bool, tuple[float, float], dict], ...] = (
        ("dead reckoning (row_anchoring=False)", v1, False, sensors.GAIN, {}),
        ("re-anchored, full gains (1, 1)", v1, True, (1.0, 1.0), {}),
        (f"re-anchored, shipped gains {sensors.GAIN}", v1, True, sensors.GAIN, {}),
        # v2's cameras also make gross errors: every sighting used, or those within its gate.
        ("v2 cameras, every sighting (anchor_gate=None)", v2, True, sensors.GAIN, {"anchor_gate": None}),
        ("v2 cameras, sightings within 0.2 m (v2's gate)", v2, True, sensors.GAIN, {}),
    )
    for label, env_id, anchoring, gain, options in rows:
        r = measure(episodes, args.seed, anchoring, gain, quiet=args.quiet, label=label.split(" (")[0],
                    env_id=env_id, **options)
        print(f"| {label} | {r['lateral_mean_m']:.4f} | {r['lateral_p95_m']:.4f} | {r['heading_mean_rad']:.4f} "
              f"| {100 * r['safe_success']:.1f} % |")


if __name__ == "__main__":
    main()
