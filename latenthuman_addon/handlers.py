"""Application handlers. ``@persistent`` so they survive loading files and factory settings."""

from __future__ import annotations

import bpy
from bpy.app.handlers import persistent


@persistent
def on_load_post(_dummy) -> None:
    """After a .blend loads, mark bodies whose stored codes are incomplete so the UI can say so."""
    for obj in bpy.data.objects:
        if obj.type == "ARMATURE" and obj.latenthuman.is_body:
            obj["latenthuman_codes_ok"] = "latenthuman_shape_code" in obj


_HANDLERS = ((bpy.app.handlers.load_post, on_load_post),)


def register() -> None:
    for handler_list, fn in _HANDLERS:
        if fn not in handler_list:
            handler_list.append(fn)


def unregister() -> None:
    for handler_list, fn in _HANDLERS:
        while fn in handler_list:
            handler_list.remove(fn)
