"""``latenthuman render-interpolation``: headless pictures of shape interpolations (also as
``blender -b -c latenthuman render-interpolation ...``).

One interpolation from the command line (``--codes A.npz B.npz ... --steps N``) or many from a
job file (``--job FILE.json``, see :mod:`latenthuman.core.model.interpolation`); ``--range a:b``
renders a slice of the job's steps for render farms. Per interpolation folder: ``step_NNN.png``,
``contact_sheet.png``, optional ``steps.mp4`` and meshes, ``manifest.json`` (written last, once
every step exists, by whichever slice completes the set; a folder without it is unfinished).
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

from . import CommandError, add_threads_option


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("render-interpolation", help="render shape interpolations headless (PNG steps, contact sheet, "
                                                    "MP4, manifest)")
    p.add_argument("--codes", nargs="+", metavar="CODES.npz", help="two or more code files, interpolated in order")
    p.add_argument("--job", help="JSON job listing many interpolations (instead of --codes)")
    p.add_argument("--out", required=True, help="output folder (one sub-folder per interpolation of a job)")
    p.add_argument("--steps", type=int, default=5, help="pictures along the path, ends included (default 5)")
    p.add_argument("--name", default="interpolation", help="name of a --codes interpolation (its folder for jobs)")
    p.add_argument("--through", default="linear", help="linear (codes and joints) or prior (joints via VJointer)")
    p.add_argument("--pose", default="A", help="T, A, a theta .npy, a code file with theta, or MOTION.npz:FRAME")
    p.add_argument("--engine", default="workbench", help="workbench (default), cycles (CPU) or eevee")
    p.add_argument("--resolution", type=int, help="square picture size in pixels (default 512)")
    p.add_argument("--width", type=int)
    p.add_argument("--height", type=int)
    p.add_argument("--samples", type=int, default=16, help="Cycles/EEVEE samples")
    p.add_argument("--antialiasing", default="fxaa", help="Workbench: fxaa (default: one pass, edges smoothed) or "
                                                           "5, 8, 11, 16, 32 passes averaged (each costs a pass)")
    p.add_argument("--body-mesh", default="template", help="template (default: one topology and UV map for every step, "
                                                          "the same vertices moved onto each posed body) or marching-cubes")
    p.add_argument("--mesh-resolution", type=int, default=128, help="marching-cubes grid (default 128)")
    p.add_argument("--meshes", nargs="*", default=[], metavar="FMT", help="also write meshes: ply and/or glb")
    p.add_argument("--mp4", action="store_true", help="also an MP4 of the steps (Blender's FFmpeg output)")
    p.add_argument("--fps", type=int, default=12, help="MP4 frame rate")
    p.add_argument("--range", dest="slice", metavar="A:B", help="render only the job's steps A..B-1 (render farms)")
    p.add_argument("--checkpoint", help="model file (default: the shipped one)")
    p.add_argument("--allow-other-checkpoint", action="store_true", help="accept code files made with another model")
    add_threads_option(p)
    p.set_defaults(func=run)


def _interpolations(args):
    from ..core.model.interpolation import Interpolation, load_job

    if bool(args.codes) == bool(args.job):
        raise CommandError("give either --codes A.npz B.npz ... or --job FILE.json")
    if args.job:
        return load_job(args.job)
    width = args.width or args.resolution or 512
    height = args.height or args.resolution or 512
    return [Interpolation(codes=[str(Path(c).resolve()) for c in args.codes], name=args.name, steps=args.steps,
                          through=args.through, pose=args.pose, engine=args.engine, width=width, height=height,
                          samples=args.samples, antialiasing=args.antialiasing, mesh_resolution=args.mesh_resolution,
                          body_mesh=args.body_mesh, meshes=list(args.meshes),
                          mp4=args.mp4, fps=args.fps).check()]


def run(args: argparse.Namespace) -> int:
    from ..core.io.codes import checkpoint_id
    from ..core.io.files import ensure_writable_dir, write_json
    from ..core.model.bundle import ModelBundle
    from ..core.model.checkpoint import DEFAULT_CHECKPOINT
    from ..core.model.interpolation import interpolate, load_path_codes, parse_range, resolve_pose, step_parameters

    jobs = _interpolations(args)
    out = Path(args.out)
    ensure_writable_dir(out)
    # every input is checked before anything is rendered
    bundle = ModelBundle.load(args.checkpoint)
    ckpt = checkpoint_id(args.checkpoint or DEFAULT_CHECKPOINT)
    prepared = []
    for job in jobs:
        codes = load_path_codes(job.codes, ckpt, bundle.sdf.cfg.shape_dim, args.allow_other_checkpoint)
        theta = resolve_pose(job.pose)
        joint_prior = bundle.require_priors()[1] if job.through == "prior" else None
        params = step_parameters(len(codes), job.steps)
        steps = [interpolate(codes, float(t), job.through, joint_prior) for t in params]
        prepared.append((job, codes, theta, params, steps))
    units = [(j, s) for j, (job, *_) in enumerate(prepared) for s in range(job.steps)]
    a, b = parse_range(args.slice, len(units))
    todo = units[a:b]
    from ..blender.render_stage import Stage
    from .progress import bar

    total_t0 = time.perf_counter()
    done = 0
    with bar(len(todo), "rendering", unit="step") as pbar:
        for j, (job, codes, theta, params, steps) in enumerate(prepared):
            mine = [s for jj, s in todo if jj == j]
            if not mine:
                continue
            folder = out / job.name if args.job else out
            ensure_writable_dir(folder)
            # the framing depends on every step of the interpolation (not the slice): slices agree
            lo, hi = _bounds(theta, steps)
            stage = Stage(job.engine, job.width, job.height, job.samples, lo, hi, job.antialiasing)
            records = []
            warm, last = None, None  # the previous step's template body (canonical and posed) and its index
            for s in mine:
                z, joints = steps[s]
                t0 = time.perf_counter()
                # each step starts from the one before within chains of CHAIN steps that start afresh, so that a
                # farm's slices give the very pictures one run gives: a slice that begins inside a chain first
                # makes the chain's earlier bodies (not rendered)
                anchor = s - s % CHAIN
                if s == anchor or last != s - 1:
                    warm = None
                    for p in range(anchor, s):
                        _, warm = _body_mesh(bundle, *steps[p], theta, job, warm)
                mesh, warm = _body_mesh(bundle, z, joints, theta, job, warm)
                last = s
                t1 = time.perf_counter()
                stage.show(mesh.vertices, mesh.faces)
                picture = folder / f"step_{s:03d}.png"
                stage.render(picture)
                t2 = time.perf_counter()
                files = [picture.name]
                for fmt in job.meshes:
                    files.append(_save_mesh(mesh, folder / f"step_{s:03d}.{fmt}"))
                records.append({"index": s, "t": float(params[s]), "file": picture.name, "files": files,
                                "vertices": int(len(mesh.vertices)), "extract_seconds": round(t1 - t0, 3),
                                "render_seconds": round(t2 - t1, 3)})
                done += 1
                pbar.update(1)
            parts = folder / "parts"
            parts.mkdir(exist_ok=True)
            write_json(parts / f"steps_{mine[0]:03d}-{mine[-1]:03d}.json", {"steps": records})
            _finish_if_complete(folder, job, codes, ckpt)
    seconds = time.perf_counter() - total_t0
    print(f"rendered {done} steps in {seconds:.1f} s ({seconds / max(done, 1):.2f} s/step) into {out}")
    return 0


#: steps of an interpolation whose bodies start from the step before (then one starts from the predicted mesh again)
CHAIN = 10


def _bounds(theta, steps):
    """Axis-aligned bounds of every step's posed skeleton, padded for flesh, head and feet."""
    import numpy as np
    import torch

    from ..core.model.kinematics import forward_kinematics

    pts = []
    for _, joints in steps:
        fk = forward_kinematics(torch.from_numpy(theta)[None].double(), torch.from_numpy(joints)[None].double())
        pts.append(fk.joints[0].numpy())
    pts = np.concatenate(pts)
    lo, hi = pts.min(0), pts.max(0)
    lo = lo - np.array([0.15, 0.15, 0.12])
    hi = hi + np.array([0.15, 0.15, 0.25])
    return lo, hi


def _body_mesh(bundle, z, joints, theta, job, warm=None):
    """(mesh, warm): one step's posed body, the template carried onto the canonical SDF and moved onto the posed
    one (core.model.template), warm-started from the previous step's (``warm``: what the last call returned;
    the template's vertices then move only by the residual of the small change, in one network pass or a few),
    or a marching-cubes surface of the posed SDF (``warm`` None)."""
    import numpy as np

    theta = theta.astype(np.float32)
    if job.body_mesh == "template":
        from ..core.model.template import pose_template, shipped_template, template_body

        previous = None if warm is None else (warm[0].vertices, warm[2], warm[3])
        body = template_body(bundle, z, joints, previous=previous, measure=False)
        posed = pose_template(bundle.sdf, z, joints, theta, None, body.vertices, body.weights, body.faces,
                              neighbours=shipped_template().neighbours, previous=None if warm is None else warm[1],
                              measure=False)
        from ..core.model.extract import Mesh

        v = posed.vertices.astype(np.float32)  # no normals: Blender makes its own, the files take the UV map's
        return Mesh(vertices=v, faces=body.faces, normals=None, weights=body.weights, uvs=body.uvs), (body, posed, z, joints)
    from ..core.model.extract import ExtractConfig, extract

    return extract(bundle.sdf, z, joints, theta, cfg=ExtractConfig(resolution=job.mesh_resolution)), None


def _save_mesh(mesh, path: Path) -> str:
    """PLY or GLB through trimesh; a template body's texture coordinates go with it (its vertices
    split where the UV map has seams, as every exporter must)."""
    import numpy as np
    import trimesh

    from ..core.io.files import atomic_path

    if mesh.uvs is None:
        out = trimesh.Trimesh(mesh.vertices, mesh.faces, vertex_normals=mesh.normals, process=False)
    else:
        corners = np.concatenate([mesh.faces.reshape(-1, 1).astype(np.float64), mesh.uvs.reshape(-1, 2)], axis=1)
        unique, inverse = np.unique(corners, axis=0, return_inverse=True)
        out = trimesh.Trimesh(mesh.vertices[unique[:, 0].astype(np.int64)], inverse.reshape(-1, 3), process=False,
                              visual=trimesh.visual.TextureVisuals(uv=unique[:, 1:]))
    with atomic_path(path, keep_suffix=True) as tmp:
        out.export(tmp)
    return path.name


def _finish_if_complete(folder: Path, job, codes, ckpt: str) -> None:
    """Once every step's picture and record exist (from one run or many slices): the contact
    sheet, the MP4 and manifest.json, written last."""
    import bpy
    import matplotlib.image as mpimg

    from ..core.io.files import atomic_path, file_sha256, write_json
    from ..core.plots import contact_sheet
    from ..core.version import __version__

    records = {}
    for part in sorted((folder / "parts").glob("steps_*.json")):
        for r in json.loads(part.read_text())["steps"]:
            records[r["index"]] = r
    if sorted(records) != list(range(job.steps)) or not all((folder / r["file"]).is_file() for r in records.values()):
        print(f"{job.name}: {len(records)} of {job.steps} steps done; the manifest comes with the last slice")
        return
    ordered = [records[i] for i in range(job.steps)]
    pictures = [folder / r["file"] for r in ordered]
    images = [mpimg.imread(p) for p in pictures]
    sheet_path = folder / "contact_sheet.png"
    with atomic_path(sheet_path, keep_suffix=True) as tmp:
        w, h = contact_sheet(images, [f"{r['index']}: t = {r['t']:.2f}" for r in ordered], tmp)
    outputs = {"pictures": [p.name for p in pictures], "contact_sheet": sheet_path.name,
               "contact_sheet_size": [w, h]}
    if job.mp4:
        from ..blender.render_stage import encode_mp4

        encode_mp4(pictures, job.fps, folder / "steps.mp4", job.width, job.height)
        outputs["mp4"] = "steps.mp4"
    import numpy
    import torch

    manifest = {
        "format": "latenthuman-render/1",
        "name": job.name,
        "parameters": {k: v for k, v in job.to_dict().items() if k != "codes"},
        "inputs": [{"path": p, "sha256": file_sha256(p), "source": c.source, "checkpoint": c.checkpoint}
                   for p, c in zip(job.codes, codes, strict=True)],
        "checkpoint": ckpt,
        "steps": ordered,
        "outputs": outputs,
        "software": {"latenthuman": __version__, "blender": bpy.app.version_string, "torch": torch.__version__,
                     "numpy": numpy.__version__, "python": sys.version.split()[0], "platform": platform.platform()},
        "complete": True,
    }
    write_json(folder / "manifest.json", manifest)
    print(f"{job.name}: complete ({job.steps} steps) -> {folder / 'manifest.json'}")
