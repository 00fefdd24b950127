"""``fourws eval``: evaluate a policy with the paper's protocol (:mod:`fourws.rl.evaluation`)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from fourws.apps.commands.common import USER_ERRORS, add_quiet_argument, add_trust_argument, error, parse_env_kwargs, progress_bar
from fourws.envs.config import CAMERA_MODES
from fourws.envs.task import ABLATE_SCOPES

__all__ = ["ENV_ID", "add_arguments", "pick_env", "run"]

ENV_ID = "fourws/CropRowNav-v0"
"""The environment ``fourws eval`` evaluates on without ``--env``, unless the policy's run.json names another."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``fourws eval``."""
    from fourws.envs.spec import SPECS  # cheap: the task modules are imported only when a spec is used

    parser.add_argument("--env", default=None, metavar="ENV",
                        help=f"environment to evaluate on: {', '.join(SPECS)} (default: the one the policy was "
                             f"trained on, its run.json; else {ENV_ID}; for a baseline, the first whose "
                             "baselines include it)")
    parser.add_argument("--policy", default="default",
                        help="'default' (the environment's shipped policy), a shipped policy name, a run directory, "
                             "a model.zip, an exported .onnx, or a baseline: 'pd', 'heuristic', 'random' "
                             "(CropRowNav), 'p' (RowTracking)")
    parser.add_argument("--episodes", type=int, default=420, help="episodes (the paper evaluates 420)")
    parser.add_argument("--seed", type=int, default=10_000, help="seed of the first episode (training uses < 10000)")
    parser.add_argument("--layout", default=None,
                        help="field layout (default: the run's, else the environment's default)")
    parser.add_argument("--camera", choices=CAMERA_MODES, default=None,
                        help="cameras: exact geometry, or rendered images and the detector "
                             "(default: the run's, else geometric)")
    parser.add_argument("--env-kwargs", default=None,
                        help="environment options as JSON, over those the run was trained with (its run.json)")
    parser.add_argument("--out", default="out/eval",
                        help="directory for results.json, episodes.csv and summary.json")
    parser.add_argument("--ablate", default=None, metavar="NAME[,NAME...]",
                        help="observation blocks replaced by their uninformative value, and the sensors behind "
                             "them switched off (e.g. track_error: the cameras see nothing, so they neither reach "
                             "the policy nor re-anchor the odometry)")
    parser.add_argument("--ablate-scope", choices=ABLATE_SCOPES, default="sensor",
                        help="what --ablate blinds: the sensor, wherever the environment uses it (default), or "
                             "only the policy's input")
    parser.add_argument("--workers", type=int, default=1,
                        help="processes to split the episodes over (worth it with --camera image)")
    parser.add_argument("--video", default=None, metavar="DIR",
                        help="also write the first --video-episodes episodes as videos into DIR (episode-N.mp4 or .gif)")
    parser.add_argument("--video-episodes", type=int, default=1, metavar="K",
                        help="how many episodes --video records (default: 1)")
    parser.add_argument("--video-format", choices=("mp4", "gif"), default="mp4", help="format of --video (default: mp4)")
    add_trust_argument(parser)
    add_quiet_argument(parser)


def pick_env(env: str | None, source: Any = None) -> str:
    """The environment ``fourws eval`` evaluates ``source`` (a :class:`fourws.rl.policies.PolicySource`) on.

    ``env`` (``--env``) if given; else for a baseline :data:`ENV_ID` if it is one of its
    baselines, otherwise the first environment whose spec lists it; else the
    environment of the policy's run.json, and :data:`ENV_ID` without one.

    Raises:
        ValueError: ``env`` is not a fourws environment.
    """
    from fourws.envs.spec import SPECS, get_spec
    from fourws.rl.policies import BASELINE_NAMES
    from fourws.sim.validation import ConfigError

    if env is not None:
        try:
            return get_spec(env).id
        except ValueError:
            raise ConfigError(f"--env {env!r} is not a fourws environment; one of {', '.join(SPECS)}") from None
    if source.kind in BASELINE_NAMES:
        fits = [e for e, s in SPECS.items() if source.kind in s.baselines]
        return ENV_ID if ENV_ID in fits or not fits else fits[0]
    return source.env_id if source.env_id in SPECS else ENV_ID


def _obs_size(env_id: str, config: Any) -> int:
    """Entries of ``env_id``'s observation vector for ``config``."""
    from fourws.envs.spec import get_spec

    return sum(b.size for b in get_spec(env_id).obs_blocks(config))


def run(args: argparse.Namespace) -> int:
    """Evaluate, print the results table and write ``results.json``, ``episodes.csv`` and ``summary.json``."""
    try:
        from fourws.envs.spec import SPECS, get_spec
        from fourws.rl.evaluation import ablation_env_kwargs, evaluate, evaluate_parallel, format_table, make_policy
        from fourws.rl.policies import resolve
        from fourws.rl.runs import check_writable_dir
        from fourws.sim.validation import ConfigError, check_int

        check_int("--seed", args.seed, low=0, high=2**32 - 1 - max(args.episodes, 0))
        check_int("--episodes", args.episodes, low=1)
        check_int("--workers", args.workers, low=1)
        out = check_writable_dir(args.out, "--out")  # before the evaluation, not after it
        video = None
        if args.video is not None:
            check_int("--video-episodes", args.video_episodes, low=1)
            video = check_writable_dir(args.video, "--video")
        # --env first: it picks what "default" names.
        env_id = pick_env(args.env) if args.env is not None else None
        source = resolve(args.policy, env_id or ENV_ID)
        env_id = env_id or pick_env(None, source)
        trained_on = source.env_id if source.env_id in SPECS else None
        # The run's own options, then --env-kwargs, then the explicit flags; a run's options
        # are for its own environment's config, so they are not carried over to another one.
        own = source.env_kwargs if trained_on in (None, env_id) else {}
        env_kwargs: dict[str, Any] = {"camera_mode": "geometric", **own, **(parse_env_kwargs(args.env_kwargs) or {})}
        if args.camera is not None:
            env_kwargs["camera_mode"] = args.camera
        if args.layout:
            env_kwargs["layout"] = args.layout
        config = get_spec(env_id).make_config(**env_kwargs)  # a bad layout or option fails here, before any work
        if trained_on not in (None, env_id):
            trained = _obs_size(trained_on, get_spec(trained_on).make_config(**source.env_kwargs))
            size = _obs_size(env_id, config)
            if trained != size:
                raise ConfigError(f"--env {env_id}: the policy was trained on {trained_on}, whose observations have "
                                  f"{trained} entries, not the {size} of {env_id}")
        ablate = [n.strip() for n in args.ablate.split(",")] if args.ablate is not None else []
        if any(not n for n in ablate):
            raise ConfigError(f"--ablate {args.ablate!r}: give observation block names separated by commas")
        if args.ablate_scope != "sensor" and not ablate:
            raise ConfigError(f"--ablate-scope {args.ablate_scope} needs --ablate NAME: it says what to blind of them")
        try:
            ablation_env_kwargs(env_id, env_kwargs, ablate, args.ablate_scope)
        except ValueError as exc:
            raise ConfigError(f"--ablate: {exc}") from None
        if args.workers == 1:
            policy, reset = make_policy(source, config, trusted=args.trust, env_id=env_id, seed=args.seed)
            with progress_bar(args.episodes, "eval", quiet=args.quiet) as progress:
                result = evaluate(policy, args.episodes, args.seed, env_id, env_kwargs, reset_policy=reset,
                                  progress=progress, ablate=ablate, ablate_scope=args.ablate_scope)
        else:
            result = evaluate_parallel(source, args.episodes, args.seed, env_id, env_kwargs, workers=args.workers,
                                       trusted=args.trust, ablate=ablate, ablate_scope=args.ablate_scope)
        if video is not None:
            written = _write_videos(args, source, config, env_id, env_kwargs, video, ablate)
    except USER_ERRORS as exc:  # LayoutError and ConfigError are ValueErrors, FileNotFoundError an OSError
        return error("eval", exc)
    layout, camera = str(config.layout), config.camera_mode
    title = f"Results: policy={args.policy} env={env_id} layout={layout} camera={camera} seed={args.seed}"
    scope = args.ablate_scope if ablate else None
    if ablate:
        title += f" ablate={','.join(ablate)} ({scope})"
    print(format_table(result.summary, title))
    metadata: dict[str, Any] = dict(env=env_id, policy=args.policy, camera=camera, seed=args.seed,
                                    ablate=ablate, ablate_scope=scope, layout=layout)
    result.summary.update(policy=args.policy, env=env_id, env_kwargs={k: str(v) if isinstance(v, Path) else v  # type: ignore[call-overload]
                                                                      for k, v in env_kwargs.items()},
                          layout=layout, camera=camera, seed=args.seed, ablate=ablate, ablate_scope=scope)
    try:
        result.to_json(out / "results.json")
        result.to_csv(out / "episodes.csv")
        result.to_summary_json(out / "summary.json", **metadata)
    except OSError as exc:
        return error("eval", exc)
    print(f"\nwrote {out / 'results.json'}, {out / 'episodes.csv'} and {out / 'summary.json'}")
    if video is not None:
        print(f"wrote {len(written)} video(s) to {video}")
    return 0


def _write_videos(args: argparse.Namespace, source: Any, config: Any, env_id: str, env_kwargs: dict[str, Any],
                  video: Path, ablate: list[str]) -> list[Path]:
    """Replay the first ``--video-episodes`` episodes of the evaluation (ablated as it was) as videos in ``video``."""
    from fourws.apps.demo import real_time_fps, record_episodes
    from fourws.rl.evaluation import ablate_policy, ablation_env_kwargs, make_policy
    from fourws.viz.video import write_video

    policy, reset = make_policy(source, config, trusted=args.trust, env_id=env_id, seed=args.seed)
    policy = ablate_policy(policy, env_id, config, ablate)
    env_kwargs = ablation_env_kwargs(env_id, env_kwargs, ablate, args.ablate_scope)
    fps = real_time_fps(env_id, env_kwargs)
    return [write_video(frames, video / f"episode-{episode:04d}.{args.video_format}", fps=fps)
            for episode, frames in record_episodes(policy, args.video_episodes, args.seed, env_id, env_kwargs,
                                                   reset_policy=reset, episodes=args.episodes)]
