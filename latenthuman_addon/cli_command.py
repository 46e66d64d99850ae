"""``blender -c latenthuman ...``: the same command line as ``python -m latenthuman``."""

from __future__ import annotations

import bpy

_handle = None


def execute(argv: list[str]) -> int:
    from ..cli import main

    try:
        return main(argv)
    except SystemExit as exc:  # argparse exits on --help and bad arguments
        return int(exc.code or 0)


def register() -> None:
    global _handle
    _handle = bpy.utils.register_cli_command("latenthuman", execute)


def unregister() -> None:
    global _handle
    if _handle is not None:
        bpy.utils.unregister_cli_command(_handle)
        _handle = None
