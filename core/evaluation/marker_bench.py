"""``bench markers``: optical mocap markers on held-out people in motion, tracked (core/fitting/markers.py).

The markers are made as a capture would make them: ``count`` places on the person's skin spread evenly over the
body (farthest-point sampling of the rest mesh's vertices, the same places every frame, as a marker set is taped
on), each 8-12 mm out along the skin's normal (a marker's radius plus soft tissue), carried by the body's own
skinning through an unseen motion, with ``missing`` of them lost per frame (NaN). The body's shape comes from a fit
of a dense scan of the person in the first pose, as it would in a studio (a scan, then the capture: ``scan``), or
from the markers themselves (core/fitting/marker_body.py: ``markers``)."""

from __future__ import annotations

import numpy as np
import torch


def marker_places(vertices: np.ndarray, count: int, rng: np.random.Generator) -> np.ndarray:
    """(count,) vertex indices spread evenly over a body (farthest-point sampling from a random start)."""
    chosen = [int(rng.integers(len(vertices)))]
    dist = np.linalg.norm(vertices - vertices[chosen[0]], axis=1)
    for _ in range(count - 1):
        chosen.append(int(dist.argmax()))
        dist = np.minimum(dist, np.linalg.norm(vertices - vertices[chosen[-1]], axis=1))
    return np.array(chosen)


def marker_sequence(body, theta: np.ndarray, root: np.ndarray, count: int, rng: np.random.Generator,
                    missing: float = 0.02, offset_m: tuple[float, float] = (0.008, 0.012)):
    """(markers (T, count, 3) with NaN where lost, true joints (T, 24, 3), posed vertices (T, V, 3)) of an Anny
    ``body`` moved through ``theta`` (T, 24, 3) and ``root`` (T, 3)."""
    import trimesh

    rest, _ = body.pose(torch.zeros(1, 24, 3, dtype=torch.float64), torch.zeros(1, 3, dtype=torch.float64))
    places = marker_places(rest[0].numpy(), count, rng)
    offset = rng.uniform(*offset_m, size=count)
    markers, joints, verts = [], [], []
    for t in range(len(theta)):
        v, skel = body.pose(torch.from_numpy(theta[t]), torch.from_numpy(root[t]))
        v = v[0].numpy()
        normals = trimesh.Trimesh(v, body.faces, process=False).vertex_normals
        markers.append(v[places] + offset[:, None] * normals[places])
        joints.append(skel.joints[0].numpy())
        verts.append(v)
    markers = np.stack(markers)
    markers[rng.random(markers.shape[:2]) < missing] = np.nan
    return markers, np.stack(joints), np.stack(verts)


def run(checkpoint: str | None = None, frames: int = 30, counts: tuple[int, ...] = (45, 85), people: int = 2,
        log=print, picture: str | None = None, bodies: tuple[str, ...] = ("scan", "markers")) -> dict:
    """Per marker count, held-out person and where the body came from (``bodies``: a scan fit, the markers alone):
    MPJPE against the true joints, the body's own rest-skeleton error, the markers' median distance from where the
    tracked body carries them (body to marker) and from the skin against their own offset, frames/s.
    ``picture``: a PNG of the first person's tracked body with the most markers at three frames, the markers over
    it (the first of ``bodies``)."""
    from ..fitting.config import FitConfig
    from ..fitting.fit import fit
    from ..fitting.marker_body import fit_marker_body
    from ..fitting.markers import track_markers
    from ..geometry import sample_surface
    from ..model.bundle import ModelBundle
    from ..model.kinematics import forward_kinematics
    from ..model.poses import smooth_motion
    from ..training.anny import AnnyRig
    from ..training.identities import sample_identity, test_identities
    from .fit_bench import fitted_joints

    bundle = ModelBundle.load(checkpoint)
    rig = AnnyRig()
    out: dict = {}
    for k, person in enumerate(test_identities(people + 2)[2:]):
        ident = sample_identity(person, 0, rig.local_change_labels)
        body = rig.canonical(ident.phenotype, ident.local_changes)
        motion = smooth_motion(frames, 321 + k)
        root = np.stack([np.zeros(frames), -np.linspace(0, 0.4, frames), np.full(frames, 1.0)], axis=1)
        rng = np.random.default_rng([person, 11])
        v0, _ = body.pose(torch.from_numpy(motion[0]), torch.from_numpy(root[0]))
        s0 = sample_surface(v0[0].numpy(), body.faces, body.weights.numpy(), 4000, rng)
        shape = fit(bundle, s0["points"], s0["normals"], FitConfig(), extract_mesh=False)
        # the scan fit's own joint error (its skeleton and first pose): the floor under any tracking error
        _, skel0 = body.pose(torch.from_numpy(motion[0]), torch.from_numpy(root[0]))
        scan_fit_mpjpe = float(np.linalg.norm(fitted_joints(shape) - skel0.joints[0].numpy(), axis=-1).mean())
        _, rest = body.pose(torch.zeros(1, 24, 3, dtype=torch.float64), torch.zeros(1, 3, dtype=torch.float64))
        rest = rest.joints[0].numpy()
        for count in counts:
            markers, true_joints, _ = marker_sequence(body, motion, root, count, rng)
            for source in bodies:
                if source == "scan":
                    code, joints, seconds = shape.shape_code, shape.joints, shape.report["seconds"]
                elif source == "markers":
                    mb = fit_marker_body(bundle, markers)
                    code, joints, seconds = mb.shape_code, mb.joints, mb.seconds
                else:
                    raise ValueError(f"unknown body source {source!r}: scan or markers")
                res = track_markers(bundle, markers, code, joints)
                fk = forward_kinematics(torch.from_numpy(res.theta).float(),
                                        torch.from_numpy(joints).float()[None].expand(frames, -1, -1),
                                        torch.from_numpy(res.root).float())
                mpjpe = float(np.linalg.norm(fk.joints.numpy() - true_joints, axis=-1).mean())
                rest_err = float(np.linalg.norm((joints - joints[0]) - (rest - rest[0]), axis=-1).mean())
                row = {"person": int(person), "markers": count, "body": source, "frames": frames, "mpjpe_m": mpjpe,
                       "scan_fit_mpjpe_m": scan_fit_mpjpe, "rest_skeleton_m": rest_err, "body_seconds": seconds,
                       "body_to_marker_median_m": float(np.nanmedian(res.residual_m)),
                       "surface_median_m": float(np.nanmedian(res.surface_m)), "fps": res.fps,
                       "skipped": res.skipped, "missing_pct": float(100 * np.isnan(markers[..., 0]).mean())}
                out[f"{person}/{count}/{source}"] = row
                if picture and k == 0 and count == max(counts) and source == bodies[0]:
                    _picture(bundle, code, joints, res, markers, picture)
                log(f"person {person}, {count} markers, body from the {source}: MPJPE {1000 * mpjpe:.1f} mm (the body's "
                    f"rest skeleton {1000 * rest_err:.1f} mm off; the scan fit's own, first pose: "
                    f"{1000 * scan_fit_mpjpe:.1f} mm), markers {1000 * row['body_to_marker_median_m']:.1f} mm from the "
                    f"tracked body (median), {1000 * row['surface_median_m']:.1f} mm off their offset from the skin, "
                    f"{res.fps:.1f} frames/s (the body: {seconds:.0f} s)")
    return out


def _picture(bundle, code, joints, res, markers: np.ndarray, path: str) -> None:
    """The tracked body (marching cubes at 96^3) at the first, middle and last frame, the seen markers over it."""
    from ..model.extract import ExtractConfig, extract
    from ..plots import skin_sheet

    T = len(res.theta)
    panels, marks = [], []
    for t in (0, T // 2, T - 1):
        m = extract(bundle.sdf, code, joints, res.theta[t], res.root[t],
                    cfg=ExtractConfig(resolution=96))
        panels.append((f"frame {t + 1}", np.asarray(m.vertices), np.asarray(m.faces)))
        marks.append(markers[t])
    floor = min(float(v[:, 2].min()) for _, v, _ in panels)
    skin_sheet(panels, floor, path, title=f"{markers.shape[1]} markers (blue) over the tracked body", marks=marks)


__all__ = ["marker_places", "marker_sequence", "run"]
