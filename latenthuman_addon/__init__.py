"""The Blender shell of LatentHuman: properties, preferences, panels, handlers and the
``blender -c latenthuman`` command. Registration is symmetric: everything registered here is
unregistered in reverse order, so disabling the extension leaves nothing behind.
"""

from __future__ import annotations

import bpy

from . import site_packages

site_packages.activate()  # packages installed from the preferences, before the operators look for them

from .. import operators  # noqa: E402
from . import cli_command, handlers, panels, preferences, properties  # noqa: E402

#: every bpy class of the extension, in registration order
CLASSES: tuple[type, ...] = (
    *properties.CLASSES,
    *preferences.CLASSES,
    *operators.CLASSES,
    *panels.CLASSES,
)


def register() -> None:
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    properties.register_pointers()
    handlers.register()
    cli_command.register()


#: classes registered after start-up (model operators once "Install Dependencies" succeeded)
_late: list[type] = []


def register_late(classes) -> list[type]:
    """Register the classes not registered yet (they are unregistered with the rest)."""
    added = []
    for cls in classes:
        if cls in CLASSES or cls in _late:
            continue
        bpy.utils.register_class(cls)
        _late.append(cls)
        added.append(cls)
    return added


def unregister() -> None:
    for cls in reversed(_late):
        bpy.utils.unregister_class(cls)
    _late.clear()
    cli_command.unregister()
    handlers.unregister()
    properties.unregister_pointers()
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
    site_packages.deactivate()
