"""Reading armature animation out of Blender into arrays (the bpy side of retargeting).

Blender data -> arrays only; the maths is in :mod:`latenthuman.core.retarget`. Also imports
BVH/FBX clips with Blender's bundled importers for the data pipeline's mocap corpus.
"""

from __future__ import annotations

from pathlib import Path

import bpy
import numpy as np

from ..core.errors import UserInputError
from ..core.retarget import SkeletonMotion

MOTION_SUFFIXES = (".bvh", ".fbx")


def read_armature_motion(obj: bpy.types.Object, frame_start: int, frame_end: int, step: int = 1) -> SkeletonMotion:
    """World rest and posed matrices of every bone of ``obj`` over a frame range."""
    if obj is None or obj.type != "ARMATURE":
        raise UserInputError("the source is not an armature")
    scene = bpy.context.scene
    bones = list(obj.data.bones)
    names = [b.name for b in bones]
    parents = [names.index(b.parent.name) if b.parent else -1 for b in bones]
    mw = np.array(obj.matrix_world)
    rest = np.stack([mw @ np.array(b.matrix_local) for b in bones])
    frames = list(range(frame_start, frame_end + 1, step))
    if not frames:
        raise UserInputError(f"empty frame range {frame_start}..{frame_end}")
    pose = np.empty((len(frames), len(bones), 4, 4))
    current = scene.frame_current
    try:
        for i, f in enumerate(frames):
            scene.frame_set(f)
            mw = np.array(obj.matrix_world)
            pose[i] = np.stack([mw @ np.array(pb.matrix) for pb in (obj.pose.bones[n] for n in names)])
    finally:
        scene.frame_set(current)
    fps = scene.render.fps / scene.render.fps_base / step
    return SkeletonMotion(names=names, parents=parents, rest=_rigid(rest), pose=_rigid(pose), fps=fps)


def _rigid(m: np.ndarray) -> np.ndarray:
    """Drop scale (armature objects and FBX bones are often scaled): orthonormal rotations."""
    out = m.copy()
    u, _, vt = np.linalg.svd(m[..., :3, :3])
    out[..., :3, :3] = u @ vt
    return out


def import_motion_file(path: str | Path) -> SkeletonMotion:
    """Import a BVH or FBX clip into an empty scene and read its armature's whole action."""
    path = Path(path)
    if path.suffix.lower() not in MOTION_SUFFIXES:
        raise UserInputError(f"{path.name}: not a BVH or FBX file")
    bpy.ops.wm.read_factory_settings(use_empty=True)
    if path.suffix.lower() == ".bvh":
        bpy.ops.import_anim.bvh(filepath=str(path), update_scene_fps=True, update_scene_duration=True)
    else:
        bpy.ops.import_scene.fbx(filepath=str(path))
    arms = [o for o in bpy.data.objects if o.type == "ARMATURE"]
    if not arms:
        raise UserInputError(f"{path.name} holds no armature")
    arm = max(arms, key=lambda o: len(o.data.bones))
    action = arm.animation_data.action if arm.animation_data else None
    if action is None:
        raise UserInputError(f"{path.name}: the armature has no animation")
    start, end = (int(round(v)) for v in action.frame_range)
    return read_armature_motion(arm, start, end)


def mocap_corpus(folder: str | Path, target_joints: np.ndarray, fps: float = 30.0,
                 max_error_deg: float = 5.0) -> tuple[np.ndarray, list[dict]]:
    """Every BVH/FBX clip in ``folder`` as SMPL-24 theta (P, 24, 3) resampled to ``fps``, with a
    per-clip report (frames, mapped bones, worst bone-direction error)."""
    from ..core.bone_mapping import auto_map, missing_joints
    from ..core.retarget import bone_direction_errors_deg, resample, to_smpl

    files = sorted(p for p in Path(folder).iterdir() if p.suffix.lower() in MOTION_SUFFIXES)
    if not files:
        raise UserInputError(f"no .bvh or .fbx clips in {folder}")
    poses, report = [], []
    for f in files:
        motion = import_motion_file(f)
        mapping = auto_map(motion.names, motion.parents)
        lacking = missing_joints(mapping)
        if lacking:
            raise UserInputError(f"{f.name}: no bones found for {lacking}; the rig does not look humanoid")
        theta, _ = to_smpl(motion, mapping, target_joints)
        err = bone_direction_errors_deg(motion, mapping, theta, target_joints)
        theta = resample(theta, motion.fps, fps)
        poses.append(theta)
        report.append({"file": f.name, "frames": len(theta), "source_fps": motion.fps, "mapped": len(mapping),
                       "max_direction_error_deg": max(err.values())})
        if max(err.values()) > max_error_deg:
            raise UserInputError(f"{f.name}: bone directions differ by {max(err.values()):.1f} degrees after transfer")
    return np.concatenate(poses).astype(np.float32), report
