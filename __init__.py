"""LatentHuman for Blender.

Inside Blender this folder loads as the extension ``bl_ext.<repo>.latenthuman``; outside it is
the Python package ``latenthuman`` (``from latenthuman.core import ...``). This file only
registers and unregisters: bpy is imported lazily so that ``import latenthuman.core`` works on
a machine without Blender.
"""

__version__ = "0.1.0"


def register() -> None:
    from .latenthuman_addon import register as _register

    _register()


def unregister() -> None:
    from .latenthuman_addon import unregister as _unregister

    _unregister()
