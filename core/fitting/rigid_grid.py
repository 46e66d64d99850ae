"""The SDF of a body that only moves rigidly, sampled once on a grid in its own frame.

Fitting's global alignment (paper section 4.4: the fit starts from the casual A-pose and the mean
shape, and first finds the orientation and the root) moves one fixed body - one shape code, one
skeleton, one pose - rigidly, from several up axes and headings. The model's SDF is equivariant
under a rigid motion of the whole body (every bone transform is composed with it, and the pose
features of Eq. 1 are the root seen from each bone, which it leaves unchanged), so the moved body's
SDF at a point x is the fixed body's at R^T (x - t). :class:`RigidBodyGrid` samples the fixed body
once (at ``voxel_m``, with the network's no-autograd path) and interpolates trilinearly
(``grid_sample``, differentiable in the points, so in R and t); beyond the grid the distance to its
box is added, so a far point still pulls the body towards it.

Measured on an A-pose fit (2-core EPYC): the alignment's 122 network steps (8 candidates x 12, the
best 2 x 13 more) took ~6 s at ~50 ms a step, a quarter of the fit; with the grid a step takes
~6 ms (the priors and Adam around it), the grid itself 0.4 s (~22,000 samples at 3 cm), kept on
the bundle for the next fit of the same body (:func:`alignment_grid`). The grid is within 1.2 mm
of the network near the surface (median; 5.5 mm at the 95th percentile, the fingers). Whole bodies
only: a partial scan's alignment (a bust) keeps the network (fit.fit; measured on the real bust).
"""

from __future__ import annotations

import torch

from ..model.bundle import ModelBundle
from .body import Body, body_sdf, posed_state


class RigidBodyGrid:
    """The body's SDF on a grid of ``voxel_m`` over its box (grown by ``margin_m``): sampled by the
    network at twice the voxel everywhere, then at the voxel itself where that coarse SDF is within
    ``band_m`` of the surface; elsewhere the coarse samples interpolated (the robust loss hardly
    weighs a point that far from the body, and the distance still pulls it)."""

    def __init__(self, bundle: ModelBundle, body: Body, voxel_m: float = 0.03, margin_m: float = 0.15,
                 band_m: float = 0.08, chunk: int = 32768) -> None:
        with torch.no_grad():
            # the body in its own frame: root rotation identity, pelvis at the origin
            rotations = body.rotations().clone()
            rotations[0] = torch.eye(3)
            posed = posed_state(bundle, body, rotations=rotations, trans=torch.zeros(3))
            ends = torch.cat([posed[3], posed[4]])
            lo, hi = ends.min(0).values - margin_m, ends.max(0).values + margin_m
            half = ((hi - lo) / (2 * voxel_m)).ceil().long()  # coarse cells per axis
            counts = 2 * half + 1
            hi = lo + (counts - 1).float() * voxel_m

            def sample(pts: torch.Tensor) -> torch.Tensor:
                return torch.cat([body_sdf(bundle, body, posed, pts[i:i + chunk])[0]
                                  for i in range(0, len(pts), chunk)])

            coarse = sample(_nodes(lo, hi, half + 1)).reshape(1, 1, *(half + 1).flip(0).tolist())
            fine = torch.nn.functional.interpolate(coarse, size=counts.flip(0).tolist(), mode="trilinear",
                                                   align_corners=True).reshape(-1)
            near = fine.abs() < band_m
            fine[near] = sample(_nodes(lo, hi, counts)[near])
        self.values = fine.reshape(1, 1, *counts.flip(0).tolist())  # (1, 1, z, y, x) for grid_sample
        self.lo, self.hi = lo, hi

    def __call__(self, points: torch.Tensor, rotation: torch.Tensor, trans: torch.Tensor) -> torch.Tensor:
        """SDF (N,) at posed ``points`` (N, 3) of the body moved by ``rotation`` (3, 3) and ``trans`` (3,)
        (a body point y goes to rotation @ y + trans), differentiable in all three."""
        y = (points - trans) @ rotation  # rotation^T (x - t), as rows
        inside = torch.maximum(torch.minimum(y, self.hi), self.lo)
        g = (2.0 * (inside - self.lo) / (self.hi - self.lo) - 1.0).reshape(1, -1, 1, 1, 3)
        s = torch.nn.functional.grid_sample(self.values, g, mode="bilinear", align_corners=True).reshape(-1)
        return s + (y - inside).norm(dim=-1)


def _nodes(lo: torch.Tensor, hi: torch.Tensor, counts: torch.Tensor) -> torch.Tensor:
    """(prod(counts), 3) the grid's nodes, x fastest (the (z, y, x) layout of ``grid_sample``)."""
    axes = [torch.linspace(float(lo[i]), float(hi[i]), int(counts[i])) for i in range(3)]
    zz, yy, xx = torch.meshgrid(axes[2], axes[1], axes[0], indexing="ij")
    return torch.stack([xx, yy, zz], -1).reshape(-1, 3)


def alignment_grid(bundle: ModelBundle, body: Body) -> RigidBodyGrid:
    """The grid of ``body``'s fixed shape, skeleton and pose, kept on the bundle for the next fit
    of the same one (every fit of an unknown person starts from the mean body in the A-pose)."""
    with torch.no_grad():
        key = tuple(torch.cat([body.shape_code().reshape(-1), body.joints().reshape(-1),
                               body.rotations()[1:].reshape(-1)]).tolist())
    kept = bundle.fit_cache.get("alignment_grid")
    if kept is None or kept[0] != key:
        kept = bundle.fit_cache["alignment_grid"] = (key, RigidBodyGrid(bundle, body))
    return kept[1]
