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

from .bone_mapping import ancestors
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


def _role_rotations(motion: SkeletonMotion, mapping: dict[str, str], t_heads: dict[str, np.ndarray],
                    t_rest: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """World rotation (T, 3, 3) of every target joint mapped on both sides: D C R_rest (module
    docstring). ``t_heads`` / ``t_rest``: the target's rest head position and world rest rotation
    per joint name; directions are taken between joints mapped on both sides."""
    for needed in ("pelvis", "left_hip", "right_hip"):
        if needed not in mapping or needed not in t_heads:
            raise UserInputError(f"no bone for '{needed}' on the {'source' if needed not in mapping else 'target'};"
                                 " the rig does not look humanoid")
    both = {j: b for j, b in mapping.items() if j in t_heads}
    heads_rest = motion.rest[:, :3, 3]
    src = {j: motion.index(b) for j, b in both.items()}
    eps = 1e-4 * source_leg_length(motion, both)
    t_leg = max(_leg(lambda n: t_heads.get(n)), 1e-9)
    child = {}
    for j in range(NUM_JOINTS):
        c = _direction_child(j, both, heads_rest, src, eps)
        while c is not None and np.linalg.norm(t_heads[JOINT_NAMES[c]] - t_heads[JOINT_NAMES[j]]) < 1e-4 * t_leg:
            c = _direction_child(c, both, heads_rest, src, eps)
        child[j] = c
    out = {}
    for j in range(NUM_JOINTS):
        name = JOINT_NAMES[j]
        if name not in both:
            continue
        s = src[name]
        if name == "pelvis":
            # "up" = pelvis -> the highest spine-chain joint mapped on both sides above the pelvis
            top = next((t for t in ("neck", "spine3", "spine2", "head", "spine1") if t in both
                        and np.linalg.norm(heads_rest[src[t]] - heads_rest[s]) > 1e-6), None)
            if top is None:
                raise UserInputError("the rig has no spine or head bone above the pelvis")
            up_t = t_heads[top] - t_heads["pelvis"]
            lat_t = t_heads["left_hip"] - t_heads["right_hip"]
            up_s = heads_rest[src[top]] - heads_rest[s]
            lat_s = heads_rest[src["left_hip"]] - heads_rest[src["right_hip"]]
            comp = _frame(up_s, lat_s) @ _frame(up_t, lat_t).T
        elif child[j] is None:
            comp = np.eye(3)
        else:
            c = JOINT_NAMES[child[j]]
            comp = _smallest_rotation(t_heads[c] - t_heads[name], heads_rest[src[c]] - heads_rest[s])
        delta = motion.pose[:, s, :3, :3] @ np.linalg.inv(motion.rest[s, :3, :3])[None]
        glob = delta @ (comp @ t_rest[name])[None]
        if child[j] is not None and name != "pelvis":
            # unmapped source bones between j and its mapped child (CMU's Neck1) bend the
            # segment: swing the result onto the source's posed direction
            c = JOINT_NAMES[child[j]]
            d_t = np.linalg.inv(t_rest[name]) @ (t_heads[c] - t_heads[name])  # in the bone's rest frame
            ps = motion.pose[:, src[c], :3, 3] - motion.pose[:, s, :3, 3]
            glob = _smallest_rotations(glob @ d_t, ps) @ glob
        out[name] = glob
    return out


def _leg(head) -> float:
    """Mean hip -> knee -> ankle length over the legs whose three joints ``head(name)`` gives
    (None: not there); 0 when no leg is complete."""
    out = []
    for side in ("left", "right"):
        h, k, a = (head(f"{side}_{n}") for n in ("hip", "knee", "ankle"))
        if h is not None and k is not None and a is not None:
            out.append(np.linalg.norm(k - h) + np.linalg.norm(a - k))
    return float(np.mean(out)) if out else 0.0


def to_smpl(
    motion: SkeletonMotion, mapping: dict[str, str], target_joints: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Source motion -> SMPL-24 (theta (T, 24, 3), root (T, 3)) for a T-pose skeleton with
    canonical joints ``target_joints`` (24, 3) (project frame; rest frames = identity).

    The root translation follows the source pelvis, scaled by the ratio of leg lengths.
    """
    t_heads = {n: target_joints[j] for j, n in enumerate(JOINT_NAMES)}
    rots = _role_rotations(motion, mapping, t_heads, {n: np.eye(3) for n in JOINT_NAMES})
    T = motion.pose.shape[0]
    glob = np.zeros((T, NUM_JOINTS, 3, 3))
    for j, name in enumerate(JOINT_NAMES):
        glob[:, j] = rots[name] if name in rots else (glob[:, PARENTS[j]] if j else np.eye(3))
    local = np.empty_like(glob)
    local[:, 0] = glob[:, 0]
    for j in range(1, NUM_JOINTS):
        local[:, j] = np.swapaxes(glob[:, PARENTS[j]], -1, -2) @ glob[:, j]
    theta = Rotation.from_matrix(local.reshape(-1, 3, 3)).as_rotvec().reshape(T, NUM_JOINTS, 3)
    scale = leg_length(target_joints) / max(source_leg_length(motion, mapping), 1e-9)
    root = motion.pose[:, motion.index(mapping["pelvis"]), :3, 3] * scale
    return theta, root


@dataclass
class TargetRig:
    """A target armature at rest: bone names, parents, rest matrices in armature space
    (``bone.matrix_local``) and the armature object's world matrix (which may scale)."""

    names: list[str]
    parents: list[int]
    rest: np.ndarray  #: (B, 4, 4) armature space
    matrix_world: np.ndarray  #: (4, 4)

    def world_rest(self) -> np.ndarray:
        return _rigid(self.matrix_world[None] @ self.rest)


@dataclass
class RetargetResult:
    basis: np.ndarray  #: (T, B, 4, 4) pose-bone ``matrix_basis`` per target bone
    keyed: list[int]  #: bones whose rotation the motion drives
    root_bone: int  #: the bone (the target's pelvis) that also gets a location
    pose_world: np.ndarray  #: (T, B, 4, 4) the resulting world matrices (rigid)
    unmapped: list[str]  #: SMPL joints without a bone on one side, left at rest
    scale: float  #: target / source leg length, applied to the root motion


def _rigid(m: np.ndarray) -> np.ndarray:
    out = np.array(m, dtype=np.float64, copy=True)
    u, _, vt = np.linalg.svd(out[..., :3, :3])
    out[..., :3, :3] = u @ vt
    return out


def retarget(motion: SkeletonMotion, source_map: dict[str, str], target: TargetRig, target_map: dict[str, str],
             in_place: bool = False, foot_cleanup: bool = False, up: int = 2) -> RetargetResult:
    """Source motion (world matrices) -> ``matrix_basis`` of every target bone, per frame.

    Mapped target bones take the source bones' world rotation change with rest compensation
    (:func:`_role_rotations`); unmapped ones (twist, fingers, extra spine bones) keep their rest
    relative to their parent; bones outside the pelvis' subtree stay at rest. The target pelvis
    moves by the source pelvis' displacement from its rest position, scaled by the leg-length
    ratio; ``in_place`` drops the horizontal part; ``foot_cleanup`` removes foot sliding while
    a foot is planted (:func:`plant_feet`).
    """
    names = target.names
    idx = {n: i for i, n in enumerate(names)}
    bad = [b for b in target_map.values() if b not in idx]
    if bad:
        raise UserInputError(f"the target has no bones named {bad}")
    bad = [b for b in source_map.values() if b not in motion.names]
    if bad:
        raise UserInputError(f"the source has no bones named {bad}")
    w_rest = target.world_rest()
    t_heads = {j: w_rest[idx[b], :3, 3] for j, b in target_map.items()}
    t_rest = {j: w_rest[idx[b], :3, :3] for j, b in target_map.items()}
    rots = _role_rotations(motion, source_map, t_heads, t_rest)
    T, B = motion.pose.shape[0], len(names)
    pelvis = idx[target_map["pelvis"]]
    s_pelvis = motion.index(source_map["pelvis"])
    scale = _leg(lambda n: t_heads.get(n)) / max(source_leg_length(motion, source_map), 1e-9)
    disp = (motion.pose[:, s_pelvis, :3, 3] - motion.rest[s_pelvis, :3, 3]) * scale
    if in_place:
        disp[:, [a for a in range(3) if a != up]] = 0.0
    by_bone = {idx[target_map[j]]: r for j, r in rots.items()}
    under = {pelvis} | {i for i in range(B) if pelvis in ancestors(i, target.parents)}
    pose = np.tile(w_rest, (T, 1, 1, 1))
    for i in range(B):  # parents precede children in Blender's bone order; enforced below
        p = target.parents[i]
        if p >= 0 and p > i:
            raise UserInputError("the target's bones are not ordered parents first")
        if i not in under:
            if p >= 0:
                pose[:, i] = pose[:, p] @ (np.linalg.inv(w_rest[p]) @ w_rest[i])[None]
            continue
        if i == pelvis:
            pose[:, i, :3, 3] = w_rest[i, :3, 3] + disp
        else:
            pose[:, i] = pose[:, p] @ (np.linalg.inv(w_rest[p]) @ w_rest[i])[None]
        if i in by_bone:
            pose[:, i, :3, :3] = by_bone[i]
    if foot_cleanup:
        pose = plant_feet(pose, target, target_map, under, up, fps=motion.fps)
    # world -> armature space -> matrix_basis (Blender: pose = parent_pose @ parent_rest^-1 @ rest @ basis)
    mw = target.matrix_world
    inv_mw = np.linalg.inv(mw)
    arm_pose = inv_mw[None, None] @ pose
    arm_pose[..., :3, :3] = _rigid(arm_pose)[..., :3, :3]
    basis = np.empty_like(arm_pose)
    for i in range(B):
        p = target.parents[i]
        rel = np.linalg.inv(target.rest[i]) if p < 0 else np.linalg.inv(target.rest[i]) @ target.rest[p]
        parent_pose = np.eye(4)[None] if p < 0 else np.linalg.inv(arm_pose[:, p])
        basis[:, i] = rel[None] @ parent_pose @ arm_pose[:, i]
    basis[..., :3, :3] = _rigid(basis)[..., :3, :3]
    keyed = sorted(by_bone)
    unmapped = [j for j in JOINT_NAMES if j not in rots]
    return RetargetResult(basis=basis, keyed=keyed, root_bone=pelvis, pose_world=pose, unmapped=unmapped, scale=scale)


def pose_from_basis(target: TargetRig, basis: np.ndarray) -> np.ndarray:
    """Blender's pose evaluation: (T, B, 4, 4) ``matrix_basis`` -> world matrices (rigid)."""
    arm = np.empty_like(basis)
    for i, p in enumerate(target.parents):
        local = target.rest[i] if p < 0 else np.linalg.inv(target.rest[p]) @ target.rest[i]
        arm[:, i] = (local[None] if p < 0 else arm[:, p] @ local[None]) @ basis[:, i]
    return _rigid(target.matrix_world[None, None] @ arm)


def direction_errors_deg(motion: SkeletonMotion, source_map: dict[str, str], target: TargetRig,
                         target_map: dict[str, str], pose_world: np.ndarray) -> dict[str, float]:
    """Per joint mapped on both sides, the largest angle over frames between the source bone's
    world direction (head -> the next mapped joint's head) and the target bone's."""
    idx = {n: i for i, n in enumerate(target.names)}
    both = {j: b for j, b in source_map.items() if j in target_map}
    src = {j: motion.index(b) for j, b in both.items()}
    eps = 1e-4 * source_leg_length(motion, both)
    out = {}
    for j, name in enumerate(JOINT_NAMES):
        if name == "pelvis":
            continue
        c = _direction_child(j, both, motion.rest[:, :3, 3], src, eps)
        if c is None:
            continue
        cn = JOINT_NAMES[c]
        ds = motion.pose[:, src[cn], :3, 3] - motion.pose[:, src[name], :3, 3]
        dt = pose_world[:, idx[target_map[cn]], :3, 3] - pose_world[:, idx[target_map[name]], :3, 3]
        cos = (ds * dt).sum(1) / (np.linalg.norm(ds, axis=1) * np.linalg.norm(dt, axis=1)).clip(1e-12)
        out[name] = float(np.degrees(np.arccos(np.clip(cos, -1, 1))).max())
    return out


def plant_feet(pose: np.ndarray, target: TargetRig, target_map: dict[str, str], under: set[int], up: int = 2,
               fps: float = 30.0, height: float = 0.03, speed: float = 0.5) -> np.ndarray:
    """Foot-contact clean-up: where a foot is low and nearly still it is planted, and the
    horizontal drift of planted feet is taken out of the whole body's translation (the root
    moves so the planted foot stays put), so feet stop skating. Thresholds are fractions of
    the leg length (per second for the speed)."""
    idx = {n: i for i, n in enumerate(target.names)}
    feet = [idx[target_map[j]] for j in ("left_ankle", "right_ankle") if j in target_map]
    if not feet or len(pose) < 2:
        return pose
    rest = target.world_rest()
    leg = _leg(lambda n: rest[idx[target_map[n]], :3, 3] if n in target_map else None) or 1.0
    pos = pose[:, feet][:, :, :3, 3]  # (T, F, 3)
    flat = [a for a in range(3) if a != up]
    low = pos[:, :, up] < pos[:, :, up].min(0) + height * leg
    vel = np.zeros(pos.shape[:2])
    vel[1:] = np.linalg.norm(np.diff(pos[:, :, flat], axis=0), axis=2)
    planted = low & (vel * fps < speed * leg)
    correction = np.zeros((len(pose), 3))
    for t in range(1, len(pose)):
        step = np.zeros(3)
        both = planted[t] & planted[t - 1]
        if both.any():
            moved = (pos[t] + correction[t - 1]) - (pos[t - 1] + correction[t - 1])
            step[flat] = -moved[both][:, flat].mean(0)
        correction[t] = correction[t - 1] + step
    out = pose.copy()
    for i in under:
        out[:, i, :3, 3] += correction
    return out


def leg_length(joints: np.ndarray) -> float:
    """Hip -> knee -> ankle length of an SMPL-24 skeleton (mean of both legs)."""
    return _leg(lambda n: joints[JOINT_INDEX[n]])


def source_leg_length(motion: SkeletonMotion, mapping: dict[str, str]) -> float:
    """The source rig's rest leg length (legs with hip, knee and ankle mapped; mean of both)."""
    heads = motion.rest[:, :3, 3]
    length = _leg(lambda n: heads[motion.index(mapping[n])] if n in mapping else None)
    if not length:
        raise UserInputError("the rig has no complete leg (hip, knee, ankle) to scale the root motion by")
    return length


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


__all__: Sequence[str] = ("SkeletonMotion", "TargetRig", "RetargetResult", "retarget", "plant_feet", "pose_from_basis",
                         "direction_errors_deg", "to_smpl", "bone_direction_errors_deg", "resample", "leg_length")
