"""The body's shape and skeleton from optical mocap markers alone (MoSh's first stage, Loper et al. 2014,
section 3, on our SDF body): no scan of the person, only their capture.

A marker stands its own few millimetres (``MarkerConfig.offset_m``, ~1 cm: its radius plus soft tissue) outside
the skin in every frame. Over frames in different poses the markers say where the surface is all round the body;
one shape code, one skeleton and a pose per frame that put every marker at that distance from the surface (the
paper's SDF, Eq. 3, shifted by the offset; section 4.4's fit with its priors) are the person. In rounds:

0. **A starting body of about the right size**: the semantic map's bodies at ``MarkerConfig.probe_heights_m``
   (or training people of those heights' quantiles), each tracked over three frames (the first calibrates the markers'
   attachments to its bones, :func:`.markers.track_markers`); the one whose bones carry the markers best on the
   other two is kept. Their distances from the skin cannot tell a tall body from a short one (a pose bends a long
   leg onto the markers; person 39, 1.44 m: 1.75-2.83 mm at every height from 1.45 to 1.95 m), the rigid
   attachments can (5.5 mm at 1.45 m, rising to 11.3 mm at 1.85 m).
1. **Track** up to ``MarkerConfig.body_frames`` frames spread over the capture with the body as it stands: a pose
   for every frame.
2. **Solve key frames together**: ``MarkerConfig.key_frames`` of them, spread over the capture, for one shape
   (the model's PCA coordinates, :class:`..model.shape_space.ShapeSpace`), one skeleton (VJointer's latent) and
   each frame's pose, on the surface term alone, with the fit's priors (:func:`..body.prior_loss`: the shape's
   Gaussian and bound, the skeleton latent's prior, left/right symmetry) and each pose held near the one the
   tracker found (``MarkerConfig.body_pose_hold``): a marker's distance from the skin is one number, a pose has 69,
   and 45 markers a frame let free poses bend the body onto them (from a scan fit's body, 3.3 mm from the person's
   skeleton, free poses moved it to 21.4 mm; held, 5.0 mm).

Not yet within its bar (docs/track-and-retarget.md, "Figures"; docs/design.md, "Cost facts": what was measured,
tried and not kept, and the proposed next step).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import torch

from ..errors import UserInputError
from ..model.bundle import ModelBundle
from ..progress import Progress, notify
from ..threads import running_on
from .body import Body, body_sdf, posed_state, prior_loss
from .config import FitConfig
from .markers import MarkerConfig, MarkerTrackResult, _cauchy, marker_array, track_markers

FAR_M = 0.03  #: a marker this far from its offset off the skin is not where the body carries it (the report counts them)


@dataclass
class MarkerBody:
    """A body fitted to markers: a code file's contents and what the fit saw."""

    shape_code: np.ndarray  #: (64,)
    joints: np.ndarray  #: (24, 3) canonical
    joint_latent: np.ndarray  #: (32,) VJointer's latent of ``joints``
    theta: np.ndarray  #: (24, 3) the first key frame's pose
    root: np.ndarray  #: (3,) its root
    key_frames: list[int] = field(default_factory=list)  #: the frames solved together (indices into the capture)
    surface_m: float = float("nan")  #: median |a marker's distance from the skin - the offset| on the key frames
    surface_p90_m: float = float("nan")  #: its 90th percentile
    markers_used: int = 0  #: markers seen on the key frames, all together
    #: of those, how many stand more than FAR_M from their offset off the skin (a robust fit lets a few go: a bowed
    #: head under its crown marker), and the worst
    far_markers: int = 0
    worst_m: float = float("nan")
    moved_joints_m: float = float("nan")  #: mean distance of the rest joints from the model's mean body's
    poor: bool = False  #: the markers' median distance from their offset over MarkerConfig.poor_body_m
    rounds: int = 0
    seconds: float = 0.0
    threads: int = 0

    def describe(self, offset_m: float, poor_body_m: float, markers: int, frames: int, units: str = "m",
                 units_hint: str = "the markers' units") -> str:
        """The body's verdict in a line or two (the CLI prints it, Blender reports it): how far the markers stand from
        their distance ``offset_m`` to the skin, how many stand far from it, POOR over ``poor_body_m`` (then what to
        check: ``units_hint``, the option or setting that gives the units)."""
        text = (f"body from {markers} markers ({units}) on {len(self.key_frames)} key frames of {frames}: the markers "
                f"{1000 * self.surface_m:.1f} mm from their {1000 * offset_m:.1f} mm off the skin (median; 90 % within "
                f"{1000 * self.surface_p90_m:.1f} mm), the skeleton {1000 * self.moved_joints_m:.0f} mm from the mean "
                f"body's; {self.seconds:.0f} s")
        if self.far_markers:
            text += (f"\n{self.far_markers} of {self.markers_used} markers seen on the key frames stand more than "
                     f"{1000 * FAR_M:.0f} mm from it (worst {1000 * self.worst_m:.0f} mm): the body is not where they "
                     "are there (look at it beside them)")
        if self.poor:
            text += (f"\nPOOR FIT: the markers stand more than {1000 * poor_body_m:.0f} mm from where a body carries "
                     f"them. Check {units_hint} and that the file holds one person's markers")
        return text

    def report(self) -> dict:
        return {"key_frames": self.key_frames, "surface_median_m": self.surface_m, "surface_p90_m": self.surface_p90_m,
                "markers_used": self.markers_used, "far_markers": self.far_markers, "far_m": FAR_M,
                "worst_m": self.worst_m, "moved_joints_m": self.moved_joints_m, "poor_fit": self.poor,
                "rounds": self.rounds,
                "seconds": self.seconds, "threads": self.threads}


def fit_marker_body(bundle: ModelBundle, markers: np.ndarray, cfg: MarkerConfig | None = None,
                    progress: Progress | None = None) -> MarkerBody:
    """The shape and skeleton of the person in ``markers`` (T, M, 3) metres, NaN where a marker was lost."""
    cfg = cfg or MarkerConfig()
    markers = marker_array(markers)
    t0 = time.perf_counter()
    frames = spread_frames(markers, cfg)
    with running_on(cfg.threads) as th:
        mean_joints = bundle.mean_joints.float()
        # progress in work units: a tracked frame, ten steps of the key frames' solve (the heading search of the
        # first probe counted as its frames)
        probes = 3 * len(cfg.probe_heights_m)
        per_round = len(frames) + cfg.body_steps // 10
        total = probes + cfg.body_rounds * per_round

        def at(offset: int, what: str):
            def report(done: int, _total: int = 0, _what: str = "") -> bool | None:
                return progress(min(offset + done, total), total, what) if progress else None
            return report

        code, joints, start = starting_body(bundle, markers, frames, cfg, at(0, "the body's size"))
        for r in range(cfg.body_rounds):
            first = track_markers(bundle, markers[frames], code.numpy(), joints.numpy(), cfg, init_theta=start[0],
                                  init_root=start[1], progress=at(probes + r * per_round, f"round {r + 1}: tracking"))
            shaping = at(probes + r * per_round + len(frames), f"round {r + 1}: the shape")
            body = _solve_key_frames(bundle, markers, frames, first, code, joints, cfg,
                                     lambda k, shaping=shaping: notify(shaping, k // 10, total))
            code, joints = torch.from_numpy(body.shape_code).float(), torch.from_numpy(body.joints).float()
            start = (first.theta[first.first_frame], first.root[first.first_frame])
    body.rounds = cfg.body_rounds
    body.poor = body.surface_m > cfg.poor_body_m
    body.moved_joints_m = float(torch.linalg.norm(joints - mean_joints, dim=1).mean())
    body.seconds = time.perf_counter() - t0
    body.threads = th.threads
    return body


def starting_body(bundle: ModelBundle, markers: np.ndarray, frames: np.ndarray, cfg: MarkerConfig,
                  progress: Progress | None = None) -> tuple[torch.Tensor, torch.Tensor, tuple[np.ndarray, np.ndarray]]:
    """(shape code, canonical joints, (pose, root) on the first of ``frames``) of the candidate body whose bones
    carry the markers best over three of ``frames`` (the first calibrates the attachments): the semantic map's bodies
    of ``cfg.probe_heights_m`` (core.model.phenotypes: the other phenotypes at the training people's mean, a smooth
    family), else (no map for this model) training people at those quantiles of their skeletons' height. Each
    searches its own first pose."""
    candidates = _candidates(bundle, cfg)
    probe = frames[np.linspace(0, len(frames) - 1, 4).round().astype(int)[:3]]
    best = None
    for n, (code, joints) in enumerate(candidates):
        notify(progress, 3 * n, 3 * len(candidates), "the body's size")
        res = track_markers(bundle, markers[probe], code.numpy(), joints.numpy(), cfg)
        carried = np.nanmedian(np.delete(res.residual_m, res.first_frame))
        if np.isfinite(carried) and (best is None or carried < best[0]):
            best = (carried, code, joints, (res.theta[res.first_frame], res.root[res.first_frame]))
    if best is None:
        return bundle.mean_code.float(), bundle.mean_joints.float(), (None, None)
    return best[1], best[2], best[3]


def _candidates(bundle: ModelBundle, cfg: MarkerConfig) -> list[tuple[torch.Tensor, torch.Tensor]]:
    from ..model.phenotypes import PhenotypeMap, ShapeRequest

    try:
        semantic = PhenotypeMap.load()
        semantic.check_model(bundle)
    except UserInputError:
        semantic = None
    if semantic is not None:
        out = []
        for h in cfg.probe_heights_m:
            a = semantic.solve(ShapeRequest(height_m=h))
            if not a.clamped:  # beyond the training people's heights: the same body as the last
                out.append((torch.from_numpy(a.code).float(), torch.from_numpy(a.joints).float()))
        if out:
            return out
    skeletons = bundle.train_joints
    if skeletons is None:
        return [(bundle.mean_code.float(), bundle.mean_joints.float())]
    skeletons = skeletons.float()
    height = skeletons[:, 15, 2] - skeletons[:, :, 2].min(1).values  # the head joint over the lowest (the feet)
    order = torch.argsort(height)
    picks = sorted({int(order[int(round(q * (len(order) - 1)))]) for q in np.linspace(0.02, 0.98, len(cfg.probe_heights_m))})
    return [(bundle.train_codes[i].float(), skeletons[i]) for i in picks]


def spread_frames(markers: np.ndarray, cfg: MarkerConfig) -> np.ndarray:
    """At most ``cfg.body_frames`` frame indices spread evenly over the capture (every frame of a short one)."""
    stride = max(1, int(np.ceil(len(markers) / cfg.body_frames)))
    return np.arange(0, len(markers), stride)


def key_frames(track: MarkerTrackResult, seen: np.ndarray, count: int) -> list[int]:
    """``count`` positions among the tracked frames, spread evenly over them, each its stretch's frame with the most
    markers seen (``seen`` (F,) per tracked frame); frames the tracker carried are left out."""
    carried = set(track.skipped)
    keys = []
    for piece in np.array_split(np.arange(len(seen)), min(count, len(seen))):
        piece = np.array([i for i in piece if i not in carried], dtype=np.int64)
        if len(piece):
            keys.append(int(piece[np.argmax(seen[piece])]))
    return keys


def _solve_key_frames(bundle: ModelBundle, markers: np.ndarray, frames: np.ndarray, track: MarkerTrackResult,
                      code0: torch.Tensor, joints0: torch.Tensor, cfg: MarkerConfig, tick) -> MarkerBody:
    fit_cfg = FitConfig()
    space = bundle.shape_space(fit_cfg.shape_components)
    _, joint_prior = bundle.require_priors()
    with torch.no_grad():
        z_joint0 = joint_prior.encode(joints0[None])[0][0]
    coeffs = torch.nn.Parameter(space.coefficients(code0).float().clone())
    z_joint = torch.nn.Parameter(z_joint0.clone())
    valid = np.isfinite(markers[frames]).all(2)
    keys = key_frames(track, valid.sum(1), cfg.key_frames)
    if not keys:
        raise UserInputError(f"no frame has {cfg.min_markers} markers seen: the body cannot be fitted to them")
    bodies, seen, held = [], [], []
    for k in keys:
        b = Body(bundle, "direct", track.theta[k][0], track.root[k], torch.from_numpy(track.theta[k]).float(),
                 code0, z_joint0, space)
        b.shape_coeffs, b.z_joint = coeffs, z_joint  # one shape and skeleton for every key frame
        bodies.append(b)
        seen.append(torch.from_numpy(markers[frames[k]][valid[k]]).float())
        held.append(b.rot6d.detach().clone())
    opt = torch.optim.Adam([{"params": [p for b in bodies for p in (b.rot6d, b.orient, b.trans)], "lr": cfg.lr},
                            {"params": [z_joint], "lr": cfg.lr * fit_cfg.joint_lr_scale},
                            {"params": [coeffs], "lr": cfg.lr * fit_cfg.shape_lr_scale}])
    base_lr = [g["lr"] for g in opt.param_groups]

    def offsets() -> list[torch.Tensor]:
        return [body_sdf(bundle, b, posed_state(bundle, b), x)[0] - cfg.offset_m for b, x in zip(bodies, seen,
                                                                                                    strict=True)]

    for step in range(cfg.body_steps):
        for g, lr in zip(opt.param_groups, base_lr, strict=True):  # cosine decay to a tenth
            g["lr"] = lr * (0.1 + 0.45 * (1 + np.cos(np.pi * step / max(cfg.body_steps - 1, 1))))
        opt.zero_grad()
        surface = sum(_cauchy(d, cfg.surface_scale_m).mean() for d in offsets()) / len(bodies)
        hold = sum(((b.rot6d - r) ** 2).sum() for b, r in zip(bodies, held, strict=True))
        (surface + prior_loss(bodies[0], fit_cfg) + cfg.body_pose_hold * hold).backward()
        opt.step()
        if step % 10 == 0:
            tick(step)
    with torch.no_grad():
        off = torch.cat(offsets()).abs()
        joints = bodies[0].joints()
        first = bodies[0]
        return MarkerBody(shape_code=space.code(coeffs).numpy().copy(), joints=joints.numpy().copy(),
                          joint_latent=z_joint.detach().numpy().copy(), theta=first.theta().numpy().copy(),
                          root=first.trans.detach().numpy().copy(), key_frames=[int(frames[k]) for k in keys],
                          surface_m=float(off.median()), surface_p90_m=float(torch.quantile(off, 0.9)),
                          markers_used=int(len(off)), far_markers=int((off > FAR_M).sum()), worst_m=float(off.max()))


__all__ = ["FAR_M", "MarkerBody", "fit_marker_body", "key_frames", "spread_frames", "starting_body"]
