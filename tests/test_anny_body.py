"""Anny on the SMPL-24 skeleton: T-pose, grouping, posing by theta, watertightness."""

import math
import sys

import numpy as np
import pytest
import torch
import trimesh
from latenthuman.core.errors import MissingDependencyError, UserInputError
from latenthuman.core.model.kinematics import forward_kinematics
from latenthuman.core.model.skeleton import JOINT_INDEX as J

anny_body = pytest.importorskip("latenthuman.core.training.anny")


@pytest.fixture(scope="module")
def rig():
    return anny_body.AnnyRig()


@pytest.fixture(scope="module")
def body(rig):
    return rig.canonical({"gender": 0.3, "age": 0.7, "weight": 0.6})


def _angle_deg(a: torch.Tensor, b: torch.Tensor) -> float:
    return math.degrees(math.acos(float(torch.dot(a, b) / (a.norm() * b.norm())).__round__(12)))


def test_every_anny_bone_is_grouped_once(rig):
    grouped = [b for bones in anny_body.BONE_GROUPS.values() for b in bones]
    assert len(grouped) == len(set(grouped)) == 104
    assert set(anny_body.BONE_GROUPS) == set(J)


def test_theta_zero_is_the_smpl_t_pose(body):
    v, skel = body.pose(torch.zeros(24, 3, dtype=torch.float64))
    np.testing.assert_allclose(v[0].numpy(), body.vertices.numpy(), atol=1e-12)
    for side, sign in (("left", 1.0), ("right", -1.0)):
        upper = body.joints[J[f"{side}_elbow"]] - body.joints[J[f"{side}_shoulder"]]
        fore = body.joints[J[f"{side}_wrist"]] - body.joints[J[f"{side}_elbow"]]
        axis = torch.tensor([sign, 0.0, 0.0], dtype=torch.float64)
        assert _angle_deg(upper, axis) < 3.0
        assert _angle_deg(fore, axis) < 3.0
        # legs straight: shin continues the thigh
        thigh = body.joints[J[f"{side}_knee"]] - body.joints[J[f"{side}_hip"]]
        shin = body.joints[J[f"{side}_ankle"]] - body.joints[J[f"{side}_knee"]]
        assert _angle_deg(thigh, shin) < 1.0 and thigh[2] < 0
    # body facing -Y: the toes are in front of the ankles
    assert body.joints[J["left_foot"], 1] < body.joints[J["left_ankle"], 1]
    assert body.joints[J["left_hip"], 0] > 0  # +X is the body's left


def test_weights_sum_to_one_and_mesh_is_closed(body):
    np.testing.assert_allclose(body.weights.sum(1).numpy(), 1.0, atol=1e-9)
    assert trimesh.Trimesh(body.vertices.numpy(), body.faces, process=False).is_watertight


def test_elbow_bend_moves_only_the_forearm_and_hand(body):
    theta = torch.zeros(24, 3, dtype=torch.float64)
    theta[J["left_elbow"]] = torch.tensor([0.0, 0.0, -math.pi / 2], dtype=torch.float64)
    verts, skel = body.pose(theta)
    moved = (verts[0] - body.vertices).norm(dim=1) > 1e-9
    lower = {J["left_elbow"], J["left_wrist"], J["left_hand"]}
    influenced = body.weights[:, sorted(lower)].sum(1) > 0
    assert moved.any()
    assert not (moved & ~influenced).any(), "vertices outside the left forearm and hand moved"
    # the posed wrist matches forward kinematics, and the forearm turned to -Y (forward)
    fk = forward_kinematics(theta[None], body.joints[None])
    wrist = fk.joints[0, J["left_wrist"]]
    elbow = body.joints[J["left_elbow"]]
    length = (body.joints[J["left_wrist"]] - elbow).norm()
    np.testing.assert_allclose(wrist.numpy(), (elbow + torch.tensor([0, -1.0, 0], dtype=torch.float64) * length).numpy(),
                               atol=1e-3)
    rigid = body.weights[:, J["left_wrist"]] > 0.999
    assert rigid.sum() > 10
    b = skel.bone_transforms[0, J["left_wrist"]]
    expected = body.vertices[rigid] @ b[:3, :3].T + b[:3, 3]
    assert float((verts[0, rigid] - expected).norm(dim=1).max()) < 1e-3


def test_posed_body_stays_watertight(body):
    from latenthuman.core.model.poses import sample_procedural

    theta = sample_procedural(2, np.random.default_rng(0))
    verts, _ = body.pose(theta)
    for v in verts:
        assert trimesh.Trimesh(v.numpy(), body.faces, process=False).is_watertight


def test_apose_theta_brings_the_arms_down(body):
    verts, skel = body.pose(body.apose_theta)
    arm = skel.joints[0, J["left_elbow"]] - skel.joints[0, J["left_shoulder"]]
    assert arm[2] < -0.3 * arm.norm()  # Anny's rest pose has the arms well below horizontal


def test_bad_phenotypes_are_refused(rig):
    with pytest.raises(UserInputError, match="unknown phenotype"):
        rig.canonical({"wingspan": 0.5})
    with pytest.raises(UserInputError, match="out of range"):
        rig.canonical({"age": 1.7})
    with pytest.raises(UserInputError, match="local changes"):
        rig.canonical({"age": 0.5}, {"no-such-change": 0.1})


def test_missing_anny_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "anny", None)
    with pytest.raises(MissingDependencyError, match=r"\.\[train\]"):
        anny_body.AnnyRig()
