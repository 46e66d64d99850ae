"""A loaded LatentHuman model: the SDF network, the training identities' codes and the priors.

``ModelBundle.load(path)`` reads a checkpoint written by training (and completed by prior
training); ``None`` loads the checkpoint shipped in ``weights/``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import torch

from .checkpoint import load_checkpoint
from .errors import UserInputError
from .model import LatentHumanSDF, ModelConfig


@dataclass
class ModelBundle:
    sdf: LatentHumanSDF
    train_codes: torch.Tensor  #: (I, 64) shape codes of the training identities
    train_identities: torch.Tensor  #: (I,) their dataset identity indices
    header: dict
    tensors: dict[str, torch.Tensor] = field(repr=False, default_factory=dict)
    path: Path | None = None

    @staticmethod
    def load(path: str | Path | None = None) -> ModelBundle:
        tensors, header = load_checkpoint(path)
        try:
            cfg = ModelConfig(**header["model"])
            sdf = LatentHumanSDF(cfg)
            state = {k[4:]: v for k, v in tensors.items() if k.startswith("sdf.")}
            sdf.load_state_dict(state)
            codes, ids = tensors["codes.train"], tensors["codes.identities"]
        except (KeyError, TypeError, RuntimeError) as exc:
            raise UserInputError(f"{path or 'the shipped checkpoint'} is incomplete or of another model ({exc})") from exc
        sdf.eval()
        for p in sdf.parameters():
            p.requires_grad_(False)
        return ModelBundle(sdf=sdf, train_codes=codes, train_identities=ids, header=header, tensors=tensors,
                           path=None if path is None else Path(path))

    @property
    def mean_code(self) -> torch.Tensor:
        return self.train_codes.mean(0)

    def identity_code(self, k: int) -> torch.Tensor:
        hits = (self.train_identities == k).nonzero()
        if not len(hits):
            raise UserInputError(f"identity {k} is not a training identity of this model "
                                 f"(it has {len(self.train_identities)}: {self.train_identities[:5].tolist()} ...)")
        return self.train_codes[int(hits[0, 0])]
