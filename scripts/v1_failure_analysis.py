"""Where and why CropRowNav-v1 episodes fail, and how much of that any policy could avoid.

Four measurements on the held-out seeds (docs/results.md, section 6):

1. **Where the PD follower touches plants**: every failed episode is classified by the
   steering configuration of the step that touched a plant, where the robot centre was
   along the rows, by its x alone (a row end: within 0.6 m outside the crop sections' x
   range or 0.1 m inside it; inside that range; beyond it, in the headland) and whether it happened in the first
   ``--early`` steps, and how far the robot centre was from the row line it straddles.
2. **Contacts no policy can avoid at the start**: the episodes in which the PD follower
   touches a plant within ``--early`` steps are replayed with every constant zero-turn
   action in a grid (the PD follower otherwise); an episode that touches a plant with
   every one of them is counted as forced. That bounds from above what any policy of
   this family can reach, not what any policy can: it is an optimistic ceiling only for
   the start.
3. **Whether anything saves the forced episodes**: each is searched for an action
   sequence of any form, by the cross-entropy method over open-loop sequences of
   ``SEARCH_STEPS`` actions (``--search`` rounds of ``SEARCH_SAMPLES``, each round drawn
   around the best tenth of the last), ranked by the waypoints reached before a contact,
   then the steps survived. Holding still (action 0) touches nothing but leaves the
   robot turning in place for ever: the rule keeps zero turn until the heading is within
   0.35 rad of the route, so the episode runs out of steps. A search that finds nothing
   is evidence, not proof, that no policy can finish the episode safely.
4. **The waypoint tolerance**: the PD follower's safe success with the route's waypoints
   consumed within 0.3 m (the paper's, v1's default), 0.2 m and 0.15 m (Manhattan).

    python scripts/v1_failure_analysis.py [--episodes 420] [--seed 10000] [--search 12] [--json out/v1_failures.json]
"""

from __future__ import annotations

import argparse
import collections
import json
from pathlib import Path

import numpy as np

from fourws.envs.spec import get_spec
from fourws.rl.controllers import WaypointPD
from fourws.rl.evaluation import evaluate, make_policy
from fourws.sim.kinematics import SteeringMode

ENV = "fourws/CropRowNav-v1"
MODES = {int(m): m.name.lower() for m in SteeringMode}
SEARCH_SAMPLES = 1500
SEARCH_STEPS = 80  # 16 s: with any constant zero-turn action the forced contacts come within 3 s


def _zone(x: float, section_bounds: np.ndarray) -> str:
    xmin, xmax = float(section_bounds[:, 0].min()), float(section_bounds[:, 2].max())
    if xmin - 0.6 <= x <= xmin + 0.1 or xmax - 0.1 <= x <= xmax + 0.6:
        return "row end"
    return "inside" if xmin < x < xmax else "headland"


def _run(seeds: list[int], steps: int, zero_turn_action: float | None = None) -> list[dict]:
    """Run the PD follower on ``seeds`` for at most ``steps``; with ``zero_turn_action``, that
    constant action replaces it in zero turn. Returns, per episode, its first contact (or None)."""
    spec = get_spec(ENV)
    env = spec.make_vector(len(seeds), autoreset_mode="Disabled")
    task = env.task
    obs, _ = env.reset(seed=seeds)
    pd = WaypointPD(task.config)
    contact: list[dict | None] = [None] * len(seeds)
    done = np.zeros(len(seeds), dtype=bool)
    for step in range(steps):
        mode = task.rule_mode.copy()
        action = pd(obs)[:, 0]
        if zero_turn_action is not None:
            action = np.where(mode == SteeringMode.ZERO_TURN, zero_turn_action, action)
        obs, _, terminated, truncated, info = env.step(action[:, None].astype(np.float32))
        for i in np.flatnonzero((info["r_damage"] < 0) & ~done):
            field, (x, y, _) = task.episodes[i].field, task.world.pose[i]
            # Rows run along +x: how far the robot centre is from the row line it straddles.
            offset = min(abs(float(np.interp(x, row[:, 0], row[:, 1])) - y) for row in field.row_coords)
            contact[i] = {"seed": seeds[i], "step": step + 1, "mode": MODES[int(mode[i])],
                          "zone": _zone(float(x), field.section_bounds), "offset_m": offset}
        done |= terminated | truncated
        if done.all():
            break
    return contact


def search(seed: int, rounds: int, samples: int = SEARCH_SAMPLES, steps: int = SEARCH_STEPS,
           rng: np.random.Generator | None = None) -> dict:
    """Cross-entropy search for open-loop actions that take episode ``seed`` safely along its route.

    Returns the sequences tried, how many reached the goal with no plant touched, the
    most waypoints any reached before its first contact (or the horizon), and how many
    waypoints the episode's route has.
    """
    rng = rng if rng is not None else np.random.default_rng(seed)
    spec = get_spec(ENV)
    env = spec.make_vector(samples, autoreset_mode="Disabled")
    mean, std = np.zeros(steps), np.full(steps, 0.6)
    safe_successes, most_waypoints, waypoints = 0, 0, 0
    for _ in range(rounds):
        actions = np.clip(mean + std * rng.standard_normal((samples, steps)), -1.0, 1.0).astype(np.float32)
        env.reset(seed=[seed] * samples)
        waypoints = int(env.task.n_wp[0])
        alive = np.ones(samples, dtype=bool)
        safe = np.zeros(samples, dtype=bool)
        score = np.zeros(samples)
        for t in range(steps):
            _, _, terminated, truncated, info = env.step(actions[:, t:t + 1])
            alive &= info["r_damage"] >= 0
            safe |= alive & np.asarray(info["is_success"], dtype=bool)
            score = np.where(alive, 100 * env.task.wp_idx + t, score)
            alive &= ~(terminated | truncated)
        safe_successes += int(safe.sum())
        most_waypoints = max(most_waypoints, int(score.max()) // 100)
        elite = actions[np.argsort(score)[-max(samples // 10, 2):]]
        # The floor on the spread keeps the search from settling on one sequence.
        mean, std = elite.mean(axis=0), elite.std(axis=0) + 0.05
    return {"seed": seed, "sequences": rounds * samples, "safe_successes": safe_successes,
            "most_waypoints": most_waypoints, "waypoints": waypoints}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=420)
    parser.add_argument("--seed", type=int, default=10_000, help="seed of the first episode")
    parser.add_argument("--early", type=int, default=12, help="steps that count as the start (default 12)")
    parser.add_argument("--search", type=int, default=12, metavar="ROUNDS",
                        help=f"cross-entropy rounds of {SEARCH_SAMPLES} sequences per forced episode (default 12; "
                             "0: no search)")
    parser.add_argument("--json", default=None, help="also write the results to this JSON file")
    args = parser.parse_args(argv)
    if args.episodes < 1 or args.early < 1:
        parser.error("--episodes and --early must be at least 1")
    if args.search < 0:
        parser.error("--search must be 0 or more")
    seeds = [args.seed + k for k in range(args.episodes)]
    max_steps = get_spec(ENV).make_config().max_steps

    contacts = [c for c in _run(seeds, max_steps) if c is not None]
    where = collections.Counter((c["mode"], c["zone"], "start" if c["step"] <= args.early else "later")
                                for c in contacts)
    print(f"PD follower on {ENV}, {args.episodes} episodes from seed {args.seed}: "
          f"{len(contacts)} touch a plant")
    print("| configuration | where | when | episodes |\n|---|---|---|---|")
    for (mode, zone, when), n in where.most_common():
        print(f"| {mode} | {zone} | {when} | {n} |")

    later = np.array([c["offset_m"] for c in contacts if c["mode"] == "symmetric" and c["step"] > args.early])
    if later.size:
        print(f"\nsymmetric 4WS after the start ({later.size} contacts): the robot centre {later.min():.2f}-"
              f"{later.max():.2f} m (median {np.median(later):.2f} m) from the nearest row line")

    early = [c["seed"] for c in contacts if c["step"] <= args.early]
    forced = np.ones(len(early), dtype=bool)
    grid = [float(a) for a in np.linspace(-1.0, 1.0, 21) if a != 0.0]
    for a in grid if early else []:
        forced &= np.array([c is not None for c in _run(early, args.early, zero_turn_action=a)])
    forced_seeds = [s for s, f in zip(early, forced) if f]
    print(f"\n{len(early)} touch a plant within {args.early} steps; with each of {len(grid)} constant zero-turn "
          f"actions in [-1, 1], {len(forced_seeds)} still do: {forced_seeds}")
    searched = [search(seed, args.search) for seed in forced_seeds] if args.search else []
    for found in searched:
        print(f"episode {found['seed']}: of {found['sequences']} action sequences searched, "
              f"{found['safe_successes']} reach the goal safely; the most waypoints reached before a contact: "
              f"{found['most_waypoints']} of {found['waypoints']}")

    tolerance = {}
    policy, reset = make_policy("pd", env_id=ENV)
    print("\n| waypoint tolerance (m) | PD safe success |\n|---|---|")
    for tol in (0.3, 0.2, 0.15):
        summary = evaluate(policy, args.episodes, args.seed, env_id=ENV, env_kwargs={"waypoint_tolerance": tol},
                           reset_policy=reset).summary
        tolerance[tol] = summary["safe_success_rate"]
        print(f"| {tol:g} | {100 * tolerance[tol]:.1f} % |")

    if args.json:
        path = Path(args.json)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps({
            "episodes": args.episodes, "seed": args.seed, "contacts": contacts,
            "where": [{"mode": m, "zone": z, "when": w, "episodes": n} for (m, z, w), n in where.most_common()],
            "early": early, "forced": forced_seeds, "search": searched,
            "pd_safe_success_by_waypoint_tolerance": tolerance,
        }, indent=2))
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
