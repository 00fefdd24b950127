"""The ``fourws`` command line: the top-level parser and the table of subcommands.

Each subcommand is a module of :mod:`fourws.apps.commands` with ``add_arguments(parser)``
and ``run(args) -> int``. Only the module of the subcommand being run is imported, and
its arguments are added only then: ``fourws --help`` imports no command module at all,
and ``fourws eval --help`` only :mod:`fourws.apps.commands.eval` and the core modules it
imports. The heavy libraries (torch, stable-baselines3, Ray, onnx) are imported inside ``run``.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

import fourws

__all__ = ["COMMANDS", "build_parser", "command_of", "main"]

COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("fourws.apps.commands.demo", "run the shipped policy on the default field, print results, save a figure"),
    "eval": ("fourws.apps.commands.eval", "evaluate a policy with the paper's protocol (420 random episodes)"),
    "train": ("fourws.apps.commands.train", "train a policy with stable-baselines3 (needs the rl extra)"),
    "ship": ("fourws.apps.commands.ship", "copy a trained run into the package as a shipped policy"),
    "curves": ("fourws.apps.commands.curves", "plot learning curves of training runs"),
    "track-row": ("fourws.apps.commands.track_row", "the paper's single curved row experiment"),
    "compare-skid": ("fourws.apps.commands.compare_skid", "C path: 4WIS4WID against a PD skid-steer robot"),
    "bench": ("fourws.apps.commands.bench", "run the performance benchmarks and print a table"),
    "sweep": ("fourws.apps.commands.sweep",
              "train every (algorithm, seed) as a Ray Tune trial (needs the distributed extra)"),
    "export": ("fourws.apps.commands.export", "export a trained policy to ONNX for deployment (needs the export extra)"),
    "detect": ("fourws.apps.commands.detect",
               "run a crop-row detector on a folder of photographs (e.g. CRBD), write JSON, score against ground truth"),
    "teleop": ("fourws.apps.commands.teleop",
               "drive the robot from the keyboard in a window, or replay keys headless (--keys)"),
}
"""Subcommand name -> (its module under :mod:`fourws.apps.commands`, its one-line help)."""


def command_of(argv: Sequence[str]) -> str | None:
    """The subcommand named by ``argv`` (its first word that is not an option), or None.

    The top-level parser has only flags (``-h``, ``--version``), so the first word that
    does not start with ``-`` is the subcommand.
    """
    for arg in argv:
        if not arg.startswith("-"):
            return arg if arg in COMMANDS else None
    return None


class _DefaultsShown(argparse.HelpFormatter):
    """Shows every option's default, unless its help already says it or there is none to show."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if (not action.option_strings or action.default in (None, False, argparse.SUPPRESS)
                or "(default" in text):
            return text
        return f"{text} (default: %(default)s)".strip()


def _show_defaults(parser: argparse.ArgumentParser) -> None:
    # argparse formats no help line at all for an option without help text: such an
    # option gets one that shows its default.
    for action in parser._actions:
        if action.help is None and action.option_strings and action.default not in (None, False, argparse.SUPPRESS):
            action.help = "(default: %(default)s)"


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The argument parser: every subcommand with its help line, and the arguments of ``command``.

    Only ``command``'s module is imported (none for ``None``); the other subcommands'
    parsers stay empty, which is all ``fourws --help`` needs to list them.
    """
    parser = argparse.ArgumentParser(
        prog="fourws",
        description="Crop-row navigation for four-wheel-independent-steering robots.",
    )
    parser.add_argument("--version", action="version", version=f"fourws {fourws.__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module_name, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text, formatter_class=_DefaultsShown)
        if name == command:
            module = importlib.import_module(module_name)
            module.add_arguments(p)
            _show_defaults(p)
            p.set_defaults(_run=module.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``fourws`` console script; returns the exit status."""
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(command_of(argv))
    args = parser.parse_args(argv)
    run = getattr(args, "_run", None)
    if run is None:
        parser.print_help()
        return 0
    # Every command turns the errors it expects into one line itself; this is the net
    # for a library error none of them anticipated, and for Ctrl-C outside training.
    from fourws.sim.validation import FourwsError

    try:
        return int(run(args) or 0)
    except FourwsError as exc:
        print(f"fourws {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"fourws {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
