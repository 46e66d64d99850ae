"""Batched, differentiable rotation conversions (thin layer over ``roma``).

Conventions: axis-angle vectors are (..., 3) with the angle in radians as the norm; rotation
matrices are (..., 3, 3) and act on column vectors; the 6D representation (Zhou et al. 2019, used
by VPoser's decoder) is the first two *columns* of the matrix, flattened column-major: (..., 6) =
(r00, r10, r20, r01, r11, r21).
"""

from __future__ import annotations

import roma
import torch


def axis_angle_to_matrix(axis_angle: torch.Tensor) -> torch.Tensor:
    """(..., 3) axis-angle -> (..., 3, 3) rotation matrices; exact and smooth at angle 0."""
    return roma.rotvec_to_rotmat(axis_angle)


def matrix_to_axis_angle(matrix: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) rotation matrices -> (..., 3) axis-angle with angle in [0, pi].

    roma goes through a unit quaternion (Shepperd's method), which stays accurate near 0 and pi
    where the trace-based formula loses the axis.
    """
    return roma.rotmat_to_rotvec(matrix)


def rot6d_to_matrix(rot6d: torch.Tensor) -> torch.Tensor:
    """(..., 6) -> (..., 3, 3) by Gram-Schmidt on the two columns (third = cross product)."""
    cols = rot6d.reshape(*rot6d.shape[:-1], 2, 3).transpose(-1, -2)  # (..., 3, 2)
    return roma.special_gramschmidt(cols)


def matrix_to_rot6d(matrix: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) -> (..., 6): the first two columns."""
    return matrix[..., :, :2].transpose(-1, -2).reshape(*matrix.shape[:-2], 6)


def axis_angle_to_rot6d(axis_angle: torch.Tensor) -> torch.Tensor:
    return matrix_to_rot6d(axis_angle_to_matrix(axis_angle))


def rot6d_to_axis_angle(rot6d: torch.Tensor) -> torch.Tensor:
    return matrix_to_axis_angle(rot6d_to_matrix(rot6d))


def rotation_x(angle_rad: float, dtype: torch.dtype = torch.float64) -> torch.Tensor:
    """A (3, 3) rotation about +X by ``angle_rad`` (right-handed)."""
    return axis_angle_to_matrix(torch.tensor([angle_rad, 0.0, 0.0], dtype=dtype))


def rotation_z(angle_rad: float, dtype: torch.dtype = torch.float64) -> torch.Tensor:
    """A (3, 3) rotation about +Z by ``angle_rad`` (right-handed)."""
    return axis_angle_to_matrix(torch.tensor([0.0, 0.0, angle_rad], dtype=dtype))
