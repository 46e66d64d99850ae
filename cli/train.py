"""``latenthuman train --config FILE --out DIR``: train (or resume) the SDF network."""

from __future__ import annotations

import argparse

from . import CommandError, add_threads_option


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train", help="train the LatentHuman SDF network (resumes from DIR)")
    p.add_argument("--config", required=True, help="JSON training config (see configs/)")
    p.add_argument("--out", required=True, help="run folder: checkpoints, log.csv, loss.png")
    p.add_argument("--data", help="override the config's dataset folder")
    p.add_argument("--steps", type=int, help="override the config's step count")
    p.add_argument("--max-minutes", type=float, help="stop with a checkpoint after this long")
    add_threads_option(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..core.training.trainer import TrainConfig, Trainer, init_distributed
    from .progress import bar, reporter

    cfg = TrainConfig.load(args.config)
    if args.data:
        cfg.data = args.data
    if args.steps is not None:
        if args.steps < 1:
            raise CommandError("--steps must be at least 1")
        cfg.steps = args.steps
    if args.max_minutes is not None:
        cfg.max_minutes = args.max_minutes
    rank, world = init_distributed()
    trainer = Trainer(cfg, args.out, rank=rank, world=world)
    start = trainer.step
    if start >= cfg.steps:
        print(f"{args.out} already trained to step {start}")
        return 0
    pbar = bar(cfg.steps, "training", unit="step") if rank == 0 else None
    if pbar:
        pbar.n = start
        pbar.refresh()

    result = trainer.run(reporter(pbar, show_what=True))
    if pbar:
        pbar.close()
    if rank == 0:
        print(f"trained to step {result['step']} in {result['seconds'] / 60:.1f} min; "
              f"wrote {args.out}/latenthuman.safetensors, log.csv, loss.png")
    return 0
