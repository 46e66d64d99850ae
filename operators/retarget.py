"""``latenthuman.retarget`` (one clip, several selected sources or a folder of BVH/FBX clips)
and the bone-map tools (auto map, JSON presets).

Blender data -> arrays (:mod:`latenthuman.latenthuman_addon.armature_io`), the transfer in
:func:`latenthuman.core.retarget.retarget`, keys written back into a new Action per clip; the
result is then checked by Blender's own evaluation (the rig's constraints included) at a few
frames, and the report says what that check found.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import bpy
import numpy as np
from bpy.props import BoolProperty, EnumProperty, IntProperty, StringProperty

from ..core.bone_mapping import auto_map_detail, load_preset, missing_joints, save_preset
from ..core.errors import UserInputError
from ..core.retarget import FOOT_JOINTS, direction_errors_deg, motion_quality, retarget, source_leg_length
from ..core.rig_presets import RigKind, detect
from ..core.skeleton import JOINT_NAMES
from ..latenthuman_addon import armature_io
from .common import JsonFileOperator, guarded, progress

GROUND_ITEMS = (
    ("FEET", "Feet on Floor", "Each frame the lowest foot is as high above the floor as the source's (scaled): no float, "
     "no sinking, whatever the rest poses and root offsets"),
    ("PELVIS", "Pelvis Height", "The source pelvis' height above its floor, scaled by the leg ratio; one offset puts the "
     "contacts on the floor"),
    ("REST", "Rest Offset", "The pelvis' displacement from its rest pose, scaled (only for sources whose rest pose stands "
     "on the floor the clip walks on)"),
)
_GROUND = {"FEET": "feet", "PELVIS": "pelvis", "REST": "none"}
#: bone segments the Blender check measures (SMPL joint -> joint)
CHECK_PAIRS = (("left_hip", "left_knee"), ("left_knee", "left_ankle"), ("right_hip", "right_knee"),
               ("right_knee", "right_ankle"), ("left_shoulder", "left_elbow"), ("left_elbow", "left_wrist"),
               ("right_shoulder", "right_elbow"), ("right_elbow", "right_wrist"), ("left_ankle", "left_foot"),
               ("right_ankle", "right_foot"), ("spine3", "neck"), ("neck", "head"))


def bone_map(obj: bpy.types.Object, rig=None) -> dict[str, str]:
    """The armature's bone map: the one edited in the UI (stored on the object) if any, else
    the automatic one (the rig kind's, then names, then the hierarchy's shape). ``rig``: its
    TargetRig, if read."""
    stored = {item.joint: item.bone for item in obj.latenthuman.bone_map if item.bone}
    if stored:
        bad = [b for b in stored.values() if b not in obj.data.bones]
        if bad:
            raise UserInputError(f"{obj.name}'s bone map names bones it does not have: {bad}; run Auto Map again")
        return stored
    return automatic_bone_map(obj, rig)


def automatic_bone_map(obj: bpy.types.Object, rig=None) -> dict[str, str]:
    """The bone map from the rig kind (a generated Rigify rig: its ORG bones), else from the
    armature's names, then its hierarchy's shape."""
    return automatic_bone_map_detail(obj, rig)[0]


def automatic_bone_map_detail(obj: bpy.types.Object, rig=None) -> tuple[dict[str, str], dict[str, str]]:
    """(the automatic bone map, joint -> "kind" / "name" / "shape": how each joint was found)."""
    rig = armature_io.read_target_rig(obj) if rig is None else rig
    kind = detect(rig.names)
    if kind.geometry:
        return dict(kind.geometry), {j: "kind" for j in kind.geometry}
    return auto_map_detail(rig.names, rig.parents, heads=rig.world_rest()[:, :3, 3], tails=rig.world_tails())


def store_bone_map(obj: bpy.types.Object, mapping: dict[str, str]) -> None:
    coll = obj.latenthuman.bone_map
    coll.clear()
    for joint in JOINT_NAMES:
        item = coll.add()
        item.joint = joint
        item.bone = mapping.get(joint, "")


def _active_armature(context) -> bpy.types.Object:
    obj = context.active_object
    if obj is None or obj.type != "ARMATURE":
        raise UserInputError("make an armature active")
    return obj


def _armature(context, name: str, role: str) -> bpy.types.Object:
    obj = bpy.data.objects.get(name)
    if obj is None:
        raise UserInputError(f"there is no object named {name!r} to use as the {role}")
    if obj.type != "ARMATURE":
        raise UserInputError(f"the {role} {obj.name} is a {obj.type.lower()}, not an armature")
    return obj


def _deform_name(obj: bpy.types.Object, bone: str) -> str:
    """The bone that deforms for a mapped bone (a Rigify ORG bone's DEF twin), for the check."""
    if bone.startswith("ORG-") and "DEF-" + bone[4:] in obj.pose.bones:
        return "DEF-" + bone[4:]
    return bone


def check_in_blender(source_motion, smap: dict[str, str], target: bpy.types.Object, tmap: dict[str, str],
                     frame_start: int, result, samples: int = 8) -> dict:
    """Blender's evaluation of the baked target (constraints, drivers and switches included) at
    ``samples`` frames: per-frame angles between the source's and the target's deforming bone
    segments (degrees) and the lowest foot's height above its rest height against the transfer's."""
    scene = bpy.context.scene
    T = len(result.basis)
    frames = sorted({int(round(x)) for x in np.linspace(0, T - 1, min(samples, T))})
    src = {n: i for i, n in enumerate(source_motion.names)}
    pairs = [(a, b) for a, b in CHECK_PAIRS if all(j in smap and j in tmap for j in (a, b))]
    feet = [n for side in ("left", "right") for n in FOOT_JOINTS[side] if n in tmap]
    mw = target.matrix_world
    rest_h = {n: (mw @ target.data.bones[_deform_name(target, tmap[n])].head_local)[2] for n in feet}
    angles, feet_dev = [], []
    tiny = 1e-3 * source_leg_length(source_motion, smap)  # zero-length source segments point nowhere
    current = scene.frame_current
    try:
        for k in frames:
            scene.frame_set(frame_start + k)
            head = {j: np.array(target.matrix_world @ target.pose.bones[_deform_name(target, b)].head)
                    for j, b in tmap.items()}
            for a, b in pairs:
                ds = source_motion.pose[k, src[smap[b]], :3, 3] - source_motion.pose[k, src[smap[a]], :3, 3]
                dt = head[b] - head[a]
                n = np.linalg.norm(ds) * np.linalg.norm(dt)
                if np.linalg.norm(ds) > tiny and n > 1e-12:
                    angles.append(float(np.degrees(np.arccos(np.clip(ds @ dt / n, -1, 1)))))
            if feet and result.target_clearance is not None:
                low = min(head[n][2] - rest_h[n] for n in feet)
                feet_dev.append(abs(low - result.target_clearance[k]))
    finally:
        scene.frame_set(current)
    return {"frames": len(frames), "median_deg": float(np.median(angles)) if angles else float("nan"),
            "max_deg": float(np.max(angles)) if angles else float("nan"),
            "feet_deviation_m": float(max(feet_dev)) if feet_dev else 0.0}


def retarget_onto(source: bpy.types.Object, target: bpy.types.Object, frame_start: int, frame_end: int, *,
                  name: str, in_place: bool = False, foot_cleanup: bool = True, ground: str = "FEET",
                  foot_ik: bool = False, check: bool = True) -> dict:
    """Retarget ``source``'s motion over the frame range onto ``target`` as a new action ``name``;
    a summary of what was done and measured (see :func:`check_in_blender`)."""
    t0 = time.perf_counter()
    motion = armature_io.read_source_motion(source, frame_start, frame_end)
    rig = armature_io.read_target_rig(target)
    kind: RigKind = detect(rig.names)
    smap = bone_map(source)
    stored = any(item.bone for item in target.latenthuman.bone_map)
    tmap, how = (bone_map(target, rig), {}) if stored else automatic_bone_map_detail(target, rig)
    lacking = [j for j in ("pelvis", "left_hip", "right_hip") if j not in tmap]
    if lacking:
        raise UserInputError(f"{target.name} does not look humanoid: no bones found for {', '.join(lacking)} "
                             "(map them in the Retarget panel)")
    controls = {j: c for j, c in kind.controls.items() if tmap.get(j) == kind.geometry.get(j)}
    res = retarget(motion, smap, rig, tmap, in_place=in_place, foot_cleanup=foot_cleanup, ground=_GROUND[ground],
                   controls=controls or None, foot_ik=foot_ik)
    errors = direction_errors_deg(motion, smap, rig, tmap, res.pose_world)
    action = armature_io.bake_action(target, rig, res, frame_start, name, switches=kind.switches)
    worst = max(errors.values()) if errors else float("nan")
    action["latenthuman_max_direction_error_deg"] = worst
    by_shape = [j for j, h in how.items() if h == "shape"]
    summary = {"action": action.name, "frames": len(res.basis), "keyed": len(res.keyed), "kind": kind.label,
               "by_shape": by_shape,
               "worst_deg": worst, "scale": res.scale, "seconds": time.perf_counter() - t0,
               "unmapped": missing_joints({j: b for j, b in tmap.items() if j in smap}),
               "switched": list(action["latenthuman_switched_to_quaternion"])}
    summary["quality"] = motion_quality(motion, smap, rig, tmap, res)
    if res.target_clearance is not None:
        summary["floor_error_m"] = float(np.median(np.abs(res.target_clearance - res.source_clearance)))
    if check:
        summary["check"] = check_in_blender(motion, smap, target, tmap, frame_start, res)
        action["latenthuman_checked_median_deg"] = summary["check"]["median_deg"]
    return summary


def summary_text(s: dict, source: str, target: str) -> str:
    msg = (f"Retargeted {s['frames']} frames from {source} onto {target} ({s['kind']}) as '{s['action']}': "
           f"{s['keyed']} bones keyed, root x{s['scale']:.2f}")
    if "check" in s:
        c = s["check"]
        msg += f"; Blender's evaluation at {c['frames']} frames: bones within {c['median_deg']:.1f} deg median, " \
               f"{c['max_deg']:.1f} max"
    else:
        msg += f"; bone directions within {s['worst_deg']:.1f} deg"
    if "floor_error_m" in s:
        msg += f"; feet on the floor (median {100 * s['floor_error_m']:.1f} cm off the source's contact)"
    if s["switched"]:
        msg += f"; {len(s['switched'])} axis-angle bones switched to quaternions"
    if s.get("by_shape"):
        msg += f"; {len(s['by_shape'])} joints mapped from the rig's shape, not its names (check the Bone Map)"
    if s["unmapped"]:
        msg += f"; not mapped (left at rest): {', '.join(s['unmapped'])}"
    return msg


_IMPORTED = ("objects", "armatures", "actions", "meshes", "materials")


def import_clip(path: Path) -> tuple[bpy.types.Object, list]:
    """Import a BVH or FBX clip with Blender's importer into the current scene: (its armature,
    every data-block the import made, to remove afterwards). Keys land on the scene's frame rate."""
    suffix = path.suffix.lower()
    before = {c: set(getattr(bpy.data, c)) for c in _IMPORTED}
    try:
        if suffix == ".bvh":
            bpy.ops.import_anim.bvh(filepath=str(path), update_scene_fps=False, update_scene_duration=False,
                                    use_fps_scale=True)
        elif suffix == ".fbx":
            bpy.ops.import_scene.fbx(filepath=str(path))
        else:
            raise UserInputError(f"{path.name}: not a BVH or FBX file")
    except RuntimeError as exc:  # the importer's own failure: a damaged or foreign file
        last = [ln.strip() for ln in str(exc).splitlines() if ln.strip()][-2:]
        raise UserInputError(f"{path.name}: Blender's importer could not read it ({' '.join(last)[:160]})") from None
    finally:
        made = [d for c, old in before.items() for d in getattr(bpy.data, c) if d not in old]
        if sys.exc_info()[0] is not None:
            remove_data(made)
    arms = [d for d in made if isinstance(d, bpy.types.Object) and d.type == "ARMATURE"]
    if not arms:
        remove_data(made)
        raise UserInputError(f"{path.name} holds no armature")
    return max(arms, key=lambda o: len(o.data.bones)), made


def remove_data(blocks: list) -> None:
    """Remove data-blocks an import made (objects before the data they use)."""
    kinds = (("objects", bpy.types.Object), ("armatures", bpy.types.Armature), ("actions", bpy.types.Action),
             ("meshes", bpy.types.Mesh), ("materials", bpy.types.Material))
    for coll, cls in kinds:
        for d in blocks:
            try:
                if isinstance(d, cls):
                    getattr(bpy.data, coll).remove(d)
            except (ReferenceError, RuntimeError):
                pass


def clip_files(directory: str) -> list[Path]:
    folder = Path(bpy.path.abspath(directory))
    if not folder.is_dir():
        raise UserInputError(f"{folder} is not a folder of BVH/FBX clips")
    files = sorted(p for p in folder.iterdir() if p.suffix.lower() in (".bvh", ".fbx"))
    if not files:
        raise UserInputError(f"{folder} holds no .bvh or .fbx clips")
    return files


def stack_nla(target: bpy.types.Object, actions: list, gap: int = 10) -> None:
    """One NLA track per clip, the strips one after another, so the clips play in sequence."""
    ad = target.animation_data_create()
    start = bpy.context.scene.frame_start
    for action in actions:
        track = ad.nla_tracks.new()
        track.name = action.name
        strip = track.strips.new(action.name, int(start), action)
        start = strip.frame_end + gap
    ad.action = None


class LATENTHUMAN_OT_retarget(bpy.types.Operator):
    """Bake the selected armatures' motion, or every BVH/FBX clip in a folder, onto the active humanoid armature"""

    bl_idname = "latenthuman.retarget"
    bl_label = "Retarget Motion"
    bl_options = {"REGISTER", "UNDO"}

    source: StringProperty(name="Source", description="Armature to copy from (default: the selected ones)")  # type: ignore[valid-type]
    target: StringProperty(name="Target", description="Armature to bake onto (default: the active one)")  # type: ignore[valid-type]
    directory: StringProperty(name="Clips Folder", subtype="DIR_PATH",  # type: ignore[valid-type]
                              description="Retarget every BVH/FBX clip in this folder (imported, baked, removed)")
    use_scene_range: BoolProperty(name="Scene Frame Range", default=True,  # type: ignore[valid-type]
                                  description="Bake the scene's frame range (clips from a folder: each clip's own range)")
    frame_start: IntProperty(name="Start", default=1)  # type: ignore[valid-type]
    frame_end: IntProperty(name="End", default=250)  # type: ignore[valid-type]
    ground: EnumProperty(name="Ground", items=GROUND_ITEMS, default="FEET")  # type: ignore[valid-type]
    foot_ik: BoolProperty(name="Foot IK", default=False,  # type: ignore[valid-type]
                          description="Bend each leg so that every foot, not only the lowest, is as high above the floor "
                                      "as the source's (characters with other leg proportions)")
    in_place: BoolProperty(name="In Place", description="Drop the horizontal root motion", default=False)  # type: ignore[valid-type]
    foot_cleanup: BoolProperty(name="Clean Up Foot Contacts", default=True,  # type: ignore[valid-type]
                               description="Keep feet still while the source's feet are planted (the root moves instead)")
    use_nla: BoolProperty(name="NLA Strips", default=False,  # type: ignore[valid-type]
                          description="Several clips: put each action on an NLA track, one after another")
    action_name: StringProperty(name="Action", description="Name of the new action (default: source->target)")  # type: ignore[valid-type]

    def _target(self, context) -> bpy.types.Object:
        target = _armature(context, self.target, "target") if self.target else context.active_object
        if target is None or target.type != "ARMATURE":
            raise UserInputError("make the target armature active (and select the source), or name them")
        return target

    def _sources(self, context, target) -> list[bpy.types.Object]:
        if self.source:
            sources = [_armature(context, self.source, "source")]
        else:
            sources = [o for o in context.selected_objects if o is not target and o.type == "ARMATURE"]
            if not sources:
                raise UserInputError("select the source armature(s) besides the active target, or choose a clips folder")
        if target in sources:
            raise UserInputError("the source and the target are the same armature")
        return sources

    def _options(self) -> dict:
        return {"in_place": self.in_place, "foot_cleanup": self.foot_cleanup, "ground": self.ground,
                "foot_ik": self.foot_ik}

    @guarded
    def execute(self, context):
        target = self._target(context)
        scene = context.scene
        if self.directory:
            return self._folder(context, target)
        sources = self._sources(context, target)
        start, end = (scene.frame_start, scene.frame_end) if self.use_scene_range else (self.frame_start, self.frame_end)
        if end < start:
            raise UserInputError(f"empty frame range {start}..{end}")
        done = []
        for k, source in enumerate(sources):
            name = self.action_name if (self.action_name and len(sources) == 1) else f"{source.name}->{target.name}"
            s = retarget_onto(source, target, start, end, name=name, **self._options())
            done.append((source.name, s))
            progress(context, (k + 1) / len(sources))
        return self._finish(target, done, [])

    def _folder(self, context, target):
        files = clip_files(self.directory)
        done, skipped = [], []
        for k, path in enumerate(files):
            made = []
            try:
                source, made = import_clip(path)
                rng = armature_io.action_frame_range(source)
                if rng is None:
                    raise UserInputError(f"{path.name} has no animation")
                s = retarget_onto(source, target, rng[0], rng[1], name=f"{path.stem}->{target.name}", **self._options())
                done.append((path.name, s))
            except UserInputError as exc:
                skipped.append(f"{path.name} ({exc})")
            finally:
                remove_data(made)
            progress(context, (k + 1) / len(files))
        if not done:
            raise UserInputError(f"no clip in {self.directory} could be retargeted: {'; '.join(skipped)}")
        return self._finish(target, done, skipped)

    def _finish(self, target, done, skipped):
        if self.use_nla and len(done) > 1:
            stack_nla(target, [bpy.data.actions[s["action"]] for _, s in done])
        if len(done) == 1 and not skipped:
            name, s = done[0]
            self.report({"WARNING"} if s["unmapped"] else {"INFO"}, summary_text(s, name, target.name))
            return {"FINISHED"}
        checks = [s["check"]["median_deg"] for _, s in done if "check" in s]
        floor = [s["floor_error_m"] for _, s in done if "floor_error_m" in s]
        msg = (f"Retargeted {len(done)} clips onto {target.name} ({done[0][1]['kind']}): "
               f"{', '.join(s['action'] for _, s in done)}")
        if checks:
            msg += f"; bones within {max(checks):.1f} deg median in Blender's evaluation"
        if floor:
            msg += f"; feet within {100 * max(floor):.1f} cm of the source's contacts"
        if self.use_nla and len(done) > 1:
            msg += "; stacked as NLA strips"
        if skipped:
            msg += f"; skipped: {'; '.join(skipped)}"
        self.report({"WARNING"} if skipped else {"INFO"}, msg)
        return {"FINISHED"}


class LATENTHUMAN_OT_retarget_folder(bpy.types.Operator):
    """Choose a folder of BVH/FBX clips and bake each onto the active armature as its own action"""

    bl_idname = "latenthuman.retarget_folder"
    bl_label = "Retarget Clips Folder"
    bl_options = {"REGISTER", "UNDO"}

    directory: StringProperty(subtype="DIR_PATH")  # type: ignore[valid-type]
    use_nla: BoolProperty(name="NLA Strips", default=True,  # type: ignore[valid-type]
                          description="Put each clip's action on an NLA track, one after another")

    def invoke(self, context, event):
        context.window_manager.fileselect_add(self)
        return {"RUNNING_MODAL"}

    @guarded
    def execute(self, context):
        target = _active_armature(context)
        try:
            return bpy.ops.latenthuman.retarget(target=target.name, directory=self.directory, use_nla=self.use_nla)
        except RuntimeError as exc:  # the retarget's own report, already one line
            raise UserInputError(str(exc).strip().removeprefix("Error: ")) from None


class LATENTHUMAN_OT_auto_map_bones(bpy.types.Operator):
    """Fill the active armature's bone map from its bone names (and hierarchy), for editing"""

    bl_idname = "latenthuman.auto_map_bones"
    bl_label = "Auto Map Bones"
    bl_options = {"REGISTER", "UNDO"}

    @guarded
    def execute(self, context):
        obj = _active_armature(context)
        mapping, how = automatic_bone_map_detail(obj)
        store_bone_map(obj, mapping)
        lacking = missing_joints(mapping)
        shape = [j for j in JOINT_NAMES if how.get(j) == "shape"]
        self.report({"WARNING" if lacking or shape else "INFO"}, f"Mapped {len(mapping)} of 24 joints on {obj.name}"
                    + (f"; from the hierarchy's shape, not names (check them): {', '.join(shape)}" if shape else "")
                    + (f"; not found: {', '.join(lacking)}" if lacking else ""))
        return {"FINISHED"}


class LATENTHUMAN_OT_save_bone_map(JsonFileOperator, bpy.types.Operator):
    """Save the active armature's bone map as a JSON preset"""

    bl_idname = "latenthuman.save_bone_map"
    bl_label = "Save Bone Map"
    bl_options = {"REGISTER"}

    @guarded
    def execute(self, context):
        obj = _active_armature(context)
        path = self.output_path()
        mapping = bone_map(obj)
        save_preset(path, mapping, rig=obj.name)
        self.report({"INFO"}, f"Saved {len(mapping)} mapped joints of {obj.name} to {path}")
        return {"FINISHED"}


class LATENTHUMAN_OT_load_bone_map(JsonFileOperator, bpy.types.Operator):
    """Load a JSON bone-map preset onto the active armature"""

    bl_idname = "latenthuman.load_bone_map"
    bl_label = "Load Bone Map"
    bl_options = {"REGISTER", "UNDO"}

    @guarded
    def execute(self, context):
        obj = _active_armature(context)
        mapping = load_preset(bpy.path.abspath(self.filepath))
        absent = [b for b in mapping.values() if b not in obj.data.bones]
        if absent:
            raise UserInputError(f"{obj.name} has no bones named {absent[:5]}; the preset is for another rig")
        store_bone_map(obj, mapping)
        self.report({"INFO"}, f"Loaded {len(mapping)} mapped joints onto {obj.name}")
        return {"FINISHED"}


CLASSES = (LATENTHUMAN_OT_retarget, LATENTHUMAN_OT_retarget_folder, LATENTHUMAN_OT_auto_map_bones,
           LATENTHUMAN_OT_save_bone_map, LATENTHUMAN_OT_load_bone_map)
