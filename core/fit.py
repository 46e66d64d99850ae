"""Fitting codes to point clouds and tracking poses through sequences (paper sections 4.4, 4.5).

:func:`fit` optimises, for an unordered point cloud (a scan: complete or one depth view, noisy,
non-watertight, with outliers or loose clothing), the surface code z_s and the skeleton latent
z_j (VJointer) of the shape, and the pose: the pose-prior latent z_p (VPoser-style), the global
orientation and the root translation. The data term is the paper's manifold loss - the model's
SDF at the scan points should be zero - made robust (Cauchy, scale ``robust_scale_m``) so that
outliers and clothing offsets pull weakly; with normals, the normal term aligns the SDF gradient
with them. Priors: ||z_p||^2, ||z_j||^2 and ||z_s - mean||^2. Stages, as the paper initialises
from the casual A-pose: (1) global alignment from several headings and both up directions,
(2) pose, (3) shape, (4) everything jointly. :func:`track` keeps the shape fixed and optimises
pose latent, orientation and root per frame, warm-started from the previous frame (section 4.5).
``pose_space="direct"`` optimises 6D joint rotations instead of the latent (Table 4's ablation).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch

from .bundle import ModelBundle
from .errors import LatentHumanError, UserInputError
from .model import bone_segments, candidate_parts
from .poses import casual_apose
from .rotations import axis_angle_to_matrix, matrix_to_axis_angle, matrix_to_rot6d, rot6d_to_matrix
from .scan_prep import (
    PreparedScan,
    detect_scale,
    free_space_points,
    remove_supports,
    robust_extent,
    sensor_viewpoint,
    surface_samples,
)
from .shape_space import bone_asymmetry, plausibility


class FitCancelled(LatentHumanError):
    """The progress callback asked to stop."""


@dataclass
class FitConfig:
    max_points: int = 20_000  #: clouds are subsampled to this many points (bounded memory)
    batch_points: int = 1000  #: points per optimisation step
    units: str = "auto"  #: "auto" (from the extent), "m", "cm" or "mm"
    up_axis: str = "auto"  #: "auto" or one of x, y, z, -x, -y, -z
    headings: int = 4  #: initial headings tried about the up axis
    align_steps: int = 25
    pose_search: bool = True  #: search prior poses for bodies that are not in an A-pose (pose_search())
    search_samples: int = 1024
    search_headings: int = 12
    search_keep: int = 4
    search_steps: int = 30
    #: a searched pose replaces the (equally refined) aligned A-pose only if its loss is lower by this factor
    search_margin: float = 0.9
    pose_steps: int = 120
    shape_steps: int = 100
    joint_steps: int = 150
    lr: float = 0.03
    #: the pose, shape and joint stages' learning rate decays geometrically to lr * lr_final
    lr_final: float = 0.1
    robust_scale_m: float = 0.015
    coarse_scale_m: float = 0.08  #: the robust scale starts here in every stage and shrinks to robust_scale_m
    normal_weight: float = 0.02
    pose_prior_weight: float = 2e-4
    shape_prior_weight: float = 1e-3
    joint_prior_weight: float = 1e-3
    #: "hybrid" (default: the pose prior's pose corrected per joint by small rotations), "latent"
    #: (the paper's section 4.4) or "direct" (6D). Measured (bench fit, 3 unseen bodies in arbitrary
    #: poses): latent 18.6 mm D_s2m (one body at 35 mm: the prior cannot reach the pose the search
    #: found), hybrid 3.2 mm
    pose_space: str = "hybrid"
    residual_weight: float = 0.05  #: hybrid: the per-joint residual rotations' L2 weight
    #: "pca" (default): the shape code moves in the PCA space of the training codes (core.shape_space)
    #: under a Gaussian prior and a Mahalanobis bound; "free": the 64-d code itself (the paper's L2 only)
    shape_space: str = "pca"
    shape_components: int = 32
    shape_lr_scale: float = 5.0  #: the PCA coordinates' learning rate relative to lr (they are in std units)
    #: the fitted shape may reach this multiple of the training codes' largest Mahalanobis radius
    shape_bound: float = 1.25
    symmetry_weight: float = 1.0  #: left/right bone lengths kept equal (squared relative difference)
    #: scan points *outside* the body (clothing, hair, noise) pull with this weight through a
    #: redescending (Geman-McClure) loss; points inside the body push with 1 (Cauchy): the body
    #: settles inside loose clothes instead of swelling to fill them
    outside_weight: float = 1.0
    #: free space (core.scan_prep.free_space_points: camera rays of a depth view, the outside of a
    #: closed scan) where the body's SDF must be positive
    #: measured on upper-body depth views: weight 1 left 5.1 % of the observed points hidden by the body, 4 passes 5 %
    free_space_weight: float = 4.0
    free_space_points: int = 4000
    #: when the up direction is known (given, or a depth camera's), the body's root may lean this far
    #: from it freely; beyond, a penalty (measured on upper-body depth views: 30 degrees and weight 1 let
    #: the body lean 34 degrees, 15 and 1 roll 20)
    upright_deg: float = 10.0
    upright_weight: float = 10.0
    remove_supports: bool = True  #: find and ignore floors, pedestals, chairs (core.scan_prep.remove_supports)
    viewpoint: str = "auto"  #: "auto" (a PCD VIEWPOINT or a sensor-space cloud), "none", or "x,y,z" in scan units
    seed: int = 0
    threads: int = 0
    poor_fit_m: float = 0.01  #: a median scan-to-body distance above this flags the fit as poor
    #: a depth view whose observed points the body hides (more than 1 cm in front of them) beyond this fraction is poor
    poor_occluded_fraction: float = 0.05
    #: a closed scan with more than this fraction of the body surface outside it (by 1 cm) is poor
    poor_outside_fraction: float = 0.05
    mesh_resolution: int = 128


@dataclass
class TrackConfig:
    #: measured (bench track, 1000 points, 10 frames, 2 cores): 40 steps without the constant-velocity
    #: start below 14.5 mm at 0.55 frames/s; with it, 30 steps 13.9 mm at 0.98 frames/s, 25 steps
    #: 13.8-16.0 mm at ~1.0-1.2 frames/s; 25 steps without it 15.3 mm (all latent, constant lr)
    steps_per_frame: int = 30
    first_frame_steps: int = 80
    batch_points: int = 600
    lr: float = 0.05  #: measured: 0.02 lags a 0.25 rad/frame knee bend by half; 0.1 overshoots
    #: each frame's learning rate decays geometrically from lr to lr * lr_final over its steps: a large
    #: step follows the motion, a small one settles in the noise (measured, direct, learnt shape,
    #: 1000 points: constant lr 91.2 % IoU / 7.8 mm; decay to 0.1 x 94.6 % / 4.3 mm, same speed)
    lr_final: float = 0.1
    robust_scale_m: float = 0.015
    coarse_scale_m: float = 0.08
    pose_prior_weight: float = 2e-4
    #: "direct" (6D per joint, the default), "latent" (the paper's section 4.5) or "hybrid" (latent +
    #: per-joint residuals). Measured on 30 unseen frames, fitted shape: direct 93.8 % / 7.3 mm,
    #: hybrid 93.7 % / 7.6 mm, latent drifts from 92 % to 80 % as the motion leaves the pose prior's
    #: support (our VAE reconstructs held-out poses to 7-10 degrees) - the opposite of the paper's
    #: Table 4, whose prior was trained on AMASS
    pose_space: str = "direct"
    residual_weight: float = 0.05  #: hybrid: the per-joint residual rotations' L2 weight
    smoothing: float = 0.0  #: optional temporal smoothing of theta (0 = none, the paper's setting)
    keep_optimizer: bool = True
    #: warm start: each frame starts from the previous one moved on by this fraction of the last
    #: frame-to-frame change of every parameter (constant-velocity prediction; 0 = previous frame)
    extrapolate: float = 0.5
    #: weight of the bone-coverage term (_coverage); 0 = the paper's one-sided loss only
    coverage_weight: float = 0.0
    seed: int = 0
    threads: int = 0


@dataclass
class FitResult:
    shape_code: np.ndarray
    joint_latent: np.ndarray
    joints: np.ndarray
    theta: np.ndarray
    root: np.ndarray
    scale_to_m: float
    report: dict = field(default_factory=dict)
    mesh: object | None = None
    residuals_m: np.ndarray | None = None  #: per input point (after NaN removal), scan -> model


def prepare_scan(points: np.ndarray, normals: np.ndarray | None, cfg: FitConfig, faces: np.ndarray | None = None,
                 viewpoint: np.ndarray | None = None) -> PreparedScan:
    """The fit's view of a scan (core.scan_prep): finite points, scaled to metres by human size,
    mesh scans sampled by area, the camera of a depth view, floors and props removed,
    subsampled to ``cfg.max_points``. ``faces`` (F, 3) when ``points`` are a mesh's vertices."""
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise UserInputError(f"points must be (N, 3), got {pts.shape}")
    finite = np.isfinite(pts).all(1)
    if normals is not None:
        normals = np.asarray(normals, dtype=np.float64)
        if normals.shape != pts.shape:
            raise UserInputError("normals must have the shape of the points")
        finite &= np.isfinite(normals).all(1)
    dropped = int((~finite).sum())
    if finite.sum() < 100:
        raise UserInputError(f"the cloud has {int(finite.sum())} valid points; at least 100 are needed")
    scale, units = detect_scale(pts[finite], cfg.units)
    vertices = np.where(finite[:, None], pts, np.nan) * scale  # every input row, for the per-vertex residuals
    extent = np.sort(robust_extent(vertices[finite]))
    if extent[-1] < 0.15 or extent[-1] > 3.0:
        raise UserInputError(f"the cloud is {extent[-1]:.2f} m across in {units}; a body is 0.3-2.5 m. "
                             "Set the units (or a factor to metres) explicitly")
    if extent[0] < 0.01 * extent[-1]:
        raise UserInputError("the cloud is flat or degenerate (all points on a line or plane)")
    closed_mesh = None
    if faces is not None and len(faces):
        faces = np.asarray(faces, dtype=np.int64)
        if faces.ndim != 2 or faces.shape[1] != 3 or faces.min() < 0 or faces.max() >= len(pts):
            raise UserInputError("faces must be (F, 3) indices of the points")
        good = finite[faces].all(1)
        cloud, cloud_n, closed = surface_samples(np.nan_to_num(vertices), faces[good], max(2 * cfg.max_points, 20_000),
                                                 cfg.seed)
        closed_mesh = (np.nan_to_num(vertices), faces[good]) if closed and good.all() else None
    else:
        cloud, cloud_n = vertices[finite], None if normals is None else normals[finite]
    vp_given = None
    if viewpoint is not None:
        vp_given = np.asarray(viewpoint, dtype=np.float64).copy()
        vp_given[:3] *= scale
    cam, up_hint = (None, None) if cfg.viewpoint == "none" else sensor_viewpoint(cloud, vp_given)
    if cfg.viewpoint not in ("auto", "none"):
        try:
            cam = np.array([float(v) for v in cfg.viewpoint.split(",")]) * scale
            assert cam.shape == (3,)
        except (ValueError, AssertionError):
            raise UserInputError(f"viewpoint {cfg.viewpoint!r}: give auto, none or x,y,z") from None
    removal = {"planes": [], "removed_points": 0, "removed_clusters": 0}
    if cfg.remove_supports:
        keep, removal = remove_supports(cloud, cfg.seed)
        if keep.sum() < 100:
            raise UserInputError("after removing the floor and props fewer than 100 points are left; "
                                 "turn off prop removal if the scan is only the person")
        cloud = cloud[keep]
        cloud_n = None if cloud_n is None else cloud_n[keep]
    rng = np.random.default_rng(cfg.seed)
    if len(cloud) > cfg.max_points:
        sel = rng.choice(len(cloud), cfg.max_points, replace=False)
        pts_s, nrm_s = cloud[sel], None if cloud_n is None else cloud_n[sel]
    else:
        pts_s, nrm_s = cloud, cloud_n
    if nrm_s is not None:
        nrm_s = nrm_s / np.linalg.norm(nrm_s, axis=1, keepdims=True).clip(1e-12)
    info = {"input_points": int(len(finite)), "dropped_nonfinite": dropped, "units": units, "scale_to_m": scale,
            "used_points": len(pts_s), "mesh_scan": faces is not None and len(faces) > 0,
            "closed_scan": closed_mesh is not None, "depth_view": cam is not None, "supports": removal}
    return PreparedScan(points=pts_s, all_points=cloud, normals=nrm_s, scale_to_m=scale, units=units, viewpoint=cam,
                        up_hint=up_hint, closed_mesh=closed_mesh,
                        info={**info, "_vertices": vertices, "planes": removal["planes"]})


def _up_candidates(points: np.ndarray, up_axis: str, up_hint: np.ndarray | None = None) -> list[np.ndarray]:
    """Up directions to try: the given axis; else the camera's up of a depth view; else both
    ways along the cloud's major axis, or along each principal axis when the cloud is compact
    (a bust or a crouch: its longest side need not be its height)."""
    axes = {"x": [1, 0, 0], "y": [0, 1, 0], "z": [0, 0, 1]}
    if up_axis != "auto":
        sign = -1.0 if up_axis.startswith("-") else 1.0
        key = up_axis.lstrip("+-")
        if key not in axes:
            raise UserInputError(f"unknown up axis {up_axis!r}; use auto, x, y, z, -x, -y or -z")
        return [sign * np.array(axes[key], dtype=np.float64)]
    if up_hint is not None:
        return [np.asarray(up_hint, dtype=np.float64) / np.linalg.norm(up_hint)]
    c = _inliers(points)
    c = c - c.mean(0)
    _, sv, vt = np.linalg.svd(c[:: max(1, len(c) // 5000)], full_matrices=False)
    if sv[0] >= 1.5 * sv[1]:
        return [vt[0], -vt[0]]
    return [sign * vt[i] for i in range(3) for sign in (1.0, -1.0)]


def _inliers(points: np.ndarray) -> np.ndarray:
    """Points inside the robust box (median +- 1.5 x the 5-95 % half-range): for statistics."""
    lo, hi = np.percentile(points, [5, 95], axis=0)
    mid, half = np.median(points, axis=0), (hi - lo) * 0.75 + 1e-6
    keep = (np.abs(points - mid) <= half).all(1)
    return points[keep] if keep.sum() >= 50 else points


def _orientations(points: np.ndarray, up_axis: str, headings: int, up_hint: np.ndarray | None = None) -> list[np.ndarray]:
    """Root orientations (axis-angle) for every up candidate x ``headings`` turns about it."""
    from scipy.spatial.transform import Rotation

    out = []
    for up in _up_candidates(points, up_axis, up_hint):
        r_up = _rotation_taking_z_to(up)
        for h in range(headings):
            r = r_up @ Rotation.from_rotvec([0, 0, 2 * math.pi * h / headings]).as_matrix()
            out.append(Rotation.from_matrix(r).as_rotvec())
    return out


def _rotation_taking_z_to(up: np.ndarray) -> np.ndarray:
    z = np.array([0.0, 0.0, 1.0])
    axis = np.cross(z, up)
    s, c = np.linalg.norm(axis), float(np.dot(z, up))
    if s < 1e-9:
        return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    from scipy.spatial.transform import Rotation

    return Rotation.from_rotvec(axis / s * math.atan2(s, c)).as_matrix()


class _Body(torch.nn.Module):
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
        self.mean_code = bundle.mean_code.float()

    def shape_code(self) -> torch.Tensor:
        return self.space.code(self.shape_coeffs) if self.space is not None else self.z_shape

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

    def joints(self) -> torch.Tensor:
        return self.joint_prior.decode(self.z_joint[None])[0]

    def pose_params(self) -> list[torch.nn.Parameter]:
        return {"latent": [self.z_pose], "hybrid": [self.z_pose, self.residual], "direct": [self.rot6d]}[self.pose_space]


def _posed(bundle: ModelBundle, body: _Body):
    """(theta, joints, skeleton, pose features, posed capsule segments) of the body as it is now."""
    model = bundle.sdf
    theta, joints = body.theta(), body.joints()
    skel, feat = model.pose(theta[None], joints[None], body.trans[None])
    with torch.no_grad():
        start, end = bone_segments(joints[None])
        rot, tr = skel.bone_transforms[0, :, :3, :3], skel.bone_transforms[0, :, :3, 3]
        ps = (rot @ start[0, :, :, None]).squeeze(-1) + tr
        pe = (rot @ end[0, :, :, None]).squeeze(-1) + tr
    return joints, skel, feat, ps, pe


def _body_sdf(bundle: ModelBundle, body: _Body, posed, pts: torch.Tensor, need_grad: bool = False):
    model = bundle.sdf
    joints, skel, feat, ps, pe = posed
    with torch.no_grad():
        parts = candidate_parts(pts, ps, pe, model.part_radius, model.cfg.candidates)
    s, g = model.part_sdf(pts, torch.zeros(len(pts), dtype=torch.long), parts, body.shape_code()[None], joints[None],
                          skel.bone_transforms, feat, need_grad=need_grad)
    blend, w = model.blend(s)
    return blend, w, g


def _data_loss(bundle: ModelBundle, body: _Body, pts: torch.Tensor, nrm: torch.Tensor | None, scale: float,
               normal_weight: float, outside_weight: float = 1.0, free: torch.Tensor | None = None,
               free_weight: float = 0.0) -> tuple[torch.Tensor, torch.Tensor]:
    """The paper's manifold term made robust at ``scale``, on the scan points: points inside the
    body push (Cauchy), points outside pull with ``outside_weight`` through a redescending loss. With
    ``free`` points (known free space), the body's SDF there must be positive (a hinge through
    the same robust loss). With normals, the normal term aligns the SDF gradient with them."""
    posed = _posed(bundle, body)
    need_grad = nrm is not None and normal_weight > 0
    blend, w, g = _body_sdf(bundle, body, posed, pts, need_grad)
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
        s_free, _, _ = _body_sdf(bundle, body, posed, free)
        loss = loss + free_weight * torch.log1p((torch.relu(0.002 - s_free) / scale) ** 2).mean()
    return loss, blend.detach()


def annealed_scale(step: int, steps: int, fine: float, coarse: float) -> float:
    """Robust-loss scale, geometric from ``coarse`` to ``fine`` over the first 60 % of a stage: a
    Cauchy loss with a small scale has almost no gradient for residuals far above it, so large
    pose changes (a knee bending between frames) need a wide scale first (graduated non-convexity)."""
    t = min(1.0, step / max(1.0, 0.6 * steps))
    return float(coarse * (fine / coarse) ** t)


def decay_lr(opt: torch.optim.Optimizer, lr: float, final: float, step: int, steps: int) -> None:
    """Set the learning rate of ``step`` of ``steps``: geometric from ``lr`` to ``lr * final``
    (times a parameter group's own ``scale``, when it has one)."""
    for group in opt.param_groups:
        group["lr"] = group.get("scale", 1.0) * lr * final ** (step / max(1, steps - 1))


def _priors(body: _Body, cfg) -> torch.Tensor:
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
        else:
            out = out + cfg.shape_prior_weight * ((body.z_shape - body.mean_code) ** 2).sum()
        out = out + cfg.joint_prior_weight * (body.z_joint**2).sum()
        if cfg.symmetry_weight:
            out = out + cfg.symmetry_weight * (bone_asymmetry(body.joints()) ** 2).sum()
        if body.up is not None and cfg.upright_weight:
            body_up = axis_angle_to_matrix(body.orient)[:, 2]
            angle = torch.acos((body_up @ body.up).clamp(-1 + 1e-6, 1 - 1e-6))
            out = out + cfg.upright_weight * torch.relu(angle - math.radians(cfg.upright_deg)) ** 2
    return out


def _segment_distance(p: torch.Tensor, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Distances (C, N, S) from points p (N, 3) to segments a -> b (C, S, 3)."""
    ab = b - a
    ap = p[None, :, None, :] - a[:, None]  # (C, N, S, 3)
    t = ((ap * ab[:, None]).sum(-1) / (ab * ab).sum(-1).clamp_min(1e-9)[:, None]).clamp(0, 1)
    return (ap - t[..., None] * ab[:, None]).norm(dim=-1)


def pose_search(bundle: ModelBundle, points: np.ndarray, orients: list[np.ndarray], centroid: np.ndarray,
                samples: int = 1024, keep: int = 4, seed: int = 0, n_points: int = 256, refine: int = 96,
                refine_steps: int = 150) -> list[tuple]:
    """Initial poses for bodies in arbitrary poses (FitConfig.pose_search; the paper starts every
    fit from the casual A-pose, section 4.4, which fails for a crouch or a raised leg).

    Candidates: the casual A-pose, the key poses (seated, crouching: core.poses.key_poses) and
    ``samples`` poses drawn from the pose prior (section 3.3),
    under every given root orientation, each translated so that its skeleton's volume centre sits
    on the cloud's centroid. Score (cheap: the mean skeleton's bone capsules, no network):
    scan points outside every capsule (a robust one-sided distance) plus capsules with no scan
    point near them (what is not covered). Returns the ``keep`` best (theta (24, 3), root (3,)),
    best first, for a short SDF refinement each."""
    from .poses import casual_apose, key_poses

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
    best = torch.argsort(scores)[:keep]
    return [(theta[i].numpy().astype(np.float64), shift[i].numpy().astype(np.float64)) for i in best.tolist()]


def _capsule_radius(bundle: ModelBundle) -> torch.Tensor:
    """(24,) the capsule radii of the skeleton scores: 0.6 x the model's culling radii."""
    return bundle.sdf.part_radius.float() * 0.6


def _outside(pts: torch.Tensor, start: torch.Tensor, end: torch.Tensor, radius: torch.Tensor) -> torch.Tensor:
    """(C,) mean distance of the points outside every capsule (clamped at 0.15 m)."""
    d = _segment_distance(pts, start, end) - radius
    return d.min(dim=2).values.clamp(0, 0.15).mean(1)


def _bone_samples(start: torch.Tensor, end: torch.Tensor) -> torch.Tensor:
    """(C, 24, 3, 3): three points along every bone."""
    return torch.stack([start * (1 - f) + end * f for f in (0.2, 0.5, 0.8)], 2)


def _uncovered(nearest: torch.Tensor, radius: torch.Tensor) -> torch.Tensor:
    """(C,) from (C, 24, 3) distances of the bone samples to their nearest scan point: how far
    the bones reach beyond the cloud (clamped at 0.15 m)."""
    return (nearest - radius[None, :, None]).clamp(0, 0.15).mean((1, 2))


def _capsule_terms(bundle, pts, tree_pts, theta, shift, radius):
    """The two score terms (C,) for posed mean skeletons: points outside every capsule, and
    capsule samples far from every point; differentiable in theta and shift."""
    from .kinematics import forward_kinematics

    joints = bundle.mean_joints.float()[None].expand(len(theta), -1, -1)
    posed = forward_kinematics(theta, joints).joints + shift[:, None]
    start, end = bone_segments(posed)
    mids = _bone_samples(start, end).reshape(len(theta), -1, 3)
    near = torch.cdist(mids, tree_pts[None].expand(len(theta), -1, -1)).min(dim=2).values
    return _outside(pts, start, end, radius), _uncovered(near.reshape(len(theta), 24, 3), radius)


def _refine_skeletons(bundle, points, theta, shift, steps, seed, n_points):
    """Adam on the capsule score for a batch of candidates at once: pose latent (through the
    prior's decoder), root orientation and translation. No network: milliseconds per step."""
    pose_prior, _ = bundle.require_priors()
    rng = np.random.default_rng(seed + 1)
    pts = torch.from_numpy(points[rng.choice(len(points), min(n_points, len(points)), replace=False)]).float()
    cover = torch.from_numpy(points[rng.choice(len(points), min(2 * n_points, len(points)), replace=False)]).float()
    radius = _capsule_radius(bundle)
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

    from .kinematics import forward_kinematics

    with torch.no_grad():
        joints = bundle.mean_joints.float()[None].expand(len(theta), -1, -1)
        posed = forward_kinematics(theta, joints).joints  # root at the origin
        start, end = bone_segments(posed)
        radius = _capsule_radius(bundle)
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
            mids = _bone_samples(start[sl], end[sl])
            near, _ = tree.query(mids.reshape(-1, 3).numpy())
            uncovered = _uncovered(torch.from_numpy(near).float().reshape(mids.shape[:3]), radius)
            scores[sl] = _outside(pts, start[sl], end[sl], radius) + 0.5 * uncovered
    return scores, shift


def fit(
    bundle: ModelBundle,
    points: np.ndarray,
    normals: np.ndarray | None = None,
    cfg: FitConfig | None = None,
    progress: Callable[[float, str], bool | None] | None = None,
    extract_mesh: bool = True,
    faces: np.ndarray | None = None,
    viewpoint: np.ndarray | None = None,
) -> FitResult:
    """Fit a body to a scan: a point cloud, or a mesh's vertices with its ``faces`` (sampled by
    area; a closed mesh also gives free space). ``viewpoint``: a depth camera's pose (a PCD
    VIEWPOINT, in scan units). ``progress(fraction, stage)`` may return True to cancel."""
    cfg = cfg or FitConfig()
    if cfg.shape_space not in ("pca", "free"):
        raise UserInputError(f"unknown shape space {cfg.shape_space!r}; use pca or free")
    t0 = time.perf_counter()
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    prep = prepare_scan(points, normals, cfg, faces, viewpoint)
    vertices = prep.info.pop("_vertices")
    info = {k: v for k, v in prep.info.items() if k != "planes"}
    pts_np, scale = prep.points, prep.scale_to_m
    pts = torch.from_numpy(pts_np).float()
    # the normal term uses the file's own normals; a mesh's area samples carry face normals only for
    # the free space (measured: the normal term costs 50 % more per step for no gain in D_s2m there)
    nrm = None if prep.normals is None or info["mesh_scan"] else torch.from_numpy(prep.normals).float()
    free_np = free_space_points(prep, cfg.free_space_points, np.random.default_rng(cfg.seed + 3))
    free = torch.from_numpy(free_np).float() if len(free_np) and cfg.free_space_weight > 0 else None
    info["free_space_points"] = 0 if free is None else len(free)
    g = torch.Generator().manual_seed(cfg.seed)
    pose_prior, joint_prior = bundle.require_priors()
    space = bundle.shape_space(cfg.shape_components) if cfg.shape_space == "pca" else None
    with torch.no_grad():
        z_joint0 = joint_prior.encode(bundle.mean_joints[None].float())[0][0]
    apose = casual_apose().float()
    ups = _up_candidates(pts_np, cfg.up_axis, prep.up_hint)
    total = len(ups) * cfg.headings * cfg.align_steps + cfg.pose_steps + \
        cfg.shape_steps + cfg.joint_steps + ((cfg.search_keep + 1) * cfg.search_steps if cfg.pose_search else 0)
    done = [0]

    def tick(stage: str) -> None:
        done[0] += 1
        if progress and done[0] % 5 == 0 and progress(done[0] / total, stage):
            raise FitCancelled("fitting cancelled")

    def batch(gen: torch.Generator) -> tuple[torch.Tensor, torch.Tensor | None, torch.Tensor | None]:
        i = torch.randint(len(pts), (min(cfg.batch_points, len(pts)),), generator=gen)
        f = None if free is None else free[torch.randint(len(free), (min(cfg.batch_points // 2, len(free)),),
                                                         generator=gen)]
        return pts[i], None if nrm is None else nrm[i], f

    def run(body: _Body, params: list, steps: int, stage: str, normals_on: bool = True,
            gen: torch.Generator | None = None, decay: float = 1.0) -> float:
        shape = {id(p) for p in body.shape_params()} if body.space is not None else set()
        groups = [{"params": [p], "scale": cfg.shape_lr_scale if id(p) in shape else 1.0} for p in params]
        opt = torch.optim.Adam(groups, lr=cfg.lr)
        last = 0.0
        for i in range(steps):
            decay_lr(opt, cfg.lr, decay, i, steps)
            p, n, f = batch(gen or g)
            scale = annealed_scale(i, steps, cfg.robust_scale_m, cfg.coarse_scale_m)
            loss, _ = _data_loss(bundle, body, p, n if normals_on else None, scale, cfg.normal_weight,
                                 cfg.outside_weight, f, cfg.free_space_weight)
            loss = loss + _priors(body, cfg)
            opt.zero_grad()
            loss.backward()
            opt.step()
            last = float(loss.detach())
            tick(stage)
        return last

    known_up = None
    if cfg.up_axis != "auto" or prep.up_hint is not None:
        known_up = torch.from_numpy(ups[0]).float()

    def new_body(orient, trans, theta0) -> _Body:
        b = _Body(bundle, cfg.pose_space, orient, trans, theta0, bundle.mean_code, z_joint0, space)
        b.up = known_up
        return b

    # (1) global alignment: the up candidates x several headings, A-pose, mean shape; a partial scan
    # (shorter than 1.1 m: a bust, an upper-body view) is also tried with the body's head at its top
    centroid = _inliers(pts_np).mean(0)
    partial = float(robust_extent(pts_np).max()) < 1.1
    if partial:
        total += len(ups) * cfg.headings * cfg.align_steps
    best = None
    for orient in _orientations(pts_np, cfg.up_axis, cfg.headings, prep.up_hint):
        starts = [centroid]
        if partial:
            up = axis_angle_to_matrix(torch.as_tensor(orient, dtype=torch.float32)).numpy()[:, 2]
            starts.append(_head_at_top(bundle, pts_np, up, centroid))
        for start in starts:
            body = new_body(orient, start, apose)
            loss = run(body, [body.orient, body.trans], cfg.align_steps, "align", normals_on=False)
            if best is None or loss < best[0]:
                best = (loss, body)
    body = aligned = best[1]
    initial_pose = "A-pose"
    # the search places whole skeletons by the cloud's centroid: meaningless for a bust or an upper body
    if cfg.pose_search and not partial:
        search_gen = torch.Generator().manual_seed(cfg.seed + 7919)
        # a fair race: the aligned A-pose gets the same short pose refinement as each candidate
        best = (run(aligned, [*aligned.pose_params(), aligned.orient, aligned.trans], cfg.search_steps, "pose search",
                    gen=search_gen), aligned)
        # (1b) arbitrary poses: skeleton-level search over prior samples x orientations, then a
        # short SDF refinement of the best few; kept only if it beats the aligned A-pose
        orients = _orientations(pts_np, cfg.up_axis, cfg.search_headings, prep.up_hint)
        for theta0, root0 in pose_search(bundle, pts_np, orients, centroid, cfg.search_samples, cfg.search_keep,
                                         cfg.seed):
            cand = new_body(theta0[0], root0, torch.from_numpy(theta0).float())
            loss = run(cand, [*cand.pose_params(), cand.orient, cand.trans], cfg.search_steps, "pose search",
                       gen=search_gen)  # its own batches: a rejected search leaves the fit as it was
            if loss < best[0] * (cfg.search_margin if best[1] is aligned else 1.0):
                best = (loss, cand)
        if best[1] is not aligned:
            initial_pose = "searched pose"
        body = best[1]
    # (2) pose, (3) shape, (4) jointly
    run(body, [*body.pose_params(), body.orient, body.trans], cfg.pose_steps, "pose", decay=cfg.lr_final)
    run(body, [*body.shape_params(), body.z_joint, body.trans], cfg.shape_steps, "shape", decay=cfg.lr_final)
    run(body, [*body.pose_params(), body.orient, body.trans, *body.shape_params(), body.z_joint], cfg.joint_steps,
        "joint", decay=cfg.lr_final)
    with torch.no_grad():
        theta, joints, code = body.theta(), body.joints(), body.shape_code()
    result = FitResult(shape_code=code.detach().numpy().copy(), joint_latent=body.z_joint.detach().numpy().copy(),
                       joints=joints.numpy().copy(), theta=theta.numpy().copy(), root=body.trans.detach().numpy().copy(),
                       scale_to_m=scale)
    fit_seconds = time.perf_counter() - t0
    report = {**info, "fit_seconds": fit_seconds, "pose_space": cfg.pose_space, "shape_space": cfg.shape_space,
              "initial_pose": initial_pose}
    report.update(plausibility(bundle.shape_space(cfg.shape_components), result.shape_code, result.joints,
                               cfg.shape_bound * 1.02))
    if extract_mesh:
        from .extract import ExtractConfig, extract
        from .fit_quality import body_up, fit_quality

        mesh = extract(bundle.sdf, result.shape_code, result.joints, result.theta, result.root,
                       cfg=ExtractConfig(resolution=cfg.mesh_resolution, largest_component=False,
                                         min_component_fraction=0.02))
        result.mesh = mesh
        quality, result.residuals_m = fit_quality(bundle, result, prep, vertices)
        report.update(quality)
        report["up_axis"] = body_up(result.theta).round(3).tolist()
        reasons = []
        if report["d_s2m_median_m"] > cfg.poor_fit_m:
            reasons.append(f"the scan is {report['d_s2m_median_m'] * 1000:.0f} mm from the body (median)")
        if report.get("occluded_fraction", 0.0) > cfg.poor_occluded_fraction:
            reasons.append(f"the body hides {100 * report['occluded_fraction']:.0f} % of what the camera saw")
        if report.get("outside_fraction", 0.0) > cfg.poor_outside_fraction:
            reasons.append(f"{100 * report['outside_fraction']:.0f} % of the body is outside the scan")
        if not report["plausible"]:
            reasons.append("the body is not a plausible person (shape outside the learnt space or asymmetric bones)")
        report["poor_fit"] = bool(reasons)
        report["poor_fit_reasons"] = reasons
    report["seconds"] = time.perf_counter() - t0
    result.report = report
    return result


def _head_at_top(bundle: ModelBundle, points: np.ndarray, up: np.ndarray, centroid: np.ndarray) -> np.ndarray:
    """The root position that puts the mean A-pose body's head top at the cloud's top along ``up``
    (horizontally at the centroid)."""
    from .kinematics import forward_kinematics

    with torch.no_grad():
        joints = forward_kinematics(casual_apose().float()[None], bundle.mean_joints.float()[None]).joints[0]
    head_above_root = float(joints[15, 2] - joints[0, 2]) + 0.12  # the head joint to the crown, roughly
    top = float(np.quantile(points @ up, 0.995))
    return centroid + up * (top - head_above_root - float(centroid @ up))


def track(
    bundle: ModelBundle,
    frames: list[np.ndarray],
    shape_code: np.ndarray,
    joints: np.ndarray,
    cfg: TrackConfig | None = None,
    init_theta: np.ndarray | None = None,
    init_root: np.ndarray | None = None,
    progress: Callable[[int, int], bool | None] | None = None,
) -> dict:
    """Track a sequence of clouds (metres) with the shape fixed. Returns theta (T, 24, 3), root
    (T, 3), per-frame residuals (mean |SDF| at the points, m), skipped frame indices and fps."""
    cfg = cfg or TrackConfig()
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    if not frames:
        raise UserInputError("the sequence has no frames")
    t0 = time.perf_counter()
    g = torch.Generator().manual_seed(cfg.seed)
    theta0 = torch.from_numpy(init_theta).float() if init_theta is not None else casual_apose().float()
    first = next((f for f in frames if f is not None and len(f) >= 100), None)
    if first is None:
        raise UserInputError("no frame of the sequence has 100 valid points")
    root0 = init_root if init_root is not None else np.asarray(first, dtype=np.float64).mean(0)
    pose_prior, joint_prior = bundle.require_priors()
    with torch.no_grad():
        z_joint = joint_prior.encode(torch.as_tensor(joints, dtype=torch.float32)[None])[0][0]
    body = _Body(bundle, cfg.pose_space, theta0[0].numpy(), root0, theta0, torch.as_tensor(shape_code), z_joint)
    body.z_shape.requires_grad_(False)
    body.z_joint.requires_grad_(False)
    # the skeleton is given exactly (not through VJointer's reconstruction)
    fixed_joints = torch.as_tensor(joints, dtype=torch.float32)
    body.joints = lambda: fixed_joints  # type: ignore[method-assign]
    thetas, roots, residuals, skipped = [], [], [], []
    history: list[tuple[int, list[torch.Tensor]]] = []
    radius = _capsule_radius(bundle)
    opt = None
    for fi, frame in enumerate(frames):
        pts = None if frame is None else np.asarray(frame, dtype=np.float64)
        if pts is not None:
            pts = pts[np.isfinite(pts).all(1)]
        if pts is None or len(pts) < 100:
            skipped.append(fi)
            thetas.append(thetas[-1] if thetas else theta0.numpy())
            roots.append(roots[-1] if roots else np.asarray(root0, dtype=np.float32))
            residuals.append(float("nan"))
            continue
        p_all = torch.from_numpy(pts).float()
        params = [*body.pose_params(), body.orient, body.trans]
        if opt is None or not cfg.keep_optimizer:
            # one optimiser for the whole sequence: Adam's moments carry the motion's direction
            # from frame to frame (measured: twice the knee-bend tracking of a fresh one per frame)
            opt = torch.optim.Adam(params, lr=cfg.lr)
        steps = cfg.first_frame_steps if not thetas or len(skipped) == fi else cfg.steps_per_frame
        if cfg.extrapolate and len(history) >= 2 and history[-1][0] == fi - 1 and history[-2][0] == fi - 2:
            with torch.no_grad():
                for p_, a, b in zip(params, history[-2][1], history[-1][1], strict=True):
                    p_.copy_(b + cfg.extrapolate * (b - a))
        for k in range(steps):
            decay_lr(opt, cfg.lr, cfg.lr_final, k, steps)
            i = torch.randint(len(p_all), (min(cfg.batch_points, len(p_all)),), generator=g)
            scale = annealed_scale(k, steps, cfg.robust_scale_m, cfg.coarse_scale_m)
            loss, _ = _data_loss(bundle, body, p_all[i], None, scale, 0.0)
            loss = loss + _priors(body, cfg)
            if cfg.coverage_weight:
                loss = loss + cfg.coverage_weight * _coverage(bundle, body, fixed_joints, p_all[i], radius)
            opt.zero_grad()
            loss.backward()
            opt.step()
        with torch.no_grad():
            history = (history + [(fi, [p_.detach().clone() for p_ in params])])[-2:]
            _, blend = _data_loss(bundle, body, p_all[: cfg.batch_points * 4], None, cfg.robust_scale_m, 0.0)
            thetas.append(body.theta().numpy().copy())
            roots.append(body.trans.detach().numpy().copy())
        residuals.append(float(blend.abs().mean()))
        if progress and progress(fi + 1, len(frames)):
            raise FitCancelled("tracking cancelled")
    theta = np.stack(thetas)
    if cfg.smoothing > 0 and len(theta) > 2:
        theta = _smooth(theta, cfg.smoothing)
    seconds = time.perf_counter() - t0
    return {"theta": theta, "root": np.stack(roots), "residual_m": np.array(residuals), "skipped": skipped,
            "seconds": seconds, "fps": len(frames) / seconds}


def _coverage(bundle: ModelBundle, body: _Body, joints: torch.Tensor, pts: torch.Tensor, radius: torch.Tensor
              ) -> torch.Tensor:
    """The other direction of the data term, cheaply: points along every posed bone should have a
    scan point within the bone's capsule radius (pose_search's "uncovered" term). It pulls limbs
    back onto the cloud where the one-sided manifold loss is blind (a limb drifting off it)."""
    from .kinematics import forward_kinematics

    posed = forward_kinematics(body.theta()[None], joints[None], body.trans[None]).joints
    mids = _bone_samples(*bone_segments(posed))
    near = torch.cdist(mids.reshape(-1, 3), pts).min(dim=1).values.reshape(1, 24, 3)
    return _uncovered(near, radius)[0]


def _smooth(theta: np.ndarray, strength: float) -> np.ndarray:
    """Light temporal smoothing on rotation matrices (neighbour average, re-orthonormalised)."""
    r = axis_angle_to_matrix(torch.from_numpy(theta)).numpy()
    out = r.copy()
    out[1:-1] = (1 - strength) * r[1:-1] + strength * 0.5 * (r[:-2] + r[2:])
    u, _, vt = np.linalg.svd(out)
    return matrix_to_axis_angle(torch.from_numpy(u @ vt)).numpy()
