"""``fourws export``: a trained policy as ONNX for a robot (:func:`fourws.rl.export.export_policy`)."""

from __future__ import annotations

import argparse

from fourws.apps.commands.common import USER_ERRORS, add_trust_argument, error, parse_env_kwargs
from fourws.rl.constants import ALGOS, DEFAULT_OPSET, VECNORMALIZE_FILES

__all__ = ["add_arguments", "run"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``fourws export``."""
    parser.add_argument("policy", metavar="POLICY",
                        help="'default' (the shipped PPO of --env, else of CropRowNav-v0), a shipped policy name, a model.zip or a run directory")
    parser.add_argument("--onnx", required=True, metavar="OUT.onnx", help="ONNX file to write (OUT.json beside it)")
    parser.add_argument("--algo", choices=ALGOS, default=None, help="default: from run.json, else detected")
    parser.add_argument("--vecnormalize", default=None, metavar="PATH",
                        help=f"VecNormalize statistics to fold in (default: {' or '.join(VECNORMALIZE_FILES)} "
                             "beside the model, if present)")
    parser.add_argument("--env", default=None, help="environment id (default: from run.json)")
    parser.add_argument("--env-kwargs", default=None, help="environment options as JSON (default: from run.json)")
    parser.add_argument("--opset", type=int, default=DEFAULT_OPSET, help=f"ONNX opset (default {DEFAULT_OPSET})")
    add_trust_argument(parser)


def run(args: argparse.Namespace) -> int:
    """Export, verify against ``model.predict`` and print what was written."""
    try:
        env_kwargs = parse_env_kwargs(args.env_kwargs)
        from fourws.rl.export import export_policy

        result = export_policy(args.policy, args.onnx, algo=args.algo, vecnormalize=args.vecnormalize,
                               env_id=args.env, env_kwargs=env_kwargs, opset=args.opset, trusted=args.trust)
    except (*USER_ERRORS, RuntimeError) as exc:  # type: ignore[misc]  # RuntimeError: failed verification
        return error("export", exc)
    m = result.metadata
    print(f"wrote {result.onnx_path} and {result.json_path}: {m['algo'].upper()} on {m['env']['id']}, "
          f"obs ({m['observation']['dim']},) -> action ({m['action']['dim']},), opset {m['opset']}; "
          f"max |onnx - predict| = {result.max_abs_diff:.2g} on {m['verification']['observations']} observations")
    return 0
