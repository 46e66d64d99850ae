"""The training losses of paper section 3.3 (Eqs. 4-12), on the part outputs and on the blend.

Distances enter in the network's scaled units (metres / ``coord_scale_m``, a part is ~1 unit),
so the weights are comparable with IGR's (manifold 1, normals 1, eikonal 0.1, latent 1e-3).
Why each default weight (:class:`LossWeights`):

* ``manifold`` 1 and ``dual_manifold`` 1: the zero level set is the main signal (IGR: 1). On raw
  data (no signed distance) set ``dual_manifold`` below the blend's weight (0.3 in the raw configs
  and ``finetune``): where two parts meet at a surface point and both are at zero, the SoftMin blend
  there is -ln 2 / lambda = -14 mm, so the two L1 terms at equal weight have a flat optimum anywhere
  between the parts' surface and the blend's, and the blend (the body) drifts outward. The SDF
  regression pins the blend on watertight data; without it the blend's manifold must outweigh the
  parts'. Measured (24 identities x 8 poses, 800 steps, eval seen --limit 12): IoU 89.6 % at 1,
  92.9 % at 0.3 (watertight: 94.7 %).
* ``normal`` 1: IGR's value; it fixes the orientation of the level set from few points. Eq. 6
  is applied to the *normalised* gradient (1 - cos): with the raw gradient the term is
  unbounded below and training blows the gradient up (measured: |grad| ~ 2000 after 90 steps).
* ``eikonal`` 0.1: IGR's value; enough to keep |grad| ~ 1 without flattening detail.
* ``non_manifold`` 0.03: SIREN's ratio (1e2 / 3e3) of off-surface to on-surface terms.
* ``one_sided`` 0.1: strong enough to stop a part growing through its neighbours (paper Fig. 4)
  without fighting the dual weighting at joints (the top-2 parts of a point are excluded).
* ``shape_code`` 1e-3: IGR's latent weight; keeps codes near the origin so that interpolation and
  fitting stay in the learned space.
* ``sdf`` 1: *our addition*, not in the paper: the training meshes are watertight, so near and
  box points carry their exact signed distance; regressing it (L1) converges far faster on a
  CPU budget. Set it to 0 to train exactly as the paper (raw, non-watertight data).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
import torch.nn.functional as F


@dataclass
class LossWeights:
    manifold: float = 1.0
    dual_manifold: float = 1.0
    normal: float = 1.0
    eikonal: float = 0.1
    non_manifold: float = 0.03
    one_sided: float = 0.1
    shape_code: float = 1e-3
    sdf: float = 1.0
    part_bound: float = 1.0  #: our addition: no part more inside than the body (train.part_bound_loss)
    nm_alpha: float = 5.0  #: paper: alpha = 5 (per metre)
    os_delta_m: float = 0.01  #: paper: delta = 0.01
    os_beta: float = 10.0  #: paper: beta = 10
    dual_weighting: bool = True  #: False: the manifold loss on the top-1 part only (ablation)

    def to_dict(self) -> dict:
        return asdict(self)


def _blend(lam: float, s: torch.Tensor, g: torch.Tensor | None):
    w = torch.softmax(-lam * s, dim=-1)
    blended = -torch.logsumexp(-lam * s, dim=-1) / lam
    grad = None if g is None else (w[..., None] * g).sum(dim=-2)
    return blended, grad


def training_losses(
    s: torch.Tensor,
    grad: torch.Tensor,
    parts: torch.Tensor,
    kind: torch.Tensor,
    normals: torch.Tensor,
    top_weights: torch.Tensor,
    sdf_target: torch.Tensor,
    codes: torch.Tensor,
    weights: LossWeights,
    softmin_lambda: float,
    scale_m: float,
) -> dict[str, torch.Tensor]:
    """All loss terms, unweighted, as a dict; ``total`` is the weighted sum.

    s (N, K) part SDFs (m) and grad (N, K, 3) of the point-part pairs, where for surface points
    columns 0 and 1 are the point's top-2 skinning parts and for box points column 0 is the
    box's part; kind (N,) 0 surface, 1 near, 2 box; normals (N, 3); top_weights (N, 2) the two
    skinning weights; sdf_target (N,) exact SDF (m, NaN where unknown); codes (B, 64).
    """
    surf, box = kind == 0, kind == 2
    off = ~surf
    blend_s, blend_g = _blend(softmin_lambda, s, grad)
    u = 1.0 / scale_m
    out: dict[str, torch.Tensor] = {}
    zero = s.new_zeros(())
    # manifold (Eq. 5) on the blend, dual-weighted manifold (Eq. 10) on the parts
    out["manifold"] = (blend_s[surf].abs() * u).mean() if surf.any() else zero
    if weights.dual_weighting:
        dual = top_weights[surf, 0] * s[surf, 0].abs() + top_weights[surf, 1] * s[surf, 1].abs()
    else:
        dual = s[surf, 0].abs()
    out["dual_manifold"] = (dual * u).mean() if surf.any() else zero
    # normals (Eq. 6) on the blend and on the top-1 part
    if surf.any():
        n = normals[surf]
        cos_blend = F.cosine_similarity(blend_g[surf], n, dim=-1, eps=1e-8)
        cos_part = F.cosine_similarity(grad[surf, 0], n, dim=-1, eps=1e-8)
        out["normal"] = (1 - cos_blend).mean() + (1 - cos_part).mean()
    else:
        out["normal"] = zero
    # eikonal (Eq. 7) on the blend at every point and on every evaluated part
    out["eikonal"] = (blend_g.norm(dim=-1) - 1).abs().mean() + (grad.norm(dim=-1) - 1).abs().mean()
    # non-manifold (Eq. 8) at off-surface points on the blend, and on a box point's own part
    nm = torch.exp(-weights.nm_alpha * blend_s[off].abs()).mean() if off.any() else zero
    if box.any():
        nm = nm + torch.exp(-weights.nm_alpha * s[box, 0].abs()).mean()
    out["non_manifold"] = nm
    # one-sided non-manifold (Eq. 9): surface points of other parts must not be inside part b
    if surf.any() and s.shape[1] > 2:
        d = weights.os_delta_m
        other = s[surf, 2:]
        out["one_sided"] = F.softplus((-other + d) / (2 * d), beta=weights.os_beta).mean()
    else:
        out["one_sided"] = zero
    out["shape_code"] = (codes**2).sum(-1).mean()
    known = off & torch.isfinite(sdf_target)
    out["sdf"] = ((blend_s[known] - sdf_target[known]).abs() * u).mean() if known.any() else zero
    w = weights.to_dict()
    out["total"] = sum(w[name] * value for name, value in out.items())  # part_bound is added by the trainer
    return out
