"""The two priors of paper section 3.1: a VPoser-style pose VAE and VJointer.

* :class:`PoseVAE` - the 23 non-root joint rotations (axis-angle in, 6D -> Gram-Schmidt out,
  as VPoser V02) through a 32-d latent. The root orientation stays outside the prior (as in
  VPoser) and is optimised directly.
* :class:`VJointer` - a VAE over a shape's 24 canonical T-pose joints (metres, project frame)
  through a 32-d latent (paper: trained on SURREAL; here on Anny shapes).

Both are small MLPs (VPoser's 512-wide encoder/decoder, LeakyReLU); training is a few thousand
Adam steps on the CPU (:func:`train_pose_vae`, :func:`train_vjointer`).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch import nn

from ..progress import notify
from ..rotations import axis_angle_to_matrix, matrix_to_axis_angle, rot6d_to_matrix
from .skeleton import NUM_JOINTS


@dataclass
class PriorConfig:
    latent: int = 32
    hidden: int = 512
    kl_weight: float = 0.005  #: VPoser's constant KL weight
    lr: float = 1e-3
    weight_decay: float = 1e-5
    steps: int = 4000
    batch: int = 256
    seed: int = 0

    def to_dict(self) -> dict:
        return asdict(self)


def _mlp(d_in: int, hidden: int, d_out: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(d_in, hidden), nn.LeakyReLU(0.2), nn.Linear(hidden, hidden), nn.LeakyReLU(0.2),
                         nn.Linear(hidden, d_out))


class PoseVAE(nn.Module):
    def __init__(self, cfg: PriorConfig | None = None) -> None:
        super().__init__()
        self.cfg = cfg or PriorConfig()
        n = NUM_JOINTS - 1
        self.encoder = _mlp(3 * n, self.cfg.hidden, 2 * self.cfg.latent)
        self.decoder = _mlp(self.cfg.latent, self.cfg.hidden, 6 * n)

    def encode(self, theta: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """theta (B, 24, 3) or (B, 23, 3) -> (mu, log-variance), each (B, 32)."""
        body = theta[:, 1:] if theta.shape[1] == NUM_JOINTS else theta
        h = self.encoder(body.reshape(body.shape[0], -1))
        mu, logvar = h.chunk(2, dim=-1)
        return mu, logvar.clamp(-10, 10)

    def decode_matrices(self, z: torch.Tensor) -> torch.Tensor:
        """z (B, 32) -> (B, 23, 3, 3) rotation matrices."""
        return rot6d_to_matrix(self.decoder(z).reshape(z.shape[0], NUM_JOINTS - 1, 6))

    def decode(self, z: torch.Tensor, root: torch.Tensor | None = None) -> torch.Tensor:
        """z (B, 32) -> theta (B, 24, 3) with the given root orientation (default zero)."""
        body = matrix_to_axis_angle(self.decode_matrices(z))
        root = torch.zeros(z.shape[0], 1, 3, dtype=body.dtype) if root is None else root.reshape(-1, 1, 3)
        return torch.cat([root.to(body.dtype), body], dim=1)


class VJointer(nn.Module):
    def __init__(self, cfg: PriorConfig | None = None) -> None:
        super().__init__()
        self.cfg = cfg or PriorConfig(hidden=256)
        self.encoder = _mlp(3 * NUM_JOINTS, self.cfg.hidden, 2 * self.cfg.latent)
        self.decoder = _mlp(self.cfg.latent, self.cfg.hidden, 3 * NUM_JOINTS)
        self.register_buffer("mean", torch.zeros(NUM_JOINTS, 3))
        self.register_buffer("scale", torch.ones(()))

    def encode(self, joints: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        h = self.encoder(((joints - self.mean) / self.scale).reshape(joints.shape[0], -1))
        mu, logvar = h.chunk(2, dim=-1)
        return mu, logvar.clamp(-10, 10)

    def decode(self, z: torch.Tensor) -> torch.Tensor:
        """z (B, 32) -> canonical joints (B, 24, 3), metres."""
        return self.decoder(z).reshape(z.shape[0], NUM_JOINTS, 3) * self.scale + self.mean


def _kl(mu: torch.Tensor, logvar: torch.Tensor) -> torch.Tensor:
    return (-0.5 * (1 + logvar - mu**2 - logvar.exp()).sum(-1)).mean()


def _fit_vae(model: nn.Module, data: torch.Tensor, reconstruction, cfg: PriorConfig, progress) -> None:
    """The VAE loop both priors share: Adam with weight decay and a cosine schedule, a random
    batch a step, the reparameterised latent, ``reconstruction(decoded z, batch indices)`` + KL."""
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, cfg.steps)
    g = torch.Generator().manual_seed(cfg.seed)
    for step in range(cfg.steps):
        idx = torch.randint(len(data), (min(cfg.batch, len(data)),), generator=g)
        mu, logvar = model.encode(data[idx])
        z = mu + torch.randn(mu.shape, generator=g) * (0.5 * logvar).exp()
        loss = reconstruction(z, idx) + cfg.kl_weight * _kl(mu, logvar)
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        notify(progress, step + 1, cfg.steps, f"loss={float(loss.detach()):.3g}")
    model.eval()


def train_pose_vae(train: torch.Tensor, cfg: PriorConfig | None = None, progress=None) -> PoseVAE:
    """train: (P, 24, 3) theta (root ignored). Loss: rotation-matrix MSE + KL (VPoser)."""
    cfg = cfg or PriorConfig()
    torch.manual_seed(cfg.seed)
    vae = PoseVAE(cfg)
    target = axis_angle_to_matrix(train[:, 1:].float())
    _fit_vae(vae, train.float(), lambda z, idx: ((vae.decode_matrices(z) - target[idx]) ** 2).sum((-1, -2)).mean(),
             cfg, progress)
    return vae


def pose_reconstruction_error_deg(vae: PoseVAE, theta: torch.Tensor) -> float:
    """Mean geodesic angle (degrees) between poses and their reconstruction through the latent mean."""
    with torch.no_grad():
        rec = vae.decode_matrices(vae.encode(theta.float())[0])
        tgt = axis_angle_to_matrix(theta[:, 1:].float())
        rel = rec.transpose(-1, -2) @ tgt
        cos = ((rel.diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2).clamp(-1, 1)
        return float(torch.rad2deg(torch.arccos(cos)).mean())


def train_vjointer(train: torch.Tensor, cfg: PriorConfig | None = None, progress=None) -> VJointer:
    """train: (S, 24, 3) canonical joints. Loss: joint MSE (normalised units) + KL."""
    cfg = cfg or PriorConfig(hidden=256, kl_weight=1e-3)
    torch.manual_seed(cfg.seed)
    vj = VJointer(cfg)
    x = train.float()
    vj.mean.copy_(x.mean(0))
    vj.scale.fill_(float((x - vj.mean).std()))
    _fit_vae(vj, x, lambda z, idx: (((vj.decode(z) - x[idx]) / vj.scale) ** 2).sum((-1, -2)).mean(), cfg, progress)
    return vj


def joint_reconstruction_error_m(vj: VJointer, joints: torch.Tensor) -> float:
    with torch.no_grad():
        rec = vj.decode(vj.encode(joints.float())[0])
    return float((rec - joints.float()).norm(dim=-1).mean())


def prior_tensors(pose: PoseVAE, joints: VJointer) -> dict[str, torch.Tensor]:
    out = {f"prior.pose.{k}": v for k, v in pose.state_dict().items()}
    out.update({f"prior.joints.{k}": v for k, v in joints.state_dict().items()})
    return out


def load_priors(tensors: dict[str, torch.Tensor], header: dict) -> tuple[PoseVAE, VJointer]:
    pose = PoseVAE(PriorConfig(**header["priors"]["pose_config"]))
    pose.load_state_dict({k[len("prior.pose."):]: v for k, v in tensors.items() if k.startswith("prior.pose.")})
    vj = VJointer(PriorConfig(**header["priors"]["joints_config"]))
    vj.load_state_dict({k[len("prior.joints."):]: v for k, v in tensors.items() if k.startswith("prior.joints.")})
    pose.eval()
    vj.eval()
    for p in (*pose.parameters(), *vj.parameters()):
        p.requires_grad_(False)
    return pose, vj


