"""The one optimisation loop of fitting and tracking: Adam steps under a geometric learning-rate
decay and a robust scale annealed from coarse to fine (graduated non-convexity), used by every
stage of :func:`..fit.fit` and every frame of :func:`..track.track`."""

from __future__ import annotations

from collections.abc import Callable

import torch


def annealed_scale(step: int, steps: int, fine: float, coarse: float) -> float:
    """Robust-loss scale, geometric from ``coarse`` to ``fine`` over the first 60 % of a stage: a
    Cauchy loss with a small scale has almost no gradient for residuals far above it, so large
    pose changes (a knee bending between frames) need a wide scale first (graduated non-convexity)."""
    t = min(1.0, step / max(1.0, 0.6 * steps))
    return float(coarse * (fine / coarse) ** t)


def decay_lr(opt: torch.optim.Optimizer, lr: float, final: float, step: int, steps: int) -> None:
    """Set the learning rate of ``step`` of ``steps``: geometric from ``lr`` to ``lr * final``
    (times a parameter group's own ``scale``, when it has one)."""
    for group in opt.param_groups:
        group["lr"] = group.get("scale", 1.0) * lr * final ** (step / max(1, steps - 1))


def run_stage(opt: torch.optim.Optimizer, steps: int, lr: float, lr_final: float, fine: float, coarse: float,
              step_loss: Callable[[float], torch.Tensor], after_step: Callable[[], None] | None = None,
              span: tuple[int, int] | None = None) -> float:
    """``steps`` Adam steps on ``step_loss(robust_scale)``: the learning rate decays from ``lr`` to
    ``lr * lr_final``, the robust scale shrinks from ``coarse`` to ``fine`` (annealed_scale).
    Returns the last loss; ``after_step`` runs after every step (progress, cancellation). ``span``
    (first, stop): only those steps of the schedule, so that a stage can be run in pieces with the
    same optimizer (the alignment's candidates are pruned half-way: fit.fit)."""
    last = 0.0
    for i in range(*(span or (0, steps))):
        decay_lr(opt, lr, lr_final, i, steps)
        loss = step_loss(annealed_scale(i, steps, fine, coarse))
        opt.zero_grad()
        loss.backward()
        opt.step()
        last = float(loss.detach())
        if after_step is not None:
            after_step()
    return last
