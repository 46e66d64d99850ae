"""World-space rotation transfer with rest-pose compensation between humanoid skeletons.

One module serves the mocap -> SMPL-24 conversion of the data pipeline and the retargeting
operators. Inputs are plain arrays, read from Blender (or any source) beforehand:

* a source skeleton: bone names, parents, rest-pose *world* matrices (J, 4, 4) and per-frame
  posed world matrices (T, J, 4, 4) (Blender: ``obj.matrix_world @ bone.matrix_local`` and
  ``obj.matrix_world @ pose_bone.matrix``);
* a mapping target joint -> source bone.

For a mapped bone the source's world delta D = R_pose R_rest^-1 is what the motion does to it.
The target bone's rest direction (joint -> mapped child) generally differs (T- vs A-pose,
other proportions), so a constant compensation C aligns it to the source's rest direction first
(the smallest rotation for limbs; a two-vector frame - up the spine and across the hips - for
the pelvis). The target's posed world rotation is then D C R_target_rest: every mapped bone
points where the source bone points, and twist relative to the rest pose is carried by D, so
bone rolls do not matter. Unmapped target joints keep their rest pose relative to their parent.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from .errors import UserInputError
from .skeleton import BONE_TAIL_CHILD, JOINT_INDEX, JOINT_NAMES, NUM_JOINTS, PARENTS


@dataclass
class SkeletonMotion:
    names: list[str]
    parents: list[int]
    rest: np.ndarray  #: (J, 4, 4) world rest matrices
    pose: np.ndarray  #: (T, J, 4, 4) world posed matrices
    fps: float

    def index(self, name: str) -> int:
        return self.names.index(name)


def _smallest_rotation(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    a = a / np.linalg.norm(a)
    b = b / np.linalg.norm(b)
    axis = np.cross(a, b)
    s, c = np.linalg.norm(axis), float(np.dot(a, b))
    if s < 1e-9:
        if c > 0:
            return np.eye(3)
        perp = np.cross(a, [1.0, 0, 0]) if abs(a[0]) < 0.9 else np.cross(a, [0, 1.0, 0])
        return Rotation.from_rotvec(perp / np.linalg.norm(perp) * np.pi).as_matrix()
    return Rotation.from_rotvec(axis / s * np.arctan2(s, c)).as_matrix()


def _frame(primary: np.ndarray, secondary: np.ndarray) -> np.ndarray:
    """Orthonormal basis (columns) with x = secondary made orthogonal, z = primary."""
    z = primary / np.linalg.norm(primary)
    x = secondary - np.dot(secondary, z) * z
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z], axis=1)


def _smallest_rotations(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(T, 3), (T, 3) -> (T, 3, 3) smallest rotations taking a to b (identity where degenerate)."""
    a = a / np.linalg.norm(a, axis=1, keepdims=True).clip(1e-12)
    b = b / np.linalg.norm(b, axis=1, keepdims=True).clip(1e-12)
    axis = np.cross(a, b)
    s = np.linalg.norm(axis, axis=1, keepdims=True)
    ang = np.arctan2(s[:, 0], (a * b).sum(1))
    rv = np.where(s > 1e-12, axis / s.clip(1e-12) * ang[:, None], 0.0)
    return Rotation.from_rotvec(rv).as_matrix()


def _direction_child(j: int, mapping: dict[str, str], heads: np.ndarray, src: dict[str, int], eps: float) -> int | None:
    """The first mapped SMPL descendant of joint j along its bone whose source head is not at
    joint j's own head (zero-length source bones point nowhere)."""
    if JOINT_NAMES[j] not in mapping:
        return None
    c = BONE_TAIL_CHILD[j]
    while c >= 0:
        name = JOINT_NAMES[c]
        if name in mapping and np.linalg.norm(heads[src[name]] - heads[src[JOINT_NAMES[j]]]) > eps:
            return c
        c = BONE_TAIL_CHILD[c]
    return None


def to_smpl(
    motion: SkeletonMotion, mapping: dict[str, str], target_joints: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Source motion -> SMPL-24 (theta (T, 24, 3), root (T, 3)) for a T-pose skeleton with
    canonical joints ``target_joints`` (24, 3) (project frame; rest frames = identity).

    The root translation follows the source pelvis, scaled by the ratio of leg lengths.
    """
    for needed in ("pelvis", "left_hip", "right_hip"):
        if needed not in mapping:
            raise UserInputError(f"the rig has no bone for '{needed}'; it does not look humanoid")
    heads_rest = motion.rest[:, :3, 3]
    src = {j: motion.index(b) for j, b in mapping.items()}
    eps = 1e-4 * source_leg_length(motion, mapping)
    child = {j: _direction_child(j, mapping, heads_rest, src, eps) for j in range(NUM_JOINTS)}
    T = motion.pose.shape[0]
    glob = np.zeros((T, NUM_JOINTS, 3, 3))
    comp = {}
    for j in range(NUM_JOINTS):
        name = JOINT_NAMES[j]
        if name not in mapping:
            continue
        if name == "pelvis":
            # "up" = pelvis -> the highest mapped spine-chain joint that is not at the pelvis
            top = next((t for t in ("neck", "spine3", "spine2", "head", "spine1") if t in mapping
                        and np.linalg.norm(heads_rest[src[t]] - heads_rest[src["pelvis"]]) > 1e-6), None)
            if top is None:
                raise UserInputError("the rig has no spine or head bone above the pelvis")
            up_t = target_joints[JOINT_INDEX[top]] - target_joints[0]
            lat_t = target_joints[JOINT_INDEX["left_hip"]] - target_joints[JOINT_INDEX["right_hip"]]
            up_s = heads_rest[src[top]] - heads_rest[src["pelvis"]]
            lat_s = heads_rest[src["left_hip"]] - heads_rest[src["right_hip"]]
            comp[j] = _frame(up_s, lat_s) @ _frame(up_t, lat_t).T
            continue
        c = child[j]
        if c is None:
            comp[j] = np.eye(3)
            continue
        d_t = target_joints[c] - target_joints[j]
        d_s = heads_rest[src[JOINT_NAMES[c]]] - heads_rest[src[name]]
        comp[j] = _smallest_rotation(d_t, d_s)
    rest_rot = motion.rest[:, :3, :3]
    for j in range(NUM_JOINTS):
        name = JOINT_NAMES[j]
        if name in mapping:
            s = src[name]
            delta = motion.pose[:, s, :3, :3] @ np.linalg.inv(rest_rot[s])[None]
            glob[:, j] = delta @ comp[j][None]
            c = child[j]
            if c is not None and name != "pelvis":
                # unmapped source bones between j and its mapped child (CMU's Neck1) bend the
                # segment: swing the result onto the source's posed direction
                d_t = target_joints[c] - target_joints[j]
                ps = motion.pose[:, src[JOINT_NAMES[c]], :3, 3] - motion.pose[:, s, :3, 3]
                glob[:, j] = _smallest_rotations(glob[:, j] @ d_t, ps) @ glob[:, j]
        else:
            glob[:, j] = glob[:, PARENTS[j]] if j else np.eye(3)
    local = np.empty_like(glob)
    local[:, 0] = glob[:, 0]
    for j in range(1, NUM_JOINTS):
        local[:, j] = np.swapaxes(glob[:, PARENTS[j]], -1, -2) @ glob[:, j]
    theta = Rotation.from_matrix(local.reshape(-1, 3, 3)).as_rotvec().reshape(T, NUM_JOINTS, 3)
    scale = leg_length(target_joints) / max(source_leg_length(motion, mapping), 1e-9)
    root = motion.pose[:, src["pelvis"], :3, 3] * scale
    return theta, root


def leg_length(joints: np.ndarray) -> float:
    """Hip -> knee -> ankle length of an SMPL-24 skeleton (mean of both legs)."""
    out = []
    for side in ("left", "right"):
        h, k, a = (joints[JOINT_INDEX[f"{side}_{n}"]] for n in ("hip", "knee", "ankle"))
        out.append(np.linalg.norm(k - h) + np.linalg.norm(a - k))
    return float(np.mean(out))


def source_leg_length(motion: SkeletonMotion, mapping: dict[str, str]) -> float:
    heads = motion.rest[:, :3, 3]
    out = []
    for side in ("left", "right"):
        names = [mapping.get(f"{side}_{n}") for n in ("hip", "knee", "ankle")]
        if None in names:
            continue
        h, k, a = (heads[motion.index(n)] for n in names)
        out.append(np.linalg.norm(k - h) + np.linalg.norm(a - k))
    if not out:
        raise UserInputError("the rig has no complete leg (hip, knee, ankle) to scale the root motion by")
    return float(np.mean(out))


def bone_direction_errors_deg(
    motion: SkeletonMotion, mapping: dict[str, str], theta: np.ndarray, target_joints: np.ndarray
) -> dict[str, float]:
    """Per mapped bone, the largest angle (degrees) over frames between the source bone's world
    direction (head -> mapped child's head) and the SMPL result's."""
    import torch

    from .kinematics import forward_kinematics

    fk = forward_kinematics(torch.from_numpy(theta), torch.from_numpy(np.broadcast_to(target_joints, theta.shape).copy()))
    posed = fk.joints.numpy()
    heads = motion.pose[:, :, :3, 3]
    src = {j: motion.index(b) for j, b in mapping.items()}
    eps = 1e-4 * source_leg_length(motion, mapping)
    out = {}
    for j in range(NUM_JOINTS):
        name = JOINT_NAMES[j]
        c = _direction_child(j, mapping, motion.rest[:, :3, 3], src, eps) if name != "pelvis" else None
        if c is None:
            continue
        ds = heads[:, motion.index(mapping[JOINT_NAMES[c]])] - heads[:, motion.index(mapping[name])]
        dt = posed[:, c] - posed[:, j]
        ok = np.linalg.norm(ds, axis=1) > eps
        if not ok.any():
            continue
        cos = (ds[ok] * dt[ok]).sum(1) / (np.linalg.norm(ds[ok], axis=1) * np.linalg.norm(dt[ok], axis=1))
        out[name] = float(np.degrees(np.arccos(np.clip(cos, -1, 1))).max())
    return out


def resample(values: np.ndarray, fps_in: float, fps_out: float) -> np.ndarray:
    """Nearest-frame resampling along the first axis."""
    if fps_in <= 0 or fps_out <= 0:
        raise UserInputError("frame rates must be positive")
    n_out = max(1, int(round((len(values) - 1) * fps_out / fps_in)) + 1)
    idx = np.clip(np.round(np.arange(n_out) * fps_in / fps_out).astype(int), 0, len(values) - 1)
    return values[idx]


__all__: Sequence[str] = ("SkeletonMotion", "to_smpl", "bone_direction_errors_deg", "resample", "leg_length")
