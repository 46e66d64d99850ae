"""The Blender shell of LatentHuman: properties, preferences, panels, handlers and the
``blender -c latenthuman`` command. Registration is symmetric: everything registered here is
unregistered in reverse order, so disabling the extension leaves nothing behind.
"""

from __future__ import annotations

import bpy

from .. import operators
from . import cli_command, handlers, panels, preferences, properties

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


def unregister() -> None:
    cli_command.unregister()
    handlers.unregister()
    properties.unregister_pointers()
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
