"""The N-panel tab "LatentHuman" with sub-panels Body, Fit, and Pose & Motion."""

from __future__ import annotations

import bpy

from ..core.dependencies import missing


def _active_body(context: bpy.types.Context):
    obj = context.active_object
    if obj is not None and obj.type == "ARMATURE" and obj.latenthuman.is_body:
        return obj
    return None


class LATENTHUMAN_PT_main(bpy.types.Panel):
    bl_label = "LatentHuman"
    bl_idname = "LATENTHUMAN_PT_main"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "LatentHuman"

    def draw(self, context: bpy.types.Context) -> None:
        layout = self.layout
        lacking = missing()
        if lacking:
            box = layout.box()
            box.alert = True
            box.label(text="Missing: " + ", ".join(lacking), icon="ERROR")
            box.label(text="Install them from the add-on preferences")
            box.operator("latenthuman.check_dependencies", icon="FILE_REFRESH")
        body = _active_body(context)
        layout.label(text=f"Active body: {body.name}" if body else "No body selected", icon="ARMATURE_DATA")


class _SubPanel:
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "LatentHuman"
    bl_parent_id = "LATENTHUMAN_PT_main"


class LATENTHUMAN_PT_body(_SubPanel, bpy.types.Panel):
    bl_label = "Body"
    bl_idname = "LATENTHUMAN_PT_body"

    def draw(self, context: bpy.types.Context) -> None:
        settings = context.scene.latenthuman
        col = self.layout.column()
        col.prop(settings, "shape_source")
        col.prop(settings, "resolution")


class LATENTHUMAN_PT_fit(_SubPanel, bpy.types.Panel):
    bl_label = "Fit"
    bl_idname = "LATENTHUMAN_PT_fit"

    def draw(self, context: bpy.types.Context) -> None:
        self.layout.prop(context.scene.latenthuman, "heat_map")


class LATENTHUMAN_PT_pose_motion(_SubPanel, bpy.types.Panel):
    bl_label = "Pose & Motion"
    bl_idname = "LATENTHUMAN_PT_pose_motion"

    def draw(self, context: bpy.types.Context) -> None:
        body = _active_body(context)
        self.layout.label(text="Pose the body's bones; rotations are SMPL parameters")
        if body is None:
            self.layout.label(text="Select a LatentHuman body", icon="INFO")


CLASSES: tuple[type, ...] = (
    LATENTHUMAN_PT_main,
    LATENTHUMAN_PT_body,
    LATENTHUMAN_PT_fit,
    LATENTHUMAN_PT_pose_motion,
)
