"""One module per user action. Operators translate Blender data to arrays, call ``core`` and
write results back; no maths lives here."""

from __future__ import annotations

from . import dependencies

CLASSES: tuple[type, ...] = (*dependencies.CLASSES,)
