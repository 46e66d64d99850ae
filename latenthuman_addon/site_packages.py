"""The extension's own folder for Python packages installed from the preferences (Blender's
Python has no torch, scikit-image or trimesh): ``bpy.utils.extension_path_user(...)/site-packages``,
put on ``sys.path`` when the extension registers and taken off when it unregisters."""

from __future__ import annotations

import sys

import bpy

from .preferences import ADDON_PACKAGE


def folder(create: bool = False) -> str | None:
    try:
        return bpy.utils.extension_path_user(ADDON_PACKAGE, path="site-packages", create=create)
    except ValueError:  # not running as an extension (the package imported from a source tree)
        return None


def activate() -> None:
    path = folder()
    if path and path not in sys.path:
        sys.path.append(path)  # after Blender's own packages: never shadow its numpy


def deactivate() -> None:
    path = folder()
    if path in sys.path:
        sys.path.remove(path)
