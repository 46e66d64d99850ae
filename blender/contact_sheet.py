"""Contact sheets of a retarget, judged on the skin: a character's meshes as Blender's depsgraph deforms them
(the very triangles skin_check measures) at a few frames, from the side over the character's floor, one PNG
(core.plots.skin_sheet). The scene is left as it was (the current frame restored)."""

from __future__ import annotations

from pathlib import Path

import bpy
import numpy as np

from ..core.io.files import atomic_path
from ..core.plots import skin_sheet
from .skin_check import evaluated_world, skinned_meshes


def contact_sheet(arm: bpy.types.Object, frames: list[int], path: str | Path, floor_z: float | None = None,
                  title: str = "") -> Path:
    """``arm``'s skinned meshes at ``frames`` from the side over a floor at ``floor_z`` (world; default the lowest
    rest point), side by side in ``path`` (PNG)."""
    meshes = skinned_meshes(arm)
    if not meshes:
        raise ValueError(f"{arm.name} deforms no mesh: nothing to look at")
    scene = bpy.context.scene
    current = scene.frame_current
    panels = []
    try:
        for f in frames:
            scene.frame_set(f)
            depsgraph = bpy.context.evaluated_depsgraph_get()
            parts = [evaluated_world(o, depsgraph, triangles=True) for o in meshes]
            offsets = np.cumsum([0] + [len(v) for v, _ in parts[:-1]])
            panels.append((f"frame {f}", np.concatenate([v for v, _ in parts]),
                           np.concatenate([t + k for (_, t), k in zip(parts, offsets, strict=True)])))
    finally:
        scene.frame_set(current)
    if floor_z is None:
        floor_z = min(float(v[:, 2].min()) for _, v, _ in panels)
    path = Path(path)
    with atomic_path(path, keep_suffix=True) as out:
        skin_sheet(panels, float(floor_z), out, title=title)
    return path
