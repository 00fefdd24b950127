"""``fourws train``: train a policy with stable-baselines3 (:func:`fourws.rl.training.train`)."""

from __future__ import annotations

import argparse
import sys

from fourws.apps.commands.common import EXIT_INTERRUPTED, USER_ERRORS, add_trust_argument, error, parse_env_kwargs
from fourws.rl.constants import ALGOS

__all__ = ["add_arguments", "run"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``fourws train``."""
    parser.add_argument("--algo", choices=ALGOS, default="ppo", help="algorithm (default ppo)")
    parser.add_argument("--env", default="fourws/CropRowNav-v0", help="environment id (default fourws/CropRowNav-v0)")
    parser.add_argument("--timesteps", type=int, default=None,
                        help="environment steps in total (default: n_timesteps of the hyperparameter file, "
                             "printed with the time it should take; with --resume: the run's own target)")
    parser.add_argument("--hyperparams", default=None, metavar="FILE.yml",
                        help="hyperparameter file in rl-baselines3-zoo's format (default: the shipped "
                             "fourws/rl/hyperparams/ALGO.yml, the paper's)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="overrides",
                        help="override one hyperparameter, the value read as YAML (repeatable), e.g. "
                             "--set learning_rate=lin_3e-4 --set normalize=true")
    parser.add_argument("--seed", type=int, default=0, help="seed of the robots and of torch (default 0)")
    parser.add_argument("--out", default=None, help="run directory (default runs/ALGO-seedS); an existing run "
                                                   "there is refused unless --overwrite")
    parser.add_argument("--overwrite", action="store_true", help="replace the run already in --out")
    parser.add_argument("--resume", action="store_true",
                        help="continue the run in --out up to --timesteps in total, from its newest model or "
                             "checkpoint (algorithm, env, options, seed, hyperparameters and --n-envs come from "
                             "its run.json)")
    parser.add_argument("--init", default=None, metavar="POLICY",
                        help="fine-tune: start from the weights (and observation normalisation) of a trained policy "
                             "of the same algorithm and spaces (a shipped name, a run directory or a model.zip), "
                             "e.g. on image cameras or another layout (default: random weights)")
    add_trust_argument(parser)
    parser.add_argument("--checkpoint-every", type=int, default=100_000, metavar="STEPS",
                        help="save checkpoints/model_STEPS.zip every STEPS timesteps (default 100000; 0: never)")
    parser.add_argument("--eval-every", type=int, default=0, metavar="STEPS",
                        help="evaluate the policy every STEPS timesteps on the same held-out episodes, logged to "
                             "TensorBoard (eval/) and evaluations.csv (default 0: never)")
    parser.add_argument("--eval-episodes", type=int, default=20, help="episodes of each evaluation (default 20)")
    parser.add_argument("--eval-seed", type=int, default=50_000,
                        help="seed of the first evaluation episode (default 50000)")
    parser.add_argument("--n-envs", type=int, default=None,
                        help="robots stepped together (default: the file's n_envs; PPO keeps its steps per update)")
    parser.add_argument("--env-kwargs", default="{}", help='environment options as JSON, e.g. \'{"layout": "maize"}\'')
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def _announce(info: dict) -> None:
    """Say how long a run whose length was not given will take."""
    if not info["timesteps_from_file"]:
        return
    minutes = info["expected_s"] / 60
    took = f"about {minutes:.0f} min" if minutes >= 1 else "under a minute"
    print(f"fourws train: no --timesteps: training {info['timesteps']} timesteps (n_timesteps of "
          f"{info['hyperparams_file']}), {took} on 2 CPU cores; pass --timesteps to choose", file=sys.stderr)


def run(args: argparse.Namespace) -> int:
    """Train, save the run directory and print where the model is; Ctrl-C saves the run so far (exit 130)."""
    out = args.out or f"runs/{args.algo}-seed{args.seed}"
    try:
        env_kwargs = parse_env_kwargs(args.env_kwargs)
        from fourws.rl.hyperparams import parse_overrides
        from fourws.rl.training import train

        overrides = parse_overrides(args.overrides)
        path = train(args.algo, args.env, args.timesteps, args.seed, out, args.n_envs, env_kwargs,
                     progress_bar=not args.no_progress, overwrite=args.overwrite, resume=args.resume,
                     checkpoint_every=args.checkpoint_every or None, hyperparams=args.hyperparams,
                     overrides=overrides or None, eval_every=args.eval_every or None,
                     eval_episodes=args.eval_episodes, eval_seed=args.eval_seed, on_start=_announce,
                     init=args.init, trusted=args.trust)
    except USER_ERRORS as exc:
        return error("train", exc)
    except KeyboardInterrupt as exc:
        if getattr(exc, "model_path", None) is not None:  # fourws.rl.training.TrainingInterrupted
            print(f"fourws train: interrupted after {exc.timesteps} timesteps; saved {exc.model_path}, run.json "  # type: ignore[attr-defined]
                  "and monitor.csv beside it", file=sys.stderr)
        else:  # before training started: nothing to save
            print("fourws train: interrupted before training started; nothing written", file=sys.stderr)
        return EXIT_INTERRUPTED
    print(f"saved {path}")
    return 0
