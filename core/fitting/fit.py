"""Fitting codes to point clouds (paper section 4.4).

:func:`fit` optimises, for an unordered point cloud (a scan: complete or one depth view, noisy,
non-watertight, with outliers or loose clothing), the surface code z_s and the skeleton latent
z_j (VJointer) of the shape, and the pose: the pose-prior latent z_p (VPoser-style), the global
orientation and the root translation. The data term is the paper's manifold loss - the model's
SDF at the scan points should be zero - made robust (Cauchy, scale ``robust_scale_m``) so that
outliers and clothing offsets pull weakly; with normals, the normal term aligns the SDF gradient
with them. Priors: ||z_p||^2, ||z_j||^2 and ||z_s - mean||^2. Stages, as the paper initialises
from the casual A-pose: (1) global alignment from several headings and both up directions,
(2) pose, (3) shape, (4) everything jointly; each stage is :func:`.stages.run_stage`.
``pose_space="direct"`` optimises 6D joint rotations instead of the latent (Table 4's ablation).
Tracking, with the shape fixed, is :mod:`.track`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import torch

from ..errors import UserInputError
from ..model.bundle import ModelBundle
from ..model.poses import casual_apose
from ..model.shape_space import plausibility
from ..progress import Progress, notify
from ..threads import running_on
from .body import Body, body_sdf, data_loss, posed_state, prior_loss
from .config import FitConfig
from .quality import root_axis
from .rigid_grid import alignment_grid
from .scan_prep import free_space_points, inliers, orientations, prepare_scan, robust_extent, up_candidates
from .search import pose_search
from .stages import run_stage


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


def fit(
    bundle: ModelBundle,
    points: np.ndarray,
    normals: np.ndarray | None = None,
    cfg: FitConfig | None = None,
    progress: Progress | None = None,
    extract_mesh: bool = True,
    faces: np.ndarray | None = None,
    viewpoint: np.ndarray | None = None,
    room: list[dict] | None = None,
) -> FitResult:
    """Fit a body to a scan: a point cloud, or a mesh's vertices with its ``faces`` (sampled by
    area; a closed mesh also gives free space). ``viewpoint``: a depth camera's pose (a PCD
    VIEWPOINT, in scan units). ``room``: the planes of a fixed depth camera's room found in its
    sequence (core.fitting.track.sequence_room), taken out of a depth view before its own are looked
    for. ``progress(done, total, stage)`` may return True to cancel (core.progress). It runs on
    ``cfg.threads`` threads, or on the count :mod:`..threads` chooses for the machine's load when
    that is 0."""
    cfg = cfg or FitConfig()
    if cfg.shape_space not in ("pca", "free"):
        raise UserInputError(f"unknown shape space {cfg.shape_space!r}; use pca or free")
    with running_on(cfg.threads) as th:
        result = _fit(bundle, points, normals, cfg, progress, extract_mesh, faces, viewpoint, room)
    result.report["threads"] = th.threads
    result.report["threads_chosen"] = th.choice.describe()
    return result


def _fit(bundle: ModelBundle, points: np.ndarray, normals: np.ndarray | None, cfg: FitConfig,
         progress: Progress | None, extract_mesh: bool, faces: np.ndarray | None,
         viewpoint: np.ndarray | None, room: list[dict] | None = None) -> FitResult:
    t0 = time.perf_counter()
    prep = prepare_scan(points, normals, cfg, faces, viewpoint, room)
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
    if cfg.person is not None:
        # a known person: their own code and skeleton, the code free (the PCA space of the training
        # codes need not hold a fine-tuned person's code) and held near theirs
        code0, _, z_joint0 = (t.float() for t in bundle.person(cfg.person))
        space = None
    else:
        code0 = bundle.mean_code
        space = bundle.shape_space(cfg.shape_components) if cfg.shape_space == "pca" else None
        with torch.no_grad():
            z_joint0 = joint_prior.encode(bundle.mean_joints[None].float())[0][0]
    apose = casual_apose().float()
    ups = up_candidates(pts_np, cfg.up_axis, prep.up_hint)
    total = len(ups) * cfg.headings * cfg.align_steps + cfg.pose_steps + \
        cfg.shape_steps + cfg.joint_steps + ((cfg.search_keep + 1) * cfg.search_steps if cfg.pose_search else 0)
    done = [0]

    def tick(stage: str) -> None:
        done[0] += 1
        if done[0] % 5 == 0:
            notify(progress, done[0], total, stage)

    def batch(gen: torch.Generator) -> tuple[torch.Tensor, torch.Tensor | None, torch.Tensor | None]:
        i = torch.randint(len(pts), (min(cfg.batch_points, len(pts)),), generator=gen)
        f = None if free is None else free[torch.randint(len(free), (min(cfg.batch_points // 2, len(free)),),
                                                         generator=gen)]
        return pts[i], None if nrm is None else nrm[i], f

    outside_weight = [cfg.outside_weight]  # lowered for a clothed scan once the pose is found (below)

    def stage_runner(body: Body, params: list, steps: int, stage: str, normals_on: bool = True,
                     gen: torch.Generator | None = None, decay: float = 1.0, grid=None):
        """A stage of ``steps`` Adam steps on ``params``, run in pieces: ``advance(first, stop)``
        takes those steps of its schedule (one optimizer throughout) and returns the last loss.
        ``grid``: the body moves only rigidly and its SDF comes from this grid (data_loss)."""
        shape = {id(p) for p in body.shape_params()} if body.space is not None else set()
        # the skeleton's own rate on whole bodies only: a bust shows no legs to hold it (measured on the real bust:
        # 5.8 / 9.3 mm at the base rate, 12.0 / 18.5 mm and flagged poor at 5x)
        joint_scale = 1.0 if partial else cfg.joint_lr_scale
        groups = [{"params": [p], "scale": cfg.shape_lr_scale if id(p) in shape else
                   joint_scale if p is body.z_joint else 1.0} for p in params]
        opt = torch.optim.Adam(groups, lr=cfg.lr)

        def step_loss(scale: float) -> torch.Tensor:
            p, n, f = batch(gen or g)
            loss, _ = data_loss(bundle, body, p, n if normals_on else None, scale, cfg.normal_weight,
                                outside_weight[0], f, cfg.free_space_weight, grid)
            return loss + prior_loss(body, cfg)

        def advance(first: int, stop: int) -> float:
            # what the stage does not optimise is held fixed: no gradient through it, and the body
            # keeps its decoded skeleton / pose instead of decoding them every step (Body._constant)
            stage_params = {id(p) for p in params}
            own = body.own_parameters()
            before = [p.requires_grad for p in own]
            for p in own:
                p.requires_grad_(id(p) in stage_params)
            try:
                return run_stage(opt, steps, cfg.lr, decay, cfg.robust_scale_m, cfg.coarse_scale_m, step_loss,
                                 lambda: tick(stage), span=(first, stop))
            finally:
                for p, flag in zip(own, before, strict=True):
                    p.requires_grad_(flag)

        return advance

    def run(body: Body, params: list, steps: int, stage: str, **kw) -> float:
        return stage_runner(body, params, steps, stage, **kw)(0, steps)

    known_up = None
    if cfg.up_axis != "auto" or prep.up_hint is not None:
        known_up = torch.from_numpy(ups[0]).float()

    def new_body(orient, trans, theta0) -> Body:
        b = Body(bundle, cfg.pose_space, orient, trans, theta0, code0, z_joint0, space)
        b.up = known_up
        if cfg.person is not None:
            b.mean_code, b.prior_joint = code0.clone(), z_joint0.clone()
        return b

    # (1) global alignment: the up candidates x several headings, A-pose, mean shape; a partial scan
    # (shorter than 1.1 m: a bust, an upper-body view) is also tried with the body's head at its top
    centroid = inliers(pts_np).mean(0)
    partial = float(robust_extent(pts_np).max()) < 1.1
    if partial:
        total += len(ups) * cfg.headings * cfg.align_steps
    started = []
    # the candidates move the same body rigidly: its SDF is sampled once (rigid_grid); the pose stages
    # below evaluate the network itself. A partial scan (a bust) keeps the network: measured on the real
    # bust, the grid's alignment left the body 11.2 mm from it (median; flagged poor) against 5.9 mm
    # (tests/blender/test_real_bust.py); a head alone puts its candidates' losses a few percent apart
    grid = alignment_grid(bundle, new_body(np.zeros(3), np.zeros(3), apose)) if cfg.align_grid and not partial \
        else None
    # on the grid every candidate runs cfg.align_grid_steps (a step costs milliseconds); with the network a
    # whole body's candidates are pruned to the best align_keep after align_prune_steps (successive
    # halving) and a partial scan keeps every candidate (the opposite heading is refined below)
    align_steps = cfg.align_grid_steps if grid is not None else cfg.align_steps
    total += len(ups) * cfg.headings * (align_steps - cfg.align_steps)
    first = align_steps if grid is not None else min(cfg.align_prune_steps, align_steps)
    for orient in orientations(pts_np, cfg.up_axis, cfg.headings, prep.up_hint):
        starts = [centroid]
        if partial:
            up = root_axis(orient, (0.0, 0.0, 1.0))
            starts.append(_head_at_top(bundle, pts_np, up, centroid))
        for start in starts:
            body = new_body(orient, start, apose)
            advance = stage_runner(body, [body.orient, body.trans], align_steps, "align", normals_on=False,
                                   grid=grid)
            started.append((advance(0, first), body, advance))
    started.sort(key=lambda t: t[0])
    keep = len(started) if partial or grid is not None else max(1, cfg.align_keep)
    total -= max(0, len(started) - keep) * (align_steps - first)
    tried = [(advance(first, align_steps) if first < align_steps else loss, body)
             for loss, body, advance in started[:keep]]
    if not partial:
        # a whole body's candidates ranked by the data term at the stage's fine robust scale (1.5 cm) plus a wide
        # one (4 cm), on the same points: at 1.5 cm alone every point of a person a few centimetres off the mean
        # body saturates the loss. Measured on a held-out person standing in an A-pose (bench markers' scan, 4000
        # points): at 1.5 cm an upside-down body scored best (0.845 against 0.890 for the right one; the fit then
        # ended 98 cm off, flagged poor), at 4 cm the right one was best by far (0.33 against 0.39-0.63); at 4 cm
        # alone a dress (bench fit, identity 19) kept the body 92.5 % inside (98.2 % with both)
        rank_pts = pts[torch.randperm(len(pts), generator=torch.Generator().manual_seed(cfg.seed))[:4096]]
        with torch.no_grad():
            tried = [(sum(float(data_loss(bundle, b, rank_pts, None, scale, 0.0, cfg.outside_weight, grid=grid)[0])
                          for scale in cfg.align_rank_scales_m), b) for _, b in tried]
    tried.sort(key=lambda t: t[0])
    best = tried[0]

    if partial and cfg.partial_heading_steps:
        # a head seen alone is nearly the same from the front and the back: with the mean shape the
        # two headings' losses differ by a few percent (measured on the real bust: 0.632 backwards,
        # 0.694 facing the right way); with pose and shape free for a few steps the face decides.
        # The best body of the opposite heading gets that refinement beside the best one
        fwd = _forward(best[1])
        other = next((t for t in tried[1:] if float(_forward(t[1]) @ fwd) < 0), None)
        if other is not None:
            total += 2 * cfg.partial_heading_steps
            best = min(((run(b, [*b.pose_params(), b.orient, b.trans, *b.shape_params(), b.z_joint],
                             cfg.partial_heading_steps, "align"), b) for _, b in (best, other)), key=lambda t: t[0])
    body = aligned = best[1]
    initial_pose = "A-pose"
    # the search places whole skeletons by the cloud's centroid: meaningless for a bust or an upper body
    explained = 0.0
    heading_rival = None  # a body facing the other way, fitted beside the best (below)
    if cfg.pose_search and not partial:
        search_gen = torch.Generator().manual_seed(cfg.seed + 7919)
        # a fair race: the aligned A-pose gets the same short pose refinement as each candidate
        best = (run(aligned, [*aligned.pose_params(), aligned.orient, aligned.trans], cfg.search_steps, "pose search",
                    gen=search_gen), aligned)
        # a scan the aligned A-pose already explains (every part of the cloud near its surface) needs
        # no search: measured, the search was 40 % of an A-pose fit's time
        info["apose_explained"] = explained = _explained_fraction(bundle, aligned, pts, cfg.search_skip_m)
    search = cfg.pose_search and not partial and explained < cfg.search_skip_fraction
    if cfg.pose_search and not partial and not search:
        initial_pose = "A-pose (explained: no search)"
        total -= cfg.search_keep * cfg.search_steps
    if search:
        # (1b) arbitrary poses: skeleton-level search over prior samples x orientations, then a
        # short SDF refinement of the best few; kept only if it beats the aligned A-pose
        orients = orientations(pts_np, cfg.up_axis, cfg.search_headings, prep.up_hint)
        closest = None  # the best searched body, margin or not
        raced = [best]  # every body of the race, the aligned A-pose first
        # the candidates after the search_keep best: the one facing the other way (pose_search's rival), raced on
        # batches of its own so that the others' race is the same with or without it
        rival_gen = torch.Generator().manual_seed(cfg.seed + 104729)
        for i, (theta0, root0) in enumerate(pose_search(bundle, pts_np, orients, centroid, cfg.search_samples,
                                                        cfg.search_keep, cfg.seed)):
            cand = new_body(theta0[0], root0, torch.from_numpy(theta0).float())
            loss = run(cand, [*cand.pose_params(), cand.orient, cand.trans], cfg.search_steps, "pose search",
                       gen=search_gen if i < cfg.search_keep else rival_gen)  # a rejected search leaves the fit as it was
            raced.append((loss, cand))
            if closest is None or loss < closest[0]:
                closest = (loss, cand)
            if loss < best[0] * (cfg.search_margin if best[1] is aligned else 1.0):
                best = (loss, cand)
        if best[1] is aligned and closest is not None and closest[0] < best[0] and cfg.search_tie_steps \
                and not info["closed_scan"]:
            # a searched pose better than the aligned A-pose, but within the margin: after the short race the two
            # are too close to call, and the A-pose kept as it was had not reached the pose (measured: a held-out
            # person in a procedural pose, searched 0.472 against the A-pose's 0.493; the A-pose ended 10.4 mm from
            # the scan). Both refined further (a second annealed run, from the coarse scale), then judged on the same
            # fixed points at the fine robust scale: there the A-pose won again, 0.318 against 0.397, and ended 2.0 mm
            # from the scan (60 more steps in the pose stage instead: 2.7 mm). Not on a closed scan: in a
            # long coat the scan-to-body term favours limbs spread into the coat's volume (measured on four
            # held-out people: one coat's body 98.7 -> 89.5 % inside, joints 10 -> 95 mm); its inside and
            # outside should judge there (not built)
            total += 2 * cfg.search_tie_steps
            for _, b in (best, closest):
                run(b, [*b.pose_params(), b.orient, b.trans], cfg.search_tie_steps, "pose search", gen=search_gen)
            scores = _judged(bundle, [best[1], closest[1]], pts, cfg, cfg.seed + 1)
            info["search_tie"] = [round(x, 4) for x in scores]
            if scores[1] < scores[0]:
                best = closest
        total += (len(raced) - 1 - cfg.search_keep) * cfg.search_steps  # the rival's race
        rival = _facing_away(best, raced)
        if rival is not None and not info["closed_scan"] and rival[0] * cfg.search_margin <= best[0]:
            # a body facing the other way within the search's margin: both are fitted to the end and the better
            # kept (below). A body's front and back differ in a few centimetres (face, chest, feet), which the race
            # barely sees, nor 60 or 120 more steps of either (measured: a dense scan of a person with an arm raised,
            # 0.776 backwards against 0.800; 60 more steps each judged 0.672 against 0.735, 120 in the pose stage
            # 0.637 against 0.651, both for the backward body, which ended 5.3 mm from the scan with its feet
            # pointing back; fitted to the end the other ends at 1.2 mm). Not on a closed scan, as the tie
            heading_rival = rival[1]
        if best[1] is not aligned:
            initial_pose = "searched pose"
        body = best[1]

    def finish(body: Body, gen: torch.Generator | None = None) -> float:
        """(2) pose, (3) shape, (4) jointly; returns the clothed fraction the stages were run with."""
        # a clothed scan (much of it well outside the posed body: a coat, a dress) pulls the body out
        # less from here on, so the body settles inside the clothes (measured on the long coat: body
        # inside 94.5 -> 97.7 %); bare scans keep the full pull (lowering it everywhere cost the seated
        # body 9.3 -> 13.1 mm and the A-pose 1.9 -> 2.2 mm)
        clothed = _outside_fraction(bundle, body, pts, cfg.clothed_m)
        outside_weight[0] = cfg.outside_weight * (cfg.clothed_outside_scale if clothed > cfg.clothed_fraction else 1.0)
        run(body, [*body.pose_params(), body.orient, body.trans], cfg.pose_steps, "pose", decay=cfg.lr_final, gen=gen)
        run(body, [*body.shape_params(), body.z_joint, body.trans], cfg.shape_steps, "shape", decay=cfg.lr_final,
            gen=gen)
        run(body, [*body.pose_params(), body.orient, body.trans, *body.shape_params(), body.z_joint], cfg.joint_steps,
            "joint", decay=cfg.lr_final, gen=gen)
        return clothed

    info["clothed_fraction"] = finish(body)
    if heading_rival is not None:
        total += cfg.pose_steps + cfg.shape_steps + cfg.joint_steps
        other_clothed = finish(heading_rival, rival_gen)  # batches of its own: the first body's fit is as without it
        scores = _judged(bundle, [body, heading_rival], pts, cfg, cfg.seed + 2)
        info["heading_check"] = [round(x, 4) for x in scores]
        if scores[1] < scores[0]:
            body, info["clothed_fraction"] = heading_rival, other_clothed
    with torch.no_grad():
        theta, joints, code = body.theta(), body.joints(), body.shape_code()
    result = FitResult(shape_code=code.detach().numpy().copy(), joint_latent=body.z_joint.detach().numpy().copy(),
                       joints=joints.numpy().copy(), theta=theta.numpy().copy(), root=body.trans.detach().numpy().copy(),
                       scale_to_m=scale)
    fit_seconds = time.perf_counter() - t0
    report = {**info, "fit_seconds": fit_seconds, "pose_space": cfg.pose_space, "shape_space": cfg.shape_space,
              "initial_pose": initial_pose}
    pca = bundle.shape_space(cfg.shape_components)
    report.update(plausibility(pca, result.shape_code, result.joints, cfg.shape_bound * 1.02))
    if cfg.person is not None:
        # a known person's own code may lie outside the training people's space (a fine-tuned one):
        # the fit is judged by how far it moved from them (in the same Mahalanobis units)
        moved = torch.from_numpy(result.shape_code).double() - code0.double() + pca.mean
        report["person"] = cfg.person
        report["person_shift_relative"] = shift = round(pca.radius(moved) / pca.train_radius, 3)
        report["person_moved_mm"] = round(1000 * shape_gap_m(bundle, code0, result.shape_code, result.joints), 2)
        report["plausible"] = bool(report["bone_asymmetry"] <= 0.10 and shift <= cfg.person_shift_bound)
    if extract_mesh:
        from ..model.extract import ExtractConfig, extract
        from .quality import body_up, fit_quality, poor_fit_reasons

        mesh = extract(bundle.sdf, result.shape_code, result.joints, result.theta, result.root,
                       cfg=ExtractConfig(resolution=cfg.mesh_resolution, largest_component=False,
                                         min_component_fraction=0.02))
        result.mesh = mesh
        quality, result.residuals_m = fit_quality(bundle, result, prep, vertices)
        report.update(quality)
        report["up_axis"] = body_up(result.theta).round(3).tolist()
        # a closed scan of loose clothes stands off the body by construction (the scan's median is the
        # coat's distance from the legs): there the tightest quarter of the scan judges the fit
        report["clothed"] = info["closed_scan"] and info.get("clothed_fraction", 0.0) > cfg.clothed_fraction
        reasons = poor_fit_reasons(report, cfg)
        report["poor_fit"] = bool(reasons)
        report["poor_fit_reasons"] = reasons
    report["seconds"] = time.perf_counter() - t0
    result.report = report
    return result


def shape_gap_m(bundle: ModelBundle, code_a, code_b, joints) -> float:
    """How far apart two shapes of one skeleton are, in the rest pose: the mean over both directions
    of each body's SDF at points on the other's surface (a known person's fit against their own
    shape: how much the scan moved it)."""
    from ..model.posed_sdf import BodyEvaluator

    rest = np.zeros((bundle.sdf.cfg.num_parts, 3), np.float32)
    a, b = (BodyEvaluator(bundle.sdf, torch.as_tensor(np.asarray(c, np.float32)), np.asarray(joints, np.float32), rest)
            for c in (code_a, code_b))
    return 0.5 * float(b.sdf(a.surface_points()).abs().mean() + a.sdf(b.surface_points()).abs().mean())


def _scan_sdf(bundle: ModelBundle, body: Body, pts: torch.Tensor, count: int = 4000) -> torch.Tensor:
    """The body's SDF at (up to ``count``, evenly spread) scan points."""
    with torch.no_grad():
        sel = pts[torch.linspace(0, len(pts) - 1, min(count, len(pts))).long()]
        return body_sdf(bundle, body, posed_state(bundle, body), sel)[0]


def _explained_fraction(bundle: ModelBundle, body: Body, pts: torch.Tensor, within_m: float) -> float:
    """The fraction of scan points within ``within_m`` of the body's surface."""
    return float((_scan_sdf(bundle, body, pts).abs() < within_m).float().mean())


def _outside_fraction(bundle: ModelBundle, body: Body, pts: torch.Tensor, beyond_m: float) -> float:
    """The fraction of scan points more than ``beyond_m`` outside the body."""
    return float((_scan_sdf(bundle, body, pts) > beyond_m).float().mean())


def _judged(bundle: ModelBundle, bodies: list[Body], pts: torch.Tensor, cfg: FitConfig, seed: int) -> list[float]:
    """Each body's data term at the fine robust scale on the same fixed 4096 of the points (drawn with
    ``seed``): how bodies refined apart are compared (a tie, a heading check)."""
    judge = pts[torch.randperm(len(pts), generator=torch.Generator().manual_seed(seed))[:4096]]
    with torch.no_grad():
        return [float(data_loss(bundle, b, judge, None, cfg.robust_scale_m, 0.0, cfg.outside_weight)[0]) for b in bodies]


def _facing_away(best: tuple, raced: list[tuple]) -> tuple | None:
    """The best (loss, body) of the race that faces away from ``best``'s body, if any."""
    fwd = _forward(best[1])
    away = [t for t in raced if float(_forward(t[1]) @ fwd) < 0]
    return min(away, key=lambda t: t[0]) if away else None


def _forward(body: Body) -> np.ndarray:
    """The direction a body faces (its root rotation applied to the canonical front, -Y)."""
    return root_axis(body.orient.detach().numpy(), (0.0, -1.0, 0.0))


def _head_at_top(bundle: ModelBundle, points: np.ndarray, up: np.ndarray, centroid: np.ndarray) -> np.ndarray:
    """The root position that puts the mean A-pose body's head top at the cloud's top along ``up``
    (horizontally at the centroid)."""
    from ..model.kinematics import forward_kinematics

    with torch.no_grad():
        joints = forward_kinematics(casual_apose().float()[None], bundle.mean_joints.float()[None]).joints[0]
    head_above_root = float(joints[15, 2] - joints[0, 2]) + 0.12  # the head joint to the crown, roughly
    top = float(np.quantile(points @ up, 0.995))
    return centroid + up * (top - head_above_root - float(centroid @ up))
