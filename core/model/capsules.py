"""The bones' segments and capsules (paper section 3.2: each part's SDF is evaluated near its own bone; the
capsules choose which parts a point needs), shared by the network, extraction, the trainer, fitting and the
pose search (torch, bpy-free). The distance to a segment itself is core.geometry's."""

from __future__ import annotations

import torch

from ..geometry import point_segment_distance
from .skeleton import BONE_TAIL_CHILD, PARENTS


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
