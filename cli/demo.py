"""``latenthuman demo --out DIR``: the whole product headless on embedded defaults.

Synthesises a held-out scan (an unseen Anny identity in a casual A-pose, with noise), fits a
body to it in Blender through the functions the add-on's operators call (blender/), swaps shapes with a second body, drives the
fitted body with a generated motion (AMASS-style .npz import), tracks a short point-cloud
sequence of the same person, retargets the tracked motion onto Rigify's human meta-rig and onto
a skinned character (the CC0 robot where the development data folder - $LATENTHUMAN_DATA or
../shared/data - is there, the cartoon rig otherwise), renders a picture, and renders a shape-interpolation strip with
``render-interpolation`` (batch rendering); writes ``demo.blend``, the images and ``report.md``
(metrics and timings).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

from . import CommandError


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="run the whole product headless and write a report")
    p.add_argument("--out", default="out", help="output folder (default: out)")
    p.add_argument("--track-frames", type=int, default=12)
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=run)


def _render(scene, path: Path, width: int = 512, height: int = 512) -> None:
    import bpy

    scene.render.engine = "BLENDER_WORKBENCH"
    scene.render.resolution_x, scene.render.resolution_y = width, height
    scene.render.filepath = str(path)
    scene.display.shading.light = "STUDIO"
    scene.display.shading.color_type = "OBJECT"
    bpy.ops.render.render(write_still=True)


def _camera(scene, objects, name: str = "Camera", aspect: float = 1.0):
    import bpy
    from mathutils import Vector

    pts = [o.matrix_world @ Vector(c) for o in objects for c in o.bound_box]
    lo = Vector((min(p.x for p in pts), min(p.y for p in pts), min(p.z for p in pts)))
    hi = Vector((max(p.x for p in pts), max(p.y for p in pts), max(p.z for p in pts)))
    centre, size = (lo + hi) / 2, max((hi - lo).x, (hi - lo).z * aspect)
    cam = bpy.data.objects.new(name, bpy.data.cameras.new(name))
    scene.collection.objects.link(cam)
    cam.data.type = "ORTHO"
    cam.data.ortho_scale = size * 1.15
    cam.location = centre + Vector((0.0, -6.0, 0.0))
    cam.rotation_euler = (np.pi / 2, 0.0, 0.0)
    scene.camera = cam
    return cam


def _data_folder() -> Path | None:
    """The development data folder (CC0 characters, CMU clips): $LATENTHUMAN_DATA or ../shared/data."""
    for p in (os.environ.get("LATENTHUMAN_DATA"), Path(__file__).resolve().parents[2] / "shared" / "data"):
        if p and Path(p, "rigs").is_dir():
            return Path(p)
    return None


def _skinned_character(bpy):
    """The CC0 Quaternius robot (glTF, skinned), scaled to about 1.7 m, or None without the data."""
    data = _data_folder()
    glb = data / "rigs" / "quaternius_robot_raylib.glb" if data else None
    if glb is None or not glb.is_file():
        return None
    before = set(bpy.data.objects)
    bpy.ops.import_scene.gltf(filepath=str(glb))
    arm = next((o for o in bpy.data.objects if o not in before and o.type == "ARMATURE"), None)
    if arm is None:
        return None
    arm.name = "Robot"
    arm.scale = (0.5, 0.5, 0.5)  # 3.4 m as modelled
    return arm


def run(args: argparse.Namespace) -> int:
    """The demo with the Blender library's schema registered alone (no add-on, no operators: the same functions
    the operators call)."""
    from ..blender.schema import registered

    with registered():
        return _run(args)


def _run(args: argparse.Namespace) -> int:
    import bpy
    import torch

    from ..blender import bodies
    from ..blender.body_edits import add_body, apply_shapes, codes_from_source, import_amass_motion, shape_plan
    from ..blender.model_cache import get_bundle, run_work, thread_request
    from ..blender.retarget import retarget_onto
    from ..blender.scan_fit import add_fitted_body, fit_job, fit_summary
    from ..core.fitting.config import FitConfig, TrackConfig
    from ..core.fitting.track import track
    from ..core.geometry import sample_surface
    from ..core.io.amass import write_amass
    from ..core.model.kinematics import forward_kinematics
    from ..core.model.poses import smooth_motion
    from ..core.training.anny import AnnyRig
    from ..core.training.identities import test_identities
    from ..core.training.synthetic_scans import held_out_body

    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise CommandError(f"cannot create {out}: {exc.strerror}") from exc
    t_all = time.perf_counter()
    timings: dict[str, float] = {}
    metrics: dict[str, object] = {}

    def timed(name: str, t0: float) -> None:
        timings[name] = round(time.perf_counter() - t0, 2)
        print(f"  {name}: {timings[name]:.1f} s", flush=True)

    print("LatentHuman demo", flush=True)
    t0 = time.perf_counter()
    bundle = get_bundle()  # the shipped model, the one the Blender functions use
    rig = AnnyRig()
    held = held_out_body(rig, test_identities(1)[0], rng=np.random.default_rng(args.seed), jitter=0.04, placed=False)
    person, rng = held.body, held.rng
    timed("load model and Anny", t0)
    # -- a held-out scan: unseen identity, casual A-pose, 5000 points with 3 mm noise ---------------
    scan = sample_surface(held.vertices, person.faces, person.weights.numpy(), 5000, rng)
    scan_pts = scan["points"] + rng.normal(scale=0.003, size=scan["points"].shape)
    # -- Blender scene ------------------------------------------------------------------------------
    bpy.ops.wm.read_homefile(use_empty=True)
    ctx = bpy.context
    scene = ctx.scene
    me = bpy.data.meshes.new("scan")
    me.from_pydata(scan_pts.tolist(), [], [])
    scan_obj = bpy.data.objects.new("scan", me)
    scene.collection.objects.link(scan_obj)
    t0 = time.perf_counter()
    # Fit to Scan's defaults (operators/fit_scan.py), as an artist's first click runs it
    work, scan_world = fit_job(ctx, scan_obj, FitConfig(up_axis="z", mesh_resolution=128, pose_space="hybrid"))
    res, _ = run_work(work, None, *thread_request(ctx))
    fitted = add_fitted_body(ctx, scan_obj, res, scan_world)
    print("  " + fit_summary(fitted.name, res.report), flush=True)
    timed("fit to scan (5000 points)", t0)
    metrics["fit_d_s2m_mm"] = round(float(fitted["latenthuman_fit_d_s2m_m"]) * 1000, 2)
    fitted.name = "Fitted"
    # -- a second body, then swap shapes --------------------------------------------------------------
    t0 = time.perf_counter()
    second, _ = add_body(ctx, bundle, codes_from_source(bundle, "RANDOM", seed=7), "Second")
    timed("add body", t0)
    second.location = (1.2, 0.0, 0.0)
    t0 = time.perf_counter()
    for _ in range(2):  # exchanged, and back: the fitted body keeps the scan's shape
        apply_shapes(ctx, bundle, shape_plan([fitted, second], fitted, "EXCHANGE")[1])
    timed("swap shapes (twice)", t0)
    # -- drive the fitted body with a generated motion (AMASS-style npz) -----------------------------
    motion = smooth_motion(60, args.seed)
    root = np.tile([0.0, 0.0, float(fitted.pose.bones["pelvis"].head[2])], (60, 1))
    root[:, 1] = -np.linspace(0, 0.6, 60)
    npz = out / "generated_motion.npz"
    write_amass(npz, motion, root, 30.0)
    t0 = time.perf_counter()
    import_amass_motion(scene, fitted, str(npz))
    timed("import 60-frame motion", t0)
    # -- track a short point-cloud sequence of the same person -----------------------------------------
    T = args.track_frames
    frames, gt = [], []
    for t in range(T):
        v, skel = person.pose(torch.from_numpy(motion[t]), torch.from_numpy(root[t]))
        s = sample_surface(v[0].numpy(), person.faces, person.weights.numpy(), 1000, rng)
        frames.append(s["points"] + rng.normal(scale=0.005, size=s["points"].shape))
        gt.append(skel.joints[0].numpy())
    codes = bodies.codes_of(fitted)
    t0 = time.perf_counter()
    res = track(bundle, frames, codes.shape_code, codes.joints, TrackConfig(),
                init_theta=held.theta.numpy(), init_root=root[0])
    timed(f"track {T} frames", t0)
    fk = forward_kinematics(torch.from_numpy(res.theta).float(), torch.from_numpy(codes.joints)[None].expand(T, -1, -1),
                            torch.from_numpy(res.root).float())
    # MPJPE against the person's true joints; the fitted skeleton differs slightly from the truth
    metrics["track_mpjpe_mm"] = round(float(np.linalg.norm(fk.joints.numpy() - np.stack(gt), axis=-1).mean()) * 1000, 1)
    metrics["track_fps"] = round(res.fps, 2)
    tracked, _ = add_body(ctx, bundle, bodies.codes_of(fitted), "Tracked", 96)  # the template: it keeps its UVs
    bodies.key_motion(tracked, res.theta, res.root, scene.frame_start, "tracked")
    tracked.location = (-1.2, 0.0, 0.0)
    # -- retarget the tracked motion onto Rigify's meta-rig and a skinned character ---------------------
    import addon_utils

    from ..blender import armature_io
    from ..core.retarget.synthetic_rigs import cartoon_rig

    addon_utils.enable("rigify", default_set=True)
    scene.frame_start, scene.frame_end = 1, T
    bpy.ops.object.armature_human_metarig_add()
    meta = bpy.context.active_object
    meta.name = "metarig"
    meta.location = (-2.6, 0.0, 0.0)
    armature_io.bone_mesh(bpy.context, meta, radius=0.03)
    character = _skinned_character(bpy)  # the CC0 robot with its own mesh, when the data folder is there
    if character is None:
        character = armature_io.build_armature(bpy.context, cartoon_rig(), "Cartoon")
        armature_io.bone_mesh(bpy.context, character, radius=0.03)
    character.location = (3.4 if character.name == "Robot" else 2.6, 0.0, 0.0)  # the robot's arms reach far
    # the rigs stand on the floor the bodies stand on (a body's origin is its pelvis)
    mesh = bodies.body_mesh(tracked)
    if mesh is not None:
        floor = min((mesh.matrix_world @ v.co)[2] for v in mesh.data.vertices)
        meta.location.z = character.location.z = floor
    t0 = time.perf_counter()
    for target in (meta, character):
        retarget_onto(tracked, target, scene.frame_start, scene.frame_end, name=f"Tracked->{target.name}")
        metrics[f"retarget_{target.name}_max_direction_error_deg"] = round(
            float(target.animation_data.action["latenthuman_max_direction_error_deg"]), 2)
        if "latenthuman_checked_median_deg" in target.animation_data.action:
            metrics[f"retarget_{target.name}_checked_median_deg"] = round(
                float(target.animation_data.action["latenthuman_checked_median_deg"]), 2)
    timed(f"retarget {T} frames onto the meta-rig and {character.name}", t0)
    # -- pictures -------------------------------------------------------------------------------------
    t0 = time.perf_counter()
    scene.frame_set(T // 2)
    visible = [o for o in scene.objects if o.type == "MESH"]
    _camera(scene, visible, aspect=1280 / 480)
    _render(scene, out / "demo.png", 1280, 480)
    timed("render the scene", t0)
    bpy.ops.wm.save_as_mainfile(filepath=str((out / "demo.blend").resolve()))
    # -- batch rendering: the fitted shape to the second body's, through render-interpolation --------
    from ..core.io.codes import BodyCodes, save_codes
    from . import main as cli_main

    for name, arm in (("fitted", fitted), ("second", second)):
        c = bodies.codes_of(arm)
        save_codes(out / f"{name}_codes.npz", BodyCodes(c.shape_code, c.joints, c.joint_latent, source=name,
                                                         checkpoint=c.checkpoint))
    t0 = time.perf_counter()
    rc = cli_main(["render-interpolation", "--codes", str(out / "fitted_codes.npz"), str(out / "second_codes.npz"),
                   "--steps", "5", "--resolution", "384", "--out", str(out / "interpolation")])
    if rc != 0:
        raise CommandError("render-interpolation failed in the demo")
    timed("render-interpolation (5 steps, 384x384)", t0)
    steps = json.loads((out / "interpolation" / "manifest.json").read_text())["steps"]
    metrics["render_seconds_per_step"] = round(sum(s["extract_seconds"] + s["render_seconds"] for s in steps) / len(steps), 2)
    timings["total"] = round(time.perf_counter() - t_all, 1)
    report = ["# LatentHuman demo report", "", "## Metrics", ""]
    # metric -> (comparison, limit, what the target is)
    targets = {"fit_d_s2m_mm": ("<=", 5.0, "mm (the fit target for 1000-point A-pose scans)"),
               "track_mpjpe_mm": ("<=", 15.0, "mm (the tracking target at 1000 points)"),
               "track_fps": (">=", 1.0, "frames/s (the tracking target)"),
               "retarget_metarig_max_direction_error_deg": ("<=", 5.0, "deg (mapped bone directions)"),
               "retarget_Cartoon_max_direction_error_deg": ("<=", 5.0, "deg (mapped bone directions)"),
               "retarget_Robot_max_direction_error_deg": ("<=", 5.0, "deg (mapped bone directions)"),
               "retarget_metarig_checked_median_deg": ("<=", 1.0, "deg (Blender's evaluation of the baked bones)"),
               "retarget_Cartoon_checked_median_deg": ("<=", 1.0, "deg (Blender's evaluation of the baked bones)"),
               "retarget_Robot_checked_median_deg": ("<=", 1.0, "deg (Blender's evaluation of the baked bones)"),
               "render_seconds_per_step": ("<=", 3.0, "s at 512x512 (here 384x384)"),
               "total_minutes": ("<=", 15.0, "min (the whole demo)")}
    metrics["total_minutes"] = round(timings["total"] / 60, 2)
    missed = []
    for k, v in metrics.items():
        op, limit, what = targets[k]
        ok = v <= limit if op == "<=" else v >= limit
        if not ok:
            missed.append(k)
        report.append(f"- {k}: {v}   (target {op} {limit:g} {what}: {'met' if ok else '**NOT MET**'})")
    report += ["", "Targets not met: " + (", ".join(missed) if missed else "none")]
    report += ["", "## Timings (seconds)", ""] + [f"- {k}: {v}" for k, v in timings.items()]
    report += ["", "Files: demo.blend (bodies, the tracked body, the meta-rig and the CC0 robot - or the cartoon rig where",
               "../shared/data is absent - with their retargeted",
               "actions), demo.png, interpolation/ (step PNGs, contact_sheet.png, manifest.json), generated_motion.npz,",
               "fitted_codes.npz, second_codes.npz"]
    (out / "report.md").write_text("\n".join(report) + "\n")
    print(json.dumps({"metrics": metrics, "timings": timings, "targets_not_met": missed}))
    print(f"wrote {out}/demo.blend, demo.png, interpolation/contact_sheet.png, report.md")
    return 0
