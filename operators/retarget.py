"""``latenthuman.retarget`` and the bone-map tools (auto map, JSON presets).

Blender data -> arrays (:mod:`latenthuman.latenthuman_addon.armature_io`), the transfer in
:func:`latenthuman.core.retarget.retarget`, keys written back into a new Action.
"""

from __future__ import annotations

import bpy
from bpy.props import BoolProperty, IntProperty, StringProperty

from ..core.bone_mapping import auto_map, load_preset, missing_joints, save_preset
from ..core.errors import UserInputError
from ..core.retarget import direction_errors_deg, retarget
from ..core.skeleton import JOINT_NAMES
from ..latenthuman_addon import armature_io
from .common import JsonFileOperator, guarded


def bone_map(obj: bpy.types.Object, rig=None) -> dict[str, str]:
    """The armature's bone map: the one edited in the UI (stored on the object) if any, else
    the automatic one (names, then the hierarchy's shape). ``rig``: its TargetRig, if read."""
    stored = {item.joint: item.bone for item in obj.latenthuman.bone_map if item.bone}
    if stored:
        bad = [b for b in stored.values() if b not in obj.data.bones]
        if bad:
            raise UserInputError(f"{obj.name}'s bone map names bones it does not have: {bad}; run Auto Map again")
        return stored
    return automatic_bone_map(obj, rig)


def automatic_bone_map(obj: bpy.types.Object, rig=None) -> dict[str, str]:
    """The bone map from the armature's names, then its hierarchy's shape."""
    rig = armature_io.read_target_rig(obj) if rig is None else rig
    return auto_map(rig.names, rig.parents, heads=rig.world_rest()[:, :3, 3])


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


class LATENTHUMAN_OT_retarget(bpy.types.Operator):
    """Bake the selected armature's motion onto the active armature (any humanoid rig) as a new action"""

    bl_idname = "latenthuman.retarget"
    bl_label = "Retarget Motion"
    bl_options = {"REGISTER", "UNDO"}

    source: StringProperty(name="Source", description="Armature to copy from (default: the selected one)")  # type: ignore[valid-type]
    target: StringProperty(name="Target", description="Armature to bake onto (default: the active one)")  # type: ignore[valid-type]
    use_scene_range: BoolProperty(name="Scene Frame Range", default=True)  # type: ignore[valid-type]
    frame_start: IntProperty(name="Start", default=1)  # type: ignore[valid-type]
    frame_end: IntProperty(name="End", default=250)  # type: ignore[valid-type]
    in_place: BoolProperty(name="In Place", description="Drop the horizontal root motion", default=False)  # type: ignore[valid-type]
    foot_cleanup: BoolProperty(name="Clean Up Foot Contacts", default=False)  # type: ignore[valid-type]
    action_name: StringProperty(name="Action", description="Name of the new action (default: source->target)")  # type: ignore[valid-type]

    def _objects(self, context) -> tuple[bpy.types.Object, bpy.types.Object]:
        target = _armature(context, self.target, "target") if self.target else context.active_object
        if target is None or target.type != "ARMATURE":
            raise UserInputError("make the target armature active (and select the source), or name them")
        if self.source:
            source = _armature(context, self.source, "source")
        else:
            others = [o for o in context.selected_objects if o is not target and o.type == "ARMATURE"]
            if len(others) != 1:
                raise UserInputError(f"select exactly one source armature besides the active target ({len(others)} selected)")
            source = others[0]
        if source is target:
            raise UserInputError("the source and the target are the same armature")
        return source, target

    @guarded
    def execute(self, context):
        source, target = self._objects(context)
        scene = context.scene
        start, end = (scene.frame_start, scene.frame_end) if self.use_scene_range else (self.frame_start, self.frame_end)
        if end < start:
            raise UserInputError(f"empty frame range {start}..{end}")
        motion = armature_io.read_source_motion(source, start, end)
        rig = armature_io.read_target_rig(target)
        smap, tmap = bone_map(source), bone_map(target, rig)
        lacking = [j for j in ("pelvis", "left_hip", "right_hip") if j not in tmap]
        if lacking:
            raise UserInputError(f"{target.name} does not look humanoid: no bones found for {', '.join(lacking)} "
                                 "(map them in the Retarget panel)")
        res = retarget(motion, smap, rig, tmap, in_place=self.in_place, foot_cleanup=self.foot_cleanup)
        errors = direction_errors_deg(motion, smap, rig, tmap, res.pose_world)
        name = self.action_name or f"{source.name}->{target.name}"
        action = armature_io.bake_action(target, rig, res, start, name)
        worst = max(errors.values()) if errors else float("nan")
        action["latenthuman_max_direction_error_deg"] = worst
        unmapped = missing_joints({j: b for j, b in tmap.items() if j in smap})
        msg = (f"Retargeted {len(res.basis)} frames from {source.name} onto {target.name} as '{action.name}': "
               f"{len(res.keyed)} bones keyed, bone directions within {worst:.1f} deg, root x{res.scale:.2f}")
        switched = list(action["latenthuman_switched_to_quaternion"])
        if switched:
            msg += f"; {len(switched)} axis-angle bones switched to quaternions"
        if unmapped:
            self.report({"WARNING"}, msg + f"; not mapped (left at rest): {', '.join(unmapped)}")
        else:
            self.report({"INFO"}, msg)
        return {"FINISHED"}


class LATENTHUMAN_OT_auto_map_bones(bpy.types.Operator):
    """Fill the active armature's bone map from its bone names (and hierarchy), for editing"""

    bl_idname = "latenthuman.auto_map_bones"
    bl_label = "Auto Map Bones"
    bl_options = {"REGISTER", "UNDO"}

    @guarded
    def execute(self, context):
        obj = _active_armature(context)
        mapping = automatic_bone_map(obj)
        store_bone_map(obj, mapping)
        lacking = missing_joints(mapping)
        self.report({"WARNING" if lacking else "INFO"}, f"Mapped {len(mapping)} of 24 joints on {obj.name}"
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


CLASSES = (LATENTHUMAN_OT_retarget, LATENTHUMAN_OT_auto_map_bones, LATENTHUMAN_OT_save_bone_map,
           LATENTHUMAN_OT_load_bone_map)
