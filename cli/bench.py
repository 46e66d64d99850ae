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

from ..core.evaluation.extract_bench import MODES
from ..core.io.files import write_json
from . import CommandError, add_threads_option
from .finetune import add_finetune_options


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
    r.add_argument("--sheets", metavar="DIR", help="write a contact sheet per clip and skinned character into DIR "
                   "(the skin from the side at three frames over the character's floor)")
    r.add_argument("--json", dest="json_out")
    r.set_defaults(func=run_retarget)
    rr = bsub.add_parser("render", help="seconds per interpolation step (the body + render), Workbench 512x512")
    rr.add_argument("--steps", type=int, default=6)
    rr.add_argument("--resolution", type=int, default=512)
    rr.add_argument("--engine", default="workbench")
    rr.add_argument("--antialiasing", default="fxaa", help="Workbench: fxaa (default) or 5, 8, 11, 16, 32 passes")
    rr.add_argument("--json", dest="json_out")
    add_shared_machine_options(rr)
    rr.set_defaults(func=run_render)
    tp = bsub.add_parser("template", help="the fixed-topology body: surface error against the SDF, triangle "
                                          "quality, Chamfer to the marching-cubes mesh, seconds per shape")
    tp.add_argument("--limit", type=int, default=3, help="bodies of each kind (training identities, sampled shapes)")
    tp.add_argument("--checkpoint")
    tp.add_argument("--json", dest="json_out")
    add_shared_machine_options(tp)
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
    sn.add_argument("--picture", help="PNG: the 1x Kinect frame's person points over the body fitted to it")
    sn.set_defaults(func=run_sensor)
    mk = bsub.add_parser("markers", help="optical mocap markers (45 and 85, 8-12 mm off the skin, 2 %% lost) on held-out "
                                         "people in an unseen motion, tracked: joint error, markers to body, frames/s")
    mk.add_argument("--frames", type=int, default=30)
    mk.add_argument("--counts", type=int, nargs="+", default=[45, 85])
    mk.add_argument("--people", type=int, default=2)
    mk.add_argument("--picture", help="PNG: the first person's tracked body with the markers over it, three frames")
    mk.add_argument("--body", nargs="+", choices=("scan", "markers"), default=["scan", "markers"],
                    help="where the tracked body's shape comes from: a scan fit of the first pose, the markers alone")
    mk.add_argument("--checkpoint")
    mk.add_argument("--json", dest="json_out")
    add_threads_option(mk)
    mk.set_defaults(func=run_markers)
    ds = bsub.add_parser("depth-sequence", help="a person turning half around in front of one depth camera (Kinect "
                                                "frames with the room), near enough for the upper body alone at the end: "
                                                "joint error in view, heading flips, carried frames")
    ds.add_argument("--identity", type=int, default=9, help="a held-out (test) Anny identity")
    ds.add_argument("--frames", type=int, default=60)
    ds.add_argument("--checkpoint")
    ds.add_argument("--picture", help="write a PNG of four frames' person points over the tracked body")
    ds.add_argument("--config", default="{}", help="TrackConfig fields as JSON, e.g. '{\"spine_twist_m2\": 0.002}'")
    ds.add_argument("--json", dest="json_out")
    add_threads_option(ds)
    ds.set_defaults(func=run_depth_sequence)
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
    from ..core.threads import cpu_times, stolen_share

    procs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(getattr(args, "load", 0))]
    start = cpu_times()
    try:
        if procs:
            time.sleep(0.5)  # let them reach full speed before anything is measured
            print(f"load: {len(procs)} busy core{'s' if len(procs) != 1 else ''} beside the benchmark", flush=True)
        yield
    finally:
        for proc in procs:
            proc.kill()
            proc.wait()
        share = stolen_share(start, cpu_times())
        if share is not None:
            print(f"hypervisor steal while it ran: {100 * share:.0f} % of the CPU time (on a shared VM the same "
                  "benchmark runs slower by about that share)", flush=True)


def run_extract_one(args: argparse.Namespace) -> int:
    from ..core.evaluation.extract_bench import extract_one

    print(json.dumps(extract_one(args.checkpoint, args.resolution, args.mode)))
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


def run_fit(args: argparse.Namespace) -> int:
    """``bench fit`` (core/evaluation/fit_bench.py)."""
    from ..core.evaluation.fit_bench import run
    from ..core.fitting.config import FitConfig

    overrides = _overrides(args.config, FitConfig)
    out = run(args.checkpoint, args.limit, args.conditions, overrides, args.peer, log=_log)
    print(json.dumps(out))
    if args.json_out:
        write_json(args.json_out, out)
    return 0


def run_track(args: argparse.Namespace) -> int:
    """``bench track`` (core/evaluation/track_bench.py)."""
    from ..core.evaluation.track_bench import run

    given = {"steps_per_frame": args.steps_per_frame or None, "solver": args.solver, "gn_steps": args.gn_steps or None,
             "extrapolate": args.extrapolate, "coverage_weight": args.coverage, "lr_final": args.lr_final}
    settings = {key: value for key, value in given.items() if value is not None}
    out = run(args.checkpoint, args.frames, args.points, args.shape_source, settings, log=_log)
    print(json.dumps(out))
    if args.json_out:
        write_json(args.json_out, out)
    return 0


def run_retarget(args: argparse.Namespace) -> int:
    """``bench retarget`` in the bpy module (blender/retarget_bench.py), with the schema registered alone."""
    import bpy

    from ..blender import schema
    from ..blender.retarget_bench import bake_figures, rig_rows, track_figures

    if args.frames < 2 or args.track_frames < 1:
        raise CommandError("--frames must be at least 2 and --track-frames at least 1")
    if args.sheets:
        try:
            Path(args.sheets).mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise CommandError(f"cannot create {args.sheets}: {exc.strerror}") from exc
    with schema.registered():
        bpy.ops.wm.read_homefile(use_empty=True)
        rigs, by_hand = rig_rows(Path(args.data) if args.data else None, log=_log,
                        sheets=Path(args.sheets) if args.sheets else None)
        bpy.ops.wm.read_homefile(use_empty=True)
        bake, theta, root = bake_figures(bpy.context, args.frames, log=_log)
        out = {**bake, "rigs": rigs, "posed_by_hand": by_hand, "machine": f"{platform.machine()} {os.cpu_count()} CPUs",
               "torch_threads": _threads()}
        if not args.no_track:
            out.update(track_figures(bpy.context, args.track_frames, theta, root, log=_log))
    print(json.dumps(out))
    if args.json_out:
        write_json(args.json_out, out)
    return 0


def run_sensor(args: argparse.Namespace) -> int:
    """``bench sensor`` (core/evaluation/sensor_bench.py)."""
    from ..core.evaluation.sensor_bench import run

    result = run(args.identity, args.cloud_points, Path(args.work) if args.work else None, args.cases,
                 picture=args.picture)
    return _written(args, result)


def run_markers(args: argparse.Namespace) -> int:
    """``bench markers`` (core/evaluation/marker_bench.py)."""
    from ..core.evaluation.marker_bench import run
    from ..core.threads import running_on

    with running_on(args.threads):
        result = run(args.checkpoint, args.frames, tuple(args.counts), args.people, log=_log, picture=args.picture,
                     bodies=tuple(args.body))
    return _written(args, result)


def run_depth_sequence(args: argparse.Namespace) -> int:
    """``bench depth-sequence`` (core/evaluation/depth_sequence_bench.py)."""
    from ..core.evaluation.depth_sequence_bench import run
    from ..core.fitting.config import TrackConfig
    from ..core.threads import running_on

    with running_on(args.threads):
        result = run(args.identity, args.frames, None, args.checkpoint, log=_log, picture=args.picture,
                     track_config=_overrides(args.config, TrackConfig))
    return _written(args, result)


def _overrides(text: str, config_class) -> dict:
    """``--config``'s fields of ``config_class`` (FitConfig, TrackConfig), checked: a wrong name or value is a
    CommandError."""
    try:
        overrides = json.loads(text)
        config_class(**overrides)
    except (ValueError, TypeError) as exc:
        raise CommandError(f"--config is not a JSON object of {config_class.__name__} fields: {exc}") from exc
    return overrides


def _written(args: argparse.Namespace, result: dict) -> int:
    """The result with the machine it ran on, written to ``--json`` if given; the command's exit status."""
    result["machine"] = f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores"
    if args.json_out:
        write_json(args.json_out, result)
    return 0


def _log(message: str) -> None:
    print(message, flush=True)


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
                            "--antialiasing", args.antialiasing, "--threads", str(args.threads),
                            "--out", str(Path(tmp) / "out")], capture_output=True,
                           text=True)
        wall = time.perf_counter() - t0
        if r.returncode != 0:
            raise CommandError(r.stderr.strip().splitlines()[-1] if r.stderr.strip() else "render failed")
        manifest = json.loads((Path(tmp) / "out" / "manifest.json").read_text())
    steps = manifest["steps"]
    per_step = [s["extract_seconds"] + s["render_seconds"] for s in steps]
    later = per_step[1:] or per_step  # after the first step each body starts from the previous one's
    out = {"engine": args.engine, "antialiasing": args.antialiasing, "resolution": args.resolution, "steps": len(steps),
           "seconds_per_step": sum(per_step) / len(per_step), "first_step_seconds": per_step[0],
           "later_step_seconds": sum(later) / len(later),
           "later_extract_seconds": sum(s["extract_seconds"] for s in steps[1:] or steps) / len(later),
           "extract_seconds_per_step": sum(s["extract_seconds"] for s in steps) / len(steps),
           "render_seconds_per_step": sum(s["render_seconds"] for s in steps) / len(steps),
           "wall_seconds_with_startup": wall, "machine": f"{platform.machine()} {os.cpu_count()} CPUs"}
    print(f"{args.engine} {args.resolution}x{args.resolution} ({args.antialiasing}): {out['seconds_per_step']:.2f} s/step "
          f"(extract {out['extract_seconds_per_step']:.2f} s + render {out['render_seconds_per_step']:.2f} s); first step "
          f"{out['first_step_seconds']:.2f} s, each later one {out['later_step_seconds']:.2f} s (its body "
          f"{out['later_extract_seconds']:.2f} s, warm-started from the step before); "
          f"{wall:.1f} s wall for {len(steps)} steps with start-up")
    print(json.dumps(out))
    if args.json_out:
        write_json(args.json_out, out)
    return 0


def run_template(args: argparse.Namespace) -> int:
    """``bench template`` (core/evaluation/template_bench.py)."""
    from ..core.evaluation.template_bench import run

    out = run(args.checkpoint, args.limit, log=_log)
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
