"""Feet and floor: where a foot is (its ankle, ball and toe tips, the skin's sole points), the source's floor
and contacts, planting feet that should stand still, and the two-bone leg IK that puts the character's feet at
the source's clearance on the character's own floor."""

from __future__ import annotations

import numpy as np

from .alignment import smallest_rotations
from .skeletons import SkeletonMotion, TargetRig, descendants, inv_rigid, mean_leg_length, source_leg_length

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


def source_feet(motion: SkeletonMotion, mapping: dict[str, str], up: int) -> dict[str, np.ndarray]:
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


def floor_level(motion: SkeletonMotion, mapping: dict[str, str], up: int, percentile: float = 10.0) -> float:
    """The floor, in the units of :func:`foot_heights`: the median height of the lowest point of
    the feet over the frames where a foot is down and still (within 8 % of a leg length of the
    clip's low percentile and slower than a quarter leg per second) - the height the feet really
    stand at, which in mocap is some centimetres above the lowest frames (noise, heel-toe roll)."""
    feet = source_feet(motion, mapping, up)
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
    feet = source_feet(motion, mapping, up)
    if not feet:
        return None
    c = np.concatenate(list(feet.values()), 1).min(1)
    return c - floor_level(motion, mapping, up, percentile)


def source_contacts(motion: SkeletonMotion, source_map: dict[str, str], up: int = 2, height: float = 0.03,
                    speed: float = 0.15) -> dict[str, np.ndarray]:
    """Per side ('left', 'right'), (T,) whether the source foot is planted: its lowest point
    (ankle, ball or heel) at most ``height`` x leg length above the floor (as
    :func:`source_floor_clearance` finds it) and its ankle or ball slower than ``speed`` leg
    lengths per second."""
    feet = source_feet(motion, source_map, up)
    if not feet:
        return {}
    leg = source_leg_length(motion, source_map)
    level = floor_level(motion, source_map, up)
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
    leg = mean_leg_length(lambda n: rest[idx[target_map[n]], :3, 3] if n in target_map else None) or 1.0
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


def leg_ik(pose: np.ndarray, motion: SkeletonMotion, source_map: dict[str, str], target: TargetRig,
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
    src = source_feet(motion, source_map, up)
    level = floor_level(motion, source_map, up) if src else 0.0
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
        r_thigh = smallest_rotations(knee - hip, new_knee - hip)
        r_shin = smallest_rotations(ankle - knee, goal - new_knee)
        new = {h: out[:, h].copy(), k: out[:, k].copy(), a: out[:, a].copy()}
        new[h][:, :3, :3] = r_thigh @ out[:, h, :3, :3]
        new[k][:, :3, :3] = r_shin @ out[:, k, :3, :3]
        new[k][:, :3, 3] = new_knee
        new[a][:, :3, 3] = goal
        for seg in (h, k, a):  # every bone under a segment moves with it (deeper segments take their own)
            delta = new[seg] @ inv_rigid(out[:, seg])
            deeper = set(descendants(k, target.parents)) | {k} if seg == h else (
                set(descendants(a, target.parents)) | {a} if seg == k else set())
            for i in descendants(seg, target.parents):
                if i not in deeper and i in under:
                    out[:, i] = delta @ out[:, i]
            out[:, seg] = new[seg]
    return out


def skin_clearance(pose: np.ndarray, rest: np.ndarray, skin: dict, up: int = 2) -> np.ndarray:
    """(T,) how far the lowest of the skin's sample points is above the lowest of them at rest, the points moved
    as Blender's Armature modifier moves them (linear blend skinning): ``skin`` = {"points": (N, 3) world rest
    positions, "bones": (N, K) indices into ``pose`` (-1: a bone that stays at rest), "weights": (N, K)};
    ``pose`` (T, B, 4, 4) and ``rest`` (B, 4, 4) world matrices. A chibi's body reaches lower than its one-bone
    legs: kept on the floor by its feet alone, its skin sank 4-10 % of its height into the floor."""
    pts = np.asarray(skin["points"], dtype=np.float64)
    bones = np.asarray(skin["bones"], dtype=np.int64)
    weights = np.asarray(skin["weights"], dtype=np.float64)
    homo = np.concatenate([pts, np.ones((len(pts), 1))], axis=1)
    T = pose.shape[0]
    moved = np.zeros((T, len(pts), 3))
    for k in range(bones.shape[1]):
        b, w = bones[:, k], weights[:, k]
        live = b >= 0
        if not live.any():
            continue
        m = pose[:, b[live]] @ inv_rigid(rest[b[live]])[None]  # (T, n, 4, 4) each point's bone: rest -> posed
        moved[:, live] += w[live, None] * np.einsum("tnij,nj->tni", m, homo[live])[..., :3]
        moved[:, ~live] += w[~live, None] * pts[~live][None]
    rest_weight = 1.0 - weights.sum(1)  # weights that do not sum to one leave the rest of the point where it was
    moved += rest_weight[None, :, None] * pts[None]
    return moved[..., up].min(1) - pts[:, up].min()
