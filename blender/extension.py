"""The extension's identity in Blender: its package name, its preferences, its user folder for
Python packages, and the hook run when dependencies were installed. Reading these changes
nothing; the registration package (``latenthuman_addon``) installs the hook."""

from __future__ import annotations

from collections.abc import Callable

import bpy

#: the extension's package name ("bl_ext.<repo>.latenthuman" inside Blender)
ADDON_PACKAGE = __name__.rpartition(".blender")[0]


def get_preferences(context: bpy.types.Context | None = None):
    """The add-on preferences (checkpoint, threads, wheels folder), or None when not installed."""
    context = context or bpy.context
    addon = context.preferences.addons.get(ADDON_PACKAGE)
    return addon.preferences if addon else None


def user_folder(create: bool = False) -> str | None:
    """The extension's own ``site-packages`` folder, or None when not running as an extension (the
    package imported from a source tree)."""
    try:
        return bpy.utils.extension_path_user(ADDON_PACKAGE, path="site-packages", create=create)
    except ValueError:
        return None


#: called after "Install Dependencies" succeeded: () -> (tools enabled, packages still missing)
_on_installed: list[Callable[[], tuple[int, list[str]]]] = []


def set_installed_hook(hook: Callable[[], tuple[int, list[str]]] | None) -> None:
    _on_installed.clear()
    if hook is not None:
        _on_installed.append(hook)


def dependencies_installed() -> tuple[int, list[str]]:
    """Run the registration's hook (it makes the new packages importable and registers the tools
    that need them): (tools enabled, packages still missing)."""
    added, lacking = 0, []
    for hook in _on_installed:
        a, missing = hook()
        added += a
        lacking += missing
    return added, lacking
