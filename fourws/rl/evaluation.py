"""The paper's evaluation protocol: ``fourws eval`` and ``fourws demo``.

Each of ``episodes`` episodes draws a fresh field, start and goal (episode i is seeded
with ``seed + i``, so any subset can be replayed). The results table reports, as in
the paper, the success percentage and the means of distance travelled, route
Manhattan distance and time **over the successful episodes**, plus two metrics the
paper does not have: plants damaged and the mean track error (over all episodes).

Episodes run in lockstep groups on the environment's native vector env, so that the
policy is evaluated on a batch of observations at a time. An episode's result does not depend on
the other episodes of its batch, but a torch policy's actions can differ in the last
bits with the batch size, so results are bit-reproducible for a fixed ``batch``
(``evaluate_parallel`` keeps the batches as they are). ``fourws eval --workers N``
splits the episodes over N processes.

Additions for reports: :func:`wilson_interval` (95 % Wilson score intervals of the
success rates), :func:`mcnemar_exact` (whether two policies' success rates on the same
episodes differ) and the ablations of ``fourws eval --ablate``: named observation blocks
replaced by their uninformative value before the policy sees them
(:func:`ablate_policy`), and the sensors behind them switched off in the environment
too (:func:`ablation_env_kwargs`), to measure what the policy, and the task, get from
them. :meth:`EvalResult.to_summary_json` writes the headline numbers (``summary.json``).
"""

from __future__ import annotations

import csv
import json
import math
import multiprocessing
import sys
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from gymnasium.vector import AutoresetMode

from fourws.envs.spec import get_spec
from fourws.envs.task import ABLATE_SCOPES
from fourws.rl import policies
from fourws.rl.policies import shipped_policy_path
from fourws.rl.runs import atomic_path, atomic_write_text
from fourws.sim.validation import ConfigError, check_choice, check_int

__all__ = ["ABLATE_SCOPES", "EvalResult", "ablate_policy", "ablation_env_kwargs", "ablation_mask", "evaluate",
           "evaluate_parallel", "format_table", "headline", "make_policy", "mcnemar_exact", "shipped_policy_path",
           "wilson_interval"]

Policy = Callable[[np.ndarray], np.ndarray]

Z95 = 1.959963984540054
"""The standard normal quantile of 0.975: a two-sided 95 % interval."""


def wilson_interval(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """The Wilson score interval of a success rate: ``successes`` out of ``n`` trials.

    ``(p + z²/2n ± z·sqrt(p(1-p)/n + z²/4n²)) / (1 + z²/n)`` with ``p = successes / n``;
    the default ``z`` gives the 95 % interval. Unlike the normal approximation it stays
    in [0, 1] and is not empty at 0 or n successes (0/10 gives [0, 0.278]).

    Returns:
        (low, high), fractions in [0, 1].

    Raises:
        ValueError: ``n`` < 1, ``successes`` not in [0, n], or ``z`` not positive.
    """
    check_int("n", n, low=1)
    check_int("successes", successes, low=0, high=n)
    if not (isinstance(z, (int, float)) and math.isfinite(z) and z > 0):
        raise ConfigError(f"z must be a positive finite number, got {z!r}")
    p = successes / n
    z2 = z * z
    centre = (p + z2 / (2 * n)) / (1 + z2 / n)
    half = z / (1 + z2 / n) * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n))
    # At 0 or n successes the bound is exactly 0 or 1; rounding would leave it a hair off.
    low = 0.0 if successes == 0 else max(0.0, centre - half)
    high = 1.0 if successes == n else min(1.0, centre + half)
    return low, high


def mcnemar_exact(only_a: int, only_b: int) -> float:
    """The two-sided exact McNemar p-value of two policies evaluated on the same episodes.

    Only the discordant episodes count: ``only_a`` that policy A solved and B did not,
    ``only_b`` the reverse. Under the hypothesis that both succeed equally often, each
    discordant episode is A's with probability 1/2, so the p-value is twice the binomial
    tail of the smaller count, ``2 * sum_{k <= min} C(n, k) / 2**n`` with ``n = only_a +
    only_b``, capped at 1. Paired, it separates policies whose intervals overlap when
    they fail on largely the same episodes (5 to 0 gives 0.0625; 9 to 1 gives 0.0215).

    Raises:
        ValueError: a count that is not an integer >= 0.
    """
    check_int("only_a", only_a, low=0)
    check_int("only_b", only_b, low=0)
    n = only_a + only_b
    tail = sum(math.comb(n, k) for k in range(min(only_a, only_b) + 1))
    return min(1.0, 2 * tail / 2 ** n)


def ablation_mask(env_id: str, config: Any, names: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
    """Where the observation blocks ``names`` of ``env_id`` (for ``config``) are, and their blind values.

    Returns:
        ``(mask, values)``: (obs_size,) bool, True at the entries of the named blocks, and
        (obs_size,) float32, each block's :attr:`fourws.envs.task.ObsBlock.blind` there.

    Raises:
        ValueError: a name is not an observation block of ``env_id``; the message lists the valid ones.
    """
    blocks = get_spec(env_id).obs_blocks(config)
    valid = [b.name for b in blocks]
    unknown = [n for n in names if n not in valid]
    if unknown:
        raise ConfigError(f"unknown observation block(s) {', '.join(map(repr, unknown))} to ablate for {env_id}; "
                          f"valid: {', '.join(valid)}")
    size = sum(b.size for b in blocks)
    mask, values = np.zeros(size, dtype=bool), np.zeros(size, dtype=np.float32)
    i = 0
    for b in blocks:
        if b.name in names:
            mask[i:i + b.size] = True
            values[i:i + b.size] = b.blind
        i += b.size
    return mask, values


def ablate_policy(policy: Policy, env_id: str, config: Any, names: Sequence[str]) -> Policy:
    """``policy`` seeing every observation with the blocks ``names`` replaced by their blind value.

    The blind value is what the block reads when it carries no information (the
    detector's "nothing seen" track error, 0 elsewhere; :attr:`fourws.envs.task.ObsBlock.blind`),
    so the policy is evaluated as if that input were missing. No names: ``policy`` itself.

    Raises:
        ValueError: a name is not an observation block of ``env_id`` (:func:`ablation_mask`).
    """
    if not names:
        return policy
    mask, values = ablation_mask(env_id, config, names)

    def ablated(obs: np.ndarray) -> np.ndarray:
        # A copy: the environment's own observation array must not change.
        return policy(np.where(mask, values, np.asarray(obs, dtype=np.float32)))

    return ablated


def ablation_env_kwargs(env_id: str, env_kwargs: dict[str, Any] | None, names: Sequence[str],
                        scope: str = "sensor") -> dict[str, Any]:
    """``env_kwargs`` for an ablation of the observation blocks ``names`` of ``env_id``.

    Scope ``"sensor"`` adds the options that switch off the sensors behind the blocks
    (:attr:`fourws.envs.task.ObsBlock.sensor_off`; for ``track_error`` of CropRowNav the
    cameras see nothing, so they re-anchor nothing either); ``"input"`` leaves the
    environment as it is, so only the policy's input is blinded (:func:`ablate_policy`).

    Raises:
        ValueError: ``scope`` is not one of :data:`ABLATE_SCOPES`, or a name is not an
            observation block of ``env_id``.
    """
    check_choice("ablate scope", scope, ABLATE_SCOPES)
    kwargs = dict(env_kwargs or {})
    if not names:
        return kwargs
    spec = get_spec(env_id)
    config = spec.make_config(**kwargs)
    ablation_mask(env_id, config, names)
    if scope == "sensor":
        for block in spec.obs_blocks(config):
            if block.name in names:
                kwargs.update(block.sensor_off)
    return kwargs


def make_policy(spec: Any, config: Any = None, *, trusted: bool = False,
                env_id: str = "fourws/CropRowNav-v0", seed: int = 0) -> tuple[Policy, Callable[[], None]]:
    """A batched policy ``obs (N, D) -> actions (N, 1)`` and its per-episode reset.

    ``spec``: ``"default"`` (the shipped policy), a shipped name, a run directory, a
    ``model.zip``, an exported ``.onnx``, ``"pd"``, ``"heuristic"`` or ``"random"``: see
    :func:`fourws.rl.policies.make_policy`, which this is. Model archives are loaded
    without unpickling unless ``trusted``. ``seed`` seeds the ``"random"`` baseline.

    Raises:
        FileNotFoundError: no model or exported policy at ``spec``.
        ValueError: the file is not a readable model or export, or needs unpickling
            (:class:`fourws.sim.validation.UntrustedFileError`) and ``trusted`` is False.
        ImportError: the extra a model needs (``rl`` for torch models, onnxruntime for
            ``.onnx``) is missing (:class:`fourws.sim.validation.MissingExtraError`).
    """
    return policies.make_policy(spec, config, trusted=trusted, env_id=env_id, seed=seed)


@dataclass
class EvalResult:
    """Per-episode metrics and the summary of an evaluation."""

    episodes: list[dict[str, Any]]
    summary: dict[str, float] = field(default_factory=dict)
    paths: list[np.ndarray] = field(default_factory=list, repr=False)
    fields: list[Any] = field(default_factory=list, repr=False)
    starts: list[np.ndarray] = field(default_factory=list, repr=False)
    goals: list[np.ndarray] = field(default_factory=list, repr=False)
    damaged: list[np.ndarray] = field(default_factory=list, repr=False)

    def to_json(self, path: str | Path) -> None:
        """Write the summary and the episodes as JSON (atomically)."""
        atomic_write_text(path, json.dumps({"summary": self.summary, "episodes": self.episodes}, indent=2))

    def to_csv(self, path: str | Path) -> None:
        """Write one CSV row per episode (atomically)."""
        keys = list(self.episodes[0]) if self.episodes else ["episode"]
        with atomic_path(path) as tmp, open(tmp, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=keys)
            w.writeheader()
            w.writerows(self.episodes)

    def to_summary_json(self, path: str | Path, **metadata: Any) -> dict[str, Any]:
        """Write the headline numbers and ``metadata`` (env, policy, camera, seed, ablate,
        layout, ...) as ``summary.json`` (atomically); returns what was written.

        The numbers are :func:`headline`'s: ``episodes``; ``success_rate`` and
        ``safe_success_rate`` as fractions in [0, 1] (safe: the goal reached without
        damaging a plant) with their 95 % Wilson score intervals ``success_rate_ci95``
        and ``safe_success_rate_ci95`` ([low, high]); ``mean_plants_damaged`` (over all
        episodes); ``mean_distance_m``, ``mean_manhattan_m`` (metres) and ``mean_time_s``
        (seconds) as in the paper, means **over the successful episodes only**. A number
        the environment's episodes do not provide (no plants damaged, no Manhattan
        distance) or that is undefined (a mean over no successful episode) is null.
        """
        record = {**headline(self.episodes, self.summary), **metadata}
        atomic_write_text(path, json.dumps(record, indent=2, allow_nan=False) + "\n")
        return record


def _finite(value: Any) -> float | None:
    """``value`` as a float, None for missing or NaN (JSON has no NaN)."""
    if value is None:
        return None
    value = float(value)
    return value if math.isfinite(value) else None


def headline(episodes: list[dict[str, Any]], summary: dict[str, Any] | None = None) -> dict[str, Any]:
    """The headline numbers of an evaluation, for any environment (see :meth:`EvalResult.to_summary_json`).

    Taken from the environment's ``summary`` where it has them, else computed from the
    per-episode metrics ``episodes``: safe success is ``success`` with ``plants_damaged``
    0 (None if the episodes have no ``plants_damaged``); distance (``distance_travelled``,
    else ``path_length``, m), Manhattan distance (m) and time (s) are means over the
    successful episodes (None without a success or without the metric).
    """
    summary = summary or {}
    n = len(episodes)
    ok = [e for e in episodes if e["success"]]

    def has(key: str) -> bool:
        return bool(episodes) and all(key in e for e in episodes)

    def mean_ok(*keys: str) -> float | None:
        key = next((k for k in keys if has(k)), None)
        return float(np.mean([e[key] for e in ok])) if key is not None and ok else None

    safe = summary.get("safe_successes")
    if safe is None and has("plants_damaged"):
        safe = sum(1 for e in ok if e["plants_damaged"] == 0)
    out: dict[str, Any] = {
        "episodes": n,
        "successes": len(ok),
        "success_rate": len(ok) / n if n else None,
        "success_rate_ci95": list(wilson_interval(len(ok), n)) if n else None,
        "safe_successes": None if safe is None else int(safe),
        "safe_success_rate": safe / n if safe is not None and n else None,
        "safe_success_rate_ci95": list(wilson_interval(int(safe), n)) if safe is not None and n else None,
        "mean_plants_damaged": _finite(summary.get("mean_plants_damaged", float(np.mean(
            [e["plants_damaged"] for e in episodes])) if has("plants_damaged") else None)),
        "mean_distance_m": _finite(summary.get("mean_distance_travelled", mean_ok("distance_travelled", "path_length"))),
        "mean_manhattan_m": _finite(summary.get("mean_manhattan_distance", mean_ok("manhattan_distance"))),
        "mean_time_s": _finite(summary.get("mean_time", mean_ok("time"))),
        "mean_track_error_px": _finite(summary.get("mean_track_error", float(np.mean(
            [e["mean_track_error"] for e in episodes])) if has("mean_track_error") else None)),
    }
    return out


def format_table(summary: dict[str, float], title: str = "Results") -> str:
    """The summary as the paper's results table (plain text); other environments' summaries as key/value rows."""
    if not {"episodes", "successes", "mean_distance_travelled"} <= set(summary):
        items = [(k, f"{v:.4g}" if isinstance(v, float) else str(v)) for k, v in summary.items()]
        n = summary.get("episodes", summary.get("iterations"))
        if isinstance(n, int) and n > 0 and isinstance(summary.get("success_rate"), (int, float)):
            low, high = wilson_interval(round(summary["success_rate"] * n), n)
            items.append(("success_rate_ci95", f"[{low:.4g}, {high:.4g}]"))
        width = max((len(a) for a, _ in items), default=0)
        return "\n".join([title, "-" * (width + 24)] + [f"{a.ljust(width)}  {b}" for a, b in items])
    n, k = summary["episodes"], summary["successes"]

    def rate(count: float) -> str:
        low, high = wilson_interval(count, n) if n else (math.nan, math.nan)  # type: ignore[arg-type]
        return f"{100 * count / n if n else math.nan:.2f} % ({count}/{n}), 95 % CI {100 * low:.1f}–{100 * high:.1f} %"

    rows = [("Success Percentage", rate(k))]
    if "safe_successes" in summary:
        rows.append(("Safe Success Percentage", rate(summary["safe_successes"])))
    rows += [
        ("Mean Distance Travelled", f"{summary['mean_distance_travelled']:.2f} m"),
        ("Mean Manhattan Distance", f"{summary['mean_manhattan_distance']:.2f} m"),
        ("Mean Time Taken", f"{summary['mean_time']:.1f} s"),
        ("Mean Plants Damaged", f"{summary['mean_plants_damaged']:.2f}"),
        ("Mean Track Error", f"{summary['mean_track_error']:.1f} px"),
    ]
    width = max(len(r[0]) for r in rows)
    body = [f"{a.ljust(width)}  {b}" for a, b in rows]
    return "\n".join([title, "-" * max(width + 24, *map(len, body))] + body)


def evaluate(
    policy: Policy,
    episodes: int = 420,
    seed: int = 10_000,
    env_id: str = "fourws/CropRowNav-v0",
    env_kwargs: dict[str, Any] | None = None,
    reset_policy: Callable[[], None] | None = None,
    batch: int = 16,
    keep_paths: int = 0,
    progress: Callable[[int], None] | None = None,
    ablate: Sequence[str] = (),
    ablate_scope: str = "sensor",
) -> EvalResult:
    """Run ``episodes`` episodes of ``policy``; episode i is seeded with ``seed + i``.

    The episodes run in groups of ``batch`` on the environment's native vector env
    (robot j of a group is episode ``start + j``), so the policy sees a batch of
    observations at a time; a group ends when all its episodes have ended.

    Args:
        policy: batched policy ``obs (N, D) -> actions (N, 1)``.
        episodes: number of episodes (the paper: 420).
        seed: seed of the first episode.
        env_id: a fourws environment id.
        env_kwargs: environment options.
        reset_policy: called when a new group of episodes starts (stateful controllers).
        batch: episodes run in lockstep.
        keep_paths: keep the robot paths of the first this many episodes.
        progress: called with the number of episodes finished so far after each group
            (a progress bar's update).
        ablate: names of observation blocks the policy sees replaced by their blind
            value (:func:`ablate_policy`); the recorded metrics are the real episode's.
        ablate_scope: ``"sensor"``: the sensors behind the ``ablate`` blocks are switched
            off in the environment too; ``"input"``: only the policy's input is blinded
            (:func:`ablation_env_kwargs`).

    Raises:
        ValueError: ``episodes`` or ``batch`` is not a positive int, ``env_id`` is not a
            fourws environment, ``env_kwargs`` are not its options, ``ablate`` names
            an unknown observation block, or ``ablate_scope`` is unknown.
    """
    _check_counts(episodes=episodes, batch=batch)
    check_int("seed", seed, low=0, high=2**32 - 1 - episodes)
    check_int("keep_paths", keep_paths, low=0)
    spec = get_spec(env_id)
    env_kwargs = dict(env_kwargs or {})
    if ablate:
        policy = ablate_policy(policy, env_id, spec.make_config(**env_kwargs), list(ablate))
    env_kwargs = ablation_env_kwargs(env_id, env_kwargs, list(ablate), ablate_scope)
    results: list[dict[str, Any] | None] = [None] * episodes
    kept: dict[str, list] = {"paths": [], "fields": [], "starts": [], "goals": [], "damaged": []}
    venv = None
    for start in range(0, episodes, batch):
        group = list(range(start, min(start + batch, episodes)))
        if venv is None or venv.num_envs != len(group):
            # Episodes end at different steps: with autoreset off, an ended robot simply
            # waits (its further steps are not recorded) until the whole group has ended.
            venv = spec.make_vector(len(group), autoreset_mode=AutoresetMode.DISABLED, **env_kwargs)
        obs, _ = venv.reset(seed=[seed + i for i in group])
        if reset_policy is not None:
            reset_policy()
        world = venv.world
        keep = [i < keep_paths for i in group]
        trails = [[world.pose[j, :2].copy()] if k else [] for j, k in enumerate(keep)]
        # An ended robot keeps being stepped until its group ends: what it damaged is
        # taken when its episode ends.
        damaged: list[np.ndarray | None] = [None] * len(group)
        running = np.ones(len(group), dtype=bool)
        while running.any():
            actions = np.asarray(policy(obs), dtype=np.float32).reshape(len(group), -1)
            obs, _, term, trunc, info = venv.step(actions)
            for j in np.flatnonzero(running):
                if keep[j]:
                    trails[j].append(world.pose[j, :2].copy())
                if term[j] or trunc[j]:
                    running[j] = False
                    if keep[j]:
                        damaged[j] = world.plant_xy[j, world.damaged[j]].copy()
                    results[group[j]] = {"episode": group[j], "seed": seed + group[j],
                                         **venv.task.episode_metrics(int(j))}
        for j in range(len(group)):  # type: ignore[assignment]
            if keep[j]:
                path = np.array(trails[j])
                kept["paths"].append(path)
                kept["fields"].append(world.fields[j])
                kept["starts"].append(path[0])
                kept["goals"].append(venv.task.goal[j].copy())
                kept["damaged"].append(damaged[j])
        if progress is not None:
            progress(group[-1] + 1)
    rows = [r for r in results if r is not None]
    return EvalResult(episodes=rows, summary=spec.summarise(rows), **kept)


def evaluate_parallel(
    spec: str | policies.PolicySource,
    episodes: int = 420,
    seed: int = 10_000,
    env_id: str = "fourws/CropRowNav-v0",
    env_kwargs: dict[str, Any] | None = None,
    workers: int = 2,
    batch: int = 16,
    keep_paths: int = 0,
    trusted: bool = False,
    ablate: Sequence[str] = (),
    ablate_scope: str = "sensor",
) -> EvalResult:
    """:func:`evaluate` with the episodes split over ``workers`` processes.

    Worker k runs a contiguous block of whole lockstep groups of ``batch`` episodes,
    still seeded ``seed + i``, with its own copy of the policy built from ``spec`` (as
    in :func:`make_policy`; a live policy object is not sent to other processes). Every
    group is evaluated exactly as in the serial run, so the result is bit for bit the
    serial one, except for the ``"random"`` baseline: worker k seeds its own random
    stream with its first episode's seed, so the result is reproducible for a fixed
    ``workers`` but not the serial one. ``ablate`` and ``ablate_scope`` as in :func:`evaluate`.
    Worth it where episodes are slow (``camera_mode="image"``): each
    worker pays a few seconds to start and load the policy, then runs single-threaded.
    Workers are spawned processes, so a script calling this needs the usual
    ``if __name__ == "__main__":`` guard.

    Raises:
        ValueError: ``episodes``, ``batch`` or ``workers`` is not a positive int,
            ``env_id`` is not a fourws environment, ``ablate`` names an unknown block, or
            ``ablate_scope`` is unknown.
    """
    _check_counts(episodes=episodes, batch=batch, workers=workers)
    check_int("seed", seed, low=0, high=2**32 - 1 - episodes)
    get_spec(env_id).make_config(**(env_kwargs or {}))  # bad options refused here, not in every worker
    ablate = list(ablate)
    ablation_env_kwargs(env_id, env_kwargs, ablate, ablate_scope)
    if not isinstance(spec, policies.PolicySource):
        spec = policies.resolve(spec, env_id)  # a missing or damaged file too
    # Blocks are made of whole lockstep groups: a torch policy's output can differ in the
    # last bits with the batch it is evaluated in, so every group must stay as it is serially.
    groups = math.ceil(episodes / batch)
    workers = min(workers, groups)
    bounds = [min(episodes, batch * round(k * groups / workers)) for k in range(workers + 1)]
    blocks = list(zip(bounds[:-1], bounds[1:]))
    # spawn, not fork: a forked child of a process that has run torch's thread pool can hang.
    with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) as pool:
        futures = [pool.submit(_evaluate_block, spec, a, b - a, seed, env_id, env_kwargs or {}, batch, keep_paths,
                               trusted, ablate, ablate_scope)
                   for a, b in blocks]
        parts = [f.result() for f in futures]
    merged = EvalResult(episodes=[row for part in parts for row in part.episodes])
    for name in ("paths", "fields", "starts", "goals", "damaged"):
        setattr(merged, name, [x for part in parts for x in getattr(part, name)])
    merged.summary = get_spec(env_id).summarise(merged.episodes)
    return merged


def _check_counts(**counts: int) -> None:
    for name, value in counts.items():
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ConfigError(f"{name} must be a positive int, got {value!r}")


def _evaluate_block(spec: Any, first: int, count: int, seed: int, env_id: str, env_kwargs: dict[str, Any],
                    batch: int, keep_paths: int, trusted: bool = False,
                    ablate: Sequence[str] = (), ablate_scope: str = "sensor") -> EvalResult:
    """Episodes ``first .. first + count - 1`` of an evaluation, numbered as in the whole run."""
    policy, reset = make_policy(spec, get_spec(env_id).make_config(**env_kwargs), trusted=trusted, env_id=env_id,
                                seed=seed + first)
    # One thread per worker: the workers already fill the cores, and OpenCV's and torch's
    # own thread pools only spin against each other on such small images and batches.
    cv2.setNumThreads(1)
    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(1)
    result = evaluate(policy, count, seed + first, env_id, env_kwargs, reset, batch, max(0, keep_paths - first),
                      ablate=ablate, ablate_scope=ablate_scope)
    for row in result.episodes:
        row["episode"] += first
    return result
