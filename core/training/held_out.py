"""The fine-tune's judge: held-out scans of the people it learns decide when it stops and whether
it helped at all.

Paper section 3.3 fine-tunes on raw scans for a fixed schedule. On noisy, holed scans a network
that keeps training learns the scanner (its noise, the edges of its holes) rather than the person:
measured on ``bench finetune``'s open 3 mm meshes, later fits of the person got worse than the base
model's. So ``data import-scans`` keeps each person's last scan aside (never trained on), and every
``every`` steps the judge scores the model on those scans: the root mean square of the signed
distance at the held-out scan's points (clipped at :data:`CLIP_M`, so a stray point or a garment
does not decide), with the person's current code at the pose their import fit found. The noise of a
held-out scan is independent of the training scans', so only a better surface lowers the score:
E[(s + n)^2] = s^2 + sigma^2 for a model error s and noise n.

The best state seen is what the fine-tune writes. It starts with the network frozen (the codes
alone: the base model as it knows these people) so that "the base network with the person's own
code" is always one of the candidates; if no state with a changed network beats it by
:data:`MIN_GAIN`, the base network is kept and the report says so.
"""

from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np
import torch

from ..io.files import atomic_path
from .dataset import open_dataset

CLIP_M = 0.01  #: a held-out point's signed distance counts at most this much
MIN_GAIN = 0.01  #: a changed network must lower the held-out score by this fraction to be kept
JUDGE_FILE = "judge.pt"


def aside_samples(paths: list[str]) -> list[dict[str, np.ndarray]]:
    """The held-out scans (``aside`` in an import's manifest) of the datasets, as shard arrays."""
    out = []
    for p in paths:
        m = open_dataset(p)
        for s in m.get("aside", []):
            with np.load(Path(m["root"]) / s["file"], allow_pickle=False) as z:
                out.append({k: z[k][0] for k in z.files})
    return out


class HeldOutJudge:
    """``after_step`` for :meth:`Trainer.run`: scores the held-out scans every ``every`` steps,
    keeps the best state (network and codes) in memory and in ``state_dir``, stops after
    ``patience`` checks without a better score."""

    def __init__(self, aside: list[dict], identities: np.ndarray, every: int, frozen_steps: int, patience: int,
                 state_dir: Path, network_trains: bool = True) -> None:
        ids = identities.tolist()
        self.items = [(ids.index(int(a["identity"])), torch.from_numpy(a["surf_points"]).float(),
                       torch.from_numpy(a["joints"]).float(), torch.from_numpy(a["theta"]).float())
                      for a in aside if int(a["identity"]) in ids]
        self.every, self.frozen_steps, self.patience = max(1, every), frozen_steps, patience
        self.network_trains = network_trains
        self.path = Path(state_dir) / JUDGE_FILE
        self.history: list[tuple[int, list[float]]] = []
        self.best: dict | None = None  #: step, score, model, codes
        self.frozen_best: dict | None = None  #: the best state with the base network (the codes alone)
        if self.path.exists():
            st = torch.load(self.path, weights_only=True)
            self.history = [(int(k), list(v)) for k, v in json.loads(st["history"])]
            self.best, self.frozen_best = st["best"], st.get("frozen_best")

    def score(self, model, codes: torch.Tensor) -> list[float]:
        """Per held-out scan: RMS of the clipped signed distance at its points (metres)."""
        from ..model.posed_sdf import BodyEvaluator

        out = []
        with torch.no_grad():
            for k, pts, joints, theta in self.items:
                s = BodyEvaluator(model, codes[k].detach(), joints, theta).sdf(pts)
                out.append(float(s.clamp(-CLIP_M, CLIP_M).square().mean().sqrt()))
        return out

    def __call__(self, trainer) -> bool:
        step = trainer.step
        if step % self.every and step != trainer.cfg.steps and step != self.frozen_steps:
            return False
        if self.history and self.history[-1][0] == step:  # resumed where it last scored
            return self._stop(step)
        scores = self.score(trainer.model, trainer.codes)
        self.history.append((step, scores))
        total = float(np.mean(scores))
        better = self.best is None or total < self.best["score"]
        better_frozen = step <= self.frozen_steps and (self.frozen_best is None or total < self.frozen_best["score"])
        if better or better_frozen:  # a copy of the network only for a state that may be written
            state = {"step": step, "score": total, "model": copy.deepcopy(trainer.model.state_dict()),
                     "codes": trainer.codes.detach().clone()}
            self.best = state if better else self.best
            self.frozen_best = state if better_frozen else self.frozen_best
        self._save()
        return self._stop(step)

    def _stop(self, step: int) -> bool:
        since = [s for s, _ in self.history if s > max(self.best["step"], self.frozen_steps)]
        return step > self.frozen_steps and len(since) >= self.patience

    def _save(self) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_path(self.path) as tmp:
            torch.save({"history": json.dumps(self.history), "best": self.best, "frozen_best": self.frozen_best}, tmp)

    def choose(self) -> tuple[dict, str | None]:
        """(the state to write, why the base network was kept, or None when the fine-tuned one is)."""
        best, frozen = self.best, self.frozen_best or self.best
        if not self.network_trains or best["step"] > self.frozen_steps and best["score"] <= frozen["score"] * (1 - MIN_GAIN):
            return best, None
        why = ("fine-tuning the network did not improve the held-out scans "
               f"({1000 * best['score']:.2f} mm vs {1000 * frozen['score']:.2f} mm with the base network): "
               "kept the base model's network, with the people's codes learnt from their scans")
        return frozen, why

    def report(self) -> dict:
        start = float(np.mean(self.history[0][1])) if self.history else float("nan")
        chosen, _ = self.choose()
        return {"scans": len(self.items), "every": self.every, "start_mm": 1000 * start,
                "chosen_mm": 1000 * chosen["score"], "chosen_step": int(chosen["step"]),
                "history": [(s, [round(1000 * x, 3) for x in v]) for s, v in self.history]}
