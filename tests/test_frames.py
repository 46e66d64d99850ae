import math

import numpy as np
import torch
from latenthuman.core.io import frames
from latenthuman.core.model.skeleton import JOINT_INDEX
from scipy.spatial.transform import Rotation


def test_smpl_axes_map_to_project_axes():
    up_smpl = torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64)
    facing_smpl = torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)
    left_smpl = torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64)
    np.testing.assert_allclose(frames.smpl_points_to_project(up_smpl).numpy(), [0, 0, 1], atol=1e-15)
    np.testing.assert_allclose(frames.smpl_points_to_project(facing_smpl).numpy(), [0, -1, 0], atol=1e-15)
    np.testing.assert_allclose(frames.smpl_points_to_project(left_smpl).numpy(), [1, 0, 0], atol=1e-15)
    pts = torch.randn(10, 3, dtype=torch.float64)
    np.testing.assert_allclose(frames.project_points_to_smpl(frames.smpl_points_to_project(pts)).numpy(),
                               pts.numpy(), atol=1e-14)


def test_local_rotation_conjugation_moves_points_consistently():
    # Rotating in SMPL then converting == converting then rotating with the converted pose.
    theta = torch.from_numpy(Rotation.random(24, random_state=0).as_rotvec()).unsqueeze(0)
    theta_p = frames.smpl_pose_to_project(theta, world="smpl")
    x = torch.randn(3, dtype=torch.float64)
    j = JOINT_INDEX["left_elbow"]
    r_s = Rotation.from_rotvec(theta[0, j].numpy())
    r_p = Rotation.from_rotvec(theta_p[0, j].numpy())
    lhs = frames.smpl_points_to_project(torch.from_numpy(r_s.apply(x.numpy())))
    rhs = r_p.apply(frames.smpl_points_to_project(x).numpy())
    np.testing.assert_allclose(lhs.numpy(), rhs, atol=1e-12)


def test_amass_standing_root_becomes_identity():
    # An AMASS body standing upright in its Z-up world has root orientation +90 deg about X
    # (SMPL's Y-up canonical frame turned to Z up): in the project frame that is no rotation.
    theta = torch.zeros(1, 24, 3, dtype=torch.float64)
    theta[0, 0] = torch.tensor([math.pi / 2, 0, 0], dtype=torch.float64)
    out = frames.smpl_pose_to_project(theta, world="amass")
    np.testing.assert_allclose(out.numpy(), np.zeros((1, 24, 3)), atol=1e-12)


def test_pose_conversions_round_trip():
    theta = torch.from_numpy(Rotation.random(48, random_state=1).as_rotvec().reshape(2, 24, 3))
    for world in ("amass", "smpl"):
        back = frames.project_pose_to_smpl(frames.smpl_pose_to_project(theta, world=world), world=world)
        np.testing.assert_allclose(Rotation.from_rotvec(back.reshape(-1, 3).numpy()).as_matrix(),
                                   Rotation.from_rotvec(theta.reshape(-1, 3).numpy()).as_matrix(), atol=1e-10)
