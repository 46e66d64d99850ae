"""One module per user action. Operators translate Blender data to arrays, call ``core`` and
write results back; no maths lives here.

Operators that need torch are registered only when it is importable; without it the add-on
still loads, its panels say what is missing and ``check_dependencies`` explains how to fix it.
"""

from __future__ import annotations

from ..core.dependencies import missing
from . import dependencies

CLASSES: tuple[type, ...] = (*dependencies.CLASSES,)

if not [m for m in missing() if m in ("torch", "scipy", "skimage", "roma")]:
    from . import body, fit_scan, motion, retarget, track

    CLASSES = (*CLASSES, *body.CLASSES, *fit_scan.CLASSES, *motion.CLASSES, *track.CLASSES, *retarget.CLASSES)
