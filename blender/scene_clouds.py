"""Scans in the scene as arrays, and distances painted back on them: the world-space points,
normals and triangles of a mesh or point-cloud object (what Fit to Scan and Track Sequence
read), the per-vertex heat map, and the distance of a posed body to a scan."""

from __future__ import annotations

import numpy as np

from ..core.errors import UserInputError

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


def heat_map(obj, residuals: np.ndarray, limit_m: float = 0.02) -> None:
    """Per-vertex colour: blue (on the other surface) to red (``limit_m`` or farther)."""
    me = obj.data
    t = np.clip(residuals / limit_m, 0, 1)
    colour = np.stack([t, 1 - np.abs(2 * t - 1), 1 - t, np.ones_like(t)], axis=1).astype(np.float32)
    attr = me.color_attributes.get("LatentHuman distance") or me.color_attributes.new(
        "LatentHuman distance", "FLOAT_COLOR", "POINT")
    attr.data.foreach_set("color", colour.reshape(-1))
    me.color_attributes.active_color = attr


def body_to_scan(context, mesh_obj, scan_world: np.ndarray) -> np.ndarray:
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
