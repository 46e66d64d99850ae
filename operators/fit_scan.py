"""``latenthuman.fit_scan``: fit a new body to the active mesh or point-cloud object."""

from __future__ import annotations

import bpy
from bpy.props import BoolProperty, EnumProperty, FloatProperty, IntProperty

from ..blender import bodies
from ..blender.bodies import TOPOLOGIES, canonical_mesh
from ..blender.model_cache import checkpoint_file_id, get_bundle
from ..blender.scene_clouds import body_to_scan, heat_map, scan_points
from ..core.errors import UserInputError
from ..core.fitting.fit import FitConfig, fit
from ..core.io.codes import BodyCodes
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
        pts, normals, faces = scan_points(context, self._scan, with_faces=True)
        self._scan_world = pts
        bundle = get_bundle(context)
        cfg = self._config(context)
        return lambda progress: fit(bundle, pts, normals, cfg, progress, faces=faces)

    def finish(self, context, res):
        return self._finish(context, self._scan, res)

    def _finish(self, context, scan, res):
        bundle = get_bundle(context)
        codes = BodyCodes(res.shape_code, res.joints, res.joint_latent, source=f"fit:{scan.name}",
                          checkpoint=checkpoint_file_id(bundle)).validate()
        mesh = canonical_mesh(bundle, codes, self.resolution, self.body_mesh)
        arm = bodies.create_body(context, f"{scan.name}_body", codes, mesh.vertices, mesh.faces, mesh.weights,
                                 uvs=mesh.uvs)
        # the fit is in metres in world space; a scan in cm/mm gets a scaled body object
        if res.scale_to_m != 1.0:
            arm.scale = (1 / res.scale_to_m,) * 3
        bodies.write_theta(arm, res.theta, res.root)
        if self.heat_map and scan.type == "MESH" and len(scan.data.vertices) == len(res.residuals_m):
            heat_map(scan, res.residuals_m)
        for o in context.selected_objects:
            o.select_set(False)
        arm.select_set(True)
        context.view_layer.objects.active = arm
        r = res.report
        if self.heat_map:  # the other side: how far each body vertex is from the scan
            dist = body_to_scan(context, bodies.body_mesh(arm), self._scan_world) * res.scale_to_m  # metres
            heat_map(bodies.body_mesh(arm), dist)
        for key in ("d_s2m_m", "d_s2m_median_m", "d_m2s_median_m", "shape_radius_relative", "bone_asymmetry"):
            if r.get(key) is not None:
                arm[f"latenthuman_fit_{key}"] = float(r[key])
        arm["latenthuman_fit_poor"] = bool(r["poor_fit"])
        arm["latenthuman_fit_threads"] = int(r.get("threads", 0))
        level = {"WARNING"} if r["poor_fit"] else {"INFO"}
        self.report(level, fit_summary(arm.name, r))
        return {"FINISHED"}


def fit_summary(name: str, r: dict) -> str:
    """One status-bar line: both distances, the free-space figure, plausibility, the scale used."""
    parts = [f"Fitted {name}: scan to body {r['d_s2m_median_m'] * 1000:.1f} mm (median)"]
    if r.get("d_m2s_median_m") is not None:
        parts.append(f"body to scan {r['d_m2s_median_m'] * 1000:.1f} mm")
    if "occluded_fraction" in r:
        parts.append(f"{100 * r['occluded_fraction']:.0f} % of the view hidden by the body")
    if "outside_silhouette_fraction" in r:
        parts.append(f"{100 * r['outside_silhouette_fraction']:.0f} % of the seen body outside the silhouette")
    if "outside_fraction" in r:
        parts.append(f"{100 * r['outside_fraction']:.0f} % of the body outside the scan")
    if r.get("person") is not None:
        parts.append(f"{r['person_moved_mm']:.1f} mm from person {r['person']}'s own shape")
    parts.append("plausible" if r["plausible"] else "NOT a plausible body")
    if r["scale_to_m"] != 1.0:
        parts.append(f"scale {r['units']} (x{r['scale_to_m']:g} to metres)")
    if r["supports"]["planes"]:
        parts.append(f"{len(r['supports']['planes'])} flat props ignored")
    threads = r.get("threads")
    parts.append(f"{r['seconds']:.0f} s" + (f" on {threads} thread{'s' if threads != 1 else ''}" if threads else ""))
    text = ", ".join(parts)
    if r["poor_fit"]:
        text += ". The fit looks poor: " + "; ".join(r["poor_fit_reasons"])
    return text


CLASSES = (LATENTHUMAN_OT_fit_scan,)
