"""The ``latenthuman`` command line (also ``python -m latenthuman``).

Exit codes: 0 success, 1 a user error (one line on stderr saying what to do), 2 bad arguments
(argparse). Each subcommand lives in its own module of this package and exposes
``add_parser(subparsers)``; heavy imports happen inside the command, so ``--help`` is instant.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from .. import __version__
from ..core.errors import LatentHumanError

#: subcommand modules, in the order ``--help`` lists them
COMMAND_MODULES: tuple[str, ...] = ("info", "data", "train", "priors", "evaluate", "fit", "codes", "render", "bench", "demo")


class CommandError(LatentHumanError):
    """Raised by a command for a user error; becomes exit code 1."""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="latenthuman",
        description="LatentHuman: a neural body model for Blender (fit, swap, pose, track, render).",
    )
    parser.add_argument("--version", action="version", version=f"latenthuman {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in COMMAND_MODULES:
        importlib.import_module(f"{__name__}.{name}").add_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        result = args.func(args)
    except (LatentHumanError, FileNotFoundError, PermissionError, IsADirectoryError) as exc:
        message = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        print(f"latenthuman {args.command}: error: {message}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"latenthuman {args.command}: interrupted", file=sys.stderr)
        return 130
    return int(result or 0)
