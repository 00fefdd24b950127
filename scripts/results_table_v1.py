"""Print the CropRowNav-v1 (and -v2) tables of docs/results.md from the summary.json files of scripts/reproduce_v1.sh.

    python scripts/results_table_v1.py [runs/eval-v1] [--figure docs/img/v1_trajectories.png]
    python scripts/results_table_v1.py runs/eval-v2

Each row is one `fourws eval --out DIR` (DIR/summary.json): safe success (goal reached, no plant
damaged) with its 95 % Wilson interval, success, plants damaged per episode, and the paper's means
over successful episodes. Learned policies trained with several seeds also get one row of mean and
sample standard deviation over the seeds. A third table pairs each seed of the shipped hyperparameters
(and of the same with the paper's 8 robots, and of the residual on the PD follower with them) with the PD
follower on the same episodes
(DIR/episodes.csv): how many each one alone solves safely,
and the exact McNemar p-value of the difference; then, per layout and camera, the episodes that at
least one policy solves safely. ``--figure`` draws trajectories, damaged plants
marked, of the same held-out episodes for the heuristic, the PD follower and the shipped policy.
"""

from __future__ import annotations

import argparse
import csv
import json
import re
import statistics
from collections import defaultdict
from pathlib import Path

import numpy as np

from fourws.rl.evaluation import mcnemar_exact

ENV = "fourws/CropRowNav-v1"
# Row labels of the training runs v1-NAME-seedS (v2-NAME-seedS on CropRowNav-v2) of scripts/reproduce_v1.sh,
# and of v2ft-image-seedS and v2ft2-image-seedS, the v2 seeds fine-tuned with images (scripts/reproduce_v2.sh).
RUN_LABELS = {"ppo": "PPO", "ppo-norm": "PPO+VecNormalize, constant lr", "linlr": "PPO+VecNormalize, linear lr",
              "big": "PPO+VecNormalize, linear lr, 256×256",
              "ent": "PPO+VecNormalize, linear lr, entropy 0.01, 8 robots",
              "envs32": "PPO+VecNormalize, linear lr, entropy 0.01, 32 robots",
              "envs64": "PPO+VecNormalize, linear lr, entropy 0.01, 64 robots",
              "envs128": "PPO+VecNormalize, linear lr, entropy 0.01, 128 robots",
              "envs64-2m": "PPO+VecNormalize, linear lr, entropy 0.01, 64 robots, 2M steps",
              "td3long": "TD3, 200k steps",
              "residual-envs64": "residual PPO on the PD follower, shipped hyperparameters, 64 robots",
              "ft-image": "PPO fine-tuned with images (200k steps)",
              "ft2-image": "PPO fine-tuned with images (200k + 300k steps)"}
# Paired with the PD follower: the shipped hyperparameters' runs, the same with the paper's 8 robots, the
# residual on the PD follower with them (its run directory holds its last evaluation) and the v2 fine-tuning.
PAIRED_GROUPS = ("envs64", "ent", "residual-envs64", "ft-image", "ft2-image")


def _label(policy: str) -> str:
    name = Path(policy).name
    seed = re.fullmatch(r"v\d+-?([\w-]+)-seed(\d+)", name)
    if seed:
        algo = RUN_LABELS.get(seed.group(1), seed.group(1).upper())
        return f"{algo} seed {seed.group(2)}"
    return {"pd": "PD waypoint follower", "heuristic": "sign heuristic", "random": "random actions",
            "default": "PPO (shipped)"}.get(name, name)


def _ablation(summary: dict) -> str:
    """The label suffix of an ablated evaluation: " (blind)" where the sensor was blinded
    (``--ablate``), " (input blind)" where only the policy's input was (``--ablate-scope
    input``, and every summary written before the scope was recorded)."""
    if not summary.get("ablate"):
        return ""
    return " (blind)" if summary.get("ablate_scope", "input") == "sensor" else " (input blind)"


ABLATION = re.compile(r" \((?:input )?blind\)$")


def _natural(label: str) -> list:
    """Sort key that orders the numbers in a label by value ("32 robots" before "128 robots")."""
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", label)]


def _pct(x: float | None) -> str:
    return "–" if x is None else f"{100 * x:.1f} %"


def _num(x: float | None, digits: int = 2) -> str:
    return "–" if x is None else f"{x:.{digits}f}"


def rows(root: Path) -> list[dict]:
    out = []
    for path in sorted(root.glob("*/summary.json")):
        s = json.loads(path.read_text())
        s["label"] = _label(s["policy"]) + _ablation(s)
        s["dir"] = path.parent
        out.append(s)
    return out


def table(summaries: list[dict]) -> str:
    lines = ["| policy | layout | camera | safe success (95 % CI) | success | plants damaged / episode "
             "| distance (m) | Manhattan (m) | time (s) |",
             "|---|---|---|---|---|---|---|---|---|"]
    order = {"random actions": 0, "sign heuristic": 1, "PD waypoint follower": 2}
    key = (lambda s: (s["layout"] != "potato_v1", s["layout"], s["camera"], _ablation(s),
                      order.get(ABLATION.sub("", s["label"]), 3), _natural(s["label"])))
    for s in sorted(summaries, key=key):
        lo, hi = s["safe_success_rate_ci95"]
        lines.append(f"| {s['label']} | {s['layout']} | {s['camera']} | {_pct(s['safe_success_rate'])} "
                     f"({100 * lo:.1f}–{100 * hi:.1f}) | {_pct(s['success_rate'])} | {_num(s['mean_plants_damaged'])} "
                     f"| {_num(s['mean_distance_m'])} | {_num(s['mean_manhattan_m'])} | {_num(s['mean_time_s'], 1)} |")
    return "\n".join(lines)


def seed_table(summaries: list[dict]) -> str:
    """Mean and sample std over the seeds of each learned algorithm, per layout, camera and ablation."""
    groups: dict[tuple, list[dict]] = defaultdict(list)
    for s in summaries:
        m = re.fullmatch(r"(.+) seed \d+( \((?:input )?blind\))?", s["label"])
        if m:
            groups[(m.group(1) + (m.group(2) or ""), s["layout"], s["camera"])].append(s)
    lines = ["| policy | layout | camera | seeds | safe success, mean ± std | plants damaged / episode |",
             "|---|---|---|---|---|---|"]
    for (algo, layout, camera), ss in sorted(groups.items(), key=lambda kv: (kv[0][1] != "potato_v1",
                                                                             _natural(kv[0][0]), kv[0][1:])):
        rates = [s["safe_success_rate"] for s in ss]
        std = statistics.stdev(rates) if len(rates) > 1 else 0.0
        damage = statistics.fmean(s["mean_plants_damaged"] for s in ss)
        lines.append(f"| {algo} | {layout} | {camera} | {len(ss)} | {100 * statistics.fmean(rates):.1f} ± "
                     f"{100 * std:.1f} % | {damage:.2f} |")
    return "\n".join(lines)


def safe_by_seed(eval_dir: Path) -> dict[int, bool]:
    """Episode seed -> goal reached with no plant damaged, from ``eval_dir/episodes.csv``."""
    with (eval_dir / "episodes.csv").open() as f:
        return {int(r["seed"]): r["success"] == "True" and int(r["plants_damaged"]) == 0 for r in csv.DictReader(f)}


def discordant(a: dict[int, bool], b: dict[int, bool]) -> tuple[int, int]:
    """The episodes only ``a`` solves safely and those only ``b`` does (both keyed by episode seed)."""
    return sum(a[k] and not b[k] for k in a), sum(b[k] and not a[k] for k in a)


def paired_table(summaries: list[dict]) -> str:
    """Each seed of :data:`PAIRED_GROUPS` against the PD follower on the same episodes, per
    layout and camera: the episodes both, only one or neither solve safely, and the exact McNemar
    p-value of the difference.

    Raises:
        ValueError: the two evaluations were not run on the same episode seeds.
    """
    pd = {(s["layout"], s["camera"]): s for s in summaries if s["label"] == "PD waypoint follower"}
    lines = ["| policy | layout | camera | both safe | only the policy | only PD | neither "
             "| difference | exact McNemar p |", "|---|---|---|---|---|---|---|---|---|"]
    mine = [s for s in summaries if any(s["label"].startswith(RUN_LABELS[g] + " seed") for g in PAIRED_GROUPS)
            and not s.get("ablate") and (s["layout"], s["camera"]) in pd]
    for s in sorted(mine, key=lambda s: (s["layout"] != "potato_v1", s["layout"], s["camera"], _natural(s["label"]))):
        other = pd[s["layout"], s["camera"]]
        a, b = safe_by_seed(s["dir"]), safe_by_seed(other["dir"])
        if a.keys() != b.keys():
            raise ValueError(f"{s['dir']} and {other['dir']} were not evaluated on the same episodes")
        only_a, only_b = discordant(a, b)
        both = sum(a[k] and b[k] for k in a)
        lines.append(f"| {s['label']} | {s['layout']} | {s['camera']} | {both} | {only_a} | {only_b} "
                     f"| {len(a) - both - only_a - only_b} | {100 * (only_a - only_b) / len(a):+.1f} points "
                     f"| {mcnemar_exact(only_a, only_b):.2g} |")
    return "\n".join(lines)


def solved_by_any(summaries: list[dict]) -> str:
    """Per layout and camera, the episodes that at least one policy evaluated there (not blinded)
    solves safely: a measured lower bound on what a single policy could reach on them."""
    groups: dict[tuple, list[dict]] = defaultdict(list)
    for s in summaries:
        if not s.get("ablate"):
            groups[(s["layout"], s["camera"])].append(s)
    lines = []
    for (layout, camera), ss in sorted(groups.items(), key=lambda kv: (kv[0][0] != "potato_v1", kv[0])):
        solved: dict[int, bool] = {}
        for s in ss:
            for seed, safe in safe_by_seed(s["dir"]).items():
                solved[seed] = solved.get(seed, False) or safe
        never = sorted(seed for seed, safe in solved.items() if not safe)
        lines.append(f"* {layout}, {camera}: {sum(solved.values())} of {len(solved)} episodes solved safely by at "
                     f"least one of {len(ss)} {'policy' if len(ss) == 1 else 'policies'}"
                     + (f"; by none: {', '.join(map(str, never))}" if 0 < len(never) <= 12 else ""))
    return "\n".join(lines)


def figure(out: Path, episodes: int = 4, seed: int = 10_000) -> Path:
    """Trajectories of the same episodes under the heuristic, PD and the shipped policy."""
    from matplotlib.figure import Figure

    from fourws.envs.spec import get_spec
    from fourws.rl.evaluation import evaluate, make_policy
    from fourws.viz.plotting import draw_field, save_figure

    policies = ["heuristic", "pd", "default"]
    fig = Figure(figsize=(3.6 * episodes, 3.6 * len(policies)))
    config = get_spec(ENV).make_config()
    for r, policy in enumerate(policies):
        # Trusted: the runs are this script's own (scripts/reproduce_v1.sh), VecNormalize pickles included.
        fn, reset = make_policy(policy, config, env_id=ENV, seed=seed, trusted=True)
        result = evaluate(fn, episodes, seed, ENV, {}, reset_policy=reset, keep_paths=episodes)
        for k, e in enumerate(result.episodes):
            ax = fig.add_subplot(len(policies), episodes, r * episodes + k + 1)
            outcome = "safe success" if e["success"] and not e["plants_damaged"] else (
                f"{e['plants_damaged']} plant(s) hit" if e["plants_damaged"] else "failed")
            draw_field(ax, result.fields[k], trajectories=[result.paths[k]], start=result.starts[k],
                       goal=result.goals[k], title=f"{_label(policy)}, episode {e['seed']}: {outcome}")
            hit = result.damaged[k]
            if len(hit):
                ax.scatter(hit[:, 0], hit[:, 1], marker="x", s=70, color="red", lw=2, zorder=6)
            ax.title.set_fontsize(8)
    fig.tight_layout()
    return save_figure(fig, out)


def success_curves(groups: dict[str, list[Path]], out: Path) -> Path:
    """Safe success on the training-time evaluation episodes (each run's evaluations.csv:
    100 episodes from seed 50000, never the test seeds) against timesteps, mean and
    min-max band over the seeds of each group of runs."""
    import csv

    from matplotlib.figure import Figure

    from fourws.rl.sweep import aggregate_curves
    from fourws.viz.plotting import save_figure

    fig = Figure(figsize=(7, 5.4))
    ax = fig.add_subplot()
    for k, (label, runs) in enumerate(groups.items()):
        curves = []
        for run in runs:
            rows = list(csv.DictReader((run / "evaluations.csv").open()))
            t = [float(r["timesteps"]) for r in rows]
            y = [100 * float(r["safe_success_rate"]) for r in rows]
            curves.append((t, y))
            ax.plot(t, y, color=f"C{k}", lw=0.6, alpha=0.4)
        band = aggregate_curves([(np.asarray(t), np.asarray(y)) for t, y in curves])
        ax.plot(band.timesteps, band.mean, color=f"C{k}", lw=2, label=f"{label}: mean of {band.n} seeds, band min-max")
        ax.fill_between(band.timesteps, band.low, band.high, color=f"C{k}", alpha=0.2, lw=0)
    ax.set_xlabel("timesteps")
    ax.set_ylabel("safe success (%), 100 evaluation episodes")
    ax.set_title("CropRowNav-v1: PPO during training")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.14))
    fig.tight_layout()
    return save_figure(fig, out)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("root", nargs="?", default="runs/eval-v1")
    parser.add_argument("--figure", default=None, help="also draw trajectories with damage marked into this PNG")
    parser.add_argument("--curves", default=None,
                        help="also draw safe success during training of the PPO runs (v1-GROUP-seedS under --runs) "
                             "into this PNG")
    parser.add_argument("--runs", default="runs", help="where the training runs are (for --curves)")
    parser.add_argument("--pair", nargs=2, default=None, metavar=("A", "B"),
                        help="only compare two evaluation directories under root, episode by episode (they "
                             "must have been run on the same episode seeds)")
    args = parser.parse_args()
    if args.pair:
        a, b = (safe_by_seed(Path(args.root) / d) for d in args.pair)
        if a.keys() != b.keys():
            parser.error(f"{args.pair[0]} and {args.pair[1]} were not evaluated on the same episodes")
        only_a, only_b = discordant(a, b)
        print(f"{args.pair[0]} alone {only_a}, {args.pair[1]} alone {only_b}, of {len(a)} episodes: "
              f"exact McNemar p = {mcnemar_exact(only_a, only_b):.2g}")
        return 0
    summaries = rows(Path(args.root))
    if not summaries:
        parser.error(f"no */summary.json under {args.root}")
    print(table(summaries))
    print()
    print(seed_table(summaries))
    print()
    print(paired_table(summaries))
    print()
    print(solved_by_any(summaries))
    if args.figure:
        print(f"\nwrote {figure(Path(args.figure))}")
    if args.curves:
        runs = Path(args.runs)
        groups = {label: sorted(p.parent for p in runs.glob(f"{prefix}-seed[0-9]*/evaluations.csv"))
                  for label, prefix in (
            ("PPO, paper hyperparameters", "v1-ppo"), ("PPO + VecNormalize, constant lr, 500k", "v1-ppo-norm"),
            ("PPO + VecNormalize, constant lr, continued", "v1-ppo-norm2m"),
            ("PPO + VecNormalize, linear lr", "v1-linlr"),
            ("PPO + VecNormalize, linear lr, entropy 0.01", "v1-ent"),
            ("the same with 64 robots (shipped)", "v1-envs64"),
            ("the same with 64 robots, 2M steps", "v1-envs64-2m"))}
        print(f"wrote {success_curves({k: v for k, v in groups.items() if v}, Path(args.curves))}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
