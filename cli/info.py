"""``latenthuman info``: versions of the pieces and where the shipped model is."""

from __future__ import annotations

import argparse
import importlib.metadata as md
import json
import platform

from ..core.dependencies import dependency_report
from ..core.version import __version__


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("info", help="show versions, dependencies and the default checkpoint")
    p.add_argument("--json", action="store_true", help="print JSON instead of text")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    report = {
        "latenthuman": __version__,
        "python": platform.python_version(),
        "platform": platform.platform(),
        "dependencies": dependency_report(),
    }
    try:
        report["bpy"] = md.version("bpy")
    except md.PackageNotFoundError:
        report["bpy"] = None
    from ..core.model.checkpoint import DEFAULT_CHECKPOINT

    report["checkpoint"] = {"path": str(DEFAULT_CHECKPOINT), "exists": DEFAULT_CHECKPOINT.exists()}
    if DEFAULT_CHECKPOINT.exists():
        report["checkpoint"]["mib"] = round(DEFAULT_CHECKPOINT.stat().st_size / 2**20, 1)
    if args.json:
        print(json.dumps(report, indent=2))
        return 0
    print(f"latenthuman {report['latenthuman']} (Python {report['python']}, {report['platform']})")
    print(f"  bpy module: {report['bpy'] or 'not installed'}")
    ck = report["checkpoint"]
    print(f"  checkpoint: {ck['path']} ({str(ck.get('mib')) + ' MiB' if ck['exists'] else 'MISSING'})")
    for name, info in report["dependencies"].items():
        state = info["version"] or f"MISSING ({info['hint']})"
        print(f"  {name:14s} {state}")
    return 0
