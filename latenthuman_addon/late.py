"""Late registration: the model operators, once "Install Dependencies" made their packages
importable (installed as the hook of :mod:`..blender.extension`). They are unregistered with the
rest of the extension."""

from __future__ import annotations

import importlib

import bpy

from . import site_packages

_late: list[type] = []


def register_late(classes, registered: tuple[type, ...] = ()) -> list[type]:
    """Register the classes not registered yet."""
    added = []
    for cls in classes:
        if cls in registered or cls in _late:
            continue
        bpy.utils.register_class(cls)
        _late.append(cls)
        added.append(cls)
    return added


def installed_hook(registered: tuple[type, ...]):
    def hook() -> tuple[int, list[str]]:
        from .. import operators

        site_packages.activate()
        importlib.invalidate_caches()
        lacking = operators.lacking()
        return (0 if lacking else len(register_late(operators.model_classes(), registered))), lacking

    return hook


def unregister() -> None:
    for cls in reversed(_late):
        bpy.utils.unregister_class(cls)
    _late.clear()
