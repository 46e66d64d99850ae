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


def scan_points(context, obj) -> tuple[np.ndarray, np.ndarray | None]:
    """World-space points (and normals when the object has faces) of a mesh or point cloud."""
    if obj is None:
        raise UserInputError("select the scan (a mesh or point-cloud object) and make it active")
    depsgraph = context.evaluated_depsgraph_get()
    ev = obj.evaluated_get(depsgraph)
    mw = np.array(obj.matrix_world)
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
    return world, normals


def _heat_map(obj, residuals: np.ndarray, limit_m: float = 0.02) -> None:
    """Per-vertex colour: blue (on the body) to red (``limit_m`` or farther)."""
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
        name="Up", items=(("auto", "Auto", "Detect"), ("z", "Z", ""), ("y", "Y", ""), ("-z", "-Z", ""), ("-y", "-Y", ""),
                          ("x", "X", ""), ("-x", "-X", "")), default="auto")
    heat_map: BoolProperty(name="Distance Heat-map", default=True)  # type: ignore[valid-type]
    resolution: IntProperty(name="Resolution", default=128, min=16, max=1024)  # type: ignore[valid-type]
    seed: IntProperty(name="Seed", default=0, min=0)  # type: ignore[valid-type]
    pose_space: EnumProperty(  # type: ignore[valid-type]
        name="Pose Space", items=(("hybrid", "Prior + Corrections", "The pose prior with small per-joint corrections "
                                   "(measured most accurate)"),
                                  ("latent", "Pose Prior", "The paper's latent pose space (cannot reach every pose)"),
                                  ("direct", "6D Rotations", "Rotations per joint, no prior")),
        default="hybrid")

    def _config(self) -> FitConfig:
        return FitConfig(units=self.units, up_axis=self.up_axis, seed=self.seed, mesh_resolution=self.resolution,
                         pose_space=self.pose_space)

    def prepare(self, context):
        self._scan = context.active_object
        pts, normals = scan_points(context, self._scan)
        bundle = get_bundle(context)
        cfg = self._config()
        return lambda progress: fit(bundle, pts, normals, cfg, progress)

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
        arm["latenthuman_fit_d_s2m_m"] = r["d_s2m_m"]
        level = {"WARNING"} if r["poor_fit"] else {"INFO"}
        self.report(level, f"Fitted {arm.name}: D_s2m {r['d_s2m_m'] * 1000:.1f} mm over {r['used_points']} points "
                           f"({r['units']}), {r['seconds']:.0f} s" + ("; the fit looks poor" if r["poor_fit"] else ""))
        return {"FINISHED"}


CLASSES = (LATENTHUMAN_OT_fit_scan,)
