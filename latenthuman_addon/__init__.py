"""The Blender shell of LatentHuman, registration only: properties, preferences, panels,
handlers, the ``blender -c latenthuman`` command and the late registration of the model
operators. Registration is symmetric: everything registered here is unregistered in reverse
order, so disabling the extension leaves nothing behind. Importing this package changes
nothing; ``sys.path`` gains the extension's package folder in :func:`register` only.
"""

from __future__ import annotations

import bpy

from ..blender import extension, schema
from . import cli_command, handlers, late, panels, preferences, site_packages

#: the classes registered by register(), in order (unregistered in reverse)
_registered: list[type] = []


def register() -> None:
    site_packages.activate()  # packages installed from the preferences, before the operators look for them
    from .. import operators

    schema.register()  # blender/'s data schema first: the operators and panels read it
    classes = (*preferences.CLASSES, *operators.classes(), *panels.CLASSES)
    for cls in classes:
        bpy.utils.register_class(cls)
        _registered.append(cls)
    handlers.register()
    cli_command.register()
    extension.set_installed_hook(late.installed_hook(tuple(_registered)))


def unregister() -> None:
    extension.set_installed_hook(None)
    late.unregister()
    cli_command.unregister()
    handlers.unregister()
    for cls in reversed(_registered):
        bpy.utils.unregister_class(cls)
    _registered.clear()
    schema.unregister()
    site_packages.deactivate()
