"""AMASS-style motion import and export on a body's armature."""

from __future__ import annotations

from pathlib import Path

import bpy
import torch

from ..blender import bodies
from ..core.errors import UserInputError
from ..core.io.amass import read_amass, write_amass
from ..core.io.frames import amass_trans_to_root, smpl_pose_to_project
from .common import NpzFileOperator, guarded


class LATENTHUMAN_OT_import_smpl_motion(NpzFileOperator, bpy.types.Operator):
    """Import an AMASS-style .npz motion onto the selected body (SMPL to project frame, keyed in bulk)"""

    bl_idname = "latenthuman.import_smpl_motion"
    bl_label = "Import SMPL Motion (.npz)"
    bl_options = {"REGISTER", "UNDO"}

    @guarded
    def execute(self, context):
        arm = bodies.require_active_body(context, "to receive the motion")
        smpl, trans, fps = read_amass(bpy.path.abspath(self.filepath))
        smpl_t = torch.from_numpy(smpl)
        theta = smpl_pose_to_project(smpl_t, world="amass").numpy()
        root = amass_trans_to_root(torch.from_numpy(trans), smpl_t).numpy()
        scene = context.scene
        start = scene.frame_start
        action = bodies.key_motion(arm, theta, root, start, Path(self.filepath).stem)
        scene.render.fps = max(1, int(round(fps)))
        scene.render.fps_base = scene.render.fps / fps
        scene.frame_end = start + len(theta) - 1
        self.report({"INFO"}, f"Imported {len(theta)} frames at {fps:g} fps onto {arm.name} (action {action.name})")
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
