"""``latenthuman.fit_scan``: fit a new body to the active mesh or point-cloud object."""

from __future__ import annotations

import bpy
from bpy.props import BoolProperty, EnumProperty, FloatProperty, IntProperty

from ..blender.bodies import TOPOLOGIES
from ..blender.scan_fit import add_fitted_body, fit_job, fit_summary
from ..core.errors import UserInputError
from ..core.fitting.config import FitConfig
from .common import WorkerOperator


class LATENTHUMAN_OT_fit_scan(WorkerOperator, bpy.types.Operator):
    """Fit a LatentHuman body (shape and pose) to the active scan object"""

    bl_idname = "latenthuman.fit_scan"
    bl_label = "Fit to Scan"
    bl_options = {"REGISTER", "UNDO"}
    busy_label = "fitting"

    units: EnumProperty(  # type: ignore[valid-type]
        name="Units", items=(("auto", "Auto", "From the scan's size"), ("m", "Metres", ""), ("cm", "Centimetres", ""),
                             ("mm", "Millimetres", "")), default="auto")
    statue_scale: FloatProperty(  # type: ignore[valid-type]
        name="Statue Scale", default=1.0, min=0.1, max=10.0,
        description="A statue's size relative to a person (1.6: larger than life, its head 1.6 times a person's). "
                    "The body is fitted at life size and scaled to the statue")
    up_axis: EnumProperty(  # type: ignore[valid-type]
        name="Up", items=(("z", "Z", "Blender's up: Blender's importers bring scans in Z up"),
                          ("auto", "Auto", "Detect from the scan's shape (a depth-sensor cloud in camera "
                                           "coordinates: its -Y)"),
                          ("y", "Y", ""), ("-z", "-Z", ""), ("-y", "-Y", ""), ("x", "X", ""), ("-x", "-X", "")),
        default="z")
    heat_map: BoolProperty(name="Distance Heat-map", default=True)  # type: ignore[valid-type]
    resolution: IntProperty(name="Resolution", default=128, min=16, max=1024)  # type: ignore[valid-type]
    body_mesh: EnumProperty(name="Body Mesh", items=TOPOLOGIES, default="TEMPLATE")  # type: ignore[valid-type]
    seed: IntProperty(name="Seed", default=0, min=0)  # type: ignore[valid-type]
    ignore_props: BoolProperty(  # type: ignore[valid-type]
        name="Ignore Floor and Props", default=True,
        description="Find floors, pedestals, chairs and stools (large flat patches) and detached objects, and fit "
                    "the person only")
    viewpoint: EnumProperty(  # type: ignore[valid-type]
        name="Viewpoint", items=(("auto", "Auto", "A depth-sensor cloud in camera coordinates is seen from its origin"),
                                 ("none", "None", "A scan from all sides"),
                                 ("camera", "Scene Camera", "The scan is one view seen from the scene's camera")),
        default="auto")
    pose_space: EnumProperty(  # type: ignore[valid-type]
        name="Pose Space", items=(("hybrid", "Prior + Corrections", "The pose prior with small per-joint corrections "
                                   "(measured most accurate)"),
                                  ("latent", "Pose Prior", "The paper's latent pose space (cannot reach every pose)"),
                                  ("direct", "6D Rotations", "Rotations per joint, no prior")),
        default="hybrid")

    person: IntProperty(  # type: ignore[valid-type]
        name="Known Person", default=-1, min=-1,
        description="A person the model knows (an identity added by 'latenthuman finetune': 1000000 and up, or a "
                    "training identity): the fit keeps their shape and skeleton and finds the pose. -1: anyone")

    def _config(self, context) -> FitConfig:
        viewpoint = self.viewpoint
        if viewpoint == "camera":
            cam = context.scene.camera
            if cam is None:
                raise UserInputError("the scene has no camera; add one or choose another Viewpoint")
            viewpoint = ",".join(f"{x:.6f}" for x in cam.matrix_world.translation)
        return FitConfig(units=self.units, up_axis=self.up_axis, seed=self.seed, mesh_resolution=self.resolution,
                         pose_space=self.pose_space, remove_supports=self.ignore_props, viewpoint=viewpoint,
                         statue_scale=self.statue_scale, person=None if self.person < 0 else self.person)

    def prepare(self, context):
        self._scan = context.active_object
        work, self._scan_world = fit_job(context, self._scan, self._config(context))
        return work

    def finish(self, context, res):
        arm = add_fitted_body(context, self._scan, res, self._scan_world, self.resolution, self.body_mesh,
                              self.heat_map)
        self.report({"WARNING"} if res.report["poor_fit"] else {"INFO"}, fit_summary(arm.name, res.report))
        return {"FINISHED"}


CLASSES = (LATENTHUMAN_OT_fit_scan,)
