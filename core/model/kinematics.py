"""Forward and inverse kinematics of the 24-joint SMPL skeleton (paper section 3.1).

A pose is ``theta`` (B, 24, 3): local axis-angle rotations of each joint relative to its parent,
expressed in the project frame (rest frames are axis-aligned with it, as in SMPL), plus ``root``
(B, 3): the world position of the pelvis joint. Canonical joints (B, 24, 3) are the joint
positions of the shape in its canonical T-pose (theta = 0, pelvis anywhere).

The bone transform B_b (4x4) maps a canonical point rigidly attached to bone b to its posed
position: x_posed = B_b x_canon. The paper's network queries the canonical point B_b^-1 x.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from ..rotations import axis_angle_to_matrix, matrix_to_axis_angle
from .skeleton import DEPTH_LEVELS, NUM_JOINTS, PARENTS

_LEVELS = [torch.tensor(level) for level in DEPTH_LEVELS]


@dataclass(frozen=True)
class PosedSkeleton:
    """Result of :func:`forward_kinematics`."""

    joints: torch.Tensor  #: (B, 24, 3) posed joint positions, metres
    bone_transforms: torch.Tensor  #: (B, 24, 4, 4) canonical -> posed rigid transforms
    global_rotations: torch.Tensor  #: (B, 24, 3, 3) world rotation of each joint's frame


def _check_shapes(theta: torch.Tensor, joints: torch.Tensor, root: torch.Tensor | None) -> None:
    if theta.ndim != 3 or theta.shape[1:] != (NUM_JOINTS, 3):
        raise ValueError(f"theta must be (B, {NUM_JOINTS}, 3), got {tuple(theta.shape)}")
    if joints.shape != theta.shape:
        raise ValueError(f"canonical joints must be {tuple(theta.shape)}, got {tuple(joints.shape)}")
    if root is not None and root.shape != (theta.shape[0], 3):
        raise ValueError(f"root must be ({theta.shape[0]}, 3), got {tuple(root.shape)}")


def forward_kinematics(
    theta: torch.Tensor,
    canonical_joints: torch.Tensor,
    root: torch.Tensor | None = None,
    rotations: torch.Tensor | None = None,
) -> PosedSkeleton:
    """Pose a skeleton.

    Args:
        theta: (B, 24, 3) local axis-angle rotations (ignored when ``rotations`` is given).
        canonical_joints: (B, 24, 3) canonical T-pose joints.
        root: (B, 3) posed pelvis position; defaults to the canonical pelvis (no translation).
        rotations: optional (B, 24, 3, 3) local rotation matrices instead of ``theta``.
    """
    if rotations is None:
        _check_shapes(theta, canonical_joints, root)
        rotations = axis_angle_to_matrix(theta)
    batch = canonical_joints.shape[0]
    if root is None:
        root = canonical_joints[:, 0]
    parents = torch.tensor((0, *PARENTS[1:]), device=canonical_joints.device)
    offsets = canonical_joints - canonical_joints[:, parents]  # rest frames are axis aligned
    # composed one tree level at a time (skeleton.DEPTH_LEVELS): a level's joints depend only on
    # the levels above, so each level is one batched product
    first = torch.zeros(1, dtype=torch.long, device=parents.device)
    rot = rotations.new_zeros(batch, NUM_JOINTS, 3, 3).index_copy(1, first, rotations[:, :1])
    posed = canonical_joints.new_zeros(batch, NUM_JOINTS, 3).index_copy(1, first, root[:, None].to(canonical_joints))
    for level in _LEVELS:
        level = level.to(parents.device)
        par = parents[level]
        r_par = rot[:, par]
        rot = rot.index_copy(1, level, r_par @ rotations[:, level])
        posed = posed.index_copy(1, level, posed[:, par] + (r_par @ offsets[:, level, :, None]).squeeze(-1))
    # B_j = [R_j | p_j - R_j J_j]: a canonical point x maps to R_j (x - J_j) + p_j.
    trans = posed - (rot @ canonical_joints.unsqueeze(-1)).squeeze(-1)
    bones = torch.zeros(batch, NUM_JOINTS, 4, 4, dtype=rot.dtype, device=rot.device)
    bones[..., :3, :3] = rot
    bones[..., :3, 3] = trans
    bones[..., 3, 3] = 1.0
    return PosedSkeleton(joints=posed, bone_transforms=bones, global_rotations=rot)


def inverse_kinematics(
    bone_transforms: torch.Tensor, canonical_joints: torch.Tensor | None = None
) -> tuple[torch.Tensor, torch.Tensor | None]:
    """Bone transforms (B, 24, 4, 4) -> (theta (B, 24, 3), root (B, 3) or None).

    The root is returned when the canonical joints are given (it is B_0 applied to the pelvis).
    """
    rot = bone_transforms[..., :3, :3]
    local = [rot[:, 0]]
    for j in range(1, NUM_JOINTS):
        local.append(rot[:, PARENTS[j]].transpose(-1, -2) @ rot[:, j])
    theta = matrix_to_axis_angle(torch.stack(local, dim=1))
    root = None
    if canonical_joints is not None:
        root = (rot[:, 0] @ canonical_joints[:, 0].unsqueeze(-1)).squeeze(-1) + bone_transforms[:, 0, :3, 3]
    return theta, root


def invert_rigid(transforms: torch.Tensor) -> torch.Tensor:
    """Inverse of rigid (..., 4, 4) transforms without a general matrix inverse."""
    rot_t = transforms[..., :3, :3].transpose(-1, -2)
    out = torch.zeros_like(transforms)
    out[..., :3, :3] = rot_t
    out[..., :3, 3] = -(rot_t @ transforms[..., :3, 3:4]).squeeze(-1)
    out[..., 3, 3] = 1.0
    return out


def skin_points(
    points: torch.Tensor, weights: torch.Tensor, bone_transforms: torch.Tensor
) -> torch.Tensor:
    """Linear blend skinning. points (B, N, 3) canonical, weights (N, 24) or (B, N, 24)."""
    if weights.ndim == 2:
        weights = weights.unsqueeze(0).expand(points.shape[0], -1, -1)
    blended = torch.einsum("bnj,bjkl->bnkl", weights, bone_transforms)  # (B, N, 4, 4)
    return (blended[..., :3, :3] @ points.unsqueeze(-1)).squeeze(-1) + blended[..., :3, 3]
