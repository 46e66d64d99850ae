"""Initial poses for bodies in arbitrary poses: a skeleton-level search over the pose prior's
samples and key poses, scored by bone capsules (no network), then refined."""

from __future__ import annotations

import numpy as np
import torch

from ..geometry import point_segment_distance, point_segment_distance_batched
from ..model.bundle import ModelBundle
from ..model.capsules import bone_segments
from ..model.poses import casual_apose
from ..rotations import matrix_to_axis_angle
from .body import bone_samples, capsule_radius, uncovered
from .quality import root_axis


def pose_search(bundle: ModelBundle, points: np.ndarray, orients: list[np.ndarray], centroid: np.ndarray,
                samples: int = 1024, keep: int = 4, seed: int = 0, n_points: int = 256, refine: int = 96,
                refine_steps: int = 150, rival: bool = True) -> list[tuple]:
    """Initial poses for bodies in arbitrary poses (FitConfig.pose_search; the paper starts every
    fit from the casual A-pose, section 4.4, which fails for a crouch or a raised leg).

    Candidates: the casual A-pose, the key poses (seated, crouching: core.model.poses.key_poses) and
    ``samples`` poses drawn from the pose prior (section 3.3),
    under every given root orientation, each translated so that its skeleton's volume centre sits
    on the cloud's centroid. Score (cheap: the mean skeleton's bone capsules, no network):
    scan points outside every capsule (a robust one-sided distance) plus capsules with no scan
    point near them (what is not covered). Returns the ``keep`` best (theta (24, 3), root (3,)),
    best first, for a short SDF refinement each, and with ``rival`` the best one facing away from
    the first (when none of those does): bone capsules barely tell a body's front from its back, so
    the ``keep`` best can all face the wrong way (measured: a dense scan of a person with one arm
    raised, every kept candidate backwards; the fit ended 5 mm from the scan, its feet pointing back)."""
    from ..model.poses import key_poses

    pose_prior, _ = bundle.require_priors()
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        z = torch.randn(samples, pose_prior.cfg.latent, generator=g)
        bank = pose_prior.decode(z).float()  # (P, 24, 3), root orientation zero
        bank = torch.cat([casual_apose().float().reshape(1, 24, 3), key_poses().float(), bank])
        R = torch.from_numpy(np.stack(orients)).float()  # (O, 3)
        theta = bank[None].repeat(len(R), 1, 1, 1)
        theta[:, :, 0] = R[:, None]
        theta = theta.reshape(-1, 24, 3)  # (O * P, 24, 3)
    scores, shift = skeleton_scores(bundle, points, theta, centroid, seed, n_points)
    top = torch.argsort(scores)[:refine]
    theta, shift = _refine_skeletons(bundle, points, theta[top], shift[top], refine_steps, seed, n_points)
    scores, _ = skeleton_scores(bundle, points, theta, centroid, seed, n_points, shift=shift)
    order = torch.argsort(scores)
    best = order[:keep]
    if rival:
        front = torch.from_numpy(root_axis(theta[:, 0].numpy(), (0.0, -1.0, 0.0)))  # (C, 3) where each faces
        away = order[(front[order] @ front[order[0]]) < 0]
        if len(away) and not bool((front[best] @ front[order[0]] < 0).any()):
            best = torch.cat([best, away[:1]])
    return [(theta[i].numpy().astype(np.float64), shift[i].numpy().astype(np.float64)) for i in best.tolist()]


def _outside(pts: torch.Tensor, start: torch.Tensor, end: torch.Tensor, radius: torch.Tensor) -> torch.Tensor:
    """(C,) mean distance of the points outside every capsule (clamped at 0.15 m)."""
    d = point_segment_distance_batched(pts, start, end) - radius
    return d.min(dim=2).values.clamp(0, 0.15).mean(1)


def _capsule_terms(bundle, pts, tree_pts, theta, shift, radius):
    """The two score terms (C,) for posed mean skeletons: points outside every capsule, and
    capsule samples far from every point; differentiable in theta and shift.

    Both are minima (over capsules, over points), whose gradient reaches the minimising element
    only: the minimisers are found without a graph and the distances to them alone are
    differentiated (the same values and gradients; measured: the backward pass through every
    distance was most of the refinement's time)."""
    from ..model.kinematics import forward_kinematics

    joints = bundle.mean_joints.float()[None].expand(len(theta), -1, -1)
    posed = forward_kinematics(theta, joints).joints + shift[:, None]
    start, end = bone_segments(posed)
    mids = bone_samples(start, end).reshape(len(theta), -1, 3)
    with torch.no_grad():
        seg = (point_segment_distance_batched(pts, start, end) - radius).argmin(dim=2)  # (C, N)
        nearest = torch.cdist(mids, tree_pts[None].expand(len(theta), -1, -1)).argmin(dim=2)  # (C, 72)
    a = start.gather(1, seg[..., None].expand(-1, -1, 3))
    b = end.gather(1, seg[..., None].expand(-1, -1, 3))
    outside = (point_segment_distance(pts[None], a, b, eps=1e-9) - radius[seg]).clamp(0, 0.15).mean(1)
    near = (mids - tree_pts[nearest]).norm(dim=-1)
    return outside, uncovered(near.reshape(len(theta), 24, 3), radius)


def _refine_skeletons(bundle, points, theta, shift, steps, seed, n_points):
    """Adam on the capsule score for a batch of candidates at once: pose latent (through the
    prior's decoder), root orientation and translation. No network: milliseconds per step."""
    pose_prior, _ = bundle.require_priors()
    rng = np.random.default_rng(seed + 1)
    pts = torch.from_numpy(points[rng.choice(len(points), min(n_points, len(points)), replace=False)]).float()
    cover = torch.from_numpy(points[rng.choice(len(points), min(2 * n_points, len(points)), replace=False)]).float()
    radius = capsule_radius(bundle)
    with torch.no_grad():
        z = pose_prior.encode(theta)[0].clone()
    z.requires_grad_(True)
    orient = theta[:, 0].clone().requires_grad_(True)
    trans = shift.clone().requires_grad_(True)
    opt = torch.optim.Adam([z, orient, trans], lr=0.03)
    for _ in range(steps):
        th = torch.cat([orient[:, None], matrix_to_axis_angle(pose_prior.decode_matrices(z))], dim=1)
        outside, uncovered = _capsule_terms(bundle, pts, cover, th, trans, radius)
        loss = (outside + 0.5 * uncovered).sum() + 1e-4 * (z**2).sum()
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        th = torch.cat([orient[:, None], matrix_to_axis_angle(pose_prior.decode_matrices(z))], dim=1)
    return th.detach(), trans.detach()


def skeleton_scores(bundle: ModelBundle, points: np.ndarray, theta: torch.Tensor, centroid: np.ndarray, seed: int = 0,
                    n_points: int = 256, shift: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """pose_search's score of candidate poses theta (C, 24, 3) (lower is better) and the root
    translation each was given (C, 3)."""
    from scipy.spatial import cKDTree

    from ..model.kinematics import forward_kinematics

    with torch.no_grad():
        joints = bundle.mean_joints.float()[None].expand(len(theta), -1, -1)
        posed = forward_kinematics(theta, joints).joints  # root at the origin
        start, end = bone_segments(posed)
        radius = capsule_radius(bundle)
        length = (end - start).norm(dim=-1)
        weight = length * radius**2  # a capsule's volume, roughly
        centre = (((start + end) / 2) * weight[..., None]).sum(1) / weight.sum(1, keepdim=True)
        if shift is None:
            shift = torch.from_numpy(np.asarray(centroid)).float()[None] - centre  # (C, 3)
        start, end = start + shift[:, None], end + shift[:, None]
        rng = np.random.default_rng(seed)
        pts = torch.from_numpy(points[rng.choice(len(points), min(n_points, len(points)), replace=False)]).float()
        scores = torch.empty(len(theta))
        tree = cKDTree(points)
        for c0 in range(0, len(theta), 512):
            sl = slice(c0, c0 + 512)
            mids = bone_samples(start[sl], end[sl])
            near, _ = tree.query(mids.reshape(-1, 3).numpy(), workers=-1)
            bare = uncovered(torch.from_numpy(near).float().reshape(mids.shape[:3]), radius)
            scores[sl] = _outside(pts, start[sl], end[sl], radius) + 0.5 * bare
    return scores, shift
