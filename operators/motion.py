"""AMASS-style motion import and export on a body's armature."""

from __future__ import annotations

from pathlib import Path

import bpy
import numpy as np
import torch

from ..core.codes import write_npz
from ..core.errors import UserInputError
from ..core.frames import amass_trans_to_root, project_pose_to_smpl, root_to_amass_trans, smpl_pose_to_project
from ..latenthuman_addon import bodies
from .common import NpzFileOperator, guarded


def read_amass(path: str) -> tuple[np.ndarray, np.ndarray, float]:
    """(SMPL-frame poses (T, 24, 3), trans (T, 3), fps) from an AMASS-style .npz."""
    p = Path(path)
    if not p.is_file():
        raise UserInputError(f"{path} does not exist")
    try:
        with np.load(p, allow_pickle=False) as z:
            files = set(z.files)
            if "poses" not in files:
                raise UserInputError(f"{p.name} has no 'poses' array (not an AMASS-style motion)")
            poses = np.asarray(z["poses"], dtype=np.float64)
            trans = np.asarray(z["trans"], dtype=np.float64) if "trans" in files else np.zeros((len(poses), 3))
            fps_key = next((k for k in ("mocap_framerate", "mocap_frame_rate") if k in files), None)
            fps = float(z[fps_key]) if fps_key else 30.0
    except UserInputError:
        raise
    except Exception as exc:  # zipfile.BadZipFile, OSError, ValueError ...: a damaged file of any kind
        raise UserInputError(f"{p.name} is not a readable .npz file ({type(exc).__name__}: {exc})") from exc
    if poses.ndim != 2 or poses.shape[1] not in (72, 156, 165) or len(poses) == 0:
        raise UserInputError(f"{p.name}: 'poses' has shape {poses.shape}; expected (T, 72) or (T, 156)")
    if trans.shape != (len(poses), 3):
        raise UserInputError(f"{p.name}: 'trans' has shape {trans.shape}; expected ({len(poses)}, 3)")
    if not (np.isfinite(poses).all() and np.isfinite(trans).all()) or fps <= 0:
        raise UserInputError(f"{p.name} holds NaN/inf values or a non-positive frame rate")
    body = poses[:, :66].reshape(-1, 22, 3)
    hands = np.zeros((len(poses), 2, 3))
    if poses.shape[1] == 72:
        hands = poses[:, 66:72].reshape(-1, 2, 3)
    return np.concatenate([body, hands], axis=1), trans, fps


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
        smpl = project_pose_to_smpl(torch.from_numpy(theta), world="amass")
        trans = root_to_amass_trans(torch.from_numpy(root), smpl).numpy()
        codes = bodies.codes_of(arm)
        fps = scene.render.fps / scene.render.fps_base
        write_npz(path, poses=smpl.numpy().reshape(len(theta), 72).astype(np.float32), trans=trans.astype(np.float32),
                  mocap_framerate=np.float32(fps), latenthuman_shape_code=codes.shape_code,
                  latenthuman_joints=codes.joints)
        self.report({"INFO"}, f"Exported {len(theta)} frames of {arm.name} to {path}")
        return {"FINISHED"}


CLASSES = (LATENTHUMAN_OT_import_smpl_motion, LATENTHUMAN_OT_export_smpl_motion)
