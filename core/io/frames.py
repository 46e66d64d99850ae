"""The one module that converts between coordinate frames (docs/design.md, "Conventions").

Project frame (= Blender's): Z up, the body faces -Y, +X is the body's left.
SMPL canonical frame: Y up, the body faces +Z, +X is the body's left.
AMASS worlds: Z up; AMASS root orientations map SMPL's canonical frame into that world.

``SMPL_TO_PROJECT`` is the rotation C with x_project = C x_smpl: +90 degrees about X.
A local joint rotation R (rest frames axis-aligned) becomes C R C^T. An AMASS root rotation
R_w already ends in the Z-up world, so only its canonical side changes: R_w C^T.
"""

from __future__ import annotations

import math

import torch

from ..rotations import axis_angle_to_matrix, matrix_to_axis_angle, rotation_x

SMPL_TO_PROJECT: torch.Tensor = rotation_x(math.pi / 2)  # float64 (3, 3)


def _c(like: torch.Tensor) -> torch.Tensor:
    return SMPL_TO_PROJECT.to(dtype=like.dtype, device=like.device)


def smpl_points_to_project(points: torch.Tensor) -> torch.Tensor:
    """(..., 3) points in SMPL's canonical frame -> project frame."""
    return points @ _c(points).T


def project_points_to_smpl(points: torch.Tensor) -> torch.Tensor:
    return points @ _c(points)


def smpl_pose_to_project(theta: torch.Tensor, world: str = "amass") -> torch.Tensor:
    """(..., 24, 3) SMPL axis-angle pose -> project-frame theta.

    ``world="amass"``: the root rotation ends in a Z-up world (AMASS); ``world="smpl"``: the
    root rotation ends in SMPL's Y-up frame, so it is conjugated like the other joints.
    """
    if world not in ("amass", "smpl"):
        raise ValueError(f"world must be 'amass' or 'smpl', got {world!r}")
    c = _c(theta)
    rot = axis_angle_to_matrix(theta)
    out = c @ rot @ c.T
    if world == "amass":
        out[..., 0, :, :] = rot[..., 0, :, :] @ c.T
    return matrix_to_axis_angle(out)


def project_pose_to_smpl(theta: torch.Tensor, world: str = "amass") -> torch.Tensor:
    """Inverse of :func:`smpl_pose_to_project`."""
    if world not in ("amass", "smpl"):
        raise ValueError(f"world must be 'amass' or 'smpl', got {world!r}")
    c = _c(theta)
    rot = axis_angle_to_matrix(theta)
    out = c.T @ rot @ c
    if world == "amass":
        out[..., 0, :, :] = rot[..., 0, :, :] @ c
    return matrix_to_axis_angle(out)


#: The pelvis joint of SMPL's neutral template in SMPL's canonical frame (metres, approximately:
#: shapes move it by a centimetre or two). AMASS ``trans`` is SMPL's global translation, applied
#: after rotating the body about the origin, so the pelvis lands at R_root @ J0 + trans.
SMPL_PELVIS_OFFSET = torch.tensor([0.0, -0.23, 0.028], dtype=torch.float64)


def amass_trans_to_root(trans: torch.Tensor, smpl_theta: torch.Tensor) -> torch.Tensor:
    """AMASS ``trans`` (T, 3) and SMPL-frame poses (T, 24, 3) -> our root: the pelvis position."""
    r = axis_angle_to_matrix(smpl_theta[..., 0, :])
    return trans + (r @ SMPL_PELVIS_OFFSET.to(trans.dtype)[:, None]).squeeze(-1)


def root_to_amass_trans(root: torch.Tensor, smpl_theta: torch.Tensor) -> torch.Tensor:
    r = axis_angle_to_matrix(smpl_theta[..., 0, :])
    return root - (r @ SMPL_PELVIS_OFFSET.to(root.dtype)[:, None]).squeeze(-1)
