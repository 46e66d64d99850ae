"""``latenthuman train-phenotypes --out weights/phenotypes.npz``: the semantic shape map (height, weight,
age, gender, muscle, proportions <-> shape code; core.model.phenotypes) learnt from the model's training
people, with its held-out figures (core.training.phenotype_map)."""

from __future__ import annotations

import argparse

import numpy as np

from . import CommandError, add_threads_option


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train-phenotypes", help="learn the semantic shape map (height, weight, age ... <-> shape code) "
                                                "from the model's training people; prints held-out figures")
    p.add_argument("--out", required=True, help="the map (.npz; weights/phenotypes.npz is the shipped one)")
    p.add_argument("--checkpoint", help="model file (default: the shipped one)")
    p.add_argument("--people", type=int, default=12, help="held-out Anny people it is judged on (default 12)")
    p.add_argument("--fits", type=int, default=4, help="of them, fitted from a scan to judge the estimate (default 4)")
    p.add_argument("--picture", help="PNG: bodies along the height and weight sliders (a 3 x 3 grid)")
    add_threads_option(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..core.model.bundle import ModelBundle
    from ..core.training.phenotype_map import build, evaluate
    from .progress import bar, reporter

    if not args.out.endswith(".npz"):
        raise CommandError("--out must be a .npz file")
    bundle = ModelBundle.load(args.checkpoint)
    with bar(len(bundle.train_identities), "training people", unit="body") as pbar:
        pmap = build(bundle, progress=reporter(pbar))
    with bar(args.people, "held-out people", unit="body") as pbar:
        pmap.report = evaluate(bundle, pmap, args.people, args.fits, progress=reporter(pbar))
    pmap.save(args.out)
    if args.picture:
        slider_picture(bundle, pmap, args.picture)
        print(f"wrote {args.picture}")
    print(report_text(pmap.report))
    print(f"wrote {args.out}")
    return 0


def slider_picture(bundle, pmap, out: str) -> None:
    """Bodies made by the map along two sliders: height 160/172/184 cm (rows) x weight 55/75/95 kg (columns),
    the other values the training people's mean; each labelled with what was asked and what it measures."""
    from ..core.model.phenotypes import ShapeRequest, measure_body
    from ..core.plots import body_grid
    from ..core.training.phenotype_map import canonical_body

    heights, weights = (1.60, 1.72, 1.84), (55.0, 75.0, 95.0)
    grid, captions = [], []
    for h in heights:
        row, caps = [], []
        for w in weights:
            ans = pmap.solve(ShapeRequest(height_m=h, mass_kg=w))
            mesh = canonical_body(bundle, ans.code, ans.joints, resolution=128)
            got_h, got_w = measure_body(mesh.vertices, mesh.faces)
            row.append((mesh.vertices.astype(np.float64), mesh.faces))
            caps.append(f"measures {100 * got_h:.0f} cm, {got_w:.0f} kg" + (" (range end)" if ans.clamped else ""))
        grid.append(row)
        captions.append(caps)
    body_grid(grid, [f"asked {100 * h:.0f} cm" for h in heights], [f"asked {w:.0f} kg" for w in weights], out,
              "Set Shape: height and weight (other values: the training people's mean)", captions)


def report_text(r: dict) -> str:
    def mm(key):
        s = r.get(key)
        return "n/a" if s is None else f"median {1000 * s['median']:.1f} mm, worst {1000 * s['worst']:.1f} mm"

    def kg(key):
        s = r.get(key)
        return "n/a" if s is None else f"median {s['median']:.1f} kg, worst {s['worst']:.1f} kg"

    lines = [f"held-out people {r['people']} (Anny test identities, their own local changes included):",
             f"  their Anny values -> body vs their own mesh, two-sided median: {mm('phenotype_two_sided_median_m')}",
             f"  asked by their height and weight: height {mm('units_height_error_m')}; weight {kg('units_mass_error_kg')}"
             + (f" (outside the training people's range, clamped and said so: {r['units_outside_training']})"
                if r.get("units_outside_training") else "")]
    if r.get("estimate_height_error_m"):
        est = ", ".join(f"{k} {r[f'estimate_value_{k}_error']['median']:.2f}" for k in
                        ("gender", "age", "muscle", "weight", "height", "proportions")
                        if r.get(f"estimate_value_{k}_error"))
        lines.append(f"  fitted from a 4000-point scan: height {mm('estimate_height_error_m')}; weight "
                     f"{kg('estimate_mass_error_kg')}; Anny values off by (median) {est}; age "
                     f"{r['estimate_age_years_error']['median']:.1f} y")
    return "\n".join(lines)
