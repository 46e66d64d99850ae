"""Tracking a body from optical mocap markers (MoSh's idea, Loper et al. 2014, on our SDF body): a sparse set of
skin-attached points, 40-90 a frame, some missing (NaN) where the cameras lost them.

A marker sits a few millimetres outside the skin (its radius plus soft tissue, ~1 cm) and moves with the body
part it is taped to. So, with the body's shape known (a fitted scan's codes):

1. **The first frame** (the first with most markers seen): the pose from the markers alone - a few headings
   about the vertical, each refined so that every marker lies ``offset_m`` outside the body's surface
   (the SDF term of :func:`..body.data_loss`, shifted by the offset); the best heading is kept.
2. **Calibration** (MoSh's per-marker offset and assignment): each marker's own distance from the skin
   ``r_m`` (its SDF there, clipped to 2-30 mm) and the bones it moves with (the two nearest capsules of the posed
   skeleton, blended by proximity as skinning blends a skin point), with its position in each bone's canonical
   frame.
3. **Every frame**: the pose that carries each attached marker to where it was seen (a point-to-point term
   through the skeleton's bone transforms: three residuals a marker, which also fixes the limbs' twist that
   distances to the surface cannot see) while the marker stays ``r_m`` outside the surface; warm-started from
   the previous frames (constant velocity), Adam on 6D joint rotations, root orientation and position. Missing
   markers are left out of that frame; a frame with too few is carried from the last one and reported.

The energy's terms are robust (Cauchy at a few centimetres), so a mislabelled marker pulls less than a good one.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import torch

from ..errors import UserInputError
from ..model.bundle import ModelBundle
from ..model.capsules import capsule_gaps
from ..model.kinematics import forward_kinematics
from ..model.poses import casual_apose
from ..progress import Progress, notify
from ..rotations import axis_angle_to_matrix
from ..threads import running_on
from .body import Body, body_sdf, posed_state


@dataclass
class MarkerConfig:
    offset_m: float = 0.0095  #: a marker's distance from the skin before calibration (MoSh: ~9.5 mm)
    first_frame_steps: int = 150  #: Adam steps per heading on the first frame (surface term only)
    headings: int = 8  #: headings about the vertical tried on the first frame (without an initial pose)
    steps_per_frame: int = 60  #: chosen on a person the benchmark does not report: 40 left the markers 4.5 mm off, 60 3.6, 80 3.3
    lr: float = 0.03
    lr_first: float = 0.05
    attach_scale_m: float = 0.03  #: the Cauchy scale of the marker-to-attachment distance
    blend_m: float = 0.02  #: how a marker's two nearest bones share it: softmax of their capsule gaps over this
    surface_scale_m: float = 0.01  #: the Cauchy scale of the marker's distance from its offset
    surface_weight: float = 0.3  #: the surface term against the attachment term on the tracked frames
    smooth_weight: float = 0.02  #: a pull toward the warm start (per frame), for jitter in sparse frames
    extrapolate: float = 0.5  #: constant-velocity warm start (as TrackConfig.extrapolate)
    min_markers: int = 12  #: fewer valid markers than this: the frame is carried from the last one
    up: tuple[float, float, float] = (0.0, 0.0, 1.0)  #: the markers' up axis (AMASS: Z)
    #: the body from the markers alone (core/fitting/marker_body.py): frames tracked per round (spread over the
    #: capture), key frames solved together, their steps, rounds. Chosen on held-out people the benchmark does not
    #: report (test identities 59, 69, 79; 45 markers), before the starting body and the pose hold: one round left
    #: person 69's tracked joints 33.8 mm off, two 23.5, three 23.9; 15 key frames 26.6 against 6's 23.5; 600 steps
    #: no better than 300
    body_frames: int = 30
    key_frames: int = 6
    body_steps: int = 300
    body_rounds: int = 2
    #: the starting body's candidates (core/fitting/marker_body.py): the semantic map's bodies of these heights
    probe_heights_m: tuple[float, ...] = (1.45, 1.55, 1.65, 1.75, 1.85, 1.95)
    #: each key frame's pose held near the tracker's (squared 6D difference). Chosen on the same people (tracked
    #: joints, 45 markers, 59 / 69 / 79; starting from training people, before the semantic map's bodies):
    #: 10: 21.0 / 16.7 / 24.3 mm; 1: 20.7 / 26.1 / 19.0
    body_pose_hold: float = 10.0
    #: a body from the markers whose key-frame markers stand farther than this (median) from their offset off its skin
    #: is reported poor (the tracked body's markers stand 3-4 mm from where it carries them)
    poor_body_m: float = 0.005
    threads: int = 0  #: 0: core.threads chooses
    seed: int = 0


@dataclass
class MarkerTrackResult:
    theta: np.ndarray  #: (T, 24, 3) project frame
    root: np.ndarray  #: (T, 3)
    residual_m: np.ndarray  #: (T,) median distance of the frame's markers from their attachment (NaN: skipped)
    surface_m: np.ndarray  #: (T,) median |distance from the skin - the marker's own offset|
    offsets_m: np.ndarray  #: (M,) each marker's calibrated distance from the skin
    bones: np.ndarray  #: (M, 2) the joints (SMPL indices) whose bones carry each marker (-1: never attached)
    skipped: list[int] = field(default_factory=list)
    first_frame: int = 0
    seconds: float = 0.0
    threads: int = 0  #: the thread count it ran on (core.threads)
    threads_chosen: str = ""

    @property
    def fps(self) -> float:
        return len(self.theta) / self.seconds if self.seconds else float("inf")


def _cauchy(x: torch.Tensor, scale: float) -> torch.Tensor:
    return torch.log1p((x / scale) ** 2)


def marker_array(markers) -> np.ndarray:
    """``markers`` as a (frames, markers, 3) float64 array, or the error that says what was given."""
    markers = np.asarray(markers, dtype=np.float64)
    if markers.ndim != 3 or markers.shape[2] != 3:
        raise UserInputError(f"markers must be (frames, markers, 3), got {markers.shape}")
    return markers


def track_markers(bundle: ModelBundle, markers: np.ndarray, shape_code: np.ndarray, joints: np.ndarray,
                  cfg: MarkerConfig | None = None, init_theta: np.ndarray | None = None,
                  init_root: np.ndarray | None = None, progress: Progress | None = None) -> MarkerTrackResult:
    """Track ``markers`` (T, M, 3) metres, NaN where a marker was not seen, with the body's shape fixed
    (``shape_code``, canonical ``joints``); ``init_theta`` / ``init_root``: a pose near the first tracked frame's
    (else one is searched from the markers)."""
    cfg = cfg or MarkerConfig()
    markers = marker_array(markers)
    valid = np.isfinite(markers).all(2)
    counts = valid.sum(1)
    if counts.max(initial=0) < cfg.min_markers:
        raise UserInputError(f"no frame has {cfg.min_markers} markers seen (the most in a frame: "
                             f"{int(counts.max(initial=0))}); markers are given in metres as (frames, markers, 3)")
    with running_on(cfg.threads) as th:
        result = _track(bundle, markers, valid, shape_code, joints, cfg, init_theta, init_root, progress)
    result.threads, result.threads_chosen = th.threads, th.choice.describe()
    return result


def _track(bundle, markers, valid, shape_code, joints, cfg, init_theta, init_root, progress) -> MarkerTrackResult:
    t0 = time.perf_counter()
    T, M, _ = markers.shape
    counts = valid.sum(1)
    # the first frame: the first one with (nearly) as many markers as the best frame has
    first = int(np.argmax(counts >= 0.9 * counts.max()))
    fixed_joints = torch.as_tensor(joints, dtype=torch.float32)
    code = torch.as_tensor(shape_code, dtype=torch.float32)
    pose_prior, joint_prior = bundle.require_priors()
    with torch.no_grad():
        z_joint = joint_prior.encode(fixed_joints[None])[0][0]

    def new_body(orient: np.ndarray, trans: np.ndarray, theta0: torch.Tensor) -> Body:
        b = Body(bundle, "direct", orient, trans, theta0, code, z_joint)
        b.z_shape.requires_grad_(False)
        b.z_joint.requires_grad_(False)
        b.joints = lambda: fixed_joints  # type: ignore[method-assign]
        return b

    def surface(b: Body, x: torch.Tensor) -> torch.Tensor:
        return body_sdf(bundle, b, posed_state(bundle, b), x)[0]

    def optimise(b: Body, loss_fn, steps: int, lr: float) -> float:
        opt = torch.optim.Adam([b.rot6d, b.orient, b.trans], lr=lr)
        loss = torch.zeros(())
        for k in range(steps):
            for group in opt.param_groups:  # cosine decay to a tenth
                group["lr"] = lr * (0.1 + 0.45 * (1 + np.cos(np.pi * k / max(steps - 1, 1))))
            opt.zero_grad()
            loss = loss_fn()
            loss.backward()
            opt.step()
        return float(loss.detach())

    # (1) the first frame's pose from the markers' distances to the surface
    x0 = torch.from_numpy(markers[first][valid[first]]).float()
    theta0 = torch.from_numpy(init_theta).float() if init_theta is not None else casual_apose().float()
    if init_theta is not None:
        starts = [(theta0[0].numpy(), np.asarray(init_root if init_root is not None else x0.mean(0).numpy()))]
    else:
        up = np.asarray(cfg.up, dtype=np.float64) / np.linalg.norm(cfg.up)
        starts = []
        for k in range(cfg.headings):
            spin = axis_angle_to_matrix(torch.from_numpy(up * 2 * np.pi * k / cfg.headings).float()[None])[0]
            base = _upright(up)
            orient = _matrix_to_rotvec(spin.numpy() @ base)
            starts.append((orient, x0.mean(0).numpy()))
    best = None
    for orient, trans in starts:
        b = new_body(orient, trans, theta0)

        def first_loss(b=b) -> torch.Tensor:
            return _cauchy(surface(b, x0) - cfg.offset_m, cfg.surface_scale_m).mean()

        loss = optimise(b, first_loss, cfg.first_frame_steps, cfg.lr_first)
        if best is None or loss < best[0]:
            best = (loss, b)
    body = best[1]
    # (2) calibration: each marker's own offset from the skin and the bone it is taped to
    with torch.no_grad():
        sdf0 = surface(body, x0)
        _, skel, _, ps, pe = posed_state(bundle, body)
        gaps = capsule_gaps(x0, ps, pe, bundle.sdf.part_radius)
        near = gaps.topk(2, dim=1, largest=False)
        part = near.indices  # (m, 2): the two nearest bones
        # carried by both as skinning carries a skin point: by proximity (a marker over a knee moves with thigh
        # and shin; taped to one bone, markers near joints sat 5 mm off their body point in a walk)
        blend = torch.softmax(-(near.values - near.values[:, :1]) / cfg.blend_m, dim=1)
        bt = skel.bone_transforms[0, part]  # (m, 2, 4, 4) canonical -> posed
        local = (bt[..., :3, :3].transpose(-1, -2) @ (x0[:, None] - bt[..., :3, 3])[..., None])[..., 0]
    seen0 = np.flatnonzero(valid[first])
    offsets = np.full(M, cfg.offset_m)
    offsets[seen0] = np.clip(sdf0.numpy(), 0.002, 0.03)
    bones = np.full((M, 2), -1, dtype=np.int64)
    bones[seen0] = part.numpy()
    weights_all = torch.zeros(M, 2)
    weights_all[seen0] = blend
    local_all = torch.zeros(M, 2, 3)
    local_all[seen0] = local
    r_all = torch.from_numpy(offsets).float()
    attached = bones[:, 0] >= 0  # a marker unseen on the first frame has no attachment: it is left out
    # (3) every frame, from the first one forward, then from the first one back
    thetas = np.zeros((T, 24, 3), np.float32)
    roots = np.zeros((T, 3), np.float32)
    resid = np.full(T, np.nan)
    surf = np.full(T, np.nan)
    skipped: list[int] = []
    done = [0]
    start_state = [p.detach().clone() for p in (body.rot6d, body.orient, body.trans)]
    for order in (range(first, T), range(first - 1, -1, -1)):
        with torch.no_grad():
            for p, s in zip((body.rot6d, body.orient, body.trans), start_state, strict=True):
                p.copy_(s)
        history: list[list[torch.Tensor]] = []
        for t in order:
            use = valid[t] & attached
            if use.sum() < cfg.min_markers:
                skipped.append(t)  # carried: the pose the last solved frame of this pass left
                thetas[t] = body.theta().detach().numpy()
                roots[t] = body.trans.detach().numpy()
                continue
            idx = torch.from_numpy(np.flatnonzero(use))
            x = torch.from_numpy(markers[t][use]).float()
            if cfg.extrapolate and len(history) >= 2:
                with torch.no_grad():
                    for p, a, c in zip((body.rot6d, body.orient, body.trans), history[-2], history[-1], strict=True):
                        p.copy_(c + cfg.extrapolate * (c - a))
            warm = [p.detach().clone() for p in (body.rot6d, body.orient, body.trans)]
            lm, rm, wm = local_all[idx], r_all[idx], weights_all[idx]
            bm = torch.from_numpy(bones[use.nonzero()[0]])

            def frame_loss(x=x, lm=lm, rm=rm, bm=bm, wm=wm, warm=warm) -> torch.Tensor:
                pred = _attached_points(body, fixed_joints, bm, lm, wm)
                attach = _cauchy(torch.linalg.norm(pred - x, dim=1), cfg.attach_scale_m).mean()
                surf_term = _cauchy(surface(body, x) - rm, cfg.surface_scale_m).mean()
                smooth = sum(((p - w) ** 2).sum() for p, w in zip((body.rot6d, body.orient, body.trans), warm,
                                                                   strict=True))
                return attach + cfg.surface_weight * surf_term + cfg.smooth_weight * smooth

            steps = cfg.steps_per_frame * (2 if t == first else 1)
            optimise(body, frame_loss, steps, cfg.lr)
            with torch.no_grad():
                pred = _attached_points(body, fixed_joints, bm, lm, wm)
                resid[t] = float(torch.linalg.norm(pred - x, dim=1).median())
                surf[t] = float((surface(body, x) - rm).abs().median())
                thetas[t] = body.theta().numpy()
                roots[t] = body.trans.numpy()
            history = (history + [[p.detach().clone() for p in (body.rot6d, body.orient, body.trans)]])[-2:]
            done[0] += 1
            notify(progress, done[0], T, f"frame {t + 1}/{T}")
    return MarkerTrackResult(theta=thetas, root=roots, residual_m=resid, surface_m=surf, offsets_m=offsets,
                             bones=bones, skipped=sorted(skipped), first_frame=first,
                             seconds=time.perf_counter() - t0)


def _attached_points(body: Body, joints: torch.Tensor, bones: torch.Tensor, local: torch.Tensor,
                     weights: torch.Tensor) -> torch.Tensor:
    """(m, 3) the attached markers where the body's bones carry them now: each marker's canonical point on its two
    bones (``bones`` (m, 2), ``local`` (m, 2, 3)) posed and blended by ``weights`` (m, 2)."""
    skel = forward_kinematics(None, joints[None], body.trans[None], rotations=body.rotations()[None])
    bt = skel.bone_transforms[0, bones]  # (m, 2, 4, 4)
    posed = (bt[..., :3, :3] @ local[..., None])[..., 0] + bt[..., :3, 3]
    return (weights[..., None] * posed).sum(1)


def _upright(up: np.ndarray) -> np.ndarray:
    """The rotation taking the project's up (+Z) to ``up`` (the smallest)."""
    z = np.array([0.0, 0.0, 1.0])
    axis = np.cross(z, up)
    s, c = np.linalg.norm(axis), float(z @ up)
    if s < 1e-9:
        return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    from scipy.spatial.transform import Rotation

    return Rotation.from_rotvec(axis / s * np.arctan2(s, c)).as_matrix()


def _matrix_to_rotvec(m: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(m).as_rotvec()


__all__ = ["MarkerConfig", "MarkerTrackResult", "marker_array", "track_markers"]
