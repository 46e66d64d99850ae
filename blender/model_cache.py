"""The model the add-on uses: loaded once per checkpoint path and thread setting."""

from __future__ import annotations

from ..core.dependencies import missing
from ..core.errors import MissingDependencyError

_cache: dict[tuple[str, int], object] = {}


def get_bundle(context=None):
    """The loaded :class:`~latenthuman.core.model.bundle.ModelBundle` for the preferences' checkpoint."""
    lacking = [m for m in missing() if m in ("torch", "skimage", "scipy", "roma")]
    if lacking:
        raise MissingDependencyError(f"missing Python packages: {', '.join(lacking)}; install them from "
                                     "Edit > Preferences > Add-ons > LatentHuman")
    from ..blender.extension import get_preferences

    prefs = get_preferences(context)
    path = (prefs.checkpoint_path if prefs else "") or ""
    threads = prefs.cpu_threads if prefs else 0
    key = (path, threads)
    if key not in _cache:
        import torch

        from ..core.model.bundle import ModelBundle

        if threads:
            torch.set_num_threads(threads)
        _cache.clear()
        _cache[key] = ModelBundle.load(path or None)
    return _cache[key]


def checkpoint_file_id(bundle) -> str:
    """The loaded model's file identifier (core.io.codes.checkpoint_id), stored on the bodies made with it."""
    if "_file_id" not in bundle.__dict__:
        from ..core.io.codes import checkpoint_id
        from ..core.model.checkpoint import DEFAULT_CHECKPOINT

        bundle.__dict__["_file_id"] = checkpoint_id(bundle.path or DEFAULT_CHECKPOINT)
    return bundle.__dict__["_file_id"]
