import math

import numpy as np
import pytest
import torch
from latenthuman.core import rotations as rot
from scipy.spatial.transform import Rotation


def _random_rotvecs(n: int, seed: int = 0) -> np.ndarray:
    return Rotation.random(n, random_state=seed).as_rotvec()


def test_axis_angle_to_matrix_matches_scipy():
    aa = _random_rotvecs(500)
    ours = rot.axis_angle_to_matrix(torch.from_numpy(aa)).numpy()
    np.testing.assert_allclose(ours, Rotation.from_rotvec(aa).as_matrix(), atol=1e-12)


@pytest.mark.parametrize("angle", [0.0, 1e-9, 1e-4, math.pi / 2, math.pi - 1e-6, math.pi])
def test_matrix_to_axis_angle_stable_near_0_and_pi(angle):
    axes = Rotation.random(50, random_state=1).as_rotvec()
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    aa = axes * angle
    mats = Rotation.from_rotvec(aa).as_matrix()
    back = rot.matrix_to_axis_angle(torch.from_numpy(mats)).numpy()
    # compare as rotations (at pi, axis and -axis are the same rotation)
    np.testing.assert_allclose(Rotation.from_rotvec(back).as_matrix(), mats, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(back, axis=1), angle, atol=1e-8)
    if 0 < angle < math.pi - 1e-3:
        np.testing.assert_allclose(back, aa, atol=1e-9)


def test_rot6d_round_trip_and_gram_schmidt():
    mats = torch.from_numpy(Rotation.random(200, random_state=2).as_matrix())
    six = rot.matrix_to_rot6d(mats)
    assert six.shape == (200, 6)
    np.testing.assert_allclose(rot.rot6d_to_matrix(six).numpy(), mats.numpy(), atol=1e-12)
    # a perturbed 6D vector still decodes to a proper rotation whose first column is the
    # normalised first 3 numbers
    noisy = six + 0.1 * torch.randn(200, 6, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    out = rot.rot6d_to_matrix(noisy)
    eye = torch.eye(3, dtype=torch.float64).expand(200, 3, 3)
    np.testing.assert_allclose((out.transpose(1, 2) @ out).numpy(), eye.numpy(), atol=1e-10)
    np.testing.assert_allclose(torch.det(out).numpy(), 1.0, atol=1e-10)
    first = noisy[:, :3] / noisy[:, :3].norm(dim=1, keepdim=True)
    np.testing.assert_allclose(out[:, :, 0].numpy(), first.numpy(), atol=1e-12)


def test_axis_angle_gradients_match_finite_differences():
    aa = torch.tensor(_random_rotvecs(4, seed=3), requires_grad=True)
    assert torch.autograd.gradcheck(rot.axis_angle_to_matrix, (aa,))
    small = torch.full((2, 3), 1e-7, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(rot.axis_angle_to_matrix, (small,))
    six = rot.matrix_to_rot6d(rot.axis_angle_to_matrix(aa.detach())).requires_grad_(True)
    assert torch.autograd.gradcheck(rot.rot6d_to_matrix, (six,))


def test_rotation_helpers_are_right_handed():
    rz = rot.rotation_z(math.pi / 2)
    np.testing.assert_allclose((rz @ torch.tensor([1.0, 0, 0], dtype=torch.float64)).numpy(), [0, 1, 0], atol=1e-15)
    rx = rot.rotation_x(math.pi / 2)
    np.testing.assert_allclose((rx @ torch.tensor([0, 1.0, 0], dtype=torch.float64)).numpy(), [0, 0, 1], atol=1e-15)
