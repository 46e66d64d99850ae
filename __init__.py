"""LatentHuman for Blender.

Inside Blender this folder loads as the extension ``bl_ext.<repo>.latenthuman``; outside it is
the Python package ``latenthuman`` (``from latenthuman.core import ...``). This file only
registers and unregisters: bpy is imported lazily so that ``import latenthuman.core`` works on
a machine without Blender.
"""

from .core.version import __version__  # noqa: F401 (the manifest's, for `latenthuman.__version__`)


def register() -> None:
    from .latenthuman_addon import register as _register

    _register()


def unregister() -> None:
    from .latenthuman_addon import unregister as _unregister

    _unregister()


def register_for_script() -> None:
    """Register the add-on in a script or CLI command (bpy as a Python module) and unregister it
    when the interpreter exits: Blender 4.2's bpy module crashes at exit (a segfault after the
    script's last line) when classes registered from Python are still registered."""
    import atexit

    register()

    def _leave() -> None:
        try:
            unregister()
        except Exception:  # already unregistered, or Blender tearing down first
            pass

    atexit.register(_leave)
