"""The fine-tune's pose-consistency term (core.training.pose_consistency): zero for a change that is the same in
every pose, positive for one that depends on the pose, and it reaches the network only."""

import copy

import numpy as np
import pytest
import torch
from latenthuman.core.model.bundle import ModelBundle
from latenthuman.core.training.pose_consistency import pose_consistency_loss
from latenthuman.core.training.trainer import Batch, choose_parts


@pytest.fixture(scope="module")
def base():
    return ModelBundle.load(None)


def batch_on_bodies(base, n=600):
    """Points near two training identities' posed surfaces (A-pose-like random poses from the prior)."""
    from latenthuman.core.model.posed_sdf import BodyEvaluator

    gen = torch.Generator().manual_seed(3)
    joints = base.train_joints[:2].float()
    theta = base.pose_prior.decode(torch.randn(2, base.pose_prior.cfg.latent, generator=gen) * 0.5).float()
    pts, body = [], []
    for i in range(2):
        ev = BodyEvaluator(base.sdf, base.train_codes[i], joints[i].numpy(), theta[i].numpy())
        p = ev.surface_points(n // 2, seed=i)
        pts.append(p + 0.003 * torch.randn(p.shape, generator=gen))
        body.append(torch.full((len(p),), i))
    points, body = torch.cat(pts), torch.cat(body)
    return Batch(points=points, body=body, kind=torch.zeros(len(points), dtype=torch.long),
                 forced=torch.full((len(points), 2), -1), theta=theta, joints=joints,
                 codes_index=torch.arange(2)), base.train_codes[:2].clone()


def loss_of(model, base, batch, codes):
    skel, feat = model.pose(batch.theta, batch.joints)
    parts = choose_parts(model, batch, skel.bone_transforms, model.cfg.candidates)
    return pose_consistency_loss(model, base.sdf, batch, skel, feat, codes, parts, base.pose_prior,
                                 torch.Generator().manual_seed(0), 400)


def trainable_copy(base):
    model = copy.deepcopy(base.sdf)
    for p in model.parameters():
        p.requires_grad_(True)
    return model


def test_a_change_the_same_in_every_pose_costs_nothing_and_a_pose_dependent_one_does(base):
    batch, codes = batch_on_bodies(base)
    same = trainable_copy(base)
    assert float(loss_of(same, base, batch, codes).detach()) < 1e-6  # no change at all
    with torch.no_grad():
        same.mlps.b[-1].add_(0.004)  # every part's SDF 4 mm up wherever, in whatever pose: the person, not the pose
    assert float(loss_of(same, base, batch, codes).detach()) < 1e-5  # 2.5 um
    posed = trainable_copy(base)
    with torch.no_grad():
        posed.pose_proj.mul_(1.3)  # what the parts make of the pose changed: a change that differs between poses
    loss = loss_of(posed, base, batch, codes)
    assert float(loss.detach()) > 1e-3  # 0.25 mm (in units of the 0.25 m coordinate scale)
    loss.backward()
    assert posed.pose_proj.grad is not None and float(posed.pose_proj.grad.abs().sum()) > 0
    assert codes.grad is None  # the codes are the person's: this term leaves them to the scans


def test_the_points_are_carried_through_their_own_part(base):
    """With the scan's own pose as the 'other' pose the carried points are the points themselves: no loss
    even for a pose-dependent change (the term compares poses, nothing else)."""
    import latenthuman.core.training.pose_consistency as pc

    batch, codes = batch_on_bodies(base)
    posed = trainable_copy(base)
    with torch.no_grad():
        posed.pose_proj.mul_(1.3)
    own = pc.random_poses
    try:
        pc.random_poses = lambda prior, root, gen, spread=0.8: batch.theta.clone()
        assert float(loss_of(posed, base, batch, codes).detach()) < 1e-6
    finally:
        pc.random_poses = own
    assert np.isfinite(float(loss_of(posed, base, batch, codes).detach()))
