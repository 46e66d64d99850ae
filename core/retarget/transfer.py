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

from ..errors import UserInputError
from ..model.skeleton import BONE_TAIL_CHILD, JOINT_INDEX, JOINT_NAMES, NUM_JOINTS, PARENTS
from .bone_mapping import ancestors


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
                    t_rest: dict[str, np.ndarray], head_axis: np.ndarray | None = None,
                    flat: set[str] = frozenset()) -> dict[str, np.ndarray]:
    """World rotation (T, 3, 3) of every target joint mapped on both sides: D C R_rest (module
    docstring). ``t_heads`` / ``t_rest``: the target's rest head position and world rest rotation
    per joint name; directions are taken between joints mapped on both sides. ``head_axis``: the
    target head bone's rest direction (world): the head, which has no mapped child to point at, then
    turns onto the source head bone's direction, so that a head tilted in the rest pose looks where
    the source looks (a mannequin whose rest head leaned 50 degrees back kept 36 degrees of it).
    ``flat``: the ankles whose foot bone lies on the floor, which copy the source's rotation from rest
    instead of its ankle -> toe direction (:func:`flat_ankles`)."""
    for needed in ("pelvis", "left_hip", "right_hip"):
        if needed not in mapping or needed not in t_heads:
            raise UserInputError(f"no bone for '{needed}' on the {'source' if needed not in mapping else 'target'};"
                                 " the rig does not look humanoid")
    both = {j: b for j, b in mapping.items() if j in t_heads}
    heads_rest = motion.rest[:, :3, 3]
    src = {j: motion.index(b) for j, b in both.items()}
    eps = 1e-4 * source_leg_length(motion, mapping)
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
        elif name == "head" and child[j] is None and head_axis is not None and _head_axis(motion, src, both) is not None:
            comp = _smallest_rotation(head_axis, _head_axis(motion, src, both))
        elif child[j] is None or name in flat:
            comp = np.eye(3)
        else:
            c = JOINT_NAMES[child[j]]
            comp = _smallest_rotation(t_heads[c] - t_heads[name], heads_rest[src[c]] - heads_rest[s])
        delta = motion.pose[:, s, :3, :3] @ np.linalg.inv(motion.rest[s, :3, :3])[None]
        glob = delta @ (comp @ t_rest[name])[None]
        if child[j] is not None and name != "pelvis" and name not in flat:
            # unmapped source bones between j and its mapped child (CMU's Neck1) bend the
            # segment: swing the result onto the source's posed direction
            c = JOINT_NAMES[child[j]]
            d_t = np.linalg.inv(t_rest[name]) @ (t_heads[c] - t_heads[name])  # in the bone's rest frame
            ps = motion.pose[:, src[c], :3, 3] - motion.pose[:, s, :3, 3]
            glob = _smallest_rotations(glob @ d_t, ps) @ glob
        out[name] = glob
    return out


def _head_axis(motion: SkeletonMotion, src: dict[str, int], both: dict[str, str]) -> np.ndarray | None:
    """The source head bone's rest direction (its Y axis, as Blender bones point), when it is one: within
    60 degrees of the source's neck -> head (a source whose rest rotations are not bone frames has none)."""
    if "head" not in src:
        return None
    axis = motion.rest[src["head"], :3, 1]
    below = next((j for j in ("neck", "spine3", "spine2") if j in src), None)
    if below is None:
        return None
    up = motion.rest[src["head"], :3, 3] - motion.rest[src[below], :3, 3]
    n = np.linalg.norm(axis) * np.linalg.norm(up)
    return axis / np.linalg.norm(axis) if n > 1e-12 and axis @ up / n > np.cos(np.radians(60)) else None


def flat_ankles(both: dict[str, str], t_heads: dict[str, np.ndarray], s_heads: np.ndarray, src: dict[str, int],
                t_leg: float, s_leg: float, up: int = 2) -> set[str]:
    """The ankles that carry the source's rotation from rest instead of its ankle -> toe direction: a
    target whose foot bone lies on the floor (its ankle joint under a third as high, for its leg, as the
    source's: a game robot's foot bone runs from the heel to the toes). Pitching such a foot down like
    the source's raised ankle sank the robot's toes 7 % of its height into the floor (measured on its
    skin; the bones said 0.0 cm). Tried and left: every ankle so (the cartoon's skin then sank 2.4 %
    instead of 2.0 % and Rigify's feet lost their exact directions)."""
    out = set()
    for side in ("left", "right"):
        a, f = f"{side}_ankle", f"{side}_foot"
        if a not in both or a not in t_heads or a not in src:
            continue
        if f not in both or f not in t_heads:
            continue  # no toe on one side: the ankle has no direction to match anyway
        t_h = (t_heads[a][up] - min(t_heads[a][up], t_heads[f][up])) / max(t_leg, 1e-9)
        s_h = (s_heads[src[a], up] - min(s_heads[src[a], up], s_heads[src[f], up])) / max(s_leg, 1e-9)
        if s_h > 0.02 and t_h < s_h / 3.0:
            out.add(a)
    return out


def _leg(head) -> float:
    """Mean hip -> knee -> ankle length over the legs whose three joints ``head(name)`` gives
    (None: not there); 0 when no leg is complete."""
    out = []
    for side in ("left", "right"):
        h, k, a = (head(f"{side}_{n}") for n in ("hip", "knee", "ankle"))
        if h is not None and k is not None and a is not None:
            out.append(np.linalg.norm(k - h) + np.linalg.norm(a - k))
        elif h is not None and a is not None:  # a leg of one bone (cartoon rigs): hip -> ankle
            out.append(np.linalg.norm(a - h))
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
    lengths: np.ndarray | None = None  #: (B,) bone lengths (armature space), for tails

    def world_rest(self) -> np.ndarray:
        return _rigid(self.matrix_world[None] @ self.rest)

    def world_tails(self) -> np.ndarray | None:
        """(B, 3) world tail positions, or None without lengths."""
        off = self.tail_offsets()
        return None if off is None else np.einsum("bij,bj->bi", self.world_rest(), off)[:, :3]

    def tail_offsets(self) -> np.ndarray | None:
        """(B, 4) each bone's tail in its own rigid world frame (homogeneous), or None."""
        if self.lengths is None:
            return None
        local = np.zeros((len(self.names), 4))
        local[:, 1] = self.lengths
        local[:, 3] = 1.0
        tails = np.einsum("ij,bjk,bk->bi", self.matrix_world, self.rest, local)
        return np.einsum("bij,bj->bi", np.linalg.inv(self.world_rest()), tails)


@dataclass
class RetargetResult:
    basis: np.ndarray | None  #: (T, B, 4, 4) pose-bone ``matrix_basis`` per target bone
    keyed: list[int]  #: bones whose rotation the motion drives
    root_bone: int  #: the bone (the target's pelvis, or its control) that also gets a location
    pose_world: np.ndarray  #: (T, B, 4, 4) the resulting world matrices (rigid)
    unmapped: list[str]  #: SMPL joints without a bone on one side, left at rest
    scale: float  #: target / source leg length, applied to the root motion
    #: (T,) height of the source's lowest foot above its floor, in target units (x scale)
    source_clearance: np.ndarray | None = None
    #: (T,) height of the target's lowest foot above its rest (standing) height
    target_clearance: np.ndarray | None = None
    #: bones that also get location keys: the root and driven bones their parents do not carry
    located: list[int] | None = None
    floor_offset: float = 0.0  #: the character's floor against its rest feet (world units, see retarget)
    flat_ankles: tuple[str, ...] = ()  #: ankles that carry the source's rotation from rest (:func:`flat_ankles`)
    sole_points: dict | None = None  #: the skin's foot points the floor frame kept (see retarget)


def _rigid(m: np.ndarray) -> np.ndarray:
    out = np.array(m, dtype=np.float64, copy=True)
    u, _, vt = np.linalg.svd(out[..., :3, :3])
    out[..., :3, :3] = u @ vt
    return out


#: the joints whose heights say where a foot is (its ankle and its ball/toe)
FOOT_JOINTS = {"left": ("left_ankle", "left_foot"), "right": ("right_ankle", "right_foot")}


def foot_heights(pose: np.ndarray, rest: np.ndarray, bones: dict[str, int], up: int = 2,
                 tips: dict[str, tuple[int, np.ndarray]] | None = None,
                 toe_tips: dict[str, list[tuple[int, np.ndarray]]] | None = None) -> dict[str, np.ndarray]:
    """Per side, (T, P) height of each point of the foot above that point's rest height: the ankle
    (a bone's head, or ``tips[side]``: (bone, point in its frame) for a one-bone leg's tail), the
    ball (the toe bone's head) and the heel - a point fixed to the ankle bone under the ankle at
    the ball's rest height, which a heel strike puts on the floor. ``bones``: joint -> bone index;
    ``pose`` (T, B, 4, 4) and ``rest`` (B, 4, 4) world matrices. ``toe_tips[side]``: [(bone, a point in its
    frame)], the first the toe bone's tip, or for a foot without a toe bone the foot bone's, then any points of
    the foot's skin (:func:`retarget`'s ``sole_points``) (a game robot's foot bone
    runs from the heel to the toes: without its tail a foot pitched onto its toes read 0.0 cm while its skin
    was 17 cm under the floor; the cartoon's toe tips, pitched with its foot, sank its skin 2 %)."""
    origin = np.array([0.0, 0, 0, 1])
    out = {}
    for side in ("left", "right"):
        ankle, toe = bones.get(f"{side}_ankle"), bones.get(f"{side}_foot")
        pts: list[tuple[int, np.ndarray]] = []
        if ankle is not None:
            pts.append((ankle, origin))
            if toe is not None:
                heel = np.append(rest[ankle, :3, 3], 1.0)
                heel[up] = rest[toe, up, 3]
                pts.append((ankle, np.linalg.inv(rest[ankle]) @ heel))
        elif tips and side in tips:
            pts.append(tips[side])
        if toe is not None:
            pts.append((toe, origin))
            if toe_tips and side in toe_tips:  # the toe's own tip: pitched with the foot it reaches lowest
                pts += toe_tips[side]
        elif ankle is not None and toe_tips and side in toe_tips:
            pts += toe_tips[side]
            heel = np.append(rest[ankle, :3, 3], 1.0)
            heel[up] = (rest[ankle] @ toe_tips[side][0][1])[up]
            pts.append((ankle, np.linalg.inv(rest[ankle]) @ heel))
        if pts:
            out[side] = np.stack([(pose[:, b] @ off)[:, up] - (rest[b] @ off)[up] for b, off in pts], 1)
    return out


def _source_feet(motion: SkeletonMotion, mapping: dict[str, str], up: int) -> dict[str, np.ndarray]:
    bones = {j: motion.index(b) for j, b in mapping.items() if j in FOOT_JOINTS["left"] + FOOT_JOINTS["right"]}
    return foot_heights(motion.pose, motion.rest, bones, up)


def _slow_feet(motion: SkeletonMotion, mapping: dict[str, str], speed: float) -> dict[str, np.ndarray]:
    """Per side, (T,) whether the ankle or the ball moves slower than ``speed`` leg lengths per
    second (3D): a planted foot rolls over one of them."""
    leg = source_leg_length(motion, mapping)
    out = {}
    for side in ("left", "right"):
        pts = [motion.index(mapping[n]) for n in FOOT_JOINTS[side] if n in mapping]
        if not pts:
            continue
        p = motion.pose[:, pts][:, :, :3, 3]
        v = np.zeros(p.shape[:2])
        v[1:] = np.linalg.norm(np.diff(p, axis=0), axis=2) * motion.fps
        if len(v) > 1:
            v[0] = v[1]
        out[side] = v.min(1) < speed * leg
    return out


def _floor_level(motion: SkeletonMotion, mapping: dict[str, str], up: int, percentile: float = 10.0) -> float:
    """The floor, in the units of :func:`foot_heights`: the median height of the lowest point of
    the feet over the frames where a foot is down and still (within 8 % of a leg length of the
    clip's low percentile and slower than a quarter leg per second) - the height the feet really
    stand at, which in mocap is some centimetres above the lowest frames (noise, heel-toe roll)."""
    feet = _source_feet(motion, mapping, up)
    lows = {side: h.min(1) for side, h in feet.items()}
    level0 = float(np.percentile(np.stack(list(lows.values()), 1).min(1), percentile))
    leg = source_leg_length(motion, mapping)
    slow = _slow_feet(motion, mapping, 0.25)
    down = [lows[s][(lows[s] - level0 < 0.08 * leg) & slow[s]] for s in lows if s in slow]
    down = np.concatenate(down) if down else np.zeros(0)
    return float(np.median(down)) if len(down) >= max(3, 0.05 * len(motion.pose)) else level0


def source_floor_clearance(motion: SkeletonMotion, mapping: dict[str, str], up: int = 2,
                           percentile: float = 10.0) -> np.ndarray | None:
    """(T,) height of the source's lowest foot above the floor the clip walks on (source units).

    Each foot point (ankle, ball, heel: :func:`foot_heights`) is measured against its own height
    in the rest pose, so where a joint sits in the foot does not matter; the floor is a low
    percentile of the per-frame lowest foot over the clip, not the rest pose (CMU's rest has the
    feet far below the hips' origin) and not the single lowest frame (robust to a noisy or
    penetrating foot, and to jumps: a clip spends far more than 10 % of its frames on the ground)."""
    feet = _source_feet(motion, mapping, up)
    if not feet:
        return None
    c = np.concatenate(list(feet.values()), 1).min(1)
    return c - _floor_level(motion, mapping, up, percentile)


def _pose_chain(target: TargetRig, w_rest: np.ndarray, T: int, world: dict[int, np.ndarray], root: int,
                root_pos: np.ndarray, under: set[int], fixed: dict[int, np.ndarray] | None = None) -> np.ndarray:
    """World matrices of every bone: ``world`` (bone -> (T, 3, 3) world rotation) for the driven
    bones, ``root_pos`` (T, 3) for the root bone, ``fixed`` (bone -> (T, 4, 4)) for bones whose
    whole world pose is known, the rest relative to the parent elsewhere; bones outside the
    root's subtree ``under`` follow their parents (or stay at rest)."""
    fixed = fixed or {}
    B = len(target.names)
    pose = np.tile(w_rest, (T, 1, 1, 1))
    for i in range(B):  # parents precede children in Blender's bone order; enforced below
        p = target.parents[i]
        if p >= 0 and p > i:
            raise UserInputError("the target's bones are not ordered parents first")
        if p >= 0 and (i != root):
            pose[:, i] = pose[:, p] @ (np.linalg.inv(w_rest[p]) @ w_rest[i])[None]
        if i in fixed:  # wherever it hangs (a foot bone parented to the rig's root, not the pelvis)
            pose[:, i] = fixed[i]
            continue
        if i not in under:
            continue
        if i == root:
            pose[:, i, :3, 3] = root_pos
        if i in world:
            pose[:, i, :3, :3] = world[i]
    return pose


def retarget(motion: SkeletonMotion, source_map: dict[str, str], target: TargetRig, target_map: dict[str, str],
             in_place: bool = False, foot_cleanup: bool = False, up: int = 2, ground: str = "feet",
             controls: dict[str, str] | None = None, foot_ik: bool = False, floor_offset: float = 0.0,
             sole_points: dict | None = None) -> RetargetResult:
    """Source motion (world matrices) -> ``matrix_basis`` of every target bone, per frame.

    Mapped target bones take the source bones' world rotation change with rest compensation
    (:func:`_role_rotations`); unmapped ones (twist, fingers, extra spine bones) keep their rest
    relative to their parent; bones outside the pelvis' subtree stay at rest.

    Root motion lives in a floor frame. Horizontally the target pelvis travels the source
    pelvis' displacement from its rest position times the leg-length ratio (``in_place`` drops
    it). Vertically (``ground``):

    * ``"feet"`` (default): each frame the target's lowest foot is as high above the target's
      rest (standing) feet as the source's lowest foot is above the source's floor, times the
      ratio - feet that touch the floor in the source touch it on the target, whatever the
      source's rest pose and root offset (CMU's zero hips offset, 3ds Max, FBX, Blender BVH,
      AMASS) and whatever the target's proportions; the pelvis height follows from the legs;
    * ``"pelvis"``: the pelvis height above the floor scaled by the ratio, shifted once so that
      the feet meet the floor at the source's contacts (the source's pelvis bob kept exactly);
    * ``"none"``: the pelvis displacement from the rest pose scaled (only right when both rest
      poses stand on the same floor).

    ``controls`` (joint -> bone): for rigs driven by control bones (a generated Rigify rig's FK
    controls), the bones to key instead of the mapped (deform/ORG) ones; the mapped bones give
    the geometry and each control keeps its rest offset to its mapped bone.
    ``foot_ik``: two-bone IK on each leg so that every foot, not only the lowest one, is as high
    above the floor as the source's (characters with other leg proportions).
    ``foot_cleanup`` removes foot sliding while a foot is planted (:func:`plant_feet`).
    ``floor_offset`` (world units along ``up``): where the character's floor is against its rest feet.
    The feet are placed relative to their rest height; a character whose rest pose stands above the
    plane it is designed to stand on (a game mannequin 15 cm above its origin, whose own animations
    stand on z = 0) gives the difference here (blender/skin_check.py: character_floor).
    ``sole_points`` ({"left"/"right": [(foot bone name, point in its rest frame)]}): the foot's skin where it
    reaches lowest (blender/skin_check.py: sole_points), kept on the floor with the bones' foot points.
    """
    if ground not in ("feet", "pelvis", "none"):
        raise UserInputError(f"ground must be 'feet', 'pelvis' or 'none', not {ground!r}")
    names = target.names
    idx = {n: i for i, n in enumerate(names)}
    bad = [b for b in [*target_map.values(), *(controls or {}).values()] if b not in idx]
    if bad:
        raise UserInputError(f"the target has no bones named {bad}")
    bad = [b for b in source_map.values() if b not in motion.names]
    if bad:
        raise UserInputError(f"the source has no bones named {bad}")
    w = target.world_rest()
    _require_upright({j: w[idx[b], :3, 3] for j, b in target_map.items()}, up, "target")
    _require_upright({j: motion.rest[motion.index(b), :3, 3] for j, b in source_map.items()}, up, "source")
    # the mapped (geometry) bones as their own skeleton in SMPL's tree: the transfer happens there
    virtual, vmap, tips = _geometry_skeleton(target, target_map)
    geo = _transfer(motion, source_map, virtual, vmap, tips, in_place, foot_cleanup, up, ground, foot_ik, floor_offset,
                    sole_points)
    w_rest = target.world_rest()
    fixed = {idx[b]: geo.pose_world[:, k] for k, b in enumerate(virtual.names)}
    pelvis = idx[target_map["pelvis"]]
    if controls:
        pose, keyed, root = _drive_controls(fixed, target, target_map, controls, idx)
    else:
        under = {pelvis} | set(_descendants(pelvis, target.parents))
        pose = _pose_chain(target, w_rest, len(geo.pose_world), {}, pelvis, fixed[pelvis][:, :3, 3], under, fixed=fixed)
        keyed, root = sorted(fixed), pelvis
    carried = set(_descendants(root, target.parents))
    located = [root] + [i for i in keyed if i != root and i not in carried]  # e.g. a foot bone parented to the rig root
    return RetargetResult(basis=_basis(target, pose), keyed=keyed, root_bone=root, pose_world=pose,
                          unmapped=geo.unmapped, scale=geo.scale, source_clearance=geo.source_clearance,
                          target_clearance=geo.target_clearance, located=located, floor_offset=floor_offset,
                          flat_ankles=geo.flat_ankles, sole_points=sole_points)


def _transfer(motion: SkeletonMotion, source_map: dict[str, str], target: TargetRig, target_map: dict[str, str],
              tips: dict[str, tuple[str, np.ndarray]], in_place: bool, foot_cleanup: bool, up: int, ground: str,
              foot_ik: bool, floor_offset: float = 0.0, sole_points: dict | None = None) -> RetargetResult:
    """The transfer on a skeleton whose bones are all mapped and in SMPL's tree (see :func:`retarget`).
    ``tips``: joints without a bone of their own, at another bone's tail (a one-bone leg's ankle)."""
    names = target.names
    idx = {n: i for i, n in enumerate(names)}
    w_rest = target.world_rest()
    t_heads = {j: w_rest[idx[b], :3, 3] for j, b in target_map.items()}
    t_rest = {j: w_rest[idx[b], :3, :3] for j, b in target_map.items()}
    for j, (b, off) in tips.items():
        t_heads[j], t_rest[j] = (w_rest[idx[b]] @ off)[:3], w_rest[idx[b], :3, :3]
    head_axis = w_rest[idx[target_map["head"]], :3, 1] if "head" in target_map else None
    both = {j: b for j, b in source_map.items() if j in t_heads}
    flat = flat_ankles(both, t_heads, motion.rest[:, :3, 3], {j: motion.index(b) for j, b in both.items()},
                       _leg(lambda n: t_heads.get(n)), source_leg_length(motion, source_map))
    rots = _role_rotations(motion, source_map, t_heads, t_rest, head_axis, flat=flat)
    T = motion.pose.shape[0]
    pelvis = idx[target_map["pelvis"]]
    s_pelvis = motion.index(source_map["pelvis"])
    scale = _leg(lambda n: t_heads.get(n)) / max(source_leg_length(motion, source_map), 1e-9)
    disp = (motion.pose[:, s_pelvis, :3, 3] - motion.rest[s_pelvis, :3, 3]) * scale
    if in_place:
        disp[:, [a for a in range(3) if a != up]] = 0.0
    by_bone = {idx[target_map[j]]: r for j, r in rots.items() if j in target_map}
    under = {pelvis} | {i for i in range(len(names)) if pelvis in ancestors(i, target.parents)}
    pose = _pose_chain(target, w_rest, T, by_bone, pelvis, w_rest[pelvis, :3, 3] + disp, under)
    # -- the floor frame: where the feet are ---------------------------------------------------------
    foot_bones = {j: idx[b] for j, b in target_map.items() if j in FOOT_JOINTS["left"] + FOOT_JOINTS["right"]}
    tip_ankles = {s: (idx[tips[f"{s}_ankle"][0]], tips[f"{s}_ankle"][1]) for s in ("left", "right")
                  if f"{s}_ankle" in tips}

    toe_tips = _toe_tips(target, foot_bones, sole_points)

    def lowest(p: np.ndarray) -> np.ndarray:  # (T,) the target's lowest foot point above its rest height
        return np.concatenate(list(foot_heights(p, w_rest, foot_bones, up, tip_ankles, toe_tips).values()), 1).min(1)

    feet = bool(foot_bones or tip_ankles) and any(j in source_map for j in FOOT_JOINTS["left"] + FOOT_JOINTS["right"])
    s_clear = t_clear = None
    if feet:
        # the source's whole feet even where the target lacks toes: its foot stays on the floor
        # while the source rolls onto its toes
        s_clear = source_floor_clearance(motion, source_map, up) * scale
        t_clear = lowest(pose)
    if feet and ground != "none":
        if ground == "feet":
            # a planted source foot is put exactly on the floor (mocap's planted feet wander by a
            # few percent of the leg: the target would copy that as float and sinking), eased in
            # and out over a fifth of a second
            planted = np.zeros(T, bool)
            for c in source_contacts(motion, source_map, up, speed=0.3).values():
                planted |= c
            width = min(int(round(0.1 * motion.fps)), (T - 3) // 2)
            weight = planted.astype(float)
            if width >= 1:
                kernel = np.hanning(2 * width + 3)
                weight = np.clip(2 * np.convolve(weight, kernel / kernel.sum(), mode="same"), 0, 1)
            shift = (1 - weight) * s_clear - t_clear
        else:  # the pelvis' own height over the floor, scaled; one offset puts the contacts on the floor
            contact = s_clear <= np.percentile(s_clear, 25)
            shift = np.full(T, float(np.median((s_clear - t_clear)[contact])))
        shift = shift + floor_offset
        for i in under:
            pose[:, i, up, 3] += shift
        if foot_ik:
            pose = _foot_ik(pose, motion, source_map, target, target_map, scale, up, under, foot_bones, floor_offset,
                            toe_tips)
    if foot_cleanup:
        contacts = source_contacts(motion, source_map, up, speed=0.5) if feet else None  # a skating source is pinned
        pose = plant_feet(pose, target, target_map, under, up, fps=motion.fps, planted=contacts or None,
                          ankles=tip_ankles)
    if s_clear is not None:
        t_clear = lowest(pose) - floor_offset  # above the character's floor
    unmapped = [j for j in JOINT_NAMES if j not in rots or (j not in target_map and j not in tips)]
    return RetargetResult(basis=None, keyed=sorted(by_bone), root_bone=pelvis, pose_world=pose,
                          unmapped=unmapped, scale=scale, source_clearance=s_clear, target_clearance=t_clear,
                          flat_ankles=tuple(sorted(flat)))


def _toe_tips(target: TargetRig, foot_bones: dict[str, int], sole_points: dict | None = None
              ) -> dict[str, list[tuple[int, np.ndarray]]]:
    """Per side, the foot's farthest points for :func:`foot_heights`: the toe bone's tail, or the foot bone's
    where there is no toe bone (nothing without bone lengths), then the skin's ``sole_points``
    ({side: [(bone name, point in the bone's rest frame)]}, the bones among the mapped foot bones)."""
    offsets = target.tail_offsets()
    idx = {n: i for i, n in enumerate(target.names)}
    out: dict[str, list[tuple[int, np.ndarray]]] = {}
    for side in ("left", "right"):
        j = f"{side}_foot" if f"{side}_foot" in foot_bones else f"{side}_ankle"
        if j in foot_bones and offsets is not None:
            out[side] = [(foot_bones[j], offsets[foot_bones[j]])]
        for bone, point in (sole_points or {}).get(side, []):
            if bone in idx and idx[bone] in foot_bones.values():
                out.setdefault(side, []).append((idx[bone], np.asarray(point, dtype=np.float64)))
    return out


def _require_upright(heads: dict[str, np.ndarray], up: int, role: str) -> None:
    """A humanoid stands: in its rest pose the spine rises from the pelvis and the legs hang from
    the hips. A four-legged or lying rig whose bone names look human is refused here."""
    top = next((j for j in ("neck", "spine3", "head", "spine2", "spine1") if j in heads), None)
    if top is None or "pelvis" not in heads:
        return
    # from between the hips (a pelvis bone's head may be anywhere: the chibi's is a foot behind the body)
    base = 0.5 * (heads["left_hip"] + heads["right_hip"]) if "left_hip" in heads and "right_hip" in heads else heads["pelvis"]
    v = heads[top] - base
    n = float(np.linalg.norm(v))
    angle = float(np.degrees(np.arccos(np.clip(v[up] / n, -1, 1)))) if n > 0 else 0.0
    legs = [heads[f"{s}_hip"] - heads[f"{s}_ankle"] for s in ("left", "right") if f"{s}_hip" in heads and f"{s}_ankle" in heads]
    hanging = all(d[up] > 0.5 * np.linalg.norm(d) for d in legs)
    if angle > 50 or not hanging:
        raise UserInputError(f"the {role} does not stand like a person: its spine runs {angle:.0f} deg from upright"
                             f"{'' if hanging else ' and its legs do not hang from the hips'} (a four-legged or lying rig?)."
                             " Retargeting needs humanoid rigs standing upright (Z up) in their rest pose: rotate the"
                             " armature object upright, or re-import a BVH written by Blender with Up: Z, Forward: Y")


def _geometry_skeleton(target: TargetRig, target_map: dict[str, str]) -> tuple[TargetRig, dict[str, str], dict]:
    """The mapped bones alone, each parented to the bone of its nearest mapped SMPL ancestor, and
    the limb ends without a bone (an ankle or wrist at the tail of the limb's last bone: one-bone
    legs, forearms without a hand bone) as tips: joint -> (bone, tail offset in its frame)."""
    idx = {n: i for i, n in enumerate(target.names)}
    joints = [j for j in JOINT_NAMES if j in target_map]
    names = [target_map[j] for j in joints]
    parents = []
    for j in joints:
        p = PARENTS[JOINT_INDEX[j]]
        while p >= 0 and JOINT_NAMES[p] not in target_map:
            p = PARENTS[p]
        parents.append(joints.index(JOINT_NAMES[p]) if p >= 0 else -1)
    sel = [idx[b] for b in names]
    lengths = None if target.lengths is None else target.lengths[sel]
    virtual = TargetRig(names, parents, target.rest[sel], target.matrix_world, lengths)
    tips = {}
    offsets = virtual.tail_offsets()
    if offsets is not None:
        for side in ("left", "right"):
            for chain, end in ((("hip", "knee"), "ankle"), (("shoulder", "elbow"), "wrist")):
                have = [f"{side}_{c}" for c in chain if f"{side}_{c}" in target_map]
                if have and f"{side}_{end}" not in target_map:
                    last = target_map[have[-1]]
                    tips[f"{side}_{end}"] = (last, offsets[names.index(last)])
    return virtual, {j: target_map[j] for j in joints}, tips


def _drive_controls(fixed: dict[int, np.ndarray], target: TargetRig, target_map: dict[str, str],
                    controls: dict[str, str], idx: dict[str, int]) -> tuple[np.ndarray, list[int], int]:
    """Control bones that carry the mapped bones' world motion (``fixed``: bone -> (T, 4, 4)):
    control = mapped bone's world x (mapped rest^-1 x control rest). The control hierarchy is
    posed from them (bones between controls at their rest relation: the rig's follow switches
    set so); the mapped bones keep the pose they reach through the rig's constraints, and bones
    parented to them follow that."""
    if "pelvis" not in controls or "pelvis" not in target_map:
        raise UserInputError("a control map needs a control for the pelvis (the rig's root control)")
    w_rest = target.world_rest()
    driven = {}
    for j, c in controls.items():
        if j in target_map:
            g = idx[target_map[j]]
            driven[idx[c]] = fixed[g] @ (np.linalg.inv(w_rest[g]) @ w_rest[idx[c]])[None]
    root = idx[controls["pelvis"]]
    under = {root} | set(_descendants(root, target.parents))
    T = len(next(iter(fixed.values())))
    pose = _pose_chain(target, w_rest, T, {i: m[:, :3, :3] for i, m in driven.items()}, root, driven[root][:, :3, 3],
                       under, fixed=fixed)
    return pose, sorted(driven), root


def _basis(target: TargetRig, pose: np.ndarray) -> np.ndarray:
    """World -> armature space -> matrix_basis (Blender: pose = parent_pose @ parent_rest^-1 @ rest @ basis)."""
    inv_mw = np.linalg.inv(target.matrix_world)
    arm_pose = inv_mw[None, None] @ pose
    arm_pose[..., :3, :3] = _rigid(arm_pose)[..., :3, :3]
    basis = np.empty_like(arm_pose)
    for i, p in enumerate(target.parents):
        rel = np.linalg.inv(target.rest[i]) if p < 0 else np.linalg.inv(target.rest[i]) @ target.rest[p]
        parent_pose = np.eye(4)[None] if p < 0 else _inv_rigid(arm_pose[:, p])
        basis[:, i] = rel[None] @ parent_pose @ arm_pose[:, i]
    basis[..., :3, :3] = _rigid(basis)[..., :3, :3]
    return basis


def _inv_rigid(m: np.ndarray) -> np.ndarray:
    """Inverse of (..., 4, 4) matrices whose 3x3 part is a rotation (much faster than LAPACK's)."""
    out = np.zeros_like(m)
    rt = np.swapaxes(m[..., :3, :3], -1, -2)
    out[..., :3, :3] = rt
    out[..., :3, 3] = -(rt @ m[..., :3, 3, None])[..., 0]
    out[..., 3, 3] = 1.0
    return out


def _descendants(i: int, parents: Sequence[int]) -> list[int]:
    return [k for k in range(len(parents)) if i in ancestors(k, parents)]


def _foot_ik(pose: np.ndarray, motion: SkeletonMotion, source_map: dict[str, str], target: TargetRig,
             target_map: dict[str, str], scale: float, up: int, under: set[int],
             foot_bones: dict[str, int], floor_offset: float = 0.0,
             toe_tips: dict[str, list[tuple[int, np.ndarray]]] | None = None) -> np.ndarray:
    """Two-bone IK per leg: the ankle moves vertically so that the foot's clearance (its lowest
    point above its rest height: :func:`foot_heights`) is the source foot's clearance x scale (on the
    character's floor: ``floor_offset`` from the rest feet, as in :func:`retarget`); the
    knee stays in the leg's current bending plane; the foot keeps its world rotation."""
    idx = {n: i for i, n in enumerate(target.names)}
    w_rest = target.world_rest()
    out = pose.copy()
    src = _source_feet(motion, source_map, up)
    level = _floor_level(motion, source_map, up) if src else 0.0
    for side in ("left", "right"):
        chain = [f"{side}_{n}" for n in ("hip", "knee", "ankle")]
        if not all(n in target_map for n in chain) or side not in src:
            continue
        h, k, a = (idx[target_map[n]] for n in chain)
        want = (src[side].min(1) - level) * scale + floor_offset
        have = foot_heights(out, w_rest, {j: b for j, b in foot_bones.items() if j.startswith(side)}, up,
                            toe_tips=toe_tips)[side].min(1)
        hip, knee, ankle = out[:, h, :3, 3], out[:, k, :3, 3], out[:, a, :3, 3]
        l1 = np.linalg.norm(w_rest[k, :3, 3] - w_rest[h, :3, 3])
        l2 = np.linalg.norm(w_rest[a, :3, 3] - w_rest[k, :3, 3])
        goal = ankle.copy()
        goal[:, up] += want - have
        d = goal - hip
        dist = np.clip(np.linalg.norm(d, axis=1), abs(l1 - l2) + 1e-6, (l1 + l2) * 0.9999)
        d_hat = d / np.linalg.norm(d, axis=1, keepdims=True).clip(1e-12)
        goal = hip + d_hat * dist[:, None]
        bend = knee - hip - ((knee - hip) * d_hat).sum(1, keepdims=True) * d_hat  # the knee's side of the hip-ankle line
        bend /= np.linalg.norm(bend, axis=1, keepdims=True).clip(1e-12)
        along = (l1 ** 2 - l2 ** 2 + dist ** 2) / (2 * dist)
        new_knee = hip + d_hat * along[:, None] + bend * np.sqrt(np.clip(l1 ** 2 - along ** 2, 0, None))[:, None]
        r_thigh = _smallest_rotations(knee - hip, new_knee - hip)
        r_shin = _smallest_rotations(ankle - knee, goal - new_knee)
        new = {h: out[:, h].copy(), k: out[:, k].copy(), a: out[:, a].copy()}
        new[h][:, :3, :3] = r_thigh @ out[:, h, :3, :3]
        new[k][:, :3, :3] = r_shin @ out[:, k, :3, :3]
        new[k][:, :3, 3] = new_knee
        new[a][:, :3, 3] = goal
        for seg in (h, k, a):  # every bone under a segment moves with it (deeper segments take their own)
            delta = new[seg] @ _inv_rigid(out[:, seg])
            deeper = set(_descendants(k, target.parents)) | {k} if seg == h else (
                set(_descendants(a, target.parents)) | {a} if seg == k else set())
            for i in _descendants(seg, target.parents):
                if i not in deeper and i in under:
                    out[:, i] = delta @ out[:, i]
            out[:, seg] = new[seg]
    return out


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
    world direction (head -> the next mapped joint's head) and the target bone's; for the ankles (which
    carry the source's change from rest: :func:`flat_ankles`) between the target's foot and its rest
    foot turned by the source ankle's rotation from rest."""
    idx = {n: i for i, n in enumerate(target.names)}
    w_rest = target.world_rest()
    t_heads = {j: w_rest[idx[b], :3, 3] for j, b in target_map.items()}
    flat = flat_ankles({j: b for j, b in source_map.items() if j in target_map}, t_heads, motion.rest[:, :3, 3],
                       {j: motion.index(b) for j, b in source_map.items()}, _leg(lambda n: t_heads.get(n)),
                       source_leg_length(motion, source_map))
    posed = {j: pose_world[:, idx[b], :3, 3] for j, b in target_map.items()}
    return segment_errors_deg(motion, source_map, posed, t_heads, flat)


def segment_errors_deg(motion: SkeletonMotion, source_map: dict[str, str], posed: dict[str, np.ndarray],
                       rest: dict[str, np.ndarray] | None = None, flat: set[str] = frozenset()) -> dict[str, float]:
    """The measure of :func:`direction_errors_deg` and :func:`bone_direction_errors_deg`, on the target's
    posed joint positions (joint -> (T, 3)); ``rest`` (joint -> (3,)) for the ``flat`` ankles."""
    both = {j: b for j, b in source_map.items() if j in posed}
    src = {j: motion.index(b) for j, b in both.items()}
    eps = 1e-4 * source_leg_length(motion, source_map)
    out = {}
    for j, name in enumerate(JOINT_NAMES):
        if name == "pelvis":
            continue
        c = _direction_child(j, both, motion.rest[:, :3, 3], src, eps)
        if c is None:
            continue
        skipped, k = [], BONE_TAIL_CHILD[j]
        while k >= 0 and k != c:
            skipped.append(JOINT_NAMES[k])
            k = BONE_TAIL_CHILD[k]
        if any(s in source_map for s in skipped):
            continue  # the segment would span a joint the target lacks (a robot's forearm to its palm)
        cn = JOINT_NAMES[c]
        ds = motion.pose[:, src[cn], :3, 3] - motion.pose[:, src[name], :3, 3]
        dt = posed[cn] - posed[name]
        if name in flat and rest is not None:
            delta = motion.pose[:, src[name], :3, :3] @ np.linalg.inv(motion.rest[src[name], :3, :3])[None]
            ds = delta @ (rest[cn] - rest[name])
        ok = np.linalg.norm(ds, axis=1) > eps
        if not ok.any():
            continue
        cos = (ds[ok] * dt[ok]).sum(1) / (np.linalg.norm(ds[ok], axis=1) * np.linalg.norm(dt[ok], axis=1)).clip(1e-12)
        out[name] = float(np.degrees(np.arccos(np.clip(cos, -1, 1))).max())
    return out


def source_contacts(motion: SkeletonMotion, source_map: dict[str, str], up: int = 2, height: float = 0.03,
                    speed: float = 0.15) -> dict[str, np.ndarray]:
    """Per side ('left', 'right'), (T,) whether the source foot is planted: its lowest point
    (ankle, ball or heel) at most ``height`` x leg length above the floor (as
    :func:`source_floor_clearance` finds it) and its ankle or ball slower than ``speed`` leg
    lengths per second."""
    feet = _source_feet(motion, source_map, up)
    if not feet:
        return {}
    leg = source_leg_length(motion, source_map)
    level = _floor_level(motion, source_map, up)
    slow = _slow_feet(motion, source_map, speed)
    return {side: (h.min(1) - level < height * leg) & slow[side] for side, h in feet.items() if side in slow}


def plant_feet(pose: np.ndarray, target: TargetRig, target_map: dict[str, str], under: set[int], up: int = 2,
               fps: float = 30.0, height: float = 0.03, speed: float = 0.5,
               planted: dict[str, np.ndarray] | None = None,
               ankles: dict[str, tuple[int, np.ndarray]] | None = None) -> np.ndarray:
    """Foot-contact clean-up: while a foot is planted the horizontal drift of planted feet is
    taken out of the whole body's translation (the root moves so the planted foot stays put), so
    feet stop skating. ``planted`` (side -> (T,) bool, from the source: :func:`source_contacts`)
    says when; without it a target foot is planted where it is low and nearly still (thresholds
    are fractions of the leg length, per second for the speed). ``ankles`` (side -> (bone, point
    in its frame)) where an ankle has no bone of its own (the tail of a one-bone leg)."""
    idx = {n: i for i, n in enumerate(target.names)}
    ankles = dict(ankles or {})
    for s in ("left", "right"):
        if f"{s}_ankle" in target_map:
            ankles[s] = (idx[target_map[f"{s}_ankle"]], np.array([0.0, 0, 0, 1]))
    sides = [s for s in ("left", "right") if s in ankles and (planted is None or s in planted)]
    if not sides or len(pose) < 2:
        return pose
    rest = target.world_rest()
    leg = _leg(lambda n: rest[idx[target_map[n]], :3, 3] if n in target_map else None) or 1.0
    origin = np.array([0.0, 0, 0, 1])
    # each foot's points (ankle, ball): a planted foot rolls about the one that stays put
    points = {s: [ankles[s]] + ([(idx[target_map[f"{s}_foot"]], origin)] if f"{s}_foot" in target_map else [])
              for s in sides}
    pos = [np.stack([pose[:, b] @ off for b, off in points[s]], 1)[..., :3] for s in sides]  # per side (T, P, 3)
    flat = [a for a in range(3) if a != up]
    if planted is not None:
        planted = np.stack([planted[s] for s in sides], 1)
    else:
        ank = np.stack([p[:, 0] for p in pos], 1)
        low = ank[:, :, up] < ank[:, :, up].min(0) + height * leg
        vel = np.zeros(ank.shape[:2])
        vel[1:] = np.linalg.norm(np.diff(ank[:, :, flat], axis=0), axis=2)
        planted = low & (vel * fps < speed * leg)
    correction = np.zeros((len(pose), 3))
    for t in range(1, len(pose)):
        step = np.zeros(3)
        both = planted[t] & planted[t - 1]
        if both.any():
            drifts = []
            for f in np.flatnonzero(both):
                moved = pos[f][t, :, flat].T - pos[f][t - 1, :, flat].T  # (P, 2): each point's drift
                drifts.append(moved[np.argmin(np.linalg.norm(moved, axis=1))])  # the pivot's
            step[flat] = -np.mean(drifts, axis=0)
        correction[t] = correction[t - 1] + step
    out = pose.copy()
    for i in under:
        out[:, i, :3, 3] += correction
    return out


def motion_quality(motion: SkeletonMotion, source_map: dict[str, str], target: TargetRig, target_map: dict[str, str],
                   result: RetargetResult, up: int = 2) -> dict[str, float]:
    """What a user sees of a retargeted clip's root and feet, from the world poses (metres for a
    target in metres):

    * ``floor_median_m``: median over frames of the target's lowest foot above its rest feet;
    * ``contact_error_m``: median |that - the source's lowest foot above its floor x ratio|;
    * ``feet_error_m``: the same per foot (each foot's own clearance, both feet, all frames): what
      foot IK improves for characters with other leg proportions;
    * ``travel_ratio``: the target pelvis' horizontal path over ratio x the source's (1 = exact);
    * ``sliding_mps`` / ``source_sliding_mps``: median horizontal speed of the target's feet
      (of the source's, x ratio) over the frames where the source foot is planted (low and
      slow: within 3 % of the leg length of its floor, below 15 % of a leg length per second).
    """
    idx = {n: i for i, n in enumerate(target.names)}
    T = len(result.pose_world)
    flat = [a for a in range(3) if a != up]
    out: dict[str, float] = {}
    if result.target_clearance is not None:
        out["floor_median_m"] = float(np.median(result.target_clearance))
        out["contact_error_m"] = float(np.median(np.abs(result.target_clearance - result.source_clearance)))
    step = max(1, int(round(motion.fps / 4)))  # the pelvis path at 4 samples per second
    sp = motion.pose[::step, motion.index(source_map["pelvis"])][:, flat, 3]
    tp = result.pose_world[::step, idx[target_map["pelvis"]]][:, flat, 3]
    s_path = float(np.linalg.norm(np.diff(sp, axis=0), axis=1).sum()) * result.scale
    out["travel_ratio"] = float(np.linalg.norm(np.diff(tp, axis=0), axis=1).sum() / s_path) if s_path > 1e-9 else 1.0
    contacts = source_contacts(motion, source_map, up)
    src = _source_feet(motion, source_map, up)
    level = _floor_level(motion, source_map, up) if src else 0.0
    w_rest = target.world_rest()
    feet = {j: idx[b] for j, b in target_map.items() if j in FOOT_JOINTS["left"] + FOOT_JOINTS["right"]}
    tgt = foot_heights(result.pose_world, w_rest, feet, up, toe_tips=_toe_tips(target, feet, result.sole_points))
    speeds, s_speeds, feet_err = [], [], []
    for side, planted in contacts.items():
        ank = f"{side}_ankle"
        if ank not in target_map or side not in tgt or T < 2:
            continue
        feet_err.append(np.abs(tgt[side].min(1) - (src[side].min(1) - level) * result.scale))
        # a planted foot's speed: its slowest point's (it rolls over the heel, the ankle or the ball)
        sp = [motion.index(source_map[n]) for n in FOOT_JOINTS[side] if n in source_map]
        tp_ = [idx[target_map[n]] for n in FOOT_JOINTS[side] if n in target_map]
        s_v = np.linalg.norm(np.diff(motion.pose[:, sp][:, :, flat, 3], axis=0), axis=2).min(1) * motion.fps
        t_v = np.linalg.norm(np.diff(result.pose_world[:, tp_][:, :, flat, 3], axis=0), axis=2).min(1) * motion.fps
        speeds.append(t_v[planted[1:]])
        s_speeds.append(s_v[planted[1:]] * result.scale)
    if feet_err:
        out["feet_error_m"] = float(np.median(np.concatenate(feet_err)))
    if speeds and sum(len(v) for v in speeds):
        out["sliding_mps"] = float(np.median(np.concatenate(speeds)))
        out["source_sliding_mps"] = float(np.median(np.concatenate(s_speeds)))
        out["planted_fraction"] = float(sum(len(v) for v in speeds) / (2 * (T - 1)))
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
    direction (head -> mapped child's head) and the SMPL result's (:func:`segment_errors_deg` on its
    forward kinematics)."""
    import torch

    from ..model.kinematics import forward_kinematics

    fk = forward_kinematics(torch.from_numpy(theta), torch.from_numpy(np.broadcast_to(target_joints, theta.shape).copy()))
    posed = fk.joints.numpy()
    return segment_errors_deg(motion, mapping, {name: posed[:, j] for j, name in enumerate(JOINT_NAMES)})


def resample(values: np.ndarray, fps_in: float, fps_out: float) -> np.ndarray:
    """Nearest-frame resampling along the first axis."""
    if fps_in <= 0 or fps_out <= 0:
        raise UserInputError("frame rates must be positive")
    n_out = max(1, int(round((len(values) - 1) * fps_out / fps_in)) + 1)
    idx = np.clip(np.round(np.arange(n_out) * fps_in / fps_out).astype(int), 0, len(values) - 1)
    return values[idx]


__all__: Sequence[str] = ("SkeletonMotion", "TargetRig", "RetargetResult", "retarget", "plant_feet", "pose_from_basis",
                         "source_floor_clearance", "FOOT_JOINTS", "motion_quality", "source_contacts",
                         "direction_errors_deg", "to_smpl", "bone_direction_errors_deg", "resample", "leg_length")
