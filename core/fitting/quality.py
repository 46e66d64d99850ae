"""Two-sided quality of a fit (docs/fit-a-scan.md, "Reading the report").

A one-sided distance (scan to body, the paper's D_s2m) cannot see a body that is wrong wherever
nothing was observed: an upside-down body behind a depth view, a body swollen beyond a closed
scan. The report therefore measures both directions:

* **scan -> body** over the person's points (props removed): mean, median, 90th percentile;
* **body -> scan** (to the scan's local tangent planes, so that a sparse cloud does not read as
  a distant one) where the scan covers the body: for a complete scan every body vertex inside
  the scan's extent along the body's up axis (a bust covers only the head and shoulders); for a
  depth view the body vertices the camera would see (facing it, not hidden by the body itself,
  inside the observed field of view);
* **free space**: for a depth view, the fraction of observed points the body hides (the camera's
  ray enters the body more than the sensor's error before the point: 1 cm up to 1.8 m, 2.7 cm at
  3 m) and the fraction of the body the camera would see where it saw no person (outside the
  observed silhouette grown by 3 cm, inside the image frame: a body beside the observed points);
  for a closed scan, the fraction of body vertices outside it by more than 1 cm (a body must lie
  inside its clothes).
"""

from __future__ import annotations

import numpy as np
import torch

from ..geometry import point_to_mesh_distance
from ..model.posed_sdf import BodyEvaluator


def root_axis(root_rotation, axis: tuple[float, float, float]) -> np.ndarray:
    """A canonical direction of the body (+Z up, -Y front) in the scan's frame: its root rotation
    (axis-angle) applied to ``axis``."""
    from ..rotations import axis_angle_to_matrix

    rot = torch.as_tensor(np.asarray(root_rotation, dtype=np.float64))
    return axis_angle_to_matrix(rot).numpy() @ np.asarray(axis, dtype=np.float64)


def body_up(theta: np.ndarray) -> np.ndarray:
    """The body's up direction in the scan's frame: its root rotation applied to +Z."""
    return root_axis(theta[0], (0.0, 0.0, 1.0))


def _ray_blocked(ev: BodyEvaluator, camera: np.ndarray, targets: np.ndarray, stop_m: float | np.ndarray = 0.01,
                 step_m: float = 0.01, depth_m: float = 0.005) -> np.ndarray:
    """(N,) whether the segment camera -> each target (ending ``stop_m`` short of it: one for all or one a
    target) passes through the body (SDF below -``depth_m`` somewhere along it, sampled every ``step_m``)."""
    ray = targets - camera
    length = np.linalg.norm(ray, axis=1)
    n_steps = int(np.ceil(length.max() / step_m)) + 1
    t = np.linspace(0.0, 1.0, n_steps)
    blocked = np.zeros(len(targets), dtype=bool)
    for i0 in range(0, len(targets), 512):
        sl = slice(i0, i0 + 512)
        stop = np.broadcast_to(np.asarray(stop_m, dtype=np.float64), length.shape)[sl]
        frac = np.clip(1.0 - stop / np.maximum(length[sl], 1e-6), 0.0, 1.0)
        samples = camera + ray[sl, None, :] * (t[None, :, None] * frac[:, None, None])
        with torch.no_grad():
            s = ev.sdf(torch.from_numpy(samples.reshape(-1, 3)).float()).numpy().reshape(samples.shape[:2])
        blocked[sl] = (s < -depth_m).any(1)
    return blocked


def _to_cloud(tree, cloud: np.ndarray, query: np.ndarray, k: int = 10) -> np.ndarray:
    """Distance from ``query`` points to the surface a cloud samples: to the tangent plane of the
    nearest point (its k neighbours' principal plane) when that point is within 2.5 point
    spacings, else to the point. A sparse scan (1000 points on a body: 4 cm apart) would
    otherwise read as a body 2 cm away from it everywhere (point-to-plane, as in ICP)."""
    spacing = float(np.median(tree.query(cloud[:: max(1, len(cloud) // 2000)], k=2)[0][:, 1]))
    d, i = tree.query(query)
    nbr = cloud[tree.query(cloud[i], k=min(k, len(cloud)))[1]]  # (M, k, 3)
    centred = nbr - nbr.mean(1, keepdims=True)
    normal = np.linalg.eigh(np.einsum("mki,mkj->mij", centred, centred))[1][:, :, 0]
    plane = np.abs(((query - cloud[i]) * normal).sum(1))
    return np.where(d < 2.5 * spacing, plane, d)


def fit_quality(bundle, result, prep, vertices: np.ndarray, max_points: int = 20_000, seed: int = 0
                ) -> tuple[dict, np.ndarray]:
    """(report figures, per-input-vertex distances to the body for the heat-map)."""
    from scipy.spatial import cKDTree

    from ..geometry import inside

    mesh = result.mesh
    rng = np.random.default_rng(seed)
    person = prep.all_points
    sample = person[rng.choice(len(person), min(max_points, len(person)), replace=False)]
    s2m = point_to_mesh_distance(sample, mesh.vertices, mesh.faces)
    finite = np.isfinite(vertices).all(1)
    residuals = point_to_mesh_distance(vertices[finite], mesh.vertices, mesh.faces)
    out = {"d_s2m_m": float(s2m.mean()), "d_s2m_median_m": float(np.median(s2m)),
           "d_s2m_p90_m": float(np.quantile(s2m, 0.9)), "d_s2m_p25_m": float(np.quantile(s2m, 0.25))}
    body = mesh.vertices.astype(np.float64)
    tree = cKDTree(person)
    ev = BodyEvaluator(bundle.sdf, result.shape_code, result.joints, result.theta, result.root)
    if prep.viewpoint is not None:
        cam = prep.viewpoint
        sel = rng.choice(len(sample), min(2000, len(sample)), replace=False)
        # a point counts as hidden when the body lies in front of it by more than the sensor's error there (half its
        # three sigmas and half-step, 1 cm at least): at 3 m a Kinect's points scatter +-2.7 cm about the surface,
        # and a 1 cm margin called 9 % of a well fitted body's frame (joints 12 mm from the truth) hidden
        from .sensor import depth_noise_m

        stop = np.maximum(0.01, 0.5 * depth_noise_m(sample[sel], cam)) if not prep.info.get("mesh_scan") else 0.01
        out["occluded_fraction"] = float(_ray_blocked(ev, cam, sample[sel], stop_m=stop).mean())
        # the body vertices this camera would see: facing it, not behind the body, inside the cone of observed rays
        to_cam = cam - body
        facing = (mesh.normals * to_cam).sum(1) > 0
        dirs = person - cam
        dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
        vdir = -to_cam / np.linalg.norm(to_cam, axis=1, keepdims=True)
        in_view = cKDTree(dirs).query(vdir)[0] < np.radians(1.5)
        cand = np.flatnonzero(facing & in_view)
        cand = cand[rng.permutation(len(cand))[:2000]]
        visible = cand[~_ray_blocked(ev, cam, body[cand], stop_m=0.015)] if len(cand) else cand
        covered = visible
        if prep.silhouette is not None:
            # the other side of free space: body the camera would see where it saw no person
            framed, empty = prep.silhouette.classify(body)
            seen = np.flatnonzero(facing & framed)
            seen = seen[rng.permutation(len(seen))[:2000]]
            if len(seen):
                seen = seen[~_ray_blocked(ev, cam, body[seen], stop_m=0.015)]
            out["outside_silhouette_fraction"] = float(empty[seen].mean()) if len(seen) else 0.0
    else:
        axis = body_up(result.theta)
        h_scan, h_body = person @ axis, body @ axis
        lo, hi = np.quantile(h_scan, [0.005, 0.995])
        covered = np.flatnonzero((h_body >= lo - 0.02) & (h_body <= hi + 0.02))
        if prep.closed_mesh is not None:
            verts, faces = prep.closed_mesh
            outside = ~inside(body[covered], verts, faces)
            far = point_to_mesh_distance(body[covered], verts, faces) > 0.01
            out["outside_fraction"] = float((outside & far).mean()) if len(covered) else 0.0
    if len(covered):
        m2s = _to_cloud(tree, person, body[covered])
        out.update(d_m2s_median_m=float(np.median(m2s)), d_m2s_p90_m=float(np.quantile(m2s, 0.9)),
                   covered_body_fraction=float(len(covered) / len(body)) if prep.viewpoint is None else None)
    else:
        out.update(d_m2s_median_m=None, d_m2s_p90_m=None, covered_body_fraction=0.0)
    if out.get("covered_body_fraction") is None:
        out.pop("covered_body_fraction")
    return out, residuals


def poor_fit_reasons(report: dict, cfg) -> list[str]:
    """Why a fit is poor, in words (empty: a good fit), from its report (:func:`fit_quality`'s figures,
    ``plausible``, ``clothed``) and the FitConfig's bars. Both directions judge: a body is never called
    good when the scan is far from it *or* it is far from the scan where the scan covers it (a wrong
    scale, a body beside a depth view: scan to body 1.5 mm, body to scan 245 mm)."""
    reasons = []
    clothed = report.get("clothed", False)
    # a closed scan of loose clothes stands off the body by construction (the scan's median is the coat's
    # distance from the legs): there the tightest quarter of the scan (head, hands, arms) and the body's
    # staying inside the clothes judge the fit, and the body-to-scan bar is twice as far
    if clothed and report["d_s2m_p25_m"] > cfg.poor_fit_m:
        reasons.append(f"the closest quarter of the clothed scan is {report['d_s2m_p25_m'] * 1000:.0f} mm from the body")
    elif not clothed and report["d_s2m_median_m"] > cfg.poor_fit_m:
        reasons.append(f"the scan is {report['d_s2m_median_m'] * 1000:.0f} mm from the body (median)")
    m2s = report.get("d_m2s_median_m")
    if m2s is None:
        reasons.append("no part of the body lies where the scan is")
    elif m2s > cfg.poor_body_to_scan_m * (2.0 if clothed else 1.0):
        reasons.append(f"the body is {m2s * 1000:.0f} mm from the scan where the scan covers it (median)")
    if report.get("occluded_fraction", 0.0) > cfg.poor_occluded_fraction:
        reasons.append(f"the body hides {100 * report['occluded_fraction']:.0f} % of what the camera saw")
    if report.get("outside_silhouette_fraction", 0.0) > cfg.poor_silhouette_fraction:
        reasons.append(f"{100 * report['outside_silhouette_fraction']:.0f} % of the body the camera would see "
                       "is where it saw no person")
    if report.get("outside_fraction", 0.0) > cfg.poor_outside_fraction:
        reasons.append(f"{100 * report['outside_fraction']:.0f} % of the body is outside the scan")
    if not report["plausible"]:
        reasons.append("the body is not a plausible person (shape outside the learnt space or asymmetric bones)")
    return reasons
