"""A procedural walk with planted feet, and the mocap skeletons it is written as (CMU BVH).

Retargeting is judged by where the feet are, so the test and benchmark sources need clips whose
feet really touch the floor and do not slide - and whose files look like the mocap people
download. :func:`walk` makes such a clip on the SMPL-24 skeleton: leg, arm and pelvis angles
from a gait cycle, the root moved each frame so that the stance foot's lowest point stays where
it is (no sliding by construction) and the lowest foot is on the floor z = 0.
:func:`cmu_skeleton` and :func:`write_bvh` give it the skeleton of the CMU Graphics Lab BVH files
(``Hips OFFSET 0 0 0`` with absolute root positions, so the rest pose has its feet far *below*
the origin; zero-length ``LHipJoint``; an extra ``Neck1``; Y-up; about 25 units per body), the
case that made retargeted characters float.

Axes: the project frame (X = the body's left, Y = backward, Z = up; docs/design.md "Conventions").
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from ..model.kinematics import forward_kinematics
from ..model.poses import casual_apose
from ..model.skeleton import JOINT_INDEX, JOINT_NAMES, NUM_JOINTS
from .skeletons import SkeletonMotion

#: a typical adult T-pose (metres, project frame; soles at z = 0, about 1.75 m tall)
TYPICAL_T_POSE: dict[str, tuple[float, float, float]] = {
    "pelvis": (0, 0, 1.0), "left_hip": (0.09, 0, 0.92), "right_hip": (-0.09, 0, 0.92),
    "spine1": (0, 0, 1.1), "left_knee": (0.1, 0, 0.5), "right_knee": (-0.1, 0, 0.5),
    "spine2": (0, 0, 1.23), "left_ankle": (0.1, 0, 0.08), "right_ankle": (-0.1, 0, 0.08),
    "spine3": (0, 0, 1.29), "left_foot": (0.11, -0.12, 0.02), "right_foot": (-0.11, -0.12, 0.02),
    "neck": (0, 0, 1.5), "left_collar": (0.07, 0, 1.42), "right_collar": (-0.07, 0, 1.42),
    "head": (0, -0.02, 1.58), "left_shoulder": (0.18, 0, 1.42), "right_shoulder": (-0.18, 0, 1.42),
    "left_elbow": (0.44, 0, 1.42), "right_elbow": (-0.44, 0, 1.42), "left_wrist": (0.69, 0, 1.42),
    "right_wrist": (-0.69, 0, 1.42), "left_hand": (0.77, 0, 1.42), "right_hand": (-0.77, 0, 1.42),
}

FOOT_POINTS = {"left": ("left_ankle", "left_foot"), "right": ("right_ankle", "right_foot")}


def typical_joints() -> np.ndarray:
    return np.array([TYPICAL_T_POSE[n] for n in JOINT_NAMES], dtype=np.float64)


def walk(frames: int, fps: float = 30.0, cadence_hz: float = 0.9, stride_deg: float = 20.0,
         joints: np.ndarray | None = None, turn_deg: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A walk toward -Y: (theta (T, 24, 3), root (T, 3), canonical joints (24, 3)).

    ``cadence_hz`` gait cycles (two steps) per second; ``stride_deg`` the hip swing amplitude;
    ``turn_deg`` a constant heading change over the clip. Each frame the root is placed so that
    the stance foot's lowest point (ankle or ball, relative to its rest height) has not moved since
    the previous frame and the lowest foot stands on z = 0."""
    joints = typical_joints() if joints is None else np.asarray(joints, dtype=np.float64)
    t = np.arange(frames) / fps
    phase = 2 * np.pi * cadence_hz * t
    base = casual_apose().numpy()
    theta = np.tile(base, (frames, 1, 1))
    amp = np.radians(stride_deg)
    for side, off, s in (("left", 0.0, 1.0), ("right", np.pi, -1.0)):
        ph = phase + off
        swing = np.clip(np.cos(ph + 0.3), 0, None)  # swing: the hip moving forward
        hip = np.stack([-amp * np.sin(ph), np.zeros(frames), np.zeros(frames)], 1)
        knee = np.stack([0.08 + 1.0 * swing ** 1.5, np.zeros(frames), np.zeros(frames)], 1)
        ankle = np.stack([-0.25 * swing + 0.1 * np.clip(-np.cos(ph), 0, None), np.zeros(frames), np.zeros(frames)], 1)
        theta[:, JOINT_INDEX[f"{side}_hip"]] = hip
        theta[:, JOINT_INDEX[f"{side}_knee"]] = knee
        theta[:, JOINT_INDEX[f"{side}_ankle"]] = ankle
        arm = Rotation.from_rotvec(np.stack([0.8 * amp * np.sin(ph), np.zeros(frames), np.zeros(frames)], 1))
        rest_arm = Rotation.from_rotvec(np.tile(base[JOINT_INDEX[f"{side}_shoulder"]], (frames, 1)))
        theta[:, JOINT_INDEX[f"{side}_shoulder"]] = (arm * rest_arm).as_rotvec()
        theta[:, JOINT_INDEX[f"{side}_elbow"]] = np.array([0.0, 0.0, -0.35 * s])
    heading = np.radians(turn_deg) * t / max(t[-1], 1e-9) if frames > 1 else np.zeros(frames)
    # the pelvis turns the swinging leg's hip forward (about -Z for the left leg), the chest against it
    pelvis = Rotation.from_rotvec(np.stack([np.zeros(frames), np.zeros(frames), heading - 0.08 * np.sin(phase)], 1))
    theta[:, 0] = pelvis.as_rotvec()
    theta[:, JOINT_INDEX["spine3"]] = np.stack([np.zeros(frames), np.zeros(frames), 0.1 * np.sin(phase)], 1)
    fk = forward_kinematics(torch.from_numpy(theta), torch.from_numpy(np.broadcast_to(joints, (frames, NUM_JOINTS, 3)).copy()))
    rel = fk.joints.numpy()  # joint positions with the pelvis at its rest position
    points = [JOINT_INDEX[n] for side in ("left", "right") for n in FOOT_POINTS[side]]
    clearance = rel[:, points, 2] - joints[points, 2][None]  # height above each point's standing height
    root = np.zeros((frames, 3))
    root[:, 2] = -clearance.min(1)
    for f in range(1, frames):
        pivot = points[int(np.argmin(clearance[f]))]  # the stance foot's lowest point stays put
        root[f, :2] = root[f - 1, :2] - (rel[f, pivot, :2] - rel[f - 1, pivot, :2])
    return theta, root + joints[0], joints


# the CMU Graphics Lab skeleton: (bone, parent, SMPL joint it carries or None, head position)
_CMU = (("Hips", None, "pelvis"), ("LHipJoint", "Hips", None), ("LeftUpLeg", "LHipJoint", "left_hip"),
        ("LeftLeg", "LeftUpLeg", "left_knee"), ("LeftFoot", "LeftLeg", "left_ankle"),
        ("LeftToeBase", "LeftFoot", "left_foot"), ("RHipJoint", "Hips", None), ("RightUpLeg", "RHipJoint", "right_hip"),
        ("RightLeg", "RightUpLeg", "right_knee"), ("RightFoot", "RightLeg", "right_ankle"),
        ("RightToeBase", "RightFoot", "right_foot"), ("LowerBack", "Hips", "spine1"), ("Spine", "LowerBack", "spine2"),
        ("Spine1", "Spine", "spine3"), ("Neck", "Spine1", "neck"), ("Neck1", "Neck", None), ("Head", "Neck1", "head"),
        ("LeftShoulder", "Spine1", "left_collar"), ("LeftArm", "LeftShoulder", "left_shoulder"),
        ("LeftForeArm", "LeftArm", "left_elbow"), ("LeftHand", "LeftForeArm", "left_wrist"),
        ("LeftFingerBase", "LeftHand", "left_hand"), ("RightShoulder", "Spine1", "right_collar"),
        ("RightArm", "RightShoulder", "right_shoulder"), ("RightForeArm", "RightArm", "right_elbow"),
        ("RightHand", "RightForeArm", "right_wrist"), ("RightFingerBase", "RightHand", "right_hand"))
#: metres -> CMU BVH units (a 1.75 m body is about 25 units tall)
CMU_UNITS_PER_M = 14.3


def _cmu_heads(joints: np.ndarray) -> list[np.ndarray]:
    heads = []
    for name, _, joint in _CMU:
        if joint is not None:
            heads.append(joints[JOINT_INDEX[joint]])
        elif name == "Neck1":
            heads.append(0.5 * (joints[JOINT_INDEX["neck"]] + joints[JOINT_INDEX["head"]]))
        else:  # LHipJoint / RHipJoint: zero length, at the hips
            heads.append(joints[0])
    return heads


def _local_rotations(theta: np.ndarray) -> np.ndarray:
    """(T, 24, 3) SMPL -> (T, B, 3, 3) local rotations of the CMU bones (identity for the extra ones)."""
    mats = Rotation.from_rotvec(theta.reshape(-1, 3)).as_matrix().reshape(*theta.shape[:2], 3, 3)
    out = np.tile(np.eye(3), (len(theta), len(_CMU), 1, 1))
    for b, (_, _, joint) in enumerate(_CMU):
        if joint is not None:
            out[:, b] = mats[:, JOINT_INDEX[joint]]
    return out


def cmu_skeleton(theta: np.ndarray, root: np.ndarray, joints: np.ndarray, fps: float = 30.0,
                 units: float = CMU_UNITS_PER_M) -> SkeletonMotion:
    """The clip as Blender shows an imported CMU BVH: bones in CMU units, the rest pose with the
    hips at the origin (so its feet are below it), the animation with absolute root positions."""
    heads = np.stack(_cmu_heads(joints)) - joints[0]
    names = [n for n, _, _ in _CMU]
    parents = [names.index(p) if p else -1 for _, p, _ in _CMU]
    local = _local_rotations(theta)
    T, B = len(theta), len(_CMU)
    rest = np.tile(np.eye(4), (B, 1, 1))
    rest[:, :3, 3] = heads * units
    pose = np.tile(np.eye(4), (T, B, 1, 1))
    for b, p in enumerate(parents):
        if p < 0:
            pose[:, b, :3, :3] = local[:, b]
            pose[:, b, :3, 3] = root * units
        else:
            pose[:, b, :3, :3] = pose[:, p, :3, :3] @ local[:, b]
            pose[:, b, :3, 3] = pose[:, p, :3, 3] + pose[:, p, :3, :3] @ ((heads[b] - heads[p]) * units)
    return SkeletonMotion(names=names, parents=parents, rest=rest, pose=pose, fps=fps)


# project frame (Z up, facing -Y) -> BVH (Y up; Blender's importer maps BVH (x, y, z) to (x, -z, y))
_TO_BVH = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])


def write_bvh(path: str | Path, theta: np.ndarray, root: np.ndarray, joints: np.ndarray, fps: float = 30.0,
              units: float = CMU_UNITS_PER_M) -> Path:
    """Write the clip as a CMU-style BVH file (Hips OFFSET 0 0 0, absolute root positions, ZYX
    Euler channels, Y up), readable by Blender's ``import_anim.bvh`` and any mocap tool."""
    path = Path(path)
    heads = [_TO_BVH @ (h - joints[0]) * units for h in _cmu_heads(joints)]
    names = [n for n, _, _ in _CMU]
    parents = [names.index(p) if p else -1 for _, p, _ in _CMU]
    kids = {b: [c for c, p in enumerate(parents) if p == b] for b in range(len(names))}
    lines = ["HIERARCHY"]

    def emit(b: int, depth: int) -> None:
        pad = "  " * depth
        p = parents[b]
        off = heads[b] - (heads[p] if p >= 0 else heads[b])
        lines.append(f"{pad}{'ROOT' if p < 0 else 'JOINT'} {names[b]}")
        lines.append(pad + "{")
        lines.append(f"{pad}  OFFSET {off[0]:.6f} {off[1]:.6f} {off[2]:.6f}")
        chans = "6 Xposition Yposition Zposition Zrotation Yrotation Xrotation" if p < 0 else "3 Zrotation Yrotation Xrotation"
        lines.append(f"{pad}  CHANNELS {chans}")
        for c in kids[b]:
            emit(c, depth + 1)
        if not kids[b]:
            tip = heads[b] - heads[p] if p >= 0 else np.array([0, 1.0, 0])
            tip = tip / max(np.linalg.norm(tip), 1e-9) * 0.3 * units * 0.1
            lines.extend([f"{pad}  End Site", pad + "  {", f"{pad}    OFFSET {tip[0]:.6f} {tip[1]:.6f} {tip[2]:.6f}",
                          pad + "  }"])
        lines.append(pad + "}")

    emit(0, 0)
    local = _TO_BVH[None, None] @ _local_rotations(theta) @ _TO_BVH.T[None, None]
    euler = Rotation.from_matrix(local.reshape(-1, 3, 3)).as_euler("ZYX", degrees=True).reshape(len(theta), len(names), 3)
    pos = (root @ _TO_BVH.T) * units
    lines += ["MOTION", f"Frames: {len(theta)}", f"Frame Time: {1.0 / fps:.6f}"]
    for t in range(len(theta)):
        vals = [*pos[t], *euler[t].reshape(-1)]
        lines.append(" ".join(f"{v:.5f}" for v in vals))
    path.write_text("\n".join(lines) + "\n")
    return path


__all__ = ["TYPICAL_T_POSE", "FOOT_POINTS", "typical_joints", "walk", "cmu_skeleton", "write_bvh", "CMU_UNITS_PER_M"]
