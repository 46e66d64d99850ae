"""The model the add-on uses (loaded once per checkpoint path) and the CPU threads its work runs on."""

from __future__ import annotations

from ..core.dependencies import missing
from ..core.errors import MissingDependencyError

_cache: dict[str, object] = {}


def get_bundle(context=None):
    """The loaded :class:`~latenthuman.core.model.bundle.ModelBundle` for the preferences' checkpoint."""
    lacking = [m for m in missing() if m in ("torch", "skimage", "scipy", "roma")]
    if lacking:
        raise MissingDependencyError(f"missing Python packages: {', '.join(lacking)}; install them from "
                                     "Edit > Preferences > Add-ons > LatentHuman")
    from ..blender.extension import get_preferences

    prefs = get_preferences(context)
    path = (prefs.checkpoint_path if prefs else "") or ""
    if path not in _cache:
        from ..core.model.bundle import ModelBundle

        _cache.clear()
        _cache[path] = ModelBundle.load(path or None)
    return _cache[path]


def thread_request(context=None, ui: bool | None = None) -> tuple[int, int]:
    """(requested, reserve) for core.threads.running_on: the preferences' *CPU Threads* when set,
    else automatic, leaving one core to Blender itself in the UI (``ui``: not background mode)."""
    import bpy

    from ..blender.extension import get_preferences

    prefs = get_preferences(context)
    ui = (not bpy.app.background) if ui is None else ui
    return (prefs.cpu_threads if prefs else 0), (1 if ui else 0)


def checkpoint_file_id(bundle) -> str:
    """The loaded model's file identifier (core.io.codes.checkpoint_id), stored on the bodies made with it."""
    if "_file_id" not in bundle.__dict__:
        from ..core.io.codes import checkpoint_id
        from ..core.model.checkpoint import DEFAULT_CHECKPOINT

        bundle.__dict__["_file_id"] = checkpoint_id(bundle.path or DEFAULT_CHECKPOINT)
    return bundle.__dict__["_file_id"]


def run_work(work, progress, requested: int, reserve: int):
    """``work(progress)`` on the threads core.threads chooses (``requested`` > 0: exactly that many; ``reserve``
    cores left to Blender; both as :func:`thread_request` gives them), in whichever thread calls it: returns
    (result, Threads). The operators' workers, the demo and the Blender benchmark run their work through it."""
    from ..core.threads import running_on

    with running_on(requested, reserve) as th:
        return work(progress), th
