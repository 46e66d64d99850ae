"""``latenthuman eval``: IoU / Chamfer-L1 / F-score on the seen or unseen split."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from ..core.io.files import write_json
from . import CommandError, add_threads_option

DEFAULT_DATA = {"seen": "data_cache/eval_seen", "unseen": "data_cache/eval_unseen"}
#: the deterministic evaluation sets, built on first use when --data is not given: one new pose of
#: each of the 120 training identities (seen), five poses of 12 test identities (unseen); the
#: same sets as `latenthuman data build --out data_cache/eval_seen --identities 120
#: --poses-per-identity 1 --pose-offset 1000` and `... --identities 12 --poses-per-identity 5 --split test`
EVAL_SETS = {"seen": {"identities": 120, "poses_per_identity": 1, "pose_offset": 1000},
             "unseen": {"identities": 12, "poses_per_identity": 5, "split": "test"}}


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("eval", help="evaluate a checkpoint: IoU, Chamfer-L1, F-score")
    p.add_argument("--checkpoint", help="model file (default: the shipped one)")
    p.add_argument("--split", choices=("seen", "unseen"), required=True)
    p.add_argument("--data", help="evaluation dataset folder (default: data_cache/eval_<split>, built on first use)")
    p.add_argument("--limit", type=int, help="evaluate at most N frames")
    p.add_argument("--points", type=int, default=100_000, help="uniform and surface points per frame")
    p.add_argument("--resolution", type=int, default=128, help="extraction resolution for Chamfer/F-score")
    p.add_argument("--baseline", choices=("rigid",), help="rigidly moved canonical part meshes instead")
    p.add_argument("--json", dest="json_out", help="write the metrics here")
    add_threads_option(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..core.evaluation.benchmark import EvalConfig, evaluate
    from ..core.model.bundle import ModelBundle
    from .progress import bar, reporter

    data = args.data or DEFAULT_DATA[args.split]
    if not Path(data).exists():
        if args.data:
            raise CommandError(f"evaluation data {data} not found")
        _build_eval_set(args.split, data)
    if args.limit is not None and args.limit < 1:
        raise CommandError("--limit must be at least 1")
    bundle = None if args.baseline else ModelBundle.load(args.checkpoint)
    with bar(args.limit or 0, f"eval {args.split}", unit="frame") as pbar:
        res = evaluate(bundle, data, args.split, args.limit,
                       EvalConfig(points=args.points, resolution=args.resolution), args.baseline,
                       reporter(pbar, follow_total=True))
    summary = {k: res[k] for k in ("iou", "chamfer_l1", "fscore", "frames")}
    print(json.dumps(summary))
    if args.json_out:
        write_json(args.json_out, res)
    return 0


def _build_eval_set(split: str, folder: str) -> None:
    """Build the deterministic evaluation set of ``split`` into ``folder`` (written atomically)."""
    import sys

    from ..core.training.dataset import BuildConfig, build
    from .progress import bar, reporter

    cfg = BuildConfig(**EVAL_SETS[split])
    print(f"building the {split} evaluation set in {folder} (once; about a minute per 10 bodies)", file=sys.stderr)
    tmp = Path(folder + ".partial")  # resumed if an earlier build was interrupted
    with bar(cfg.identities * cfg.poses_per_identity, f"eval {split} data", unit="body") as pbar:
        build(str(tmp), cfg, progress=reporter(pbar))
    tmp.rename(folder)
