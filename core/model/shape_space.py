"""The space of bodies the model learnt, and how plausible a fitted body is.

The auto-decoder of the paper (section 3.3) learns one 64-d surface code per training identity
and regularises codes only with an L2 term; nothing stops a fit from walking to codes that no
training body is near, where the network extrapolates (a pointed head, lumpy arms, a trunk
swollen to fill a dress). :class:`ShapeSpace` is the principal-component model of the training
codes: a fit optimises the coordinates ``c`` of the first ``components`` directions, each in
units of its standard deviation, under the Gaussian prior ||c||^2 and a Mahalanobis bound
(the largest radius of the training codes themselves, times a margin). The skeleton stays in
VJointer's latent (section 3.3) with left/right bone lengths kept equal.

:func:`plausibility` scores a body: its shape's Mahalanobis radius against the training codes'
and the largest left/right bone-length difference.
"""

from __future__ import annotations

import numpy as np
import torch

from .skeleton import JOINT_INDEX, PARENTS

#: left/right joint pairs whose bone (joint -> parent) lengths should match
SYMMETRIC_BONES = tuple((JOINT_INDEX[f"left_{n}"], JOINT_INDEX[f"right_{n}"])
                        for n in ("hip", "knee", "ankle", "foot", "collar", "shoulder", "elbow", "wrist", "hand"))


class ShapeSpace:
    """PCA of the training shape codes (I, D): ``code(c) = mean + (c * std) @ basis``."""

    def __init__(self, codes: torch.Tensor, components: int = 32) -> None:
        codes = codes.double()
        self.mean = codes.mean(0)
        _, s, vt = torch.linalg.svd(codes - self.mean, full_matrices=False)
        k = int(min(components, len(s) - 1 if len(s) > 1 else 1, codes.shape[1]))
        self.components = k
        self.basis = vt[:k]  # (k, D)
        self.std = (s[:k] / max(1.0, (len(codes) - 1) ** 0.5)).clamp_min(1e-8)
        self.explained = float((s[:k] ** 2).sum() / (s**2).sum().clamp_min(1e-12))
        train = self.coefficients(codes)
        #: the training codes' radii ||c||: their largest is where the learnt bodies end
        self.train_radius = float(train.norm(dim=1).max())

    def code(self, coeffs: torch.Tensor) -> torch.Tensor:
        return (self.mean + (coeffs.double() * self.std) @ self.basis).to(coeffs.dtype)

    def coefficients(self, code: torch.Tensor) -> torch.Tensor:
        return ((code.double() - self.mean) @ self.basis.T) / self.std

    def radius(self, code: torch.Tensor) -> float:
        """Mahalanobis radius of a code (its component inside the space)."""
        return float(self.coefficients(code).norm())

    def off_space(self, code: torch.Tensor) -> float:
        """Length of the code's part outside the space, in units of the smallest kept std."""
        c = self.coefficients(code)
        rest = code.double() - self.code(c.to(torch.float64))
        return float(rest.norm() / self.std[-1])


def bone_asymmetry(joints: torch.Tensor) -> torch.Tensor:
    """(pairs,) relative left/right bone-length differences |l - r| / mean(l, r), differentiable."""
    j = joints.reshape(-1, 3)
    lengths = torch.stack([(j[a] - j[PARENTS[a]]).norm() for a, _ in SYMMETRIC_BONES]), \
        torch.stack([(j[b] - j[PARENTS[b]]).norm() for _, b in SYMMETRIC_BONES])
    left, right = lengths
    return (left - right).abs() / (0.5 * (left + right)).clamp_min(1e-6)


def plausibility(space: ShapeSpace, shape_code, joints, bound: float) -> dict:
    """How much a body looks like the people the model learnt: the shape's Mahalanobis radius
    (relative to the training codes' largest), the code's part outside the shape space, and
    the worst left/right bone-length difference. ``plausible`` needs the radius within
    ``bound`` x the training radius and the bones symmetric within 10 %."""
    code = torch.as_tensor(np.asarray(shape_code), dtype=torch.float64)
    radius = space.radius(code)
    asym = float(bone_asymmetry(torch.as_tensor(np.asarray(joints), dtype=torch.float64)).max())
    relative = radius / space.train_radius
    off = space.off_space(code)
    return {"shape_radius": round(radius, 3), "shape_radius_relative": round(relative, 3),
            "shape_off_space": round(off, 3), "bone_asymmetry": round(asym, 4),
            "plausible": bool(relative <= bound and asym <= 0.10 and off < 3.0)}
