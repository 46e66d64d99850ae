"""``latenthuman bench sensor``: full-size sensor data, each fitted by ``latenthuman fit`` in its own
process (its time and peak resident memory its own), judged against the body that is really there.

Inputs, made from a held-out Anny body (core.training.synthetic_scans.held_out_body):

* a Kinect v1 frame of the person in a room (core.evaluation.sensor_frames.kinect_frame: walls,
  floor, a table, depth noise and quantisation, flying pixels) as an organised ASCII PCD with rgb,
  at 1x (640 x 480), 0.5x (every other valid pixel) and 4x (1280 x 960) density;
* a dense point cloud (``--cloud-points``, 2 M by default, 1 mm noise) as ``.npy``;
* a dense mesh (the body's mesh subdivided: 3.4 M vertices) as binary PLY.

Figures per input: seconds and peak memory of the fit, the report's two directions and verdict, the
fitted body's median distance to the true body and back, the depth frame's up error and hidden
fraction, and the bodies of the three densities against each other.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np


def _run_fit(scan: Path, out: Path, extra: list[str] | None = None) -> dict:
    """``latenthuman fit`` in a child process: its report, wall seconds and peak resident MB. The peak is
    GNU time's (``/usr/bin/time -f %M``, the child's own): a child's rusage after fork and exec also holds
    the parent's resident size at the fork (this benchmark's inputs), so it is used only without GNU time."""
    cmd = [sys.executable, "-m", "latenthuman", "fit", str(scan), "--out", str(out.with_suffix(".npz")),
           "--mesh", str(out.with_suffix(".ply")), "--report", str(out.with_suffix(".json")), *(extra or [])]
    gnu_time = Path("/usr/bin/time").exists()
    peak_file = out.with_suffix(".peak")
    if gnu_time:
        cmd = ["/usr/bin/time", "-f", "%M", "-o", str(peak_file), *cmd]
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    _, status, usage = os.wait4(proc.pid, 0)
    seconds = time.perf_counter() - t0
    err = proc.stderr.read() if proc.stderr else ""
    code = os.waitstatus_to_exitcode(status)
    peak = usage.ru_maxrss / 1024
    if gnu_time and peak_file.exists():
        try:
            peak = float(peak_file.read_text().split()[-1]) / 1024
        except (ValueError, IndexError):
            pass
    if code != 0:
        return {"error": err.strip().splitlines()[-1] if err.strip() else f"exit {code}", "seconds": seconds,
                "peak_mb": peak}
    report = json.loads(out.with_suffix(".json").read_text())
    return {"report": report.get("report", report), "seconds": seconds, "peak_mb": peak,
            "mesh": out.with_suffix(".ply")}


def _two_sided(mesh_path: Path, true_v: np.ndarray, true_f: np.ndarray, region: np.ndarray | None = None) -> dict:
    """Median distances true body -> fitted body and fitted body -> true body (mm). ``region``: the true
    vertices the sensor saw (a depth frame): then only they, and the fitted vertices within 5 cm of them,
    count (the legs out of the frame are the prior's guess, not a measurement)."""
    import trimesh
    from scipy.spatial import cKDTree

    from ..geometry import point_to_mesh_distance

    m = trimesh.load(mesh_path, process=False)
    fitted = np.asarray(m.vertices)
    tv = true_v if region is None else true_v[region]
    if region is not None:
        fitted = fitted[cKDTree(tv).query(fitted, distance_upper_bound=0.05)[0] < 0.05]
    a = point_to_mesh_distance(tv, m.vertices, m.faces)
    b = point_to_mesh_distance(fitted, true_v, true_f) if len(fitted) else np.array([np.nan])
    return {"true_to_fit_mm": round(1000 * float(np.median(a)), 2), "fit_to_true_mm": round(1000 * float(np.median(b)), 2)}


def _frame_picture(fr, mesh_path: str, out: str) -> None:
    """The frame's person points (blue, every 40th) over the fitted body, side and front, in the room's upright axes
    (the camera's coordinates turned back into the world's)."""
    import trimesh

    from ..plots import skin_sheet

    mesh = trimesh.load(mesh_path, process=False)
    to_world = fr.camera_from_world  # rows: the camera's axes in world coordinates
    body = np.asarray(mesh.vertices) @ to_world + fr.camera
    seen = fr.points[fr.person][::40] @ to_world + fr.camera
    skin_sheet([("Kinect frame, fitted", body, np.asarray(mesh.faces))], 0.0, out,
               title="A 640 x 480 Kinect frame (the person's points, blue) and the body fitted to it", marks=[seen],
               height_px=360)


def run(identity: int = 9, cloud_points: int = 2_000_000, work: Path | None = None, cases: list[str] | None = None,
        log=print, picture: str | None = None) -> dict:
    """Every case (``cases``: kinect_1x, kinect_half, kinect_4x, cloud, mesh; default all): a dict of figures.
    ``picture``: a PNG of the 1x Kinect frame's person points over the body fitted to the frame."""
    import tempfile

    import trimesh

    from ..geometry import sample_surface
    from ..io.scans import write_pcd
    from ..training.anny import AnnyRig
    from ..training.synthetic_scans import held_out_body
    from .sensor_frames import kinect_frame

    cases = cases or ["kinect_1x", "kinect_half", "kinect_4x", "cloud", "mesh"]
    work = Path(work or tempfile.mkdtemp(prefix="lh_bench_sensor_"))
    work.mkdir(parents=True, exist_ok=True)
    hb = held_out_body(AnnyRig(), identity, 0, "apose", on_floor=True, placed=False)
    v, f = hb.vertices, np.asarray(hb.body.faces, dtype=np.int64)
    out: dict = {"identity": identity, "cases": {}}
    frames = {}
    for case in cases:
        rng = np.random.default_rng(0)
        if case.startswith("kinect"):
            width = 1280 if case == "kinect_4x" else 640
            fr = kinect_frame(v, f, rng, width=width, height=width * 3 // 4)
            pts, rgb = fr.points, fr.rgb
            if case == "kinect_half":  # the same frame with every other valid pixel
                valid = np.flatnonzero(np.isfinite(pts).all(1))
                pts = pts.copy()
                pts[valid[1::2]] = np.nan
            path = work / f"{case}.pcd"
            write_pcd(path, pts, rgb=rgb, width=fr.width, height=fr.height)
            truth_v = fr.to_camera(v)
            # the true body's part the camera saw: vertices within 2 cm of an observed person point
            from scipy.spatial import cKDTree

            seen = cKDTree(fr.points[fr.person]).query(truth_v, distance_upper_bound=0.02)[0] < 0.02
            frames[case] = fr
        elif case == "cloud":
            s = sample_surface(v, f, np.zeros((len(v), 1)), cloud_points, rng)
            path = work / "cloud.npy"
            np.save(path, (s["points"] + rng.normal(size=s["points"].shape) * 0.001).astype(np.float32))
            truth_v, seen = v, None
        elif case == "mesh":
            sv, sf = trimesh.remesh.subdivide_loop(v, f, iterations=3)
            sv, sf = trimesh.remesh.subdivide(sv, sf)
            path = work / "mesh.ply"
            trimesh.Trimesh(sv, sf, process=False).export(path)
            truth_v, seen = v, None
        else:
            raise ValueError(f"unknown case {case!r}")
        log(f"{case}: fitting {path.name} ({path.stat().st_size / 1e6:.0f} MB) ...")
        r = _run_fit(path, work / f"fit_{case}")
        row = {"input_mb": round(path.stat().st_size / 1e6, 1), "seconds": round(r["seconds"], 1),
               "peak_mb": round(r["peak_mb"])}
        if "error" in r:
            row["error"] = r["error"]
        else:
            rep = r["report"]
            row.update(points=rep.get("input_points"), depth_view=rep.get("depth_view"), units=rep.get("units"),
                       scan_to_body_mm=round(1000 * rep["d_s2m_median_m"], 2),
                       body_to_scan_mm=None if rep.get("d_m2s_median_m") is None else round(1000 * rep["d_m2s_median_m"], 2),
                       poor_fit=rep.get("poor_fit"), reasons=rep.get("poor_fit_reasons"))
            row.update(_two_sided(r["mesh"], truth_v, f, seen))
            if case.startswith("kinect"):
                up = np.asarray(rep["up_axis"])
                row["up_error_deg"] = round(float(np.degrees(np.arccos(np.clip(up @ frames[case].up, -1, 1)))), 1)
                row["hidden_pct"] = round(100 * rep.get("occluded_fraction", 0.0), 1)
            row["mesh"] = str(r["mesh"])
        out["cases"][case] = row
        log(f"  {json.dumps({k: w for k, w in row.items() if k != 'mesh'})}")
        if picture and case == "kinect_1x" and "mesh" in row:
            _frame_picture(frames[case], row["mesh"], picture)
    meshes = {c: out["cases"][c].get("mesh") for c in ("kinect_half", "kinect_1x", "kinect_4x") if c in out["cases"]}
    if "kinect_1x" in meshes and meshes["kinect_1x"]:
        from scipy.spatial import cKDTree

        from ..geometry import point_to_mesh_distance

        ref = trimesh.load(meshes["kinect_1x"], process=False)
        # the part of the body the camera saw (within 5 cm of its person points): the rest is the prior's guess
        seen_pts = cKDTree(frames["kinect_1x"].points[frames["kinect_1x"].person])

        def seen(v):
            return seen_pts.query(v, distance_upper_bound=0.05)[0] < 0.05

        for c, m in meshes.items():
            if c != "kinect_1x" and m:
                other = trimesh.load(m, process=False)
                a = point_to_mesh_distance(other.vertices, ref.vertices, ref.faces)
                b = point_to_mesh_distance(ref.vertices, other.vertices, other.faces)
                out["cases"][c]["vs_1x_mm"] = round(1000 * max(float(np.median(a)), float(np.median(b))), 2)
                sa, sb = seen(np.asarray(other.vertices)), seen(np.asarray(ref.vertices))
                if sa.any() and sb.any():
                    out["cases"][c]["vs_1x_seen_mm"] = round(1000 * max(float(np.median(a[sa])),
                                                                        float(np.median(b[sb]))), 2)
    return out
