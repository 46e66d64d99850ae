"""A fine-tune's change kept the same in every pose: the person, not the poses they were scanned in.

Fine-tuning (paper section 3.3) adapts the part MLPs s_b(x_b, z_p^b, z_s) (section 3.2, Eq. 2) to a
person's few scans. The part MLPs see the pose features z_p^b (Eq. 1), so a change learnt from scans in an
A-pose and two other poses is free to differ in every other pose: measured on ``bench finetune``, fits of
the same person gained 14-23 % on a held-out A-pose scan and 4 % or lost 13 % on a held-out scan in a pose
of its own. What a scan teaches about a person (a rounder shoulder, a longer nose) is a property of the
canonical body, the same in every pose; so this term asks the change of each part's SDF at a point of its
canonical frame, fine-tuned minus base network, to be the same under a pose drawn from the pose prior as
under the scan's own pose:

    L = mean_x | [s'_b(x_r, z_p(theta_r)) - s_b(x_r, z_p(theta_r))] - sg[s'_b(x, z_p(theta)) - s_b(x, z_p(theta))] |

with x a scan sample (posed by theta), b its nearest part, x_r the same canonical point posed by theta_r
(x_r = B_b(theta_r) B_b(theta)^-1 x), s' the network being fine-tuned, s the base network (frozen), both with
the person's current code (not trained by this term), sg a stop-gradient: the other poses follow the scan
pose's change rather than the change being undone. In units of the canonical coordinate scale and as an L1
mean, like the manifold and SDF terms (section 3.3's losses): weight 1 prices a millimetre of pose-dependent
change like a millimetre of surface error. The pose-dependent shape the base network learnt from every
training identity (bulging muscles, creases) stays the base's.
"""

from __future__ import annotations

import torch

from ..model.kinematics import invert_rigid


def random_poses(pose_prior, root: torch.Tensor, gen: torch.Generator, spread: float = 0.8) -> torch.Tensor:
    """(B, 24, 3) poses drawn from the pose prior (latents ``spread`` x N(0, 1)), each with the root
    orientation ``root`` (B, 3) of the body it stands in for."""
    z = torch.randn(len(root), pose_prior.cfg.latent, generator=gen) * spread
    with torch.no_grad():
        return pose_prior.decode(z, root).float()


def pose_consistency_loss(model, base_sdf, batch, skel, feat, codes: torch.Tensor, parts: torch.Tensor, pose_prior,
                          gen: torch.Generator, points: int) -> torch.Tensor:
    """The term above on ``points`` of the batch's surface and near samples. ``skel``, ``feat``: the batch's posed skeleton and
    pose features (``model.pose`` of ``batch.theta``); ``parts`` (N, K): the parts the step evaluates, nearest
    first."""
    candidates = torch.nonzero(batch.kind < 2).squeeze(1)
    pick = candidates[torch.randint(len(candidates), (min(points, len(candidates)),), generator=gen)]
    x, body, part = batch.points[pick], batch.body[pick], parts[pick, 0]
    theta_r = random_poses(pose_prior, batch.theta[:, 0], gen)
    skel_r, feat_r = model.pose(theta_r, batch.joints)
    carry = skel_r.bone_transforms[body, part] @ invert_rigid(skel.bone_transforms[body, part])  # (M, 4, 4)
    x_r = (carry[:, :3, :3] @ x[:, :, None]).squeeze(-1) + carry[:, :3, 3]
    z = codes.detach()
    one = part[:, None]
    args = (z, batch.joints)
    here = model.part_sdf(x, body, one, *args, skel.bone_transforms, feat)[0][:, 0]
    there = model.part_sdf(x_r, body, one, *args, skel_r.bone_transforms, feat_r)[0][:, 0]
    with torch.no_grad():
        base_skel, base_feat = base_sdf.pose(batch.theta, batch.joints)
        base_skel_r, base_feat_r = base_sdf.pose(theta_r, batch.joints)
        base_here = base_sdf.part_sdf(x, body, one, *args, base_skel.bone_transforms, base_feat)[0][:, 0]
        base_there = base_sdf.part_sdf(x_r, body, one, *args, base_skel_r.bone_transforms, base_feat_r)[0][:, 0]
    change_here = (here - base_here).detach()
    u = 1.0 / model.cfg.coord_scale_m
    return (((there - base_there) - change_here) * u).abs().mean()
