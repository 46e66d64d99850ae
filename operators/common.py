"""What every LatentHuman operator shares: turning core errors into status-bar reports, and
leaving the scene unchanged when something fails half-way."""

from __future__ import annotations

import functools
import sys
import time
import traceback

import bpy
from bpy.props import StringProperty

from ..blender.model_cache import run_work, thread_request
from ..core.errors import LatentHumanError
from ..core.progress import Cancelled


class _FileOperator:
    """Mixin of the operators that read or write a file: the file browser in the UI, a
    ``filepath`` property when scripted (as Blender's importers and exporters)."""

    extension = ""
    filepath: StringProperty(subtype="FILE_PATH")  # type: ignore[valid-type]

    def invoke(self, context, event):
        context.window_manager.fileselect_add(self)
        return {"RUNNING_MODAL"}

    def output_path(self) -> str:
        """The absolute path to write, with the extension (an error when none was chosen)."""
        from ..core.errors import UserInputError

        if not self.filepath:
            raise UserInputError("choose a file to write")
        return bpy.path.ensure_ext(bpy.path.abspath(self.filepath), self.extension)


class NpzFileOperator(_FileOperator):
    extension = ".npz"
    filter_glob: StringProperty(default="*.npz", options={"HIDDEN"})  # type: ignore[valid-type]


class JsonFileOperator(_FileOperator):
    extension = ".json"
    filter_glob: StringProperty(default="*.json", options={"HIDDEN"})  # type: ignore[valid-type]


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


def unexpected_error_message(label: str, exc: BaseException) -> str:
    """One line for the status bar about a failure nobody planned for; the traceback goes to the
    system console (stderr) only (Window > Toggle System Console on Windows)."""
    traceback.print_exception(type(exc), exc, exc.__traceback__, file=sys.stderr)
    detail = str(exc).splitlines()[0][:160] if str(exc) else ""
    return (f"{label} failed unexpectedly ({type(exc).__name__}{': ' + detail if detail else ''}); nothing was "
            "changed. Try other settings (units, up axis, a lower resolution); the details are in the system console")


def user_error_message(exc: BaseException) -> str:
    return str(exc).splitlines()[0] if str(exc) else type(exc).__name__


def guarded(execute):
    """Wrap ``execute``: core errors -> ``self.report({'ERROR'}, ...)`` and CANCELLED, with every
    data-block created meanwhile removed; any other exception the same, as one line naming it
    (its traceback on the console, never in front of the user); success reports the time taken."""

    @functools.wraps(execute)
    def wrapper(self, context):
        tx = Transaction()
        tx.track_new()
        t0 = time.perf_counter()
        try:
            result = execute(self, context)
        except (LatentHumanError, OSError, ValueError) as exc:
            tx.rollback()
            self.report({"ERROR"}, user_error_message(exc))
            return {"CANCELLED"}
        except Exception as exc:
            tx.rollback()
            self.report({"ERROR"}, unexpected_error_message(self.bl_label, exc))
            return {"CANCELLED"}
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


class WorkerOperator:
    """Long operators: in the UI the pure-core work runs in a worker thread while a modal
    handler shows progress in the status bar and Esc cancels; the scene is touched only on the
    main thread once the work is done (``finish``), inside a rollback transaction. In background
    mode ``execute`` runs the same work synchronously.

    Subclasses implement ``prepare(context) -> work`` (reads Blender data, returns a callable
    ``work(progress) -> result`` where ``progress(done, total, stage) -> bool`` says "cancel": the
    core's :data:`~latenthuman.core.progress.Progress`), ``finish(context, result) -> set``; ``work``
    (the core code it calls) raises :class:`~latenthuman.core.progress.Cancelled` when told to stop.
    """

    busy_label = "working"
    threads = None  #: the core.threads.Threads the last work ran on

    def invoke(self, context, event):
        if bpy.app.background:
            return self.execute(context)
        import threading

        try:
            work = self.prepare(context)
        except (LatentHumanError, OSError, ValueError) as exc:
            self.report({"ERROR"}, user_error_message(exc))
            return {"CANCELLED"}
        except Exception as exc:
            self.report({"ERROR"}, unexpected_error_message(self.bl_label, exc))
            return {"CANCELLED"}
        self._state = state = {"fraction": 0.0, "stage": "starting", "cancel": False, "result": None, "error": None}
        requested, reserve = thread_request(context)

        def run() -> None:
            try:
                state["result"], self.threads = run_work(work, lambda done, total, stage="": state.update(
                    fraction=done / max(total, 1), stage=stage) or state["cancel"], requested, reserve)
            except BaseException as exc:  # reported by the modal handler in the main thread
                state["error"] = exc

        self._thread = threading.Thread(target=run, daemon=True)
        self._thread.start()
        wm = context.window_manager
        self._timer = wm.event_timer_add(0.2, window=context.window)
        wm.progress_begin(0, 1000)
        wm.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        wm = context.window_manager
        state = self._state
        if event.type == "ESC":
            state["cancel"] = True
        if event.type != "TIMER":
            return {"RUNNING_MODAL"}
        wm.progress_update(int(1000 * state["fraction"]))
        context.workspace.status_text_set(f"LatentHuman: {self.busy_label} ({state['stage']}, "
                                          f"{100 * state['fraction']:.0f} %) - Esc to cancel")
        if self._thread.is_alive():
            return {"RUNNING_MODAL"}
        wm.event_timer_remove(self._timer)
        wm.progress_end()
        context.workspace.status_text_set(None)
        if isinstance(state["error"], Cancelled):
            self.report({"WARNING"}, "Cancelled; nothing was changed")
            return {"CANCELLED"}
        err = state["error"]
        if err is not None:
            expected = isinstance(err, (LatentHumanError, OSError, ValueError))
            self.report({"ERROR"}, user_error_message(err) if expected else unexpected_error_message(self.bl_label, err))
            return {"CANCELLED"}
        tx = Transaction()
        tx.track_new()
        try:
            return self.finish(context, state["result"])
        except (LatentHumanError, OSError, ValueError) as exc:  # leave nothing half-made behind
            tx.rollback()
            self.report({"ERROR"}, user_error_message(exc))
            return {"CANCELLED"}
        except Exception as exc:
            tx.rollback()
            self.report({"ERROR"}, unexpected_error_message(self.bl_label, exc))
            return {"CANCELLED"}

    @guarded
    def execute(self, context):
        work = self.prepare(context)
        begin_progress(context)

        def report_progress(done: int, total: int, stage: str = "") -> bool:
            progress(context, 0.9 * done / max(total, 1))
            return False

        result, self.threads = run_work(work, report_progress, *thread_request(context))
        return self.finish(context, result)
