"""``latenthuman.track_sequence``: a point-cloud sequence -> an action on a body's armature
(paper section 4.5 through :func:`latenthuman.core.fitting.fit.track`)."""

from __future__ import annotations

from pathlib import Path

import bpy
import numpy as np
from bpy.props import BoolProperty, EnumProperty, IntProperty, StringProperty

from ..blender import bodies
from ..blender.scene_clouds import scan_points
from ..blender.tracking import MarkerWork, key_tracking, markers_job, tracking_job
from ..core.errors import UserInputError
from ..core.io.scans import read_cloud_folder
from .common import WorkerOperator


class LATENTHUMAN_OT_track_sequence(WorkerOperator, bpy.types.Operator):
    """Track a point-cloud sequence with the active body's shape and key the motion on its armature"""

    bl_idname = "latenthuman.track_sequence"
    bl_label = "Track Sequence"
    bl_options = {"REGISTER", "UNDO"}
    busy_label = "tracking"

    frames_from: EnumProperty(  # type: ignore[valid-type]
        name="Frames", items=(
            ("FOLDER", "Folder", "One PLY/OBJ/PCD/NPY file per frame, in name order"),
            ("OBJECTS", "Selected Objects", "The selected mesh or point-cloud objects, one per frame, in name order"),
            ("ANIMATED", "Animated Object", "The selected mesh evaluated at every frame of the scene range"),
            ("MARKERS", "Mocap Markers", "Optical markers: a C3D file, an AMASS .npz with marker_data (or a (T, M, 3) "
                                         ".npy), tracked as points taped to the skin")),
        default="FOLDER")
    # not remembered between runs: the panel's buttons ask for them each time (a script passes them)
    directory: StringProperty(name="Folder", subtype="DIR_PATH", options={"SKIP_SAVE"})  # type: ignore[valid-type]
    marker_file: StringProperty(name="Marker File", subtype="FILE_PATH",  # type: ignore[valid-type]
                                options={"SKIP_SAVE"})
    #: what the file browser chose (the panel's buttons open it when no folder or marker file is set)
    filepath: StringProperty(subtype="FILE_PATH", options={"HIDDEN", "SKIP_SAVE"})  # type: ignore[valid-type]
    filter_glob: StringProperty(default="*.npz;*.c3d;*.npy;*.ply;*.obj;*.pcd",  # type: ignore[valid-type]
                                options={"HIDDEN"})
    fit_body: BoolProperty(  # type: ignore[valid-type]
        name="Body from the Markers",
        description="Fit the body's shape and skeleton to the markers before tracking (a few minutes; the armature "
                    "takes them) instead of keeping the active body's. Not yet reliable: 28-85 mm joint error on "
                    "held-out people, against 7-14 mm with the shape of a scan of the person", default=False)
    frame_start: IntProperty(name="First Frame", description="Frame of the first key (0: the scene's start)",
                             default=0)  # type: ignore[valid-type]
    pose_space: EnumProperty(  # type: ignore[valid-type]
        name="Pose Space", items=(("direct", "6D Rotations", "Rotations per joint (measured most accurate)"),
                                  ("latent", "Pose Prior", "The paper's latent pose space (drifts on poses far "
                                   "from the prior's training motions)"),
                                  ("hybrid", "Prior + Corrections", "The pose prior with small per-joint corrections")),
        default="direct")
    action_name: StringProperty(name="Action", default="tracked")  # type: ignore[valid-type]

    def draw(self, context):
        layout = self.layout
        if self.frames_from == "MARKERS":
            layout.prop(self, "fit_body")
        else:
            layout.prop(self, "pose_space")
        layout.prop(self, "frame_start")
        layout.prop(self, "action_name")

    def _clouds(self, context, arm) -> list[np.ndarray | None]:
        scene = context.scene
        if self.frames_from == "FOLDER":
            folder = Path(bpy.path.abspath(self.directory)) if self.directory else None
            if folder is None or not folder.is_dir():
                raise UserInputError(f"choose a folder of per-frame clouds ({self.directory or 'none chosen'})")
            return read_cloud_folder(folder)  # file coordinates are world coordinates
        others = sorted((o for o in context.selected_objects if o is not arm and o.type in ("MESH", "POINTCLOUD")),
                        key=lambda o: o.name)
        if not others:
            raise UserInputError("select the cloud objects as well as the body (the body active)")
        if self.frames_from == "OBJECTS":
            return [scan_points(context, o)[0] for o in others]
        if len(others) != 1:
            raise UserInputError(f"select one animated object besides the body ({len(others)} selected)")
        current = scene.frame_current
        clouds = []
        try:
            for f in range(scene.frame_start, scene.frame_end + 1):
                scene.frame_set(f)
                clouds.append(scan_points(context, others[0])[0])
        finally:
            scene.frame_set(current)
        return clouds

    def invoke(self, context, event):
        # from the panel: the folder or the marker file chosen in the file browser first (its sidebar shows the
        # options: the first frame, the pose space, Body from the Markers); it then runs the operator
        if not bpy.app.background and (self.frames_from == "FOLDER" and not self.directory
                                       or self.frames_from == "MARKERS" and not self.marker_file):
            context.window_manager.fileselect_add(self)
            return {"RUNNING_MODAL"}
        return super().invoke(context, event)

    def prepare(self, context):
        arm = bodies.require_active_body(context, "to track with (its shape is kept)")
        self._arm = arm
        if self.frames_from == "MARKERS":
            chosen = self.marker_file or self.filepath
            path = Path(bpy.path.abspath(chosen)) if chosen else None
            if path is None or not path.is_file():
                raise UserInputError(f"choose a marker file ({chosen or 'none chosen'})")
            return markers_job(context, arm, path, self.fit_body)
        return tracking_job(context, arm, self._clouds(context, arm), self.pose_space)

    def finish(self, context, res):
        verdict, poor = "", False
        if isinstance(res, MarkerWork):
            if res.codes is not None:  # the body fitted to the markers: the armature takes its shape and skeleton
                from ..blender.body_edits import reshape

                reshape(context, self._arm, res.codes)
                verdict, poor = res.verdict.replace("\n", "; ") + ". ", bool(res.body.poor or res.body.far_markers)
            res = res.track
        msg, attention = key_tracking(self._arm, res, self.frame_start or context.scene.frame_start, self.action_name)
        self.report({"WARNING"} if attention or poor else {"INFO"}, verdict + msg)
        return {"FINISHED"}


CLASSES = (LATENTHUMAN_OT_track_sequence,)
