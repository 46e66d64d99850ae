"""``latenthuman.fit_scan``: fit a new body to the active mesh or point-cloud object."""

from __future__ import annotations

import bpy
import numpy as np
from bpy.props import BoolProperty, EnumProperty, IntProperty

from ..core.codes import BodyCodes
from ..core.errors import UserInputError
from ..core.fit import FitCancelled, FitConfig, fit
from ..latenthuman_addon import bodies
from ..latenthuman_addon.model_cache import get_bundle
from .body import canonical_mesh
from .common import WorkerOperator

MAX_SCAN_VERTICES = 5_000_000


def scan_points(context, obj, with_faces: bool = False):
    """World-space points (and normals when the object has faces) of a mesh or point cloud;
    with ``with_faces`` also its triangles (indices into the points) or None."""
    if obj is None:
        raise UserInputError("select the scan (a mesh or point-cloud object) and make it active")
    depsgraph = context.evaluated_depsgraph_get()
    ev = obj.evaluated_get(depsgraph)
    mw = np.array(obj.matrix_world)
    faces = None
    if obj.type == "MESH":
        me = ev.data
        n = len(me.vertices)
        if n == 0:
            raise UserInputError(f"{obj.name} has no vertices")
        if n > MAX_SCAN_VERTICES:
            raise UserInputError(f"{obj.name} has {n:,} vertices; decimate it below {MAX_SCAN_VERTICES:,} first")
        co = np.empty(n * 3, dtype=np.float32)
        me.vertices.foreach_get("co", co)
        pts = co.reshape(-1, 3).astype(np.float64)
        normals = None
        if len(me.polygons):
            nrm = np.empty(n * 3, dtype=np.float32)
            me.vertex_normals.foreach_get("vector", nrm)
            normals = nrm.reshape(-1, 3) @ np.linalg.inv(mw[:3, :3])  # inverse transpose, row vectors
            if with_faces:
                me.calc_loop_triangles()
                tri = np.empty(len(me.loop_triangles) * 3, dtype=np.int32)
                me.loop_triangles.foreach_get("vertices", tri)
                faces = tri.reshape(-1, 3).astype(np.int64)
                if np.linalg.det(mw[:3, :3]) < 0:  # a mirrored object: keep the faces' outward winding
                    faces = faces[:, ::-1]
    elif obj.type == "POINTCLOUD":
        n = len(ev.data.points)
        if n == 0:
            raise UserInputError(f"{obj.name} has no points")
        co = np.empty(n * 3, dtype=np.float32)
        ev.data.attributes["position"].data.foreach_get("vector", co)
        pts, normals = co.reshape(-1, 3).astype(np.float64), None
    else:
        raise UserInputError(f"{obj.name} is a {obj.type.lower()}; Fit to Scan needs a mesh or point cloud")
    world = pts @ mw[:3, :3].T + mw[:3, 3]
    return (world, normals, faces) if with_faces else (world, normals)


def _heat_map(obj, residuals: np.ndarray, limit_m: float = 0.02) -> None:
    """Per-vertex colour: blue (on the other surface) to red (``limit_m`` or farther)."""
    me = obj.data
    t = np.clip(residuals / limit_m, 0, 1)
    colour = np.stack([t, 1 - np.abs(2 * t - 1), 1 - t, np.ones_like(t)], axis=1).astype(np.float32)
    attr = me.color_attributes.get("LatentHuman distance") or me.color_attributes.new(
        "LatentHuman distance", "FLOAT_COLOR", "POINT")
    attr.data.foreach_set("color", colour.reshape(-1))
    me.color_attributes.active_color = attr


class LATENTHUMAN_OT_fit_scan(WorkerOperator, bpy.types.Operator):
    """Fit a LatentHuman body (shape and pose) to the active scan object"""

    bl_idname = "latenthuman.fit_scan"
    bl_label = "Fit to Scan"
    bl_options = {"REGISTER", "UNDO"}
    busy_label = "fitting"
    cancelled_error = FitCancelled

    units: EnumProperty(  # type: ignore[valid-type]
        name="Units", items=(("auto", "Auto", "From the scan's size"), ("m", "Metres", ""), ("cm", "Centimetres", ""),
                             ("mm", "Millimetres", "")), default="auto")
    up_axis: EnumProperty(  # type: ignore[valid-type]
        name="Up", items=(("z", "Z", "Blender's up: Blender's importers bring scans in Z up"),
                          ("auto", "Auto", "Detect from the scan's shape (a depth-sensor cloud in camera "
                                           "coordinates: its -Y)"),
                          ("y", "Y", ""), ("-z", "-Z", ""), ("-y", "-Y", ""), ("x", "X", ""), ("-x", "-X", "")),
        default="z")
    heat_map: BoolProperty(name="Distance Heat-map", default=True)  # type: ignore[valid-type]
    resolution: IntProperty(name="Resolution", default=128, min=16, max=1024)  # type: ignore[valid-type]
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

    def _config(self, context) -> FitConfig:
        viewpoint = self.viewpoint
        if viewpoint == "camera":
            cam = context.scene.camera
            if cam is None:
                raise UserInputError("the scene has no camera; add one or choose another Viewpoint")
            viewpoint = ",".join(f"{x:.6f}" for x in cam.matrix_world.translation)
        return FitConfig(units=self.units, up_axis=self.up_axis, seed=self.seed, mesh_resolution=self.resolution,
                         pose_space=self.pose_space, remove_supports=self.ignore_props, viewpoint=viewpoint)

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
        codes = BodyCodes(res.shape_code, res.joints, res.joint_latent, source=f"fit:{scan.name}").validate()
        mesh = canonical_mesh(bundle, codes, self.resolution)
        arm = bodies.create_body(context, f"{scan.name}_body", codes, mesh.vertices, mesh.faces, mesh.weights)
        # the fit is in metres in world space; a scan in cm/mm gets a scaled body object
        if res.scale_to_m != 1.0:
            arm.scale = (1 / res.scale_to_m,) * 3
        bodies.write_theta(arm, res.theta, res.root)
        if self.heat_map and scan.type == "MESH" and len(scan.data.vertices) == len(res.residuals_m):
            _heat_map(scan, res.residuals_m)
        for o in context.selected_objects:
            o.select_set(False)
        arm.select_set(True)
        context.view_layer.objects.active = arm
        r = res.report
        if self.heat_map:  # the other side: how far each body vertex is from the scan
            dist = _body_to_scan(context, bodies.body_mesh(arm), self._scan_world) * res.scale_to_m  # metres
            _heat_map(bodies.body_mesh(arm), dist)
        for key in ("d_s2m_m", "d_s2m_median_m", "d_m2s_median_m", "shape_radius_relative", "bone_asymmetry"):
            if r.get(key) is not None:
                arm[f"latenthuman_fit_{key}"] = float(r[key])
        arm["latenthuman_fit_poor"] = bool(r["poor_fit"])
        level = {"WARNING"} if r["poor_fit"] else {"INFO"}
        self.report(level, fit_summary(arm.name, r))
        return {"FINISHED"}


def _body_to_scan(context, mesh_obj, scan_world: np.ndarray) -> np.ndarray:
    """Per body-mesh vertex: distance (world units) of the posed, evaluated body to the nearest scan point."""
    from scipy.spatial import cKDTree

    ev = mesh_obj.evaluated_get(context.evaluated_depsgraph_get())
    n = len(ev.data.vertices)
    co = np.empty(n * 3, dtype=np.float32)
    ev.data.vertices.foreach_get("co", co)
    mw = np.array(mesh_obj.matrix_world)
    world = co.reshape(-1, 3) @ mw[:3, :3].T + mw[:3, 3]
    finite = scan_world[np.isfinite(scan_world).all(1)]
    return cKDTree(finite).query(world)[0]


def fit_summary(name: str, r: dict) -> str:
    """One status-bar line: both distances, the free-space figure, plausibility, the scale used."""
    parts = [f"Fitted {name}: scan to body {r['d_s2m_median_m'] * 1000:.1f} mm (median)"]
    if r.get("d_m2s_median_m") is not None:
        parts.append(f"body to scan {r['d_m2s_median_m'] * 1000:.1f} mm")
    if "occluded_fraction" in r:
        parts.append(f"{100 * r['occluded_fraction']:.0f} % of the view hidden by the body")
    if "outside_fraction" in r:
        parts.append(f"{100 * r['outside_fraction']:.0f} % of the body outside the scan")
    parts.append("plausible" if r["plausible"] else "NOT a plausible body")
    if r["scale_to_m"] != 1.0:
        parts.append(f"scale {r['units']} (x{r['scale_to_m']:g} to metres)")
    if r["supports"]["planes"]:
        parts.append(f"{len(r['supports']['planes'])} flat props ignored")
    parts.append(f"{r['seconds']:.0f} s")
    text = ", ".join(parts)
    if r["poor_fit"]:
        text += ". The fit looks poor: " + "; ".join(r["poor_fit_reasons"])
    return text


CLASSES = (LATENTHUMAN_OT_fit_scan,)
