"""``latenthuman bench ...``: benchmarks that print figures (speed, evaluations, memory).

``bench extract``: mesh extraction at 128^3 and 256^3 for (a) multiresolution with every part
(``mise_all``), (b) ours, and with ``--dense`` (c) dense with every part at 128^3. Each run is a
fresh subprocess so that its peak resident memory is its own.
"""

from __future__ import annotations

import argparse
import json
import platform
import resource
import subprocess
import sys
import time
from pathlib import Path

from . import CommandError

MODES = {
    "ours": {},
    "mise_all": {"candidates": 24},
    "dense_all": {"candidates": 24, "dense": True},
}


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="benchmarks: extract (more with later issues)")
    bsub = p.add_subparsers(dest="bench_command", metavar="BENCH", required=True)
    e = bsub.add_parser("extract", help="mesh extraction speed, evaluations and peak memory")
    e.add_argument("--json", dest="json_out", help="write the figures here")
    e.add_argument("--dense", action="store_true", help="also dense evaluation of every part at 128^3 (minutes)")
    e.add_argument("--checkpoint", help="model file (default: the shipped one)")
    e.add_argument("--threads", type=int, default=0, help="torch CPU threads (0: default)")
    e.set_defaults(func=run_extract)
    one = bsub.add_parser("extract-one", help="(internal) one extraction measured in a fresh process")
    one.add_argument("--resolution", type=int, required=True)
    one.add_argument("--mode", choices=tuple(MODES), required=True)
    one.add_argument("--checkpoint")
    one.add_argument("--threads", type=int, default=0)
    one.set_defaults(func=run_extract_one)


def _bench_body():
    """A held-out identity (the first test identity) in a fixed procedural pose."""
    import numpy as np

    from ..core.anny_body import AnnyRig
    from ..core.poses import sample_procedural
    from ..core.shapes import sample_identity, test_identities

    rig = AnnyRig()
    ident = sample_identity(test_identities(1)[0], 0, rig.local_change_labels)
    body = rig.canonical(ident.phenotype, ident.local_changes)
    return body.joints.float(), sample_procedural(1, np.random.default_rng(2024))[0].float()


def run_extract_one(args: argparse.Namespace) -> int:
    import torch

    from ..core.bundle import ModelBundle
    from ..core.extract import ExtractConfig, extract

    if args.threads:
        torch.set_num_threads(args.threads)
    bundle = ModelBundle.load(args.checkpoint)
    joints, theta = _bench_body()
    cfg = ExtractConfig(resolution=args.resolution, **MODES[args.mode])
    extract(bundle.sdf, bundle.mean_code, joints, theta, cfg=ExtractConfig(resolution=32))  # warm-up
    base_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t0 = time.perf_counter()
    mesh = extract(bundle.sdf, bundle.mean_code, joints, theta, cfg=cfg)
    seconds = time.perf_counter() - t0
    peak_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    print(json.dumps({"seconds": round(seconds, 3), "evaluations": mesh.stats["evaluations"],
                      "peak_mb": round(peak_kb / 1024, 1), "extraction_peak_increase_mb": round((peak_kb - base_kb) / 1024, 1),
                      "vertices": mesh.stats["vertices"]}))
    return 0


def run_extract(args: argparse.Namespace) -> int:
    plan = [("128", "ours"), ("128", "mise_all"), ("256", "ours"), ("256", "mise_all")]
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
              f"peak {fig['peak_mb']:7.1f} MB")
    for res in ("128", "256"):
        r = results[res]
        print(f"{res}^3: ours uses {r['mise_all']['evaluations'] / r['ours']['evaluations']:.1f}x fewer evaluations "
              f"than multiresolution with every part, {r['mise_all']['seconds'] / r['ours']['seconds']:.1f}x faster")
    results["machine"] = {"platform": platform.platform(), "processor": platform.processor(),
                          "cpus": __import__("os").cpu_count()}
    if args.json_out:
        Path(args.json_out).write_text(json.dumps(results, indent=1))
    return 0
