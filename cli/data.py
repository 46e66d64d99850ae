"""``latenthuman data build|show|template``: training/evaluation data and the body template from the Anny body model."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from . import CommandError


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("data", help="build training/evaluation data from Anny, or look at a sample")
    dsub = p.add_subparsers(dest="data_command", metavar="ACTION", required=True)
    b = dsub.add_parser("build", help="build (or resume) a sharded dataset of posed Anny bodies")
    b.add_argument("--out", required=True, help="output folder")
    b.add_argument("--identities", type=int, required=True, help="number of identities")
    b.add_argument("--poses-per-identity", type=int, required=True)
    b.add_argument("--seed", type=int, default=0)
    b.add_argument("--split", choices=("train", "test"), default="train",
                   help="train: seen identities; test: unseen (every 10th) identities")
    b.add_argument("--pose-offset", type=int, default=0,
                   help="first pose index: held-out motions of seen identities use e.g. 1000")
    b.add_argument("--mocap-dir", help="folder of BVH/FBX clips; without it, procedural poses only")
    b.add_argument("--surface-points", type=int, default=4000, help="M (paper: 4000)")
    b.add_argument("--box-points", type=int, default=800, help="Q in total over the parts (paper: 800)")
    b.add_argument("--samples-per-shard", type=int, default=64)
    b.add_argument("--children", action="store_true", help="include teens and children (age 5+)")
    b.add_argument("--no-local-changes", action="store_true", help="phenotypes only")
    b.add_argument("--raw", action="store_true", help="simulated raw scans (depth views, holes, noise; no signed "
                                                      "distances) instead of the watertight meshes")
    b.add_argument("--raw-views", type=int, default=3, help="depth views per raw scan (0: the whole surface)")
    b.add_argument("--raw-noise-mm", type=float, default=3.0, help="raw scans' noise (std, mm)")
    b.add_argument("--raw-holes", type=int, default=3, help="holes (5-12 cm) cut into each raw scan")
    b.set_defaults(func=run_build)
    r = dsub.add_parser("import-scans", help="a folder of raw scans (a sub-folder per person) as a raw dataset: each "
                                             "fitted for its pose, joints and code (resumes; bad files skipped)")
    r.add_argument("folder", help="scans (PLY/OBJ/PCD/NPY), directly or in a folder per person")
    r.add_argument("--out", required=True, help="dataset folder")
    r.add_argument("--checkpoint", help="model that fits the scans (default: the shipped one)")
    r.add_argument("--surface-points", type=int, default=16000,
                   help="M, points kept of each scan (default: %(default)s; give data build's 4000 to mix with its "
                        "datasets)")
    r.add_argument("--box-points", type=int, default=800, help="Q (as data build)")
    r.add_argument("--statue-scale", type=float, default=1.0, help="as fit: a statue's size relative to a person")
    r.add_argument("--keep-aside", type=int, default=1,
                   help="each person's last scans (of 3 or more) held out of training: the fine-tune stops and "
                        "decides whether it helps on them (0: none; default: %(default)s)")
    r.set_defaults(func=run_import)
    s = dsub.add_parser("show", help="render a sample's surface points coloured by part")
    s.add_argument("file", help="a dataset folder or one of its shard .npz files")
    s.add_argument("--index", type=int, default=0, help="sample index inside the shard")
    s.add_argument("--out", required=True, help="PNG to write")
    s.set_defaults(func=run_show)
    t = dsub.add_parser("template", help="make the fixed-topology body template (Anny's CC0 base mesh with its UVs, "
                                         "and its shape basis for a model's codes)")
    t.add_argument("--out", default=None, help="template .npz (default: the shipped weights/template.npz)")
    t.add_argument("--checkpoint", help="model whose training identities the shape basis follows (default: shipped)")
    t.add_argument("--seed", type=int, default=0, help="the seed the model's training data was built with")
    t.set_defaults(func=run_template)


def run_build(args: argparse.Namespace) -> int:
    from ..core.io.files import ensure_writable_dir
    from ..core.training.dataset import BuildConfig, build
    from ..core.training.raw_data import RawScanConfig
    from ..core.training.sdf_samples import SamplingConfig
    from .progress import bar, reporter

    for name in ("identities", "poses_per_identity", "surface_points", "samples_per_shard"):
        if getattr(args, name) < 1:
            raise CommandError(f"--{name.replace('_', '-')} must be at least 1")
    if args.box_points < 24:
        raise CommandError("--box-points must be at least 24 (one per part)")
    cfg = BuildConfig(
        identities=args.identities, poses_per_identity=args.poses_per_identity, seed=args.seed, split=args.split,
        samples_per_shard=args.samples_per_shard, pose_offset=args.pose_offset, children=args.children,
        local_changes=not args.no_local_changes,
        sampling=SamplingConfig(surface_points=args.surface_points, box_points=args.box_points),
        raw=RawScanConfig(views=args.raw_views, noise_m=args.raw_noise_mm / 1000, holes=args.raw_holes) if args.raw
        else None,
    )
    ensure_writable_dir(args.out)
    mocap = None
    if args.mocap_dir:
        from ..blender.armature_io import mocap_corpus
        from ..core.training.anny import AnnyRig

        if not Path(args.mocap_dir).is_dir():
            raise CommandError(f"--mocap-dir {args.mocap_dir} is not a folder")
        mocap, clips = mocap_corpus(args.mocap_dir, AnnyRig().canonical({}).joints.numpy())
        for c in clips:
            print(f"mocap {c['file']}: {c['frames']} frames, {c['mapped']} joints mapped, "
                  f"bone directions within {c['max_direction_error_deg']:.2f} deg")
    total = args.identities * args.poses_per_identity
    with bar(total, "posed bodies", unit="body") as pbar:
        manifest = build(args.out, cfg, mocap_poses=mocap, progress=reporter(pbar))
    stats = manifest.pop("_stats")
    size = sum(f.stat().st_size for f in Path(args.out).glob("shard_*.npz"))
    print(f"{manifest['samples']} samples in {len(manifest['shards'])} shards, {size / 2**20:.1f} MiB; "
          f"made {stats['made']} in {stats['seconds']:.1f} s ({stats['samples_per_s']:.2f} samples/s)")
    return 0


def run_import(args: argparse.Namespace) -> int:
    from ..core.fitting.config import FitConfig
    from ..core.model.bundle import ModelBundle
    from ..core.training.import_scans import ImportConfig, import_scans, scan_files
    from ..core.training.sdf_samples import SamplingConfig
    from .progress import bar, reporter

    files = scan_files(args.folder)
    bundle = ModelBundle.load(args.checkpoint)
    if args.keep_aside < 0:
        raise CommandError("--keep-aside must be 0 or more")
    cfg = ImportConfig(keep_aside=args.keep_aside,
                       sampling=SamplingConfig(surface_points=args.surface_points, box_points=args.box_points))
    with bar(len(files), "importing scans", unit="scan") as pbar:
        manifest = import_scans(args.folder, args.out, bundle, cfg, FitConfig(statue_scale=args.statue_scale),
                                reporter(pbar), log=lambda m: print(m, file=sys.stderr))
    print(f"{manifest['samples']} scans of {len(manifest['identities'])} people in {args.out} "
          f"({len(manifest.get('aside', []))} kept aside to judge the fine-tune, {len(manifest['skipped'])} skipped); "
          f"train or fine-tune on it: latenthuman finetune --data {args.out} ...")
    return 0


def run_show(args: argparse.Namespace) -> int:
    from ..core.plots import show_sample
    from ..core.training.anny import PHENOTYPES
    from ..core.training.dataset import open_dataset

    path = Path(args.file)
    if path.is_dir():
        manifest = open_dataset(path)
        if not manifest["shards"]:
            raise CommandError(f"{path} holds no complete shard yet")
        path = path / manifest["shards"][0]["file"]
    if not path.exists():
        raise CommandError(f"{path} does not exist")
    try:
        with np.load(path, allow_pickle=False) as z:
            n = z["surf_points"].shape[0]
            if not 0 <= args.index < n:
                raise CommandError(f"--index {args.index} out of range: {path.name} holds {n} samples")
            pts, parts = z["surf_points"][args.index], z["surf_parts"][args.index, :, 0]
            phen = {k: round(float(v), 2) for k, v in zip(PHENOTYPES, z["phenotype"][args.index], strict=True)}
            ident = int(z["identity"][args.index])
    except (OSError, ValueError, KeyError) as exc:
        raise CommandError(f"{path} is not a dataset shard ({exc})") from exc
    show_sample(pts, parts, args.out, title=f"identity {ident}  {json.dumps(phen)}")
    print(f"wrote {args.out}")
    return 0


def run_template(args: argparse.Namespace) -> int:
    from ..core.model.bundle import ModelBundle
    from ..core.model.template import TEMPLATE_PATH
    from ..core.training.anny import AnnyRig
    from ..core.training.template_source import build_template

    out = Path(args.out) if args.out else TEMPLATE_PATH
    if out.suffix != ".npz":
        raise CommandError(f"--out {out} must end in .npz")
    bundle = ModelBundle.load(args.checkpoint)
    template, report = build_template(bundle, AnnyRig(), seed=args.seed)
    out.parent.mkdir(parents=True, exist_ok=True)
    template.save(out)
    print(f"{out}: {len(template.vertices)} vertices, {len(template.faces)} triangles with UVs; shape basis of "
          f"{report['components']} components from {report['identities']} training identities "
          f"({100 * report['explained']:.2f} % of their variance), predicted from a code within "
          f"{report['fit_vertex_error_median_m'] * 1000:.1f} mm (median) / {report['fit_vertex_error_p99_m'] * 1000:.1f} mm "
          f"(99 %) of the identity's own mesh")
    return 0
