"""What every LatentHuman operator shares: turning core errors into status-bar reports, and
leaving the scene unchanged when something fails half-way."""

from __future__ import annotations

import functools
import time

import bpy
from bpy.props import StringProperty

from ..core.errors import LatentHumanError


class NpzFileOperator:
    """Mixin of the operators that read or write a .npz file: the file browser in the UI, a
    ``filepath`` property when scripted (as Blender's importers and exporters)."""

    filepath: StringProperty(subtype="FILE_PATH")  # type: ignore[valid-type]
    filter_glob: StringProperty(default="*.npz", options={"HIDDEN"})  # type: ignore[valid-type]

    def invoke(self, context, event):
        context.window_manager.fileselect_add(self)
        return {"RUNNING_MODAL"}

    def output_path(self) -> str:
        """The absolute .npz path to write (an error when none was chosen)."""
        from ..core.errors import UserInputError

        if not self.filepath:
            raise UserInputError("choose a file to write")
        return bpy.path.ensure_ext(bpy.path.abspath(self.filepath), ".npz")


class Transaction:
    """Remembers the data-blocks an operator creates and removes them if it fails."""

    def __init__(self) -> None:
        self.objects: list[bpy.types.Object] = []
        self.blocks: list[tuple[object, object]] = []  # (collection of bpy.data, block)

    def track_new(self) -> None:
        self._before = {(c, b.name_full) for c in ("objects", "meshes", "armatures", "actions", "collections")
                        for b in getattr(bpy.data, c)}

    def rollback(self) -> None:
        for coll in ("objects", "meshes", "armatures", "actions", "collections"):
            data = getattr(bpy.data, coll)
            for block in list(data):
                if (coll, block.name_full) not in self._before:
                    data.remove(block)


def guarded(execute):
    """Wrap ``execute``: core errors -> ``self.report({'ERROR'}, ...)`` and CANCELLED, with every
    data-block created meanwhile removed; success reports the time taken."""

    @functools.wraps(execute)
    def wrapper(self, context):
        tx = Transaction()
        tx.track_new()
        t0 = time.perf_counter()
        try:
            result = execute(self, context)
        except (LatentHumanError, OSError, ValueError) as exc:
            tx.rollback()
            self.report({"ERROR"}, str(exc).splitlines()[0] if str(exc) else type(exc).__name__)
            return {"CANCELLED"}
        except Exception:
            tx.rollback()
            raise
        finally:
            wm = context.window_manager
            if wm is not None:
                wm.progress_end()
        self._seconds = time.perf_counter() - t0
        return result

    return wrapper


def progress(context, fraction: float) -> None:
    wm = context.window_manager
    if wm is not None:
        wm.progress_update(int(1000 * min(max(fraction, 0.0), 1.0)))


def begin_progress(context) -> None:
    wm = context.window_manager
    if wm is not None:
        wm.progress_begin(0, 1000)
