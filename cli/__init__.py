"""The ``latenthuman`` command line (also ``python -m latenthuman``).

Exit codes: 0 success, 1 a user error (one line on stderr saying what to do), 2 bad
arguments (argparse), 3 an unexpected failure (one line on stderr naming it and the log
file that holds its traceback; ``LATENTHUMAN_DEBUG=1`` prints the traceback instead).
Commands write their outputs last and atomically, so a failure leaves the files as they
were. Each subcommand lives in its own module of this package and exposes
``add_parser(subparsers)``; heavy imports happen inside the command, so ``--help`` is instant.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
import tempfile
import time
import traceback
from collections.abc import Sequence
from pathlib import Path

from ..core.errors import LatentHumanError
from ..core.version import __version__

#: subcommand modules, in the order ``--help`` lists them
COMMAND_MODULES: tuple[str, ...] = ("info", "data", "train", "finetune", "priors", "phenotypes", "evaluate", "fit", "codes",
                                     "render",
                                     "retarget",
                                     "bench", "demo")


class CommandError(LatentHumanError):
    """Raised by a command for a user error; becomes exit code 1."""


def add_threads_option(p: argparse.ArgumentParser) -> None:
    """``--threads N|auto`` on a command that runs the body model (core.threads: auto leaves to other
    work the cores it keeps busy)."""
    from ..core.threads import parse_threads

    def threads(value: str) -> int:
        try:
            return parse_threads(value)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None

    p.add_argument("--threads", type=threads, default=0, metavar="N|auto",
                   help="CPU threads (default auto: the free cores, measured when the command starts "
                        "and again during long work)")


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
        result = _run(args)
    except (LatentHumanError, FileNotFoundError, PermissionError, IsADirectoryError) as exc:
        message = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        print(f"latenthuman {args.command}: error: {message}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"latenthuman {args.command}: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # a bug or an environment problem: one line here, the traceback in a log
        if os.environ.get("LATENTHUMAN_DEBUG"):
            raise
        log = _write_traceback(args.command, exc)
        detail = str(exc).splitlines()[0][:200] if str(exc) else ""
        print(f"latenthuman {args.command}: unexpected error ({type(exc).__name__}{': ' + detail if detail else ''}); "
              f"nothing was written. Try other options (--units, --up, a lower resolution) or report it with the "
              f"traceback in {log}", file=sys.stderr)
        return 3
    return int(result or 0)


def _run(args: argparse.Namespace):
    """The command, inside one core.threads block for commands that run the body model (they take
    ``--threads``), so that every core function they call runs on the count chosen here (and
    re-chosen by long work as the load changes)."""
    if not hasattr(args, "threads"):
        return args.func(args)
    from contextlib import nullcontext

    from ..core.threads import running_on

    setup = getattr(args, "setup", None)  # e.g. a benchmark's other load, before the count is chosen
    with setup(args) if setup else nullcontext(), running_on(args.threads) as th:
        if getattr(args, "print_threads", False):
            print(f"threads: {th.choice.describe()}", flush=True)
        return args.func(args)


def _write_traceback(command: str, exc: BaseException) -> Path:
    folder = Path(tempfile.gettempdir()) / "latenthuman-logs"
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{command}-{time.strftime('%Y%m%d-%H%M%S')}-{os.getpid()}.log"
    path.write_text("".join(traceback.format_exception(type(exc), exc, exc.__traceback__)))
    return path
