import math

import numpy as np
import torch
from latenthuman.core.model import kinematics as kin
from latenthuman.core.model.skeleton import JOINT_INDEX, JOINT_NAMES, NUM_JOINTS, PARENTS, children, mirror_index
from latenthuman.core.retarget.gait import TYPICAL_T_POSE
from scipy.spatial.transform import Rotation

# A hand-made T-pose skeleton in the project frame (Z up, facing -Y, +X = body's left): core/retarget/gait.py's.
T_POSE = TYPICAL_T_POSE
JOINTS = torch.tensor([T_POSE[n] for n in JOINT_NAMES], dtype=torch.float64).unsqueeze(0)


def _zero_theta(batch: int = 1) -> torch.Tensor:
    return torch.zeros(batch, NUM_JOINTS, 3, dtype=torch.float64)


def test_skeleton_tables():
    assert NUM_JOINTS == 24 and PARENTS[0] == -1
    assert [JOINT_NAMES[c] for c in children(JOINT_INDEX["spine3"])] == ["neck", "left_collar", "right_collar"]
    assert mirror_index(JOINT_INDEX["left_wrist"]) == JOINT_INDEX["right_wrist"]
    assert mirror_index(JOINT_INDEX["head"]) == JOINT_INDEX["head"]


def test_zero_pose_is_identity_and_keeps_t_pose():
    out = kin.forward_kinematics(_zero_theta(), JOINTS)
    np.testing.assert_allclose(out.joints.numpy(), JOINTS.numpy(), atol=1e-15)
    eye = torch.eye(4, dtype=torch.float64).expand(1, 24, 4, 4)
    np.testing.assert_allclose(out.bone_transforms.numpy(), eye.numpy(), atol=1e-15)
    # SMPL's T-pose convention: the arms lie along +-X
    l_arm = JOINTS[0, JOINT_INDEX["left_wrist"]] - JOINTS[0, JOINT_INDEX["left_shoulder"]]
    assert l_arm[0] > 0 and abs(l_arm[1]) < 1e-12 and abs(l_arm[2]) < 1e-12


def test_hand_computed_elbow_bend():
    # Bend the left elbow 90 degrees about +Z: the forearm (along +X) turns to +Y.
    theta = _zero_theta()
    theta[0, JOINT_INDEX["left_elbow"]] = torch.tensor([0, 0, math.pi / 2], dtype=torch.float64)
    out = kin.forward_kinematics(theta, JOINTS)
    elbow = np.array(T_POSE["left_elbow"])
    np.testing.assert_allclose(out.joints[0, JOINT_INDEX["left_wrist"]].numpy(), elbow + [0, 0.25, 0], atol=1e-12)
    np.testing.assert_allclose(out.joints[0, JOINT_INDEX["left_hand"]].numpy(), elbow + [0, 0.33, 0], atol=1e-12)
    # everything not below the elbow stays put
    moved = {JOINT_INDEX[n] for n in ("left_wrist", "left_hand")}
    for j in set(range(24)) - moved:
        np.testing.assert_allclose(out.joints[0, j].numpy(), JOINTS[0, j].numpy(), atol=1e-12)
    # a point on the forearm, skinned rigidly to the elbow bone, follows it
    p = torch.tensor([0.55, 0.0, 1.42, 1.0], dtype=torch.float64)
    np.testing.assert_allclose((out.bone_transforms[0, JOINT_INDEX["left_elbow"]] @ p)[:3].numpy(),
                               [0.44, 0.11, 1.42], atol=1e-12)


def test_root_translation_and_rotation():
    theta = _zero_theta()
    theta[0, 0] = torch.tensor([0, 0, math.pi], dtype=torch.float64)  # turn around
    root = torch.tensor([[1.0, 2.0, 0.9]], dtype=torch.float64)
    out = kin.forward_kinematics(theta, JOINTS, root)
    np.testing.assert_allclose(out.joints[0, 0].numpy(), root[0].numpy(), atol=1e-12)
    # the left hand now points to -X, relative to the pelvis
    rel = out.joints[0, JOINT_INDEX["left_hand"]] - root[0]
    expected = JOINTS[0, JOINT_INDEX["left_hand"]] - JOINTS[0, 0]
    np.testing.assert_allclose(rel.numpy(), [-expected[0], -expected[1], expected[2]], atol=1e-12)


def test_forward_matches_independent_scipy_chain():
    rng = np.random.default_rng(4)
    theta_np = rng.normal(scale=0.5, size=(3, 24, 3))
    root_np = rng.normal(size=(3, 3))
    out = kin.forward_kinematics(torch.from_numpy(theta_np), JOINTS.expand(3, -1, -1), torch.from_numpy(root_np))
    j = JOINTS[0].numpy()
    for b in range(3):
        glob = [Rotation.from_rotvec(theta_np[b, 0])]
        pos = [root_np[b]]
        for k in range(1, 24):
            p = PARENTS[k]
            pos.append(pos[p] + glob[p].apply(j[k] - j[p]))
            glob.append(glob[p] * Rotation.from_rotvec(theta_np[b, k]))
        np.testing.assert_allclose(out.joints[b].numpy(), np.stack(pos), atol=1e-12)


def test_inverse_kinematics_round_trip_and_invert_rigid():
    rng = np.random.default_rng(5)
    theta = torch.from_numpy(Rotation.random(48, random_state=5).as_rotvec().reshape(2, 24, 3))
    root = torch.from_numpy(rng.normal(size=(2, 3)))
    joints = JOINTS.expand(2, -1, -1)
    out = kin.forward_kinematics(theta, joints, root)
    theta_back, root_back = kin.inverse_kinematics(out.bone_transforms, joints)
    np.testing.assert_allclose(theta_back.numpy(), theta.numpy(), atol=1e-9)
    np.testing.assert_allclose(root_back.numpy(), root.numpy(), atol=1e-12)
    inv = kin.invert_rigid(out.bone_transforms)
    eye = np.broadcast_to(np.eye(4), (2, 24, 4, 4))
    np.testing.assert_allclose((inv @ out.bone_transforms).numpy(), eye, atol=1e-12)


def test_forward_kinematics_gradients():
    theta = (0.3 * torch.randn(1, 24, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(6)))
    theta.requires_grad_(True)
    root = torch.zeros(1, 3, dtype=torch.float64, requires_grad=True)

    def f(t, r):
        return kin.forward_kinematics(t, JOINTS, r).joints

    assert torch.autograd.gradcheck(f, (theta, root))


def test_skinning_with_one_hot_weights_is_rigid():
    theta = _zero_theta()
    theta[0, JOINT_INDEX["left_elbow"]] = torch.tensor([0, 0, math.pi / 2], dtype=torch.float64)
    out = kin.forward_kinematics(theta, JOINTS)
    pts = torch.tensor([[[0.55, 0.0, 1.42], [0.0, 0.0, 1.2]]], dtype=torch.float64)
    w = torch.zeros(2, 24, dtype=torch.float64)
    w[0, JOINT_INDEX["left_elbow"]] = 1
    w[1, JOINT_INDEX["spine2"]] = 1
    posed = kin.skin_points(pts, w, out.bone_transforms)
    np.testing.assert_allclose(posed[0].numpy(), [[0.44, 0.11, 1.42], [0.0, 0.0, 1.2]], atol=1e-12)


def test_bad_shapes_raise():
    import pytest

    with pytest.raises(ValueError, match="theta must be"):
        kin.forward_kinematics(torch.zeros(1, 23, 3), JOINTS)
