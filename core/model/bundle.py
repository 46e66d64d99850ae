"""A loaded LatentHuman model: the SDF network, the training identities' codes and the priors.

``ModelBundle.load(path)`` reads a checkpoint written by training (and completed by prior
training); ``None`` loads the checkpoint shipped in ``weights/``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import torch

from ..errors import UserInputError
from .checkpoint import load_checkpoint
from .network import LatentHumanSDF, ModelConfig
from .priors import PoseVAE, VJointer, load_priors


@dataclass
class ModelBundle:
    sdf: LatentHumanSDF
    train_codes: torch.Tensor  #: (I, 64) shape codes of the training identities
    train_identities: torch.Tensor  #: (I,) their dataset identity indices
    header: dict
    tensors: dict[str, torch.Tensor] = field(repr=False, default_factory=dict)
    path: Path | None = None
    pose_prior: PoseVAE | None = None
    joint_prior: VJointer | None = None
    train_joints: torch.Tensor | None = None  #: (I, 24, 3) canonical joints of the identities
    #: what fitting keeps between fits of this model (core.fitting.rigid_grid.alignment_grid)
    fit_cache: dict = field(repr=False, default_factory=dict)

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
        pose_prior = joint_prior = None
        if "priors" in header:
            pose_prior, joint_prior = load_priors(tensors, header)
        return ModelBundle(sdf=sdf, train_codes=codes, train_identities=ids, header=header, tensors=tensors,
                           path=None if path is None else Path(path), pose_prior=pose_prior, joint_prior=joint_prior,
                           train_joints=tensors.get("codes.joints"))

    def require_priors(self) -> tuple[PoseVAE, VJointer]:
        if self.pose_prior is None or self.joint_prior is None:
            raise UserInputError(f"{self.path or 'the checkpoint'} has no pose/skeleton priors; "
                                 "make one with 'latenthuman ship'")
        return self.pose_prior, self.joint_prior

    @property
    def mean_joints(self) -> torch.Tensor:
        if self.train_joints is not None:
            return self.train_joints.mean(0)
        if self.joint_prior is not None:
            return self.joint_prior.mean.clone()
        raise UserInputError("the checkpoint holds no skeletons (train_joints) nor VJointer")

    def identity_joints(self, k: int) -> torch.Tensor:
        if self.train_joints is None:
            raise UserInputError("the checkpoint holds no training skeletons; make it with 'latenthuman ship'")
        hits = (self.train_identities == k).nonzero()
        if not len(hits):
            raise UserInputError(f"identity {k} is not a training identity of this model")
        return self.train_joints[int(hits[0, 0])]

    def person(self, k: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(shape code (64,), canonical joints (24, 3), VJointer latent) of identity ``k``: a training
        identity or a person added by fine-tuning (core.training.finetune). The latent is the stored
        one (``codes.joint_latents``), else the joints encoded by VJointer."""
        code, joints = self.identity_code(k), self.identity_joints(k)
        stored = self.tensors.get("codes.joint_latents") if self.tensors else None
        if stored is not None and len(stored) == len(self.train_identities):
            latent = stored[int((self.train_identities == k).nonzero()[0, 0])]
        else:
            _, joint_prior = self.require_priors()
            with torch.no_grad():
                latent = joint_prior.encode(joints[None].float())[0][0]
        return code, joints, latent

    def sample_shape(self, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
        """A random body of the shape space: (shape code, canonical joints). The surface code is
        drawn from a Gaussian fitted to the training codes, the skeleton from VJointer's prior."""
        g = torch.Generator().manual_seed(seed)
        codes = self.train_codes
        mean = codes.mean(0)
        u, s, vt = torch.linalg.svd(codes - mean, full_matrices=False)
        std = s / max(1.0, (len(codes) - 1) ** 0.5)
        code = mean + (torch.randn(len(std), generator=g) * std) @ vt
        if self.joint_prior is not None:
            with torch.no_grad():
                joints = self.joint_prior.decode(torch.randn(1, self.joint_prior.cfg.latent, generator=g))[0]
        else:
            joints = self.mean_joints
        return code, joints

    def shape_space(self, components: int = 32):
        """The PCA space of the training codes (:class:`~latenthuman.core.model.shape_space.ShapeSpace`), cached."""
        from .shape_space import ShapeSpace

        cache = self.__dict__.setdefault("_shape_spaces", {})
        if components not in cache:
            cache[components] = ShapeSpace(self.train_codes, components)
        return cache[components]

    @property
    def mean_code(self) -> torch.Tensor:
        return self.train_codes.mean(0)

    def identity_code(self, k: int) -> torch.Tensor:
        hits = (self.train_identities == k).nonzero()
        if not len(hits):
            raise UserInputError(f"identity {k} is not a training identity of this model "
                                 f"(it has {len(self.train_identities)}: {self.train_identities[:5].tolist()} ...)")
        return self.train_codes[int(hits[0, 0])]
