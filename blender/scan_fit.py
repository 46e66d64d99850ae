"""Fit to Scan as functions (the operator, the demo): the work of fitting a scan object, and the fitted body it
leaves in the scene with both heat maps and the report's figures on the armature."""

from __future__ import annotations

from . import bodies
from .body_edits import make_active
from .model_cache import checkpoint_file_id, get_bundle
from .scene_clouds import body_to_scan, heat_map, scan_points


def fit_job(context, scan, cfg):
    """Read ``scan`` (world space, with faces) on the main thread: (work(progress) -> FitResult, the scan's world
    points). ``work`` touches no Blender data, so it may run in a worker thread."""
    from ..core.fitting.fit import fit

    pts, normals, faces = scan_points(context, scan, with_faces=True)
    bundle = get_bundle(context)
    return (lambda progress: fit(bundle, pts, normals, cfg, progress, faces=faces)), pts


def add_fitted_body(context, scan, res, scan_world, resolution: int = 128, topology: str = "TEMPLATE",
                    with_heat_maps: bool = True):
    """The fitted body ``res`` as a new body named after the scan (scaled when the scan is in cm/mm), selected and
    active; heat maps on the scan (scan -> body) and the body (body -> scan); the report's figures as properties."""
    from ..core.io.codes import BodyCodes

    bundle = get_bundle(context)
    codes = BodyCodes(res.shape_code, res.joints, res.joint_latent, source=f"fit:{scan.name}",
                      checkpoint=checkpoint_file_id(bundle)).validate()
    mesh = bodies.canonical_mesh(bundle, codes, resolution, topology)
    arm = bodies.create_body(context, f"{scan.name}_body", codes, mesh.vertices, mesh.faces, mesh.weights,
                             uvs=mesh.uvs)
    if res.scale_to_m != 1.0:  # the fit is in metres in world space; a scan in cm/mm gets a scaled body object
        arm.scale = (1 / res.scale_to_m,) * 3
    bodies.write_theta(arm, res.theta, res.root)
    if with_heat_maps and scan.type == "MESH" and len(scan.data.vertices) == len(res.residuals_m):
        heat_map(scan, res.residuals_m)
    make_active(context, arm)
    r = res.report
    if with_heat_maps:  # the other side: how far each body vertex is from the scan
        dist = body_to_scan(context, bodies.body_mesh(arm), scan_world) * res.scale_to_m  # metres
        heat_map(bodies.body_mesh(arm), dist)
    for key in ("d_s2m_m", "d_s2m_median_m", "d_m2s_median_m", "shape_radius_relative", "bone_asymmetry"):
        if r.get(key) is not None:
            arm[f"latenthuman_fit_{key}"] = float(r[key])
    arm["latenthuman_fit_poor"] = bool(r["poor_fit"])
    arm["latenthuman_fit_threads"] = int(r.get("threads", 0))
    return arm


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
