"""AMASS-style motion import and export on a body's armature."""

from __future__ import annotations

import bpy

from ..blender import bodies
from ..blender.body_edits import import_amass_motion
from ..core.errors import UserInputError
from ..core.io.amass import write_amass
from .common import NpzFileOperator, guarded


class LATENTHUMAN_OT_import_smpl_motion(NpzFileOperator, bpy.types.Operator):
    """Import an AMASS-style .npz motion onto the selected body (SMPL to project frame, keyed in bulk)"""

    bl_idname = "latenthuman.import_smpl_motion"
    bl_label = "Import SMPL Motion (.npz)"
    bl_options = {"REGISTER", "UNDO"}

    @guarded
    def execute(self, context):
        arm = bodies.require_active_body(context, "to receive the motion")
        action, frames, fps = import_amass_motion(context.scene, arm, self.filepath)
        self.report({"INFO"}, f"Imported {frames} frames at {fps:g} fps onto {arm.name} (action {action.name})")
        return {"FINISHED"}


class LATENTHUMAN_OT_export_smpl_motion(NpzFileOperator, bpy.types.Operator):
    """Export the selected body's motion over the scene's frame range as an AMASS-style .npz"""

    bl_idname = "latenthuman.export_smpl_motion"
    bl_label = "Export SMPL Motion (.npz)"
    bl_options = {"REGISTER"}

    @guarded
    def execute(self, context):
        arm = bodies.require_active_body(context)
        path = self.output_path()
        scene = context.scene
        if scene.frame_end < scene.frame_start:
            raise UserInputError("the scene's frame range is empty")
        theta, root = bodies.sample_motion(arm, scene.frame_start, scene.frame_end)
        codes = bodies.codes_of(arm)
        write_amass(path, theta, root, scene.render.fps / scene.render.fps_base,
                    latenthuman_shape_code=codes.shape_code, latenthuman_joints=codes.joints)
        self.report({"INFO"}, f"Exported {len(theta)} frames of {arm.name} to {path}")
        return {"FINISHED"}


CLASSES = (LATENTHUMAN_OT_import_smpl_motion, LATENTHUMAN_OT_export_smpl_motion)
