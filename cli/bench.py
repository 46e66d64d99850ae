"""``latenthuman bench ...``: benchmarks that print figures (speed, evaluations, memory).

``bench extract``: mesh extraction at 128^3 and 256^3 for (a) multiresolution with every part
(``mise_all``: Occupancy Networks' MISE refinement rule, every part at every point), (b) ours (the
grown narrow band and part culling), and with ``--dense`` (c) dense with every part at 128^3. ``grow_all``
(our narrow band, every part) splits the factor between the band and the culling. Each run is a
fresh subprocess so that its peak resident memory is its own.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path

from ..core.io.files import write_json
from . import CommandError, add_threads_option
from .finetune import add_finetune_options

MODES = {
    "ours": {},
    "mise_all": {"candidates": 24, "narrow_band": "mise"},
    "grow_all": {"candidates": 24},
    "dense_all": {"candidates": 24, "dense": True},
}


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="benchmarks: extract (more with later issues)")
    bsub = p.add_subparsers(dest="bench_command", metavar="BENCH", required=True)
    e = bsub.add_parser("extract", help="mesh extraction speed, evaluations and peak memory")
    e.add_argument("--json", dest="json_out", help="write the figures here")
    e.add_argument("--dense", action="store_true", help="also dense evaluation of every part at 128^3 (minutes)")
    e.add_argument("--checkpoint", help="model file (default: the shipped one)")
    add_shared_machine_options(e)
    e.set_defaults(func=run_extract)
    f = bsub.add_parser("fit", help="fitting on held-out identities: A-pose, any pose, one view, clothed")
    f.add_argument("--limit", type=int, default=3, help="bodies per condition")
    f.add_argument("--json", dest="json_out")
    f.add_argument("--checkpoint")
    f.add_argument("--conditions", nargs="+", help="only these conditions (default: all)")
    f.add_argument("--config", default="{}", help="FitConfig fields as JSON, e.g. '{\"lr_final\": 1.0}'")
    f.add_argument("--no-peer", dest="peer", action="store_false",
                   help="skip the Anny parametric fit beside ours on the realistic conditions")
    add_shared_machine_options(f)
    f.set_defaults(func=run_fit)
    t = bsub.add_parser("track", help="tracking unseen motions at several point counts (paper Table 2)")
    t.add_argument("--frames", type=int, default=10)
    t.add_argument("--points", type=int, nargs="+", default=[4000, 2000, 1000, 500])
    t.add_argument("--json", dest="json_out")
    t.add_argument("--checkpoint")
    t.add_argument("--solver", choices=("gauss_newton", "adam"), help="per-frame solver (default: TrackConfig's)")
    t.add_argument("--gn-steps", type=int, help="Gauss-Newton steps per frame (default: TrackConfig's)")
    t.add_argument("--steps-per-frame", type=int, help="Adam steps per frame (default: TrackConfig's)")
    t.add_argument("--extrapolate", type=float, help="constant-velocity warm start (default: TrackConfig's)")
    t.add_argument("--coverage", type=float, help="bone-coverage weight (default: TrackConfig's)")
    t.add_argument("--lr-final", type=float, help="per-frame learning-rate decay factor (default: TrackConfig's)")
    t.add_argument("--shape-source", choices=("fit", "train"), default="fit",
                   help="fit: an unseen person, shape fitted on the first frame; train: a training identity "
                        "with its learnt code (the paper's Table 2 setting: known subjects, unseen motion)")
    add_shared_machine_options(t)
    t.set_defaults(func=run_track)
    r = bsub.add_parser("retarget", help="walks onto the rigs people use (feet, travel, sliding, directions); bake "
                                         "1000 frames onto a 60-bone rig; tracking inside Blender")
    r.add_argument("--frames", type=int, default=1000)
    r.add_argument("--track-frames", type=int, default=10)
    r.add_argument("--data", help="a folder with mocap/ (CMU clips) and rigs/ (CC0 characters), e.g. ../shared/data: "
                                  "its walks and characters join the synthetic CMU-style walk and the generated rigs")
    r.add_argument("--no-track", action="store_true", help="skip the tracking figure")
    r.add_argument("--json", dest="json_out")
    r.set_defaults(func=run_retarget)
    rr = bsub.add_parser("render", help="seconds per interpolation step (extraction + render), Workbench 512x512")
    rr.add_argument("--steps", type=int, default=6)
    rr.add_argument("--resolution", type=int, default=512)
    rr.add_argument("--engine", default="workbench")
    rr.add_argument("--json", dest="json_out")
    rr.set_defaults(func=run_render)
    tp = bsub.add_parser("template", help="the fixed-topology body: surface error against the SDF, triangle "
                                          "quality, Chamfer to the marching-cubes mesh, seconds per shape")
    tp.add_argument("--limit", type=int, default=3, help="bodies of each kind (training identities, sampled shapes)")
    tp.add_argument("--checkpoint")
    tp.add_argument("--json", dest="json_out")
    tp.set_defaults(func=run_template)
    ft = bsub.add_parser("finetune", help="fine-tuning judged against the true body: people and capture kinds the "
                                          "settings were not chosen on, base model vs fine-tuned")
    ft.add_argument("--half", default="report", choices=("tune", "report", "all"),
                    help="the people: settings are chosen on 'tune', figures reported on 'report' (default)")
    ft.add_argument("--people", help="comma-separated labels instead (core/evaluation/finetune_bench.py PEOPLE)")
    ft.add_argument("--surface-points", type=int, default=16000,
                    help="points kept of each imported scan (data import-scans --surface-points; default: %(default)s)")
    add_finetune_options(ft)
    ft.add_argument("--mesh-resolution", type=int, default=256,
                    help="the fitted bodies' marching-cubes grid the error is measured on (128 adds ~0.3 mm of "
                         "meshing error to both models)")
    ft.add_argument("--work", default="runs/bench_finetune",
                    help="folder for the scans, datasets, base fits and fine-tuned models (reused)")
    ft.add_argument("--checkpoint")
    ft.add_argument("--json", dest="json_out")
    ft.add_argument("--picture", help="PNG: each person's first held-out scan fitted, base and fine-tuned, "
                                      "coloured by the distance to the true body")
    add_threads_option(ft)
    ft.set_defaults(func=run_finetune)
    sn = bsub.add_parser("sensor", help="full-size sensor data: a Kinect frame in a room at 0.5x/1x/4x density, a 2 M-point "
                                        "cloud, a 3.4 M-vertex mesh; time, peak memory and error of each fit")
    sn.add_argument("--identity", type=int, default=9, help="a held-out (test) Anny identity")
    sn.add_argument("--cloud-points", type=int, default=2_000_000)
    sn.add_argument("--cases", nargs="+", choices=("kinect_1x", "kinect_half", "kinect_4x", "cloud", "mesh"))
    sn.add_argument("--work", help="folder for the inputs and fits (default: a temporary one)")
    sn.add_argument("--json", dest="json_out")
    sn.set_defaults(func=run_sensor)
    one = bsub.add_parser("extract-one", help="(internal) one extraction measured in a fresh process")
    one.add_argument("--resolution", type=int, required=True)
    one.add_argument("--mode", choices=tuple(MODES), required=True)
    one.add_argument("--checkpoint")
    add_threads_option(one)
    one.set_defaults(func=run_extract_one)


def add_shared_machine_options(p: argparse.ArgumentParser) -> None:
    """``--threads`` (the count, or auto) and ``--load N``: the benchmark runs beside N busy cores
    (processes spinning on one core each, started before the thread count is chosen), so the shared
    machine is measured, not guessed. The thread count it ran with is printed first."""
    add_threads_option(p)
    p.add_argument("--load", type=int, default=0, metavar="N",
                   help="keep N cores busy with other processes while it runs (default 0: alone)")
    p.set_defaults(setup=busy_cores, print_threads=True)


@contextmanager
def busy_cores(args: argparse.Namespace):
    """``args.load`` processes that each keep one core busy until the block ends."""
    procs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(getattr(args, "load", 0))]
    try:
        if procs:
            time.sleep(0.5)  # let them reach full speed before anything is measured
            print(f"load: {len(procs)} busy core{'s' if len(procs) != 1 else ''} beside the benchmark", flush=True)
        yield
    finally:
        for proc in procs:
            proc.kill()
            proc.wait()


def _bench_body():
    """A held-out identity (the first test identity) in a fixed procedural pose."""
    import numpy as np

    from ..core.model.poses import sample_procedural
    from ..core.training.anny import AnnyRig
    from ..core.training.identities import sample_identity, test_identities

    rig = AnnyRig()
    ident = sample_identity(test_identities(1)[0], 0, rig.local_change_labels)
    body = rig.canonical(ident.phenotype, ident.local_changes)
    return body.joints.float(), sample_procedural(1, np.random.default_rng(2024))[0].float()


def _peak_rss_kb() -> float | None:
    """The process' peak resident memory in KiB (POSIX ``getrusage``; None on Windows, where the
    module does not exist: the benchmark then reports no memory figure)."""
    try:
        import resource
    except ImportError:
        return None
    return float(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)


def run_extract_one(args: argparse.Namespace) -> int:

    from ..core.model.bundle import ModelBundle
    from ..core.model.extract import ExtractConfig, extract

    bundle = ModelBundle.load(args.checkpoint)
    joints, theta = _bench_body()
    cfg = ExtractConfig(resolution=args.resolution, **MODES[args.mode])
    extract(bundle.sdf, bundle.mean_code, joints, theta, cfg=ExtractConfig(resolution=32))  # warm-up
    base_kb = _peak_rss_kb()
    t0 = time.perf_counter()
    mesh = extract(bundle.sdf, bundle.mean_code, joints, theta, cfg=cfg)
    seconds = time.perf_counter() - t0
    peak_kb = _peak_rss_kb()
    memory = {} if peak_kb is None else {"peak_mb": round(peak_kb / 1024, 1),
                                         "extraction_peak_increase_mb": round((peak_kb - base_kb) / 1024, 1)}
    print(json.dumps({"seconds": round(seconds, 3), "evaluations": mesh.stats["evaluations"], **memory,
                      "vertices": mesh.stats["vertices"], "stages": mesh.stats["stage_seconds"],
                      "threads": _threads()}))
    return 0


def run_extract(args: argparse.Namespace) -> int:
    plan = [(res, mode) for res in ("128", "256") for mode in ("ours", "mise_all", "grow_all")]
    if args.dense:
        plan.append(("128", "dense_all"))
    results: dict = {}
    for res, mode in plan:
        cmd = [sys.executable, "-m", "latenthuman", "bench", "extract-one", "--resolution", res, "--mode", mode,
               "--threads", str(args.threads)]
        if args.checkpoint:
            cmd += ["--checkpoint", args.checkpoint]
        r = subprocess.run(cmd, capture_output=True, text=True)
        if r.returncode != 0:
            raise CommandError(f"bench {res}/{mode} failed: {r.stderr.strip().splitlines()[-1] if r.stderr else '?'}")
        results.setdefault(res, {})[mode] = json.loads(r.stdout.strip().splitlines()[-1])
        fig = results[res][mode]
        print(f"{res}^3 {mode:9s} {fig['seconds']:7.2f} s  {fig['evaluations']:>10,d} point-part evaluations  "
              f"peak {fig.get('peak_mb', float('nan')):7.1f} MB  {fig['threads']} thread(s)")
    for res in ("128", "256"):
        r = results[res]
        print(f"{res}^3: ours uses {r['mise_all']['evaluations'] / r['ours']['evaluations']:.1f}x fewer evaluations "
              f"than multiresolution with every part, {r['mise_all']['seconds'] / r['ours']['seconds']:.1f}x faster "
              f"(narrow band {r['mise_all']['evaluations'] / r['grow_all']['evaluations']:.1f}x, part culling "
              f"{r['grow_all']['evaluations'] / r['ours']['evaluations']:.1f}x)")
    results["machine"] = {"platform": platform.platform(), "processor": platform.processor(),
                          "cpus": __import__("os").cpu_count()}
    if args.json_out:
        write_json(args.json_out, results)
    return 0


def _iou_against(bundle, codes, joints, theta, root, verts, faces, rng, n=100_000) -> float:
    import torch

    from ..core.evaluation.metrics import iou
    from ..core.model.posed_sdf import BodyEvaluator
    from ..core.training.sdf_samples import evaluation_ground_truth

    gt = evaluation_ground_truth(verts, faces, rng, count=n)
    ev = BodyEvaluator(bundle.sdf, codes, joints, theta, root)
    pred = (ev.sdf(torch.from_numpy(gt["uniform_points"]).float()) < 0).numpy()
    return iou(pred, gt["uniform_inside"])


def _fit_row(name: str, res, scene, peer_vertices=None, peer_faces=None) -> dict:
    """The figures of one fitted body against the truth of a realistic scan (scene_scan)."""
    import numpy as np

    from ..core.geometry import inside, point_to_mesh_distance
    from ..core.model.skeleton import JOINT_INDEX

    scale = scene.scale
    fitted = (res.mesh.vertices.astype(np.float64) / res.scale_to_m) if peer_vertices is None else peer_vertices
    faces = res.mesh.faces if peer_vertices is None else peer_faces
    to_m = 1.0 / scale
    row: dict = {}
    truth_v, truth_f = scene.body_vertices, scene.body_faces
    if scene.viewpoint is not None:  # observed points: scan -> body, occlusion, up
        s2m = point_to_mesh_distance(scene.vertices, fitted, faces) * to_m
        row["s2m_median_mm"] = float(np.median(s2m) * 1000)
    if name in ("dress", "skirt", "coat"):
        gv, gf = scene.vertices, scene.faces
        outside = ~inside(fitted, gv, gf) & (point_to_mesh_distance(fitted, gv, gf) * to_m > 0.01)
        row["body_inside_pct"] = float(100 * (1 - outside.mean()))
        # where the garment is tight: scan points within 2 cm of the true head, arms or upper body
        tight_parts = [JOINT_INDEX[n] for n in ("head", "neck", "spine3", "left_collar", "right_collar",
                                                 "left_shoulder", "right_shoulder", "left_elbow", "right_elbow",
                                                 "left_wrist", "right_wrist", "left_hand", "right_hand")]
        from scipy.spatial import cKDTree

        d, idx = cKDTree(truth_v).query(gv)
        tight = np.isin(scene.body_parts[idx], tight_parts) & (d * to_m < 0.02)
        row["tight_s2m_median_mm"] = float(np.median(point_to_mesh_distance(gv[tight], fitted, faces)) * to_m * 1000)
    elif scene.viewpoint is None:  # two-sided against the true body
        a = point_to_mesh_distance(truth_v, fitted, faces) * to_m
        b = point_to_mesh_distance(fitted, truth_v, truth_f) * to_m
        row["two_sided_median_mm"] = float(max(np.median(a), np.median(b)) * 1000)
    return row


def run_fit(args: argparse.Namespace) -> int:
    import numpy as np
    import torch

    from ..core.fitting.config import FitConfig
    from ..core.fitting.fit import fit
    from ..core.fitting.scan_prep import prepare_scan, up_candidates
    from ..core.model.bundle import ModelBundle
    from ..core.training.anny import AnnyRig
    from ..core.training.identities import test_identities
    from ..core.training.synthetic_scans import (
        FIT_CONDITIONS,
        REAL_CONDITIONS,
        held_out_body,
        scene_scan,
        simulate_scan,
    )

    bundle = ModelBundle.load(args.checkpoint)
    rig = AnnyRig()
    ids = test_identities(args.limit)
    real = [*REAL_CONDITIONS, "depth_view", "fbx_scale"]
    every = [*FIT_CONDITIONS, *real]
    unknown = set(args.conditions or ()) - set(every)
    if unknown:
        raise CommandError(f"unknown conditions {sorted(unknown)}; use {every}")
    try:
        overrides = json.loads(args.config)
        FitConfig(**overrides)
    except (ValueError, TypeError) as exc:
        raise CommandError(f"--config is not a JSON object of FitConfig fields: {exc}") from exc
    out: dict = {}
    for name in every:
        if args.conditions and name not in args.conditions:
            continue
        rows, peers = [], []
        for n, k in enumerate(ids):
            if name in FIT_CONDITIONS:
                pose_kind, scan_cfg = FIT_CONDITIONS[name]
                held = held_out_body(rig, k, n, "apose" if pose_kind == "apose" else "any")
                body, rng = held.body, held.rng
                pts, nrm = simulate_scan(held.vertices, body.faces, scan_cfg, rng)
                res = fit(bundle, pts, None, FitConfig(**{"seed": n, **overrides}))
                rows.append({"d_s2m_m": res.report["d_s2m_m"], "seconds": res.report["seconds"],
                             "threads": res.report["threads"],
                             "iou": _iou_against(bundle, res.shape_code, res.joints, res.theta, res.root,
                                                 held.vertices, body.faces, rng)})
                print(f"{name} identity {k}: D_s2m {rows[-1]['d_s2m_m'] * 1000:.2f} mm, IoU {rows[-1]['iou']:.1f} %, "
                      f"{rows[-1]['seconds']:.0f} s", flush=True)
                continue
            # a realistic scan: garments, props, a seated body, a depth view in camera coordinates, FBX scale
            held = held_out_body(rig, k, n, "seated" if name == "seated" else "apose", on_floor=True)
            body, rng, v = held.body, held.rng, held.vertices
            scene = scene_scan(v, body.faces, body.part_labels, name, rng)
            res = fit(bundle, scene.vertices, None, FitConfig(**{"seed": n, **overrides}), faces=scene.faces)
            row = _fit_row(name, res, scene)
            fitted_up = res.report["up_axis"]
            row["up_error_deg"] = float(np.degrees(np.arccos(np.clip(np.dot(fitted_up, scene.up), -1, 1))))
            row.update(seconds=res.report["seconds"], threads=res.report["threads"], plausible=res.report["plausible"],
                       bone_asymmetry_pct=100 * res.report["bone_asymmetry"], poor_fit=res.report["poor_fit"],
                       occluded_pct=100 * res.report.get("occluded_fraction", 0.0), scale=res.scale_to_m)
            if "outside_silhouette_fraction" in res.report:
                row["outside_silhouette_pct"] = 100 * res.report["outside_silhouette_fraction"]
            rows.append(row)
            print(f"{name} identity {k}: " + ", ".join(f"{a} {b:.2f}" if isinstance(b, float) else f"{a} {b}"
                                                      for a, b in row.items()), flush=True)
            if args.peer:
                from ..core.fitting.anny_peer import fit_anny

                prep = prepare_scan(scene.vertices, None, FitConfig(seed=n), scene.faces)
                ups = up_candidates(prep.points, "auto", prep.up_hint)
                peer = fit_anny(rig, prep.points, res.report["seconds"], ups, seed=n)
                prow = _fit_row(name, res, scene, peer_vertices=peer.vertices / prep.scale_to_m, peer_faces=peer.faces)
                pj = peer.joints
                up_vec = (pj[12] - pj[0]) / np.linalg.norm(pj[12] - pj[0])
                from ..core.model.shape_space import bone_asymmetry

                prow.update(seconds=peer.seconds, steps=peer.steps,
                            bone_asymmetry_pct=100 * float(bone_asymmetry(torch.from_numpy(pj)).max()),
                            up_error_deg=float(np.degrees(np.arccos(np.clip(up_vec @ scene.up, -1, 1)))))
                peers.append(prow)
                print(f"{name} identity {k} (Anny parametric peer): "
                      + ", ".join(f"{a} {b:.2f}" if isinstance(b, float) else f"{a} {b}" for a, b in prow.items()),
                      flush=True)
        keys = [key for key in rows[0] if isinstance(rows[0][key], (int, float)) and not isinstance(rows[0][key], bool)]
        out[name] = {key: float(np.mean([r[key] for r in rows])) for key in keys}
        out[name]["bodies"] = len(rows)
        if rows and "plausible" in rows[0]:
            out[name]["plausible"] = all(r["plausible"] for r in rows)
        if peers:
            pk = [key for key in peers[0] if isinstance(peers[0][key], (int, float))]
            out[name]["anny_peer"] = {key: float(np.mean([r[key] for r in peers])) for key in pk}
    print(json.dumps(out))
    if args.json_out:
        write_json(args.json_out, out)
    return 0


def run_track(args: argparse.Namespace) -> int:
    import numpy as np
    import torch

    from ..core.fitting.config import FitConfig, TrackConfig
    from ..core.fitting.fit import fit
    from ..core.fitting.track import track
    from ..core.geometry import sample_surface
    from ..core.model.bundle import ModelBundle
    from ..core.model.kinematics import forward_kinematics
    from ..core.model.poses import smooth_motion
    from ..core.training.anny import AnnyRig
    from ..core.training.identities import sample_identity, test_identities

    bundle = ModelBundle.load(args.checkpoint)
    rig = AnnyRig()
    person = test_identities(2)[1] if args.shape_source == "fit" else int(bundle.train_identities[1])
    ident = sample_identity(person, 0, rig.local_change_labels)
    body = rig.canonical(ident.phenotype, ident.local_changes)
    motion = smooth_motion(args.frames, 123)  # an unseen motion: procedural keys, slerped
    root = np.stack([np.zeros(args.frames), -np.linspace(0, 0.3, args.frames), np.full(args.frames, 1.0)], axis=1)
    rng = np.random.default_rng(5)
    # the shape: fitted once on a dense first frame (the person is unseen)
    v0, _ = body.pose(torch.from_numpy(motion[0]), torch.from_numpy(root[0]))
    s0 = sample_surface(v0[0].numpy(), body.faces, body.weights.numpy(), 4000, rng)
    shape = fit(bundle, s0["points"], s0["normals"], FitConfig(), extract_mesh=False)
    if args.shape_source == "train":  # the learnt code and skeleton; the fit only gives the first pose
        shape.shape_code = bundle.identity_code(person).numpy()
        shape.joints = bundle.identity_joints(person).numpy()
    gt_verts, gt_joints = [], []
    for t in range(args.frames):
        v, skel = body.pose(torch.from_numpy(motion[t]), torch.from_numpy(root[t]))
        gt_verts.append(v[0].numpy())
        gt_joints.append(skel.joints[0].numpy())
    out: dict = {}
    # the point-count rows use the default tracker (TrackConfig: direct 6D rotations); the two
    # pose-space rows are the paper's Table 4 comparison at 1000 points
    default_space = TrackConfig().pose_space
    runs = [(str(p), p, default_space) for p in args.points] + [("direct_1000", 1000, "direct"),
                                                                ("latent_1000", 1000, "latent")]
    for name, n_points, space in runs:
        frames = []
        for t in range(args.frames):
            s = sample_surface(gt_verts[t], body.faces, body.weights.numpy(), n_points, rng)
            frames.append(s["points"] + rng.normal(scale=0.005, size=s["points"].shape))  # paper: sigma 0.005
        tcfg = TrackConfig(pose_space=space)
        if args.steps_per_frame:
            tcfg.steps_per_frame = args.steps_per_frame
        if args.solver:
            tcfg.solver = args.solver
        if args.gn_steps:
            tcfg.gn_steps = args.gn_steps
        if args.extrapolate is not None:
            tcfg.extrapolate = args.extrapolate
        if args.coverage is not None:
            tcfg.coverage_weight = args.coverage
        if args.lr_final is not None:
            tcfg.lr_final = args.lr_final
        res = track(bundle, frames, shape.shape_code, shape.joints, tcfg,
                    init_theta=shape.theta, init_root=shape.root)
        fk = forward_kinematics(torch.from_numpy(res.theta).float(),
                                torch.from_numpy(shape.joints)[None].expand(args.frames, -1, -1),
                                torch.from_numpy(res.root).float())
        mpjpe = float(np.linalg.norm(fk.joints.numpy() - np.stack(gt_joints), axis=-1).mean())
        ious = [_iou_against(bundle, shape.shape_code, shape.joints, res.theta[t], res.root[t], gt_verts[t],
                             body.faces, rng, n=20_000) for t in range(args.frames)]
        out[name] = {"iou": float(np.mean(ious)), "mpjpe_m": mpjpe, "fps": res.fps, "threads": res.threads}
        print(f"{name}: IoU {out[name]['iou']:.2f} %, MPJPE {mpjpe * 1000:.1f} mm, {res.fps:.2f} frames/s "
              f"({res.threads_chosen})", flush=True)
    print(json.dumps(out))
    if args.json_out:
        write_json(args.json_out, out)
    return 0


def run_retarget(args: argparse.Namespace) -> int:
    """In the bpy module, through the add-on's operators: a body keyed with ``--frames`` frames
    of procedural motion retargeted and baked onto the 60-bone cartoon rig, then a
    ``--track-frames`` sequence of 1000-point clouds tracked by ``latenthuman.track_sequence``."""
    import tempfile

    import bpy
    import numpy as np
    import trimesh

    from .. import register_for_script as register_addon
    from ..blender import armature_io, bodies
    from ..blender.model_cache import get_bundle
    from ..core.model.extract import ExtractConfig, extract
    from ..core.model.poses import smooth_motion
    from ..core.retarget.synthetic_rigs import cartoon_rig

    if args.frames < 2 or args.track_frames < 1:
        raise CommandError("--frames must be at least 2 and --track-frames at least 1")
    bpy.ops.wm.read_homefile(use_empty=True)
    register_addon()
    rigs = _retarget_rigs(args)
    bpy.ops.wm.read_homefile(use_empty=True)
    ctx = bpy.context
    scene = ctx.scene
    bpy.ops.latenthuman.add_body(source="MEAN", name="Actor", resolution=32, body_mesh="MARCHING_CUBES")
    actor = bpy.data.objects["Actor"]
    T = args.frames
    theta = smooth_motion(T, 3)
    root = np.tile([0.0, 0.0, float(actor.pose.bones["pelvis"].head[2])], (T, 1))
    root[:, 1] = -np.linspace(0.0, 0.01 * T, T)
    bodies.key_motion(actor, theta, root, 1, "motion")
    scene.frame_start, scene.frame_end = 1, T
    specs = cartoon_rig()
    armature_io.build_armature(ctx, specs, "Cartoon")
    t0 = time.perf_counter()
    bpy.ops.latenthuman.retarget(source="Actor", target="Cartoon")
    bake = time.perf_counter() - t0
    print(f"retarget + bake: {T} frames onto {len(specs)} bones in {bake:.2f} s", flush=True)
    out = {"bake_1000_frames_seconds": bake * 1000 / T, "frames": T, "bones": len(specs), "rigs": rigs,
           "machine": f"{platform.machine()} {os.cpu_count()} CPUs", "torch_threads": _threads()}
    if args.no_track:
        print(json.dumps(out))
        if args.json_out:
            write_json(args.json_out, out)
        return 0
    # tracking inside Blender: clouds of the body's own model at known poses, read from a folder
    bundle = get_bundle(ctx)
    codes = bodies.codes_of(actor)
    rng = np.random.default_rng(0)
    with tempfile.TemporaryDirectory() as folder:
        for t in range(args.track_frames):
            m = extract(bundle.sdf, codes.shape_code, codes.joints, theta[t].astype(np.float32),
                        root[t].astype(np.float32), cfg=ExtractConfig(resolution=64))
            pts, _ = trimesh.sample.sample_surface(trimesh.Trimesh(m.vertices, m.faces, process=False), 1000, seed=t)
            np.save(Path(folder) / f"frame_{t:04d}.npy", pts + rng.normal(scale=0.005, size=pts.shape))
        bpy.ops.latenthuman.add_body(source="MEAN", name="Tracker", resolution=32, body_mesh="MARCHING_CUBES")
        tracker = bpy.data.objects["Tracker"]
        bodies.write_theta(tracker, theta[0], root[0])
        t0 = time.perf_counter()
        bpy.ops.latenthuman.track_sequence(frames_from="FOLDER", directory=folder)
        track_s = time.perf_counter() - t0
    out.update(track_fps_in_blender=args.track_frames / track_s, track_frames=args.track_frames)
    print(f"tracking in Blender: {out['track_fps_in_blender']:.2f} frames/s ({args.track_frames} frames, 1000 points)")
    print(json.dumps(out))
    if args.json_out:
        write_json(args.json_out, out)
    return 0


def _retarget_rigs(args: argparse.Namespace) -> list[dict]:
    """A CMU-style walk (and, with --data, CMU walks) onto Rigify's generated rig and meta-rig, a
    Mixamo character at FBX scale, the cartoon rig (and the CC0 robot and chibi): per clip and
    target the figures a user judges a retarget by (blender/retarget.py: retarget_onto)."""
    import tempfile

    import addon_utils
    import bpy

    from ..blender import armature_io
    from ..blender.retarget import retarget_onto
    from ..blender.retarget_batch import import_clip, remove_data
    from ..core.retarget import gait
    from ..core.retarget.synthetic_rigs import cartoon_rig, leaning_mannequin_rig, mixamo_rig, numbered_torso_rig

    scene = bpy.context.scene
    scene.render.fps = 30
    addon_utils.enable("rigify", default_set=True)
    bpy.ops.object.armature_human_metarig_add()
    meta = bpy.context.active_object
    meta.name = "metarig"
    bpy.ops.object.armature_human_metarig_add()
    before = set(bpy.data.objects)
    bpy.ops.pose.rigify_generate()
    rigify = next(o for o in bpy.data.objects if o not in before and o.type == "ARMATURE")
    rigify.name = "rigify_generated"
    mixamo = armature_io.build_armature(bpy.context, mixamo_rig(), "mixamo_fbx_scale")
    mixamo.scale = (0.01,) * 3
    cartoon = armature_io.build_armature(bpy.context, cartoon_rig(), "cartoon")
    numbered = armature_io.build_armature(bpy.context, numbered_torso_rig(), "numbered_torso")
    mannequin = armature_io.build_armature(bpy.context, leaning_mannequin_rig(), "leaning_mannequin")
    for arm in (meta, cartoon, numbered, mannequin):  # a skin that tears and sinks as a character's does
        armature_io.skin_armature(bpy.context, arm)
    targets = [rigify, meta, mixamo, cartoon, numbered, mannequin]
    data = Path(args.data) if args.data else None
    if data is not None and (data / "rigs").is_dir():
        for glb in sorted((data / "rigs").glob("*.glb")):
            before = set(bpy.data.objects)
            bpy.ops.import_scene.gltf(filepath=str(glb))
            arm = next(o for o in bpy.data.objects if o not in before and o.type == "ARMATURE")
            arm.name = glb.stem
            targets.append(arm)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        th, root, joints = gait.walk(300)
        clips = [gait.write_bvh(Path(tmp) / "cmu_style_walk.bvh", th, root, joints)]
        if data is not None and (data / "mocap").is_dir():
            clips += [p for p in sorted((data / "mocap").iterdir()) if "walk" in p.name]
        for clip in clips:
            source, made = import_clip(clip)
            start, end = armature_io.action_frame_range(source)
            for tgt in targets:
                s = retarget_onto(source, tgt, start, end, name=f"{clip.stem}->{tgt.name}")
                q = s["quality"]
                row = {"clip": clip.name, "target": tgt.name, "kind": s["kind"], "frames": s["frames"],
                       "seconds": round(s["seconds"], 2), "direction_median_deg": round(s["check"]["median_deg"], 2),
                       "direction_max_deg": round(s["check"]["max_deg"], 2),
                       "floor_median_cm": round(100 * q.get("floor_median_m", float("nan")), 2),
                       "travel_ratio": round(q["travel_ratio"], 3),
                       "sliding_cm_s": round(100 * q["sliding_mps"], 2) if "sliding_mps" in q else None,
                       "source_sliding_cm_s": round(100 * q["source_sliding_mps"], 2) if "sliding_mps" in q else None}
                k = s.get("skin") or {}
                row.update({f"skin_{n}": k.get(n) for n in ("lowest_median_pct", "lowest_p5_pct", "stretch_max",
                                                             "own_stretch_max", "trunk_median_deg", "head_median_deg",
                                                             "warnings")})
                rows.append(row)
                print(f"{clip.name:36s} -> {tgt.name:28s} lowest foot {row['floor_median_cm']:+.1f} cm, travel "
                      f"x{row['travel_ratio']:.2f}, planted feet {row['sliding_cm_s']} cm/s (source "
                      f"{row['source_sliding_cm_s']}), bones {row['direction_median_deg']:.1f} deg median / "
                      f"{row['direction_max_deg']:.1f} max, {row['frames']} frames in {row['seconds']:.1f} s"
                      + (f"; skin lowest {k['lowest_median_pct']:+.1f} % (5th pct {k['lowest_p5_pct']:+.1f} %), "
                         f"stretch {k['stretch_max']:.2f}x, trunk {k.get('trunk_median_deg', float('nan')):.0f} / head "
                         f"{k.get('head_median_deg', float('nan')):.0f} deg" + (" WARNING" if k["warnings"] else "")
                         if k else ""), flush=True)
            remove_data(made)
    return rows


def run_sensor(args: argparse.Namespace) -> int:
    """``bench sensor`` (core/evaluation/sensor_bench.py)."""
    from ..core.evaluation.sensor_bench import run

    result = run(args.identity, args.cloud_points, Path(args.work) if args.work else None, args.cases)
    result["machine"] = f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores"
    if args.json_out:
        write_json(args.json_out, result)
    return 0


def _threads() -> int:
    import torch

    return torch.get_num_threads()


def run_render(args: argparse.Namespace) -> int:
    """``render-interpolation`` between two training identities in a fresh process (so that the
    figure includes loading, as a farm task would), timed per step from its manifest."""
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        codes = []
        for k in (0, 7):
            p = Path(tmp) / f"id{k}.npz"
            subprocess.run([sys.executable, "-m", "latenthuman", "codes", "--identity", str(k), "--out", str(p)],
                           check=True, capture_output=True)
            codes.append(str(p))
        t0 = time.perf_counter()
        r = subprocess.run([sys.executable, "-m", "latenthuman", "render-interpolation", "--codes", *codes, "--steps",
                            str(args.steps), "--resolution", str(args.resolution), "--engine", args.engine,
                            "--out", str(Path(tmp) / "out")], capture_output=True, text=True)
        wall = time.perf_counter() - t0
        if r.returncode != 0:
            raise CommandError(r.stderr.strip().splitlines()[-1] if r.stderr.strip() else "render failed")
        manifest = json.loads((Path(tmp) / "out" / "manifest.json").read_text())
    steps = manifest["steps"]
    per_step = [s["extract_seconds"] + s["render_seconds"] for s in steps]
    out = {"engine": args.engine, "resolution": args.resolution, "steps": len(steps),
           "seconds_per_step": sum(per_step) / len(per_step),
           "extract_seconds_per_step": sum(s["extract_seconds"] for s in steps) / len(steps),
           "render_seconds_per_step": sum(s["render_seconds"] for s in steps) / len(steps),
           "wall_seconds_with_startup": wall, "machine": f"{platform.machine()} {os.cpu_count()} CPUs"}
    print(f"{args.engine} {args.resolution}x{args.resolution}: {out['seconds_per_step']:.2f} s/step "
          f"(extract {out['extract_seconds_per_step']:.2f} s + render {out['render_seconds_per_step']:.2f} s); "
          f"{wall:.1f} s wall for {len(steps)} steps with start-up")
    print(json.dumps(out))
    if args.json_out:
        write_json(args.json_out, out)
    return 0


def run_template(args: argparse.Namespace) -> int:
    """The figures of the fixed-topology body (core.model.template) on training identities and shapes sampled from the
    shape space (docs/design.md, "Production bodies")."""
    import numpy as np

    from ..core.geometry import point_to_mesh_distance
    from ..core.model.bundle import ModelBundle
    from ..core.model.extract import ExtractConfig, extract
    from ..core.model.template import fit_template, folded_faces, shipped_template, triangle_quality

    bundle = ModelBundle.load(args.checkpoint)
    template = shipped_template()
    bodies = [(f"training identity {int(bundle.train_identities[i])}", bundle.train_codes[i], bundle.train_joints[i])
              for i in range(min(args.limit, len(bundle.train_codes)))]
    bodies += [(f"sampled shape {seed}", *bundle.sample_shape(seed)) for seed in range(args.limit)]
    own = triangle_quality(template.vertices, template.faces)
    print(f"template (Anny's mean training body): {len(template.vertices)} vertices, min angle median "
          f"{own['min_angle_deg_median']:.1f} deg, 1 % below {own['min_angle_deg_p01']:.1f} deg", flush=True)
    rows = []
    zero = np.zeros((24, 3), np.float32)
    for name, code, joints in bodies:
        code, joints = code.float(), joints.float()
        res = fit_template(bundle.sdf, code, joints, template, template.coefficients(bundle, code))
        q = triangle_quality(res.vertices, template.faces)
        mc = extract(bundle.sdf, code, joints, zero, cfg=ExtractConfig(resolution=256))
        a = point_to_mesh_distance(res.vertices, mc.vertices, mc.faces)
        b = point_to_mesh_distance(mc.vertices, res.vertices, template.faces)
        row = {"body": name, "seconds": res.seconds, "sdf_abs_median_mm": 1000 * res.sdf_abs_median_m,
               "sdf_abs_p99_mm": 1000 * res.sdf_abs_p99_m, "chamfer_mm": 1000 * float(0.5 * (a.mean() + b.mean())),
               "folded": folded_faces(res.start, res.vertices, template.faces), **q}
        rows.append(row)
        print(f"{name}: |SDF| median {row['sdf_abs_median_mm']:.3f} mm, 99 % {row['sdf_abs_p99_mm']:.2f} mm; Chamfer to "
              f"marching cubes 256^3 {row['chamfer_mm']:.2f} mm; min angle median {q['min_angle_deg_median']:.1f} deg, "
              f"1 % below {q['min_angle_deg_p01']:.1f}, smallest {q['min_angle_deg_min']:.2f}; {row['folded']} folded, "
              f"{q['degenerate']} degenerate; {res.seconds:.2f} s", flush=True)
    # the same vertices at a pose (Refine Pose, posed renders): skinning, then onto the posed SDF
    import torch

    from ..core.model.posed_sdf import BodyEvaluator
    from ..core.model.poses import casual_apose, key_poses
    from ..core.model.template import pose_template, template_body

    posed_rows = []
    for name, code, joints in bodies[:: max(args.limit, 1)]:  # one body of each kind
        code, joints = code.float(), joints.float()
        body = template_body(bundle, code, joints, template)
        for pose_name, theta in (("A-pose", casual_apose().numpy()), ("seated", key_poses()[0].numpy()),
                                 ("crouch", key_poses()[2].numpy())):
            res = pose_template(bundle.sdf, code, joints, theta, None, body.vertices, body.weights, template.faces,
                                neighbours=template.neighbours)
            ev = BodyEvaluator(bundle.sdf, code, joints, theta)
            s = ev.sdf(torch.from_numpy(res.vertices).float()).numpy()
            skinned = ev.sdf(torch.from_numpy(res.skinned).float()).abs()
            row = {"body": name, "pose": pose_name, "seconds": res.fit.seconds,
                   "skinned_p99_mm": 1000 * float(np.quantile(skinned.numpy(), 0.99)),
                   "sdf_abs_median_mm": 1000 * res.fit.sdf_abs_median_m, "sdf_abs_p99_mm": 1000 * res.fit.sdf_abs_p99_m,
                   "outside_2mm_pct": 100 * float((s > 0.002).mean()),
                   "folded": folded_faces(res.skinned, res.vertices, template.faces)}
            posed_rows.append(row)
            print(f"{name}, {pose_name}: skinning alone 99 % {row['skinned_p99_mm']:.1f} mm off the posed SDF; refined "
                  f"|SDF| median {row['sdf_abs_median_mm']:.3f} mm, 99 % {row['sdf_abs_p99_mm']:.2f} mm, "
                  f"{row['outside_2mm_pct']:.2f} % more than 2 mm outside; {row['folded']} folded; "
                  f"{res.fit.seconds:.2f} s", flush=True)
    out = {"template": own, "bodies": rows, "posed": posed_rows,
           "worst": {k: max(r[k] for r in rows) for k in ("seconds", "sdf_abs_median_mm", "sdf_abs_p99_mm", "chamfer_mm",
                                                        "folded", "degenerate")}}
    print("worst: " + ", ".join(f"{k} {v:.3g}" for k, v in out["worst"].items()))
    if args.json_out:
        write_json(args.json_out, out)
    return 0


def run_finetune(args: argparse.Namespace) -> int:
    """The fine-tuning benchmark (core.evaluation.finetune_bench): per person, base vs fine-tuned
    two-sided error to the true body on scans the fine-tune never saw; the mean and the worst person."""
    from ..core.evaluation.finetune_bench import CAPTURES, people, run_bench
    from .finetune import finetune_config

    selected = people(args.half, args.people.split(",") if args.people else None)
    cfg = finetune_config(args, threads=args.threads)
    rows, out = run_bench(selected, args.work, args.checkpoint, cfg, args.mesh_resolution, args.json_out,
                          args.surface_points, log=lambda m: print(m, flush=True))
    print(f"\n{'capture':<40} {'people':>6} {'base mm':>8} {'tuned mm':>8} {'mean':>7} {'worst':>7}")
    for c, s in out["captures"].items():
        print(f"{CAPTURES[c].label:<40} {s['people']:>6} {s['base_mm']:>8.2f} {s['finetuned_mm']:>8.2f} "
              f"{100 * s['mean_change']:>+6.1f}% {100 * s['worst_change']:>+6.1f}%")
    print(f"{'all':<40} {out['people']:>6} {out['base_mm']:>8.2f} {out['finetuned_mm']:>8.2f} "
          f"{100 * out['mean_change']:>+6.1f}% {100 * out['worst_change']:>+6.1f}% (worst: {out['worst_person']})")
    if args.picture:
        from ..core.geometry import point_to_mesh_distance
        from ..core.plots import error_views

        panels = []
        for r in rows:
            truth = r["_held"][0]
            for name in ("base", "finetuned"):
                v, _ = r["_meshes"][name][0]
                err = 1000 * point_to_mesh_distance(v, truth.vertices, truth.faces)
                panels.append((f"{r['person']} {name}: {r['scans'][0][name]['two_sided_mm']:.1f} mm", v, err))
        error_views(panels, args.picture, title="Held-out scans fitted: distance to the true body (mm)", columns=4)
    return 0
