"""The extension's own folder for Python packages installed from the preferences (Blender's
Python has no torch, scikit-image or trimesh): ``bpy.utils.extension_path_user(...)/site-packages``,
put on ``sys.path`` when the extension registers and taken off when it unregisters."""

from __future__ import annotations

import sys

from ..blender.extension import user_folder


def activate() -> None:
    path = user_folder()
    if path and path not in sys.path:
        sys.path.append(path)  # after Blender's own packages: never shadow its numpy


def deactivate() -> None:
    path = user_folder()
    if path in sys.path:
        sys.path.remove(path)
