"""A retarget judged on the character's skin: the meshes Blender deforms with the armature,
evaluated through the depsgraph (constraints, IK, drivers and modifiers included), not its bones.

* **The character's floor** (:func:`character_floor`): where it is designed to stand - its rest
  mesh's soles when they rest on the armature origin's plane, else that plane (a game mannequin
  whose rest pose floats 15 cm above its origin stands on z = 0 in its own animations).
* **What the skin does** (:func:`skin_report`): at sampled frames the lowest skin vertex against
  the floor (median and 5th percentile over the clip, in percent of the character's height), the
  worst edge stretch against the rest mesh (a torn hip stretched edges 10x), and the trunk (pelvis
  to neck) and head-to-trunk angles against the source. Warnings say when the skin tears (beyond
  what the character's own animation stretches it, or 1.5x without one) or the feet sink or float.

Used by :func:`.retarget.retarget_onto` after every bake (the report of the Retarget operator and
the ``retarget`` CLI) and by ``latenthuman bench retarget``.
"""

from __future__ import annotations

import bpy
import numpy as np

#: the skin's lowest point may float this far above its floor (median over a clip) or sink this far
#: below it (5th percentile), in fractions of the character's height
FLOAT_LIMIT, SINK_LIMIT = 0.015, 0.03
#: the stretch allowed beyond the most the character's own animation stretches an edge (or beyond 1.0)
STRETCH_MARGIN, STRETCH_WITHOUT_OWN = 1.25, 1.5


def skinned_meshes(arm: bpy.types.Object) -> list[bpy.types.Object]:
    """The mesh objects an armature deforms (an enabled Armature modifier pointing at it)."""
    return [o for o in bpy.data.objects if o.type == "MESH" and len(o.data.vertices)
            and any(m.type == "ARMATURE" and m.object == arm and m.show_viewport for m in o.modifiers)]


def rest_skin(arm: bpy.types.Object, meshes: list[bpy.types.Object]) -> list[np.ndarray]:
    """Each mesh as Blender deforms it with the armature at its rest position (world): the bind pose
    the mesh's edges are measured against (a glTF character's mesh data need not be in it: the
    robot's undeformed edges read 1.69x in every frame of its own animations)."""
    data = arm.data
    was = data.pose_position
    data.pose_position = "REST"
    try:
        dg = bpy.context.evaluated_depsgraph_get()
        dg.update()
        return [evaluated_world(o, dg) for o in meshes]
    finally:
        data.pose_position = was
        bpy.context.evaluated_depsgraph_get().update()


def _edges(obj: bpy.types.Object) -> np.ndarray:
    e = np.empty(2 * len(obj.data.edges), dtype=np.int64)
    obj.data.edges.foreach_get("vertices", e)
    return e.reshape(-1, 2)


def evaluated_world(obj: bpy.types.Object, depsgraph, triangles: bool = False):
    """World vertices (V, 3) of ``obj`` as the depsgraph evaluates it; with ``triangles``, (vertices, (F, 3)
    triangles) - what the contact sheets draw."""
    ev = obj.evaluated_get(depsgraph)
    me = ev.to_mesh()
    try:
        co = np.empty(3 * len(me.vertices))
        me.vertices.foreach_get("co", co)
        m = np.array(ev.matrix_world)
        world = co.reshape(-1, 3) @ m[:3, :3].T + m[:3, 3]
        if not triangles:
            return world
        me.calc_loop_triangles()
        tri = np.empty(3 * len(me.loop_triangles), dtype=np.int64)
        me.loop_triangles.foreach_get("vertices", tri)
        return world, tri.reshape(-1, 3)
    finally:
        ev.to_mesh_clear()


def character_floor(arm: bpy.types.Object, meshes: list[bpy.types.Object] | None = None, up: int = 2,
                    own_lowest: float | None = None, rest: list[np.ndarray] | None = None) -> dict | None:
    """{floor, rest_sole, height, offset (floor - rest sole), on} in world units, or None without a
    skinned mesh. The floor is where the character's own animation puts its lowest skin point
    (``own_lowest``: :func:`own_animation`'s median, on = "own animation"); without one its rest soles
    when they are within 5 % of its height of the armature origin's plane (on = "soles"), else that
    plane (on = "origin": a rest pose floating above the plane its game stands it on)."""
    meshes = skinned_meshes(arm) if meshes is None else meshes
    if not meshes:
        return None
    rest = np.concatenate(rest_skin(arm, meshes) if rest is None else rest)
    sole, top = float(rest[:, up].min()), float(rest[:, up].max())
    height = max(top - sole, 1e-9)
    origin = float(np.array(arm.matrix_world)[up, 3])
    if own_lowest is not None:
        floor, on = float(own_lowest), "own animation"
    elif abs(sole - origin) <= 0.05 * height:
        floor, on = sole, "soles"
    else:
        floor, on = origin, "origin"
    return {"floor": floor, "rest_sole": sole, "height": height, "offset": floor - sole, "on": on}


def sole_points(arm: bpy.types.Object, tmap: dict[str, str], meshes: list[bpy.types.Object] | None = None,
                deform_name=None, per_foot: int = 24, up: int = 2, rest: list[np.ndarray] | None = None) -> dict:
    """Where each foot's skin reaches lowest, for the floor frame of core.retarget.transfer.retarget: per side,
    [(mapped foot bone, point in its rest frame)] for the rest skin's vertices that the foot's bones carry (the
    ankle's and toe's bones and the unmapped bones below them: their weight group is the largest), the
    ``per_foot`` lowest and the outermost of its bottom tenth, both ways along both horizontal axes (heel, toe
    tip, the sides). A foot bone is
    not its skin: the robot's soles and toes reach past its bones' ends."""
    meshes = skinned_meshes(arm) if meshes is None else meshes
    if not meshes:
        return {}
    deform_name = deform_name or (lambda a, b: b)
    rests = rest_skin(arm, meshes) if rest is None else rest
    mw = np.array(arm.matrix_world)
    out: dict = {}
    for side in ("left", "right"):
        mapped = [tmap[j] for j in (f"{side}_foot", f"{side}_ankle") if j in tmap]
        if not mapped:  # a one-bone leg (a chibi's): tried with the leg's bone, the blended skin floated 11 %
            continue
        carrier = {}  # deforming bone -> the mapped foot bone that carries it
        for b in mapped:
            bone = arm.data.bones.get(deform_name(arm, b)) or arm.data.bones.get(b)
            if bone is None:
                continue
            for d in [bone, *bone.children_recursive]:
                carrier.setdefault(d.name, b)
        pts, owners = [], []
        for o, rest in zip(meshes, rests, strict=True):
            groups = {g.index: g.name for g in o.vertex_groups}
            for v in o.data.vertices:
                if not v.groups or v.index >= len(rest):
                    continue
                g = max(v.groups, key=lambda e: e.weight)
                name = groups.get(g.group)
                if name in carrier and g.weight > 0.5:
                    pts.append(rest[v.index])
                    owners.append(carrier[name])
        if not pts:
            continue
        pts = np.asarray(pts)
        low = pts[:, up] <= pts[:, up].min() + 0.1 * float(np.ptp(pts[:, up]))  # the bottom tenth of the foot
        pick = set(np.argsort(pts[:, up])[:per_foot].tolist())
        band = np.flatnonzero(low)
        if len(band):
            forward = [a for a in range(3) if a != up]
            for a in forward:
                pick |= {int(band[np.argmin(pts[band, a])]), int(band[np.argmax(pts[band, a])])}
        side_pts = []
        for k in sorted(pick):
            b = owners[k]
            rest_m = mw @ np.array(arm.data.bones[b].matrix_local)  # the mapped bone's frame: the transfer moves it
            rest_m[:3, :3] /= np.linalg.norm(rest_m[:3, :3], axis=0)  # rigid, as the transfer's frames
            side_pts.append((b, np.linalg.inv(rest_m) @ np.append(pts[k], 1.0)))
        out[side] = side_pts
    return out


def skin_points(arm: bpy.types.Object, meshes: list[bpy.types.Object] | None = None, rest: list[np.ndarray] | None = None,
                band: float = 0.08, count: int = 64, up: int = 2) -> dict | None:
    """The rest skin's lowest vertices (within ``band`` of the character's height above its lowest point; at most
    ``count``, spread over that band's extent), with their blend weights (deforming bones, normalised as the
    Armature modifier normalises them), for the floor frame of core.retarget.transfer.retarget: a character whose
    body reaches lower than its feet bones say (a chibi's round body) is kept on the floor by its skin."""
    meshes = skinned_meshes(arm) if meshes is None else meshes
    if not meshes:
        return None
    rests = rest_skin(arm, meshes) if rest is None else rest
    deforming = {b.name for b in arm.data.bones if b.use_deform}
    every = np.concatenate(rests)
    low, height = float(every[:, up].min()), float(np.ptp(every[:, up])) or 1.0
    pts, rows = [], []
    for o, r in zip(meshes, rests, strict=True):
        groups = {g.index: g.name for g in o.vertex_groups}
        for v in o.data.vertices:
            if v.index >= len(r) or r[v.index, up] > low + band * height:
                continue
            row = [(groups.get(g.group), g.weight) for g in v.groups if groups.get(g.group) in deforming and g.weight > 0]
            if row:
                pts.append(r[v.index])
                rows.append(sorted(row, key=lambda e: -e[1])[:4])
    if not pts:
        return None
    pts = np.asarray(pts)
    if len(pts) > count:  # the lowest ones and a spread over the band (farthest-point order, deterministic)
        pick = [int(np.argmin(pts[:, up]))]
        d = np.linalg.norm(pts - pts[pick[0]], axis=1)
        while len(pick) < count:
            k = int(np.argmax(d))
            pick.append(k)
            d = np.minimum(d, np.linalg.norm(pts - pts[k], axis=1))
        pts, rows = pts[pick], [rows[k] for k in pick]
    width = max(len(r) for r in rows)
    names = [[b for b, _ in r] + [r[0][0]] * (width - len(r)) for r in rows]
    weights = np.array([[w for _, w in r] + [0.0] * (width - len(r)) for r in rows])
    weights /= weights.sum(1, keepdims=True).clip(1e-12)
    return {"points": pts, "bones": names, "weights": weights}


def _frames(start: int, count: int, samples: int) -> list[int]:
    return sorted({start + int(round(x)) for x in np.linspace(0, count - 1, min(samples, count))})


def skin_stretch_over(arm: bpy.types.Object, frames: list[int], meshes: list[bpy.types.Object] | None = None,
                      rest: list[np.ndarray] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """((F,) the lowest skin point (world up), (F,) the worst edge stretch against the rest mesh) at
    ``frames`` of the armature's current animation (the scene's frame is restored). ``rest``: the meshes'
    :func:`rest_skin`, when the caller has it."""
    meshes = skinned_meshes(arm) if meshes is None else meshes
    scene = bpy.context.scene
    rest = rest_skin(arm, meshes) if rest is None else rest
    edges = [_edges(o) for o in meshes]
    rest_len = [np.linalg.norm(r[e[:, 1]] - r[e[:, 0]], axis=1) for r, e in zip(rest, edges, strict=True)]
    lowest, stretch = [], []
    current = scene.frame_current
    try:
        for f in frames:
            scene.frame_set(f)
            dg = bpy.context.evaluated_depsgraph_get()
            low, worst = np.inf, 1.0
            for o, r, e, rl in zip(meshes, rest, edges, rest_len, strict=True):
                w = evaluated_world(o, dg)
                low = min(low, float(w[:, 2].min()))
                ok = rl > 1e-6 * max(float(rl.max()), 1e-12)
                if ok.any() and len(w) == len(r):  # a modifier that changes the topology: no stretch
                    worst = max(worst, float((np.linalg.norm(w[e[ok, 1]] - w[e[ok, 0]], axis=1) / rl[ok]).max()))
            lowest.append(low)
            stretch.append(worst)
    finally:
        scene.frame_set(current)
    return np.array(lowest), np.array(stretch)


def _animates(action: bpy.types.Action, arm: bpy.types.Object) -> bool:
    """Whether an action is made for this armature: nearly every bone it keys is one of the armature's (an imported
    mocap clip shares a few names - Hips, Neck, Head - with a cartoon rig, and played on it tore its skin 28x,
    which then passed for the character's own animation and hid every tear)."""
    bags = [action] if not hasattr(action, "layers") else [bag for layer in action.layers for strip in layer.strips
                                                          for bag in getattr(strip, "channelbags", [])]
    keyed = {fc.data_path.split('"')[1] for bag in bags for fc in bag.fcurves if fc.data_path.startswith('pose.bones["')}
    if not keyed:
        return False
    ours = sum(name in arm.data.bones for name in keyed)
    return ours >= 0.9 * len(keyed)


def own_animation(arm: bpy.types.Object, samples: int = 8, most: int = 6, rest: list[np.ndarray] | None = None
                  ) -> tuple[float, float] | None:
    """(median lowest skin point, the most an edge is stretched) over the character's own animations
    (its current action and the other actions in the file that key its bones, up to ``most``), or None
    without one or without a skinned mesh. The action it had is put back."""
    from . import anim

    meshes = skinned_meshes(arm)
    ad = arm.animation_data
    if not meshes or ad is None:
        return None
    current, slot = ad.action, getattr(ad, "action_slot", None)

    def ours(a) -> bool:  # a retarget's bake is not the character's own animation
        return "latenthuman_max_direction_error_deg" in a or "->" in a.name

    actions = ([current] if current is not None and not ours(current) else []) + [
        a for a in bpy.data.actions if a is not current and not ours(a) and _animates(a, arm)]
    if not actions:
        return None
    lows, worst = [], 1.0
    try:
        for action in actions[:most]:
            if action is not ad.action:
                ad.action = action
                if anim.SLOTTED and len(action.slots) and ad.action_slot is None:
                    ad.action_slot = action.slots[0]
            lo, hi = (int(round(v)) for v in action.frame_range)
            rest = rest_skin(arm, meshes) if rest is None else rest  # once for every action
            low, stretch = skin_stretch_over(arm, _frames(lo, hi - lo + 1, samples), meshes, rest)
            lows.append(low)
            worst = max(worst, float(stretch.max()))
    finally:
        ad.action = current
        if slot is not None and anim.SLOTTED:
            ad.action_slot = slot
    return float(np.median(np.concatenate(lows))), worst


def _angle(a: np.ndarray, b: np.ndarray) -> float:
    n = np.linalg.norm(a) * np.linalg.norm(b)
    return float(np.degrees(np.arccos(np.clip(a @ b / n, -1, 1)))) if n > 1e-12 else float("nan")


def skin_report(arm: bpy.types.Object, source_motion, smap: dict[str, str], tmap: dict[str, str], frame_start: int,
                count: int, deform_name, floor: dict | None = None, own: float | None = None, samples: int = 12,
                rest: list[np.ndarray] | None = None) -> dict:
    """The skin figures of a baked retarget (module docstring), or {} without a skinned mesh.
    ``deform_name(arm, bone)``: the bone that deforms for a mapped bone; ``own``: the most the
    character's own animation stretches its skin (:func:`own_animation`)."""
    meshes = skinned_meshes(arm)
    if not meshes:
        return {}
    rest = rest_skin(arm, meshes) if rest is None else rest
    floor = floor or character_floor(arm, meshes, rest=rest)
    frames = _frames(frame_start, count, samples)
    lowest, stretch = skin_stretch_over(arm, frames, meshes, rest)
    rel = (lowest - floor["floor"]) / floor["height"]
    out = {"meshes": [o.name for o in meshes], "frames": len(frames), "floor_on": floor["on"],
           "floor_z": float(floor["floor"]),
           "lowest_median_pct": round(100 * float(np.median(rel)), 2),
           "lowest_p5_pct": round(100 * float(np.percentile(rel, 5)), 2),
           "stretch_max": round(float(stretch.max()), 3), "own_stretch_max": None if own is None else round(own, 3)}
    # the trunk and the head against the source, from the deforming bones Blender evaluated
    src = {n: i for i, n in enumerate(source_motion.names)}
    trunk_top = next((j for j in ("neck", "spine3", "head") if j in smap and j in tmap), None)
    hips = all(j in smap and j in tmap for j in ("left_hip", "right_hip"))
    trunk, head = [], []
    scene = bpy.context.scene
    current = scene.frame_current
    try:
        for f in frames:
            scene.frame_set(f)
            k = min(f - frame_start, source_motion.pose.shape[0] - 1)

            def t(j):
                if j == "pelvis" and hips:  # between the hips: a pelvis bone's head may lie anywhere (the chibi's
                    return 0.5 * (t("left_hip") + t("right_hip"))  # is a foot in front of its body)
                return np.array(arm.matrix_world @ arm.pose.bones[deform_name(arm, tmap[j])].head)

            def s(j, k=k):
                if j == "pelvis" and hips:
                    return 0.5 * (s("left_hip") + s("right_hip"))
                return source_motion.pose[k, src[smap[j]], :3, 3]

            if trunk_top and "pelvis" in smap and "pelvis" in tmap:
                trunk.append(_angle(t(trunk_top) - t("pelvis"), s(trunk_top) - s("pelvis")))
                if "head" in smap and "head" in tmap and trunk_top != "head":
                    # the head bones' own axes (Y along a Blender bone) against each trunk
                    tail_t = np.array(arm.matrix_world @ arm.pose.bones[deform_name(arm, tmap["head"])].tail)
                    dir_t = tail_t - t("head")
                    dir_s = source_motion.pose[k, src[smap["head"]], :3, 1]
                    head.append(abs(_angle(dir_t, t(trunk_top) - t("pelvis")) - _angle(dir_s, s(trunk_top) - s("pelvis"))))
    finally:
        scene.frame_set(current)
    if trunk:
        out["trunk_median_deg"] = round(float(np.nanmedian(trunk)), 1)
    if head:
        out["head_median_deg"] = round(float(np.nanmedian(head)), 1)
    limit = STRETCH_MARGIN * own if own is not None else STRETCH_WITHOUT_OWN
    warnings = []
    if out["stretch_max"] > limit:
        warnings.append(f"the skin tears: edges stretch {out['stretch_max']:.1f}x their rest length (at most "
                        f"{limit:.2f}x expected); check the Bone Map")
    if out["lowest_median_pct"] > 100 * FLOAT_LIMIT:
        warnings.append(f"the feet float {out['lowest_median_pct']:.1f} % of the height above the floor")
    if out["lowest_p5_pct"] < -100 * SINK_LIMIT:
        warnings.append(f"the feet sink {-out['lowest_p5_pct']:.1f} % of the height into the floor")
    out["warnings"] = warnings
    return out


def skin_text(s: dict) -> str:
    """One clause of the retarget report."""
    if not s:
        return ""
    msg = (f"; skin (Blender's evaluation, {s['frames']} frames): lowest point {s['lowest_median_pct']:+.1f} % of the "
           f"height from the floor (median), edges stretched up to {s['stretch_max']:.2f}x")
    if "trunk_median_deg" in s:
        msg += f", trunk {s['trunk_median_deg']:.0f} deg"
    if "head_median_deg" in s:
        msg += f", head {s['head_median_deg']:.0f} deg off the source"
    if s["warnings"]:
        msg += ". WARNING: " + "; ".join(s["warnings"])
    return msg
