"""The optimised body and its losses: latents (or 6D rotations), orientation and root; the
paper's manifold term made robust (section 4.4), free space, the priors, the skeleton-level
terms; the learning-rate and robust-scale schedules."""

from __future__ import annotations

import math

import numpy as np
import torch

from ..errors import UserInputError
from ..model.bundle import ModelBundle
from ..model.capsules import bone_segments, candidate_parts
from ..model.shape_space import bone_asymmetry
from ..rotations import axis_angle_to_matrix, matrix_to_axis_angle, matrix_to_rot6d, rot6d_to_matrix
from .config import FitConfig


class Body(torch.nn.Module):
    """The optimisable body: latents (or 6D rotations), orientation, translation."""

    def __init__(self, bundle: ModelBundle, pose_space: str, orient: np.ndarray, trans: np.ndarray,
                 theta0: torch.Tensor, shape_code: torch.Tensor, joint_latent: torch.Tensor, space=None) -> None:
        super().__init__()
        self.space = space  #: a ShapeSpace: the shape moves by its PCA coordinates (None: the code itself)
        self.up: torch.Tensor | None = None  #: the known up direction (the upright prior), if any
        self.bundle = bundle
        self.pose_prior, self.joint_prior = bundle.require_priors()
        if pose_space not in ("latent", "direct", "hybrid"):
            raise UserInputError(f"unknown pose space {pose_space!r}; use latent, direct or hybrid")
        self.pose_space = pose_space
        with torch.no_grad():
            zp = self.pose_prior.encode(theta0[None])[0][0]
        self.z_pose = torch.nn.Parameter(zp.clone())
        self.rot6d = torch.nn.Parameter(matrix_to_rot6d(axis_angle_to_matrix(theta0[1:].float())))
        self.residual = torch.nn.Parameter(torch.zeros(theta0.shape[0] - 1, 3))
        self.orient = torch.nn.Parameter(torch.as_tensor(orient, dtype=torch.float32).clone())
        self.trans = torch.nn.Parameter(torch.as_tensor(trans, dtype=torch.float32).clone())
        self.z_shape = torch.nn.Parameter(shape_code.clone().float())
        self.shape_coeffs = torch.nn.Parameter(
            space.coefficients(shape_code).float() if space is not None else torch.zeros(0))
        self.z_joint = torch.nn.Parameter(joint_latent.clone().float())
        self.mean_code = bundle.mean_code.float()  #: the centre of the free code's prior
        self.prior_joint = torch.zeros_like(self.z_joint.detach())  #: the centre of the skeleton latent's prior
        self._constants: dict[str, tuple] = {}  #: see _constant()

    def _constant(self, name: str, params: list[torch.Tensor], compute):
        """``compute()``, kept while none of ``params`` requires a gradient and none has changed (their
        version counters): a stage that holds part of the body fixed (the skeleton while the pose is
        fitted, the pose while the shape is) neither decodes it again every step nor differentiates
        through it (profiled on an A-pose fit's step of ~82 ms: the skeleton decoder, the pose decoder
        and its rotations ~3.5 ms forward, and their backward)."""
        if any(p.requires_grad for p in params):
            return compute()
        key = tuple((id(p), p._version) for p in params)
        kept = self._constants.get(name)
        if kept is None or kept[0] != key:
            with torch.no_grad():
                kept = self._constants[name] = (key, compute())
        return kept[1]

    def own_parameters(self) -> list[torch.nn.Parameter]:
        """The body's own parameters (latents, rotations, orientation, root, shape), not its priors'."""
        return list(self.parameters(recurse=False))

    def shape_code(self) -> torch.Tensor:
        if self.space is not None:
            return self._constant("code", [self.shape_coeffs], lambda: self.space.code(self.shape_coeffs))
        return self.z_shape

    def shape_params(self) -> list[torch.nn.Parameter]:
        return [self.shape_coeffs] if self.space is not None else [self.z_shape]

    def theta(self) -> torch.Tensor:
        if self.pose_space == "latent":
            body = matrix_to_axis_angle(self.pose_prior.decode_matrices(self.z_pose[None])[0])
        elif self.pose_space == "hybrid":  # the prior's pose, corrected per joint by a small rotation
            body = matrix_to_axis_angle(self.pose_prior.decode_matrices(self.z_pose[None])[0]
                                        @ axis_angle_to_matrix(self.residual))
        else:
            body = matrix_to_axis_angle(rot6d_to_matrix(self.rot6d))
        return torch.cat([self.orient[None], body], dim=0)

    def rotations(self) -> torch.Tensor:
        """(24, 3, 3) local rotation matrices of :meth:`theta`, without going through axis-angle
        (what the forward kinematics of every optimisation step uses)."""
        root = axis_angle_to_matrix(self.orient)[None]
        return torch.cat([root, self._constant("body_rotations", self.pose_params(), self._body_rotations)], dim=0)

    def _body_rotations(self) -> torch.Tensor:
        if self.pose_space == "latent":
            return self.pose_prior.decode_matrices(self.z_pose[None])[0]
        if self.pose_space == "hybrid":
            return self.pose_prior.decode_matrices(self.z_pose[None])[0] @ axis_angle_to_matrix(self.residual)
        return rot6d_to_matrix(self.rot6d)

    def joints(self) -> torch.Tensor:
        return self._constant("joints", [self.z_joint], lambda: self.joint_prior.decode(self.z_joint[None])[0])

    def pose_params(self) -> list[torch.nn.Parameter]:
        return {"latent": [self.z_pose], "hybrid": [self.z_pose, self.residual], "direct": [self.rot6d]}[self.pose_space]


def posed_state(bundle: ModelBundle, body: Body, rotations: torch.Tensor | None = None,
                trans: torch.Tensor | None = None):
    """(joints, skeleton, pose features, posed capsule starts, ends) of the body as it is now (or with
    these local ``rotations`` (24, 3, 3) and root ``trans``)."""
    model = bundle.sdf
    joints = body.joints()
    rotations = body.rotations() if rotations is None else rotations
    trans = body.trans if trans is None else trans
    skel, feat = model.pose(None, joints[None], trans[None], rotations=rotations[None])
    with torch.no_grad():
        start, end = bone_segments(joints[None])
        rot, tr = skel.bone_transforms[0, :, :3, :3], skel.bone_transforms[0, :, :3, 3]
        ps = (rot @ start[0, :, :, None]).squeeze(-1) + tr
        pe = (rot @ end[0, :, :, None]).squeeze(-1) + tr
    return joints, skel, feat, ps, pe


def body_sdf(bundle: ModelBundle, body: Body, posed, pts: torch.Tensor, need_grad: bool = False):
    model = bundle.sdf
    joints, skel, feat, ps, pe = posed
    with torch.no_grad():
        parts = candidate_parts(pts, ps, pe, model.part_radius, model.cfg.candidates)
    s, g = model.part_sdf(pts, torch.zeros(len(pts), dtype=torch.long), parts, body.shape_code()[None], joints[None],
                          skel.bone_transforms, feat, need_grad=need_grad)
    blend, w = model.blend(s)
    return blend, w, g


def data_loss(bundle: ModelBundle, body: Body, pts: torch.Tensor, nrm: torch.Tensor | None, scale: float,
               normal_weight: float, outside_weight: float = 1.0, free: torch.Tensor | None = None,
               free_weight: float = 0.0, grid=None) -> tuple[torch.Tensor, torch.Tensor]:
    """The paper's manifold term made robust at ``scale``, on the scan points: points inside the
    body push (Cauchy), points outside pull with ``outside_weight`` through a redescending loss. With
    ``free`` points (known free space), the body's SDF there must be positive (a hinge through
    the same robust loss). With normals, the normal term aligns the SDF gradient with them.
    ``grid`` (a :class:`.rigid_grid.RigidBodyGrid` of the body's fixed shape and pose): the body only
    moves rigidly, and its SDF comes from the grid (no normal term)."""
    if grid is not None:
        rotation = axis_angle_to_matrix(body.orient)

        def sdf_at(x: torch.Tensor) -> torch.Tensor:
            return grid(x, rotation, body.trans)

        need_grad = False
        blend = sdf_at(pts)
    else:
        posed = posed_state(bundle, body)

        def sdf_at(x: torch.Tensor) -> torch.Tensor:
            return body_sdf(bundle, body, posed, x)[0]

        need_grad = nrm is not None and normal_weight > 0
        blend, w, g = body_sdf(bundle, body, posed, pts, need_grad)
    x2 = (blend / scale) ** 2
    # inside the body (the body bulges out of the scan): Cauchy; outside (clothing, hair, a loose
    # dress): Geman-McClure, whose pull vanishes with distance (~ 1/r^3), so a skirt 20 cm away
    # does not drag the legs out while a tight sleeve still holds the arm
    loss = torch.where(blend.detach() > 0, outside_weight * x2 / (1 + x2), torch.log1p(x2)).mean()
    if need_grad:
        grad = (w[..., None] * g).sum(1)
        cos = torch.nn.functional.cosine_similarity(grad, nrm, dim=-1)
        near = (blend.detach().abs() < 2 * scale).float()
        loss = loss + normal_weight * ((1 - cos) * near).mean() / scale * 0.01
    if free is not None and len(free) and free_weight > 0:
        loss = loss + free_weight * torch.log1p((torch.relu(0.002 - sdf_at(free)) / scale) ** 2).mean()
    return loss, blend.detach()


def prior_loss(body: Body, cfg) -> torch.Tensor:
    out = cfg.pose_prior_weight * (body.z_pose**2).sum() if body.pose_space != "direct" else body.z_pose.sum() * 0
    if body.pose_space == "hybrid":
        out = out + cfg.residual_weight * (body.residual**2).sum()
    if isinstance(cfg, FitConfig):
        if body.space is not None:
            # the Gaussian prior of the PCA coordinates (||c||^2 ~ components for a training body) and
            # a wall at the Mahalanobis bound
            c = body.shape_coeffs
            bound = cfg.shape_bound * body.space.train_radius
            out = out + cfg.shape_prior_weight * (c**2).sum() + 10.0 * torch.relu(c.norm() - bound) ** 2
        else:  # the free code: near the mean code, or near a known person's (cfg.person)
            out = out + (cfg.shape_prior_weight if cfg.person is None else cfg.person_prior_weight) * \
                ((body.z_shape - body.mean_code) ** 2).sum()
        # the skeleton latent near zero (VJointer's prior), or near a known person's
        out = out + (cfg.joint_prior_weight if cfg.person is None else cfg.person_prior_weight) * \
            ((body.z_joint - body.prior_joint) ** 2).sum()
        if cfg.symmetry_weight:
            out = out + cfg.symmetry_weight * (bone_asymmetry(body.joints()) ** 2).sum()
        if body.up is not None and cfg.upright_weight:
            body_up = axis_angle_to_matrix(body.orient)[:, 2]
            angle = torch.acos((body_up @ body.up).clamp(-1 + 1e-6, 1 - 1e-6))
            out = out + cfg.upright_weight * torch.relu(angle - math.radians(cfg.upright_deg)) ** 2
    return out


def capsule_radius(bundle: ModelBundle) -> torch.Tensor:
    """(24,) the capsule radii of the skeleton scores: 0.6 x the model's culling radii."""
    return bundle.sdf.part_radius.float() * 0.6


def bone_samples(start: torch.Tensor, end: torch.Tensor) -> torch.Tensor:
    """(C, 24, 3, 3): three points along every bone."""
    return torch.stack([start * (1 - f) + end * f for f in (0.2, 0.5, 0.8)], 2)


def uncovered(nearest: torch.Tensor, radius: torch.Tensor) -> torch.Tensor:
    """(C,) from (C, 24, 3) distances of the bone samples to their nearest scan point: how far
    the bones reach beyond the cloud (clamped at 0.15 m)."""
    return (nearest - radius[None, :, None]).clamp(0, 0.15).mean((1, 2))


def coverage(bundle: ModelBundle, body: Body, joints: torch.Tensor, pts: torch.Tensor, radius: torch.Tensor
              ) -> torch.Tensor:
    """The other direction of the data term, cheaply: points along every posed bone should have a
    scan point within the bone's capsule radius (pose_search's "uncovered" term). It pulls limbs
    back onto the cloud where the one-sided manifold loss is blind (a limb drifting off it)."""
    from ..model.kinematics import forward_kinematics

    posed = forward_kinematics(body.theta()[None], joints[None], body.trans[None]).joints
    mids = bone_samples(*bone_segments(posed))
    near = torch.cdist(mids.reshape(-1, 3), pts).min(dim=1).values.reshape(1, 24, 3)
    return uncovered(near, radius)[0]
