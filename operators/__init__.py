"""One module per user action. Operators translate Blender data to arrays, call ``core`` and
write results back through the helpers of ``blender``; no maths lives here, and no operator
imports another operator or the registration package.

Operators that need torch are registered only when it is importable; without it the add-on
still loads, its panels say what is missing and ``check_dependencies`` explains how to fix it.
"""

from __future__ import annotations

from ..core.dependencies import missing
from . import dependencies

MODEL_NEEDS = ("torch", "scipy", "skimage", "roma", "safetensors", "trimesh")


def model_classes() -> tuple[type, ...]:
    """The operators that need the model's packages (importing them imports those packages)."""
    from . import body, fit_scan, motion, retarget, track

    return (*body.CLASSES, *fit_scan.CLASSES, *motion.CLASSES, *track.CLASSES, *retarget.CLASSES)


def lacking() -> list[str]:
    """The model's packages that are not importable now."""
    return [m for m in missing() if m in MODEL_NEEDS]


def classes() -> tuple[type, ...]:
    """Every operator that can be registered now: the model's only when its packages import."""
    return (*dependencies.CLASSES, *(() if lacking() else model_classes()))
