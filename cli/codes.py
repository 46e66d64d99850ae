"""``latenthuman codes --identity K | --random SEED | --mean --out FILE.npz``: a code file from
the shipped (or given) model, for batch rendering and the add-on's Import Codes."""

from __future__ import annotations

import argparse

from . import CommandError


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("codes", help="write a code file: a training identity, a random body or the mean")
    which = p.add_mutually_exclusive_group(required=True)
    which.add_argument("--identity", type=int, help="a training identity of the model")
    which.add_argument("--random", type=int, metavar="SEED", help="a random sample of the shape space")
    which.add_argument("--mean", action="store_true", help="the mean shape")
    which.add_argument("--phenotype", nargs="+", metavar="NAME=VALUE",
                       help="a body in semantic terms: height=182cm weight=80kg (or bmi=24) age=35 and Anny's gender, "
                            "muscle, proportions (0-1; gender 0 female, 1 male); unset values are the training "
                            "people's mean")
    p.add_argument("--phenotypes", help="the semantic map (default: the shipped weights/phenotypes.npz)")
    p.add_argument("--shape", nargs="+", metavar="K=VALUE", default=[],
                   help="then move the body along shape components 1-8 (the Shape 1..8 sliders; standard deviations "
                        "of the training people), e.g. --shape 2=-1.5")
    p.add_argument("--out", required=True, help=".npz code file to write")
    p.add_argument("--checkpoint", help="model file (default: the shipped one)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import torch

    from ..core.io.codes import BodyCodes, checkpoint_id, save_codes
    from ..core.model.bundle import ModelBundle
    from ..core.model.checkpoint import DEFAULT_CHECKPOINT

    if not args.out.endswith(".npz"):
        raise CommandError("--out must be a .npz file")
    bundle = ModelBundle.load(args.checkpoint)
    if args.mean:
        code, joints, source = bundle.mean_code, bundle.mean_joints, "mean"
    elif args.phenotype:
        from ..core.model.phenotypes import PhenotypeMap, parse_request

        pmap = PhenotypeMap.load(args.phenotypes)
        pmap.check_model(bundle)
        ans = pmap.solve(parse_request(args.phenotype))
        code, joints = torch.from_numpy(ans.code), torch.from_numpy(ans.joints)
        source = "phenotype:" + ",".join(f"{k}={v:.3f}" for k, v in ans.phenotype.items())
        print(f"predicted body: {100 * ans.predicted_height_m:.1f} cm, {ans.predicted_mass_kg:.1f} kg; Anny values "
              + ", ".join(f"{k} {v:.2f}" for k, v in ans.phenotype.items()))
        for note in ans.clamped:
            print(f"note: {note}; clamped to the training range")
    elif args.random is not None:
        code, joints = bundle.sample_shape(args.random)
        source = f"random:{args.random}"
    else:
        code, joints, source = bundle.identity_code(args.identity), bundle.identity_joints(args.identity), \
            f"identity:{args.identity}"
    if args.shape:
        from ..core.model.shape_components import with_components
        from ..core.model.template import shipped_template

        moved = with_components(bundle, code.numpy(), joints.numpy(), _components(args.shape), shipped_template())
        code, joints = torch.from_numpy(moved.code), torch.from_numpy(moved.joints)
        source += ";components:" + ",".join(f"{v:+.2f}" for v in moved.values)
        for note in moved.clamped:
            print(f"note: {note}; clamped")
    save_codes(args.out, BodyCodes(code.numpy(), joints.numpy(), source=source,
                                   checkpoint=checkpoint_id(args.checkpoint or DEFAULT_CHECKPOINT)))
    print(f"wrote {args.out} ({source})")
    return 0


def _components(items: list[str]) -> dict[int, float]:
    """``K=VALUE`` items (K 1-based) as with_components reads them."""
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        try:
            out[int(key) - 1] = float(value)
        except ValueError:
            raise CommandError(f"--shape takes K=VALUE (a component 1-8 and standard deviations), not {item!r}") from None
        if not sep:
            raise CommandError(f"--shape takes K=VALUE (a component 1-8 and standard deviations), not {item!r}")
    return out
