"""Run by test_model.py under torchrun: a few training steps on 2 CPU processes (gloo), then
each rank saves its weights so the test can compare them."""

import sys
from pathlib import Path

import torch
import torch.distributed as dist
from latenthuman.core.training.trainer import TrainConfig, Trainer, init_distributed

cfg = TrainConfig.load(sys.argv[1])
out = Path(sys.argv[2])
rank, world = init_distributed()
assert world == 2, world
trainer = Trainer(cfg, out, rank=rank, world=world)
idx, _ = trainer.data.sample(cfg, torch.Generator().manual_seed(cfg.seed * 1000 + rank))
(out / f"rank{rank}_batch.txt").write_text(str(idx.tolist()))
trainer.run()
torch.save({**{k: v.clone() for k, v in trainer.model.state_dict().items()}, "codes": trainer.codes.detach().clone()},
           out / f"rank{rank}.pt")
dist.barrier()
dist.destroy_process_group()
