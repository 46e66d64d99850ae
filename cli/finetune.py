"""``latenthuman finetune --data DATASET --out FILE``: adapt a model (the shipped one by default) to new
people from their scans (core.training.finetune); resumable."""

from __future__ import annotations

import argparse

from . import add_threads_option


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("finetune", help="adapt the model to new people from their (raw) scans: new identity codes, "
                                        "optionally the part MLPs (resumes)")
    p.add_argument("--data", required=True, help="dataset folder(s), comma-separated (data import-scans / data build)")
    p.add_argument("--out", required=True, help="the fine-tuned model (.safetensors; its run state in OUT.state/)")
    p.add_argument("--checkpoint", help="base model (default: the shipped one)")
    add_finetune_options(p)
    add_threads_option(p)
    p.set_defaults(func=run)


def add_finetune_options(p: argparse.ArgumentParser) -> None:
    """The fine-tune's options (``finetune``, ``bench finetune``), their defaults FinetuneConfig's."""
    from ..core.training.finetune_config import FinetuneConfig as C

    p.add_argument("--steps", type=int, default=C.steps, help="(default: %(default)s)")
    p.add_argument("--network-lr", type=float, default=C.network_lr,
                   help="the part MLPs' learning rate (0: codes only; default: %(default)s)")
    p.add_argument("--lr-codes", type=float, default=C.lr_codes, help="(default: %(default)s)")
    p.add_argument("--dual-manifold", type=float, default=C.dual_manifold,
                   help="the dual manifold loss weight (raw data: below the blend's 1; see core/training/losses.py; "
                        "default: %(default)s)")
    p.add_argument("--keep-base-cm", type=float, default=round(C.keep_base_m * 100, 6),
                   help="off-surface points farther than this from the scans keep the base model's SDF (0: off; "
                        "default: %(default)s)")
    p.add_argument("--codes-steps", type=int, default=C.codes_steps,
                   help="first steps on the codes alone, the network frozen (default: %(default)s)")
    p.add_argument("--check-every", type=int, default=C.check_every,
                   help="score the held-out scans (data import-scans --keep-aside) every this many steps; the best "
                        "state is kept (default: %(default)s)")
    p.add_argument("--patience", type=int, default=C.patience,
                   help="stop after this many held-out scores without a better one (default: %(default)s)")
    p.add_argument("--tangent-mm", type=float, default=round(C.tangent_sdf_m * 1000, 6),
                   help="near points within this of the scans take the signed distance to their tangent planes "
                        "(0: off; default: %(default)s)")


def finetune_config(args: argparse.Namespace, **more):
    """FinetuneConfig from :func:`add_finetune_options`' options (and ``more`` fields)."""
    from ..core.training.finetune_config import FinetuneConfig

    return FinetuneConfig(steps=args.steps, network_lr=args.network_lr, lr_codes=args.lr_codes,
                          dual_manifold=args.dual_manifold, keep_base_m=args.keep_base_cm / 100,
                          tangent_sdf_m=args.tangent_mm / 1000, codes_steps=args.codes_steps,
                          check_every=args.check_every, patience=args.patience, **more)


def run(args: argparse.Namespace) -> int:
    from ..core.training.finetune import finetune
    from .progress import bar, reporter

    cfg = finetune_config(args, threads=args.threads)
    with bar(cfg.steps, "fine-tuning", unit="step") as pbar:
        res = finetune(args.checkpoint, args.data, args.out, cfg, reporter(pbar, show_what=True))
    sup = res["supervision"]
    print(f"fine-tuned {res['identities']} identities for {res['step']} steps in {res['seconds'] / 60:.1f} min on "
          f"{sup['raw_samples']} raw and {sup['watertight_samples']} watertight samples (losses: "
          f"{', '.join(sup['losses'])}; {res['anchored_points']} off-surface points held to the base model where "
          f"the scans saw nothing, {res['tangent_points']} near points given the distance to the scans' tangent "
          f"planes); wrote {args.out}")
    val = res.get("validation")
    if val:
        print(f"held-out scans ({val['scans']}): {val['start_mm']:.2f} mm at the start, {val['chosen_mm']:.2f} mm at "
              f"step {val['chosen_step']} (kept)" + (f"; {res['kept']}" if res.get("kept") else ""))
    else:
        print("no scan was kept aside (data import-scans --keep-aside, 3 or more scans per person): nothing judged "
              f"the fine-tune; it ran all {res['step']} steps")
    if res["people"]:
        print("people (fit a new scan of one with: latenthuman fit SCAN --checkpoint "
              f"{args.out} --person ID): " + ", ".join(f"{k} = {v}" for k, v in res["people"].items()))
    return 0
