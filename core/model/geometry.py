"""Geometry helpers shared by the network, extraction, the trainer, fitting and the pose search (torch,
bpy-free): the distance from points to line segments, the bones' segments and capsules (paper section 3.2:
each part's SDF is evaluated near its own bone; the capsules choose which parts a point needs)."""

from __future__ import annotations

import numpy as np
import torch

from .skeleton import BONE_TAIL_CHILD, PARENTS


def point_segment_distance(x: torch.Tensor, a: torch.Tensor, b: torch.Tensor, eps: float = 1e-12) -> torch.Tensor:
    """Distances from points ``x`` to the segments ``a`` -> ``b``, all (..., 3) and broadcast against each
    other (x (N, 1, 3) against a, b (N, P, 3) gives (N, P))."""
    ab = b - a
    t = ((x - a) * ab).sum(-1) / (ab * ab).sum(-1).clamp_min(eps)
    return (x - (a + t.clamp(0, 1)[..., None] * ab)).norm(dim=-1)


def point_segment_distance_batched(p: torch.Tensor, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Distances (C, N, S) from points p (N, 3) to segments a -> b (C, S, 3), written with dot products
    (batched matrix products over (C, N, S)) instead of the (C, N, S, 3) differences:
    |p - a - t ab|^2 = |p - a|^2 - 2 t (p - a).ab + t^2 |ab|^2 (measured 3x faster; the candidate pose
    search scores thousands of skeletons)."""
    ab = b - a  # (C, S, 3)
    ab2 = (ab * ab).sum(-1).clamp_min(1e-9)  # (C, S)
    pa = torch.einsum("nk,csk->cns", p, a)  # p.a
    pab = torch.einsum("nk,csk->cns", p, ab)  # p.ab
    ap_ab = pab - (a * ab).sum(-1)[:, None]  # (p - a).ab
    ap2 = (p * p).sum(-1)[None, :, None] - 2 * pa + (a * a).sum(-1)[:, None]  # |p - a|^2
    t = (ap_ab / ab2[:, None]).clamp(0, 1)
    return (ap2 - 2 * t * ap_ab + t * t * ab2[:, None]).clamp_min(1e-12).sqrt()


def bone_segments(joints: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Canonical bone segments (start, end), each (..., 24, 3): joint -> its tail child; leaves
    (head, hands, feet) extend along their parent bone by 60 % of its length."""
    tail = joints[..., _TAIL, :]
    leaf_end = joints + 0.6 * (joints - joints[..., _PARENT, :])
    return joints, torch.where(_IS_LEAF[:, None], leaf_end, tail)


_TAIL = torch.tensor([max(c, 0) for c in BONE_TAIL_CHILD])
_PARENT = torch.tensor([max(p, 0) for p in PARENTS])
_IS_LEAF = torch.tensor([c < 0 for c in BONE_TAIL_CHILD])


def capsule_gaps(points: torch.Tensor, posed_start: torch.Tensor, posed_end: torch.Tensor,
                 radius: torch.Tensor) -> torch.Tensor:
    """(N, 3) posed points -> (N, P) distances to every part's capsule surface (< 0 inside)."""
    return point_segment_distance(points[:, None, :], posed_start[None], posed_end[None]) - radius[None]


def nearest_parts(gaps: torch.Tensor, k: int) -> torch.Tensor:
    """(N, P) capsule gaps -> (N, k) part indices, nearest capsule first."""
    return gaps.topk(k, dim=1, largest=False).indices


def candidate_parts(
    points: torch.Tensor, posed_start: torch.Tensor, posed_end: torch.Tensor, radius: torch.Tensor, k: int
) -> torch.Tensor:
    """(N, 3) posed points -> (N, k) part indices, nearest capsule first."""
    return nearest_parts(capsule_gaps(points, posed_start, posed_end, radius), k)


def signed_volume(vertices: np.ndarray, faces: np.ndarray, chunk: int = 1 << 20) -> float:
    """The signed volume of a closed mesh (positive when its faces wind outward), chunked."""
    total = 0.0
    for i in range(0, len(faces), chunk):
        t = vertices[faces[i:i + chunk]]
        total += float(np.einsum("ij,ij->", t[:, 0], np.cross(t[:, 1], t[:, 2])))
    return total / 6.0
