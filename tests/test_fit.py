"""Fitting to scans and tracking point-cloud sequences (paper sections 4.4 and 4.5)."""

import numpy as np
import pytest
import torch
from latenthuman.core.errors import UserInputError
from latenthuman.core.fitting.config import FitConfig, TrackConfig
from latenthuman.core.fitting.fit import fit
from latenthuman.core.fitting.scan_prep import prepare_scan
from latenthuman.core.fitting.track import track
from latenthuman.core.progress import Cancelled
from scipy.spatial.transform import Rotation

pytest.importorskip("anny")
_RNG = np.random.default_rng(0)


@pytest.fixture(scope="module")
def unseen_body():
    from latenthuman.core.training.anny import AnnyRig
    from latenthuman.core.training.identities import sample_identity, test_identities

    rig = AnnyRig()
    ident = sample_identity(test_identities(3)[2], 0, rig.local_change_labels)
    return rig.canonical(ident.phenotype, ident.local_changes)


def _scan(body, theta, root, n, seed):
    from latenthuman.core.geometry import sample_surface

    v, skel = body.pose(theta, torch.as_tensor(root, dtype=torch.float64))
    s = sample_surface(v[0].numpy(), body.faces, body.weights.numpy(), n, np.random.default_rng(seed))
    return s["points"], s["normals"], skel.joints[0].numpy()


def test_fit_a_casual_apose_scan_of_an_unseen_identity(shipped, unseen_body):
    from latenthuman.core.model.poses import casual_apose

    theta = casual_apose(np.random.default_rng(1), jitter=0.05)
    theta[0] = torch.from_numpy(Rotation.from_euler("z", 200, degrees=True).as_rotvec())
    pts, normals, _ = _scan(unseen_body, theta, [0.5, 0.2, 0.95], 1000, 0)
    # in millimetres, with 30 NaN rows and 20 far outliers
    noisy = np.concatenate([pts * 1000, np.full((30, 3), np.nan), np.random.default_rng(2).uniform(-3000, 3000, (20, 3))])
    res = fit(shipped, noisy, None, FitConfig(threads=0))
    r = res.report
    assert r["units"] == "mm" and r["dropped_nonfinite"] == 30
    assert r["d_s2m_median_m"] < 0.005, r
    assert np.linalg.norm(res.root - [0.5, 0.2, 0.95]) < 0.05
    assert not r["poor_fit"], r["poor_fit_reasons"]  # a good fit is not flagged
    assert r["plausible"] and r["d_m2s_median_m"] < 0.01, r  # and it is good from both sides
    assert res.residuals_m.shape == (1020,)
    # the aligned A-pose explains this scan: no pose search (FitConfig.search_skip_fraction)
    assert r["initial_pose"] == "A-pose (explained: no search)" and r["apose_explained"] >= 0.98, r


def _mean_apose_body(shipped, unseen_body, root):
    """The mean shape in the casual A-pose at ``root``, with the person's skeleton."""
    from latenthuman.core.fitting.body import Body
    from latenthuman.core.model.poses import casual_apose

    _, joint_prior = shipped.require_priors()
    with torch.no_grad():
        z_joint = joint_prior.encode(torch.as_tensor(unseen_body.joints, dtype=torch.float32)[None])[0][0]
    apose = casual_apose().float()
    return Body(shipped, "hybrid", apose[0].numpy(), np.array(root), apose, shipped.mean_code, z_joint)


def test_a_garment_counts_as_clothed_and_a_bare_scan_does_not(shipped, unseen_body):
    """FitConfig.clothed_*: the fraction of scan points well outside the body separates a scan in
    loose clothes (here the body's own points pushed 6 cm out along their normals, as a coat) from
    a bare one."""
    from latenthuman.core.fitting.fit import _outside_fraction
    from latenthuman.core.model.poses import casual_apose

    root = [0.0, 0.0, 0.95]
    body = _mean_apose_body(shipped, unseen_body, root)
    pts, normals, _ = _scan(unseen_body, casual_apose(), root, 1000, 7)
    cfg = FitConfig()
    bare = _outside_fraction(shipped, body, torch.from_numpy(pts).float(), cfg.clothed_m)
    coat = _outside_fraction(shipped, body, torch.from_numpy(pts + 0.06 * normals).float(), cfg.clothed_m)
    assert bare < cfg.clothed_fraction < coat, (bare, coat)


def test_a_person_unlike_the_mean_body_is_fitted_upright(shipped):
    """A held-out person whose surface lies 2-3 cm off the mean body's (57 % of the points inside it), standing
    in an A-pose: the rigid alignment's candidates ranked at the stage's fine robust scale put an upside-down body
    first (every point saturated the loss) and the fit ended 98 cm off in its joints. Ranked at a wide scale too, the
    fit stands up (FitConfig.align_rank_scales_m). This short person's skeleton must also converge: with the
    skeleton latent at the fit's base learning rate its legs stayed 8.5 cm too long while the shape code moved the
    surface onto the scan (joints 34 mm off, ankles 94 mm; FitConfig.joint_lr_scale: 3 mm, ankles under 1 cm)."""
    from latenthuman.core.model.poses import smooth_motion
    from latenthuman.core.training.anny import AnnyRig
    from latenthuman.core.training.identities import sample_identity, test_identities

    rig = AnnyRig()
    person = test_identities(4)[3]
    ident = sample_identity(person, 0, rig.local_change_labels)
    body = rig.canonical(ident.phenotype, ident.local_changes)
    theta = torch.from_numpy(smooth_motion(30, 322)[0])
    pts, nrm, true_joints = _scan(body, theta, np.array([0.0, 0.0, 1.0]), 4000, np.random.default_rng([person, 11]))
    res = fit(shipped, pts, nrm, FitConfig(), extract_mesh=False)
    from latenthuman.core.fitting.quality import body_up
    from latenthuman.core.model.kinematics import forward_kinematics

    assert body_up(res.theta) @ np.array([0.0, 0.0, 1.0]) > 0.9
    fk = forward_kinematics(torch.from_numpy(res.theta).float()[None], torch.from_numpy(res.joints).float()[None],
                            torch.from_numpy(res.root).float()[None])
    errors = np.linalg.norm(fk.joints[0].numpy() - true_joints, axis=1)
    assert errors.mean() < 0.012 and errors[[7, 8]].max() < 0.025, errors


def test_an_arbitrary_pose_is_not_explained_by_the_apose(shipped, unseen_body):
    """The pose search is skipped only for scans the aligned A-pose explains: points of the same
    person in an arbitrary pose are far from an A-pose body placed at the true root."""
    from latenthuman.core.fitting.fit import _explained_fraction
    from latenthuman.core.model.poses import casual_apose, sample_procedural

    root = [0.0, 0.0, 0.95]
    body = _mean_apose_body(shipped, unseen_body, root)
    still, _, _ = _scan(unseen_body, casual_apose(), root, 1000, 5)
    moved_theta = sample_procedural(1, np.random.default_rng([9, 0, 7]), 0.4)[0]
    moved_theta[0] = casual_apose()[0]
    moved, _, _ = _scan(unseen_body, moved_theta, root, 1000, 6)
    explained_still = _explained_fraction(shipped, body, torch.from_numpy(still).float(), 0.04)
    explained_moved = _explained_fraction(shipped, body, torch.from_numpy(moved).float(), 0.04)
    # measured 0.947 (the mean shape, not yet aligned or fitted: the fit's aligned body reaches >= 0.98,
    # test_fit_a_casual_apose_scan_of_an_unseen_identity) and 0.381
    assert explained_moved < 0.6 < 0.9 < explained_still, (explained_still, explained_moved)


def test_bad_clouds_are_refused(shipped):
    with pytest.raises(UserInputError, match="at least 100"):
        prepare_scan(_RNG.random((50, 3)), None, FitConfig(max_points=1000))
    with pytest.raises(UserInputError, match="flat or degenerate"):
        flat = _RNG.random((500, 3))
        flat[:, 2] = 0
        prepare_scan(flat, None, FitConfig(units="m"))
    with pytest.raises(UserInputError, match="across"):
        prepare_scan(_RNG.random((500, 3)) * 0.05, None, FitConfig(units="m"))
    with pytest.raises(UserInputError, match="no unit"):  # 8 units across: neither metres nor centimetres
        prepare_scan(_RNG.random((500, 3)) * 8, None, FitConfig())
    prep = prepare_scan(_RNG.random((6_000_000 // 100, 3)) * 170, None, FitConfig(max_points=2000, remove_supports=False))
    assert prep.info["units"] == "cm" and len(prep.points) == 2000


def test_fit_can_be_cancelled(shipped, unseen_body):
    from latenthuman.core.model.poses import casual_apose

    pts, _, _ = _scan(unseen_body, casual_apose(), [0, 0, 1.0], 500, 3)
    with pytest.raises(Cancelled):
        fit(shipped, pts, None, FitConfig(), progress=lambda done, total, stage: done > 0.05 * total)


def test_track_a_short_sequence(shipped, unseen_body):
    from latenthuman.core.model.poses import casual_apose

    # a walk-like sequence at 30 fps: the left knee bends by 0.15 rad a frame, the elbow too,
    # the body moves forward
    frames, gt_joints = [], []
    T = 6
    for t in range(T):
        theta = casual_apose()
        theta[4] = torch.tensor([0.15 * t, 0.0, 0.0], dtype=torch.float64)
        theta[18] = torch.tensor([0.0, 0.0, -0.12 * t], dtype=torch.float64)
        pts, _, joints = _scan(unseen_body, theta, [0.0, -0.03 * t, 0.95], 1000, 10 + t)
        frames.append(pts + np.random.default_rng(t).normal(scale=0.005, size=pts.shape))
        gt_joints.append(joints)
    frames.insert(2, np.zeros((0, 3)))  # an empty frame: reported as skipped
    res = track(shipped, frames, shipped.mean_code.numpy(), unseen_body.joints.numpy(), TrackConfig(),
                init_theta=casual_apose().numpy(), init_root=np.array([0.0, 0.0, 0.95]))
    assert res.skipped == [2]
    assert res.theta.shape == (T + 1, 24, 3) and res.fps > 0
    from latenthuman.core.model.kinematics import forward_kinematics

    kept = [i for i in range(T + 1) if i != 2]
    fk = forward_kinematics(torch.from_numpy(res.theta[kept]).float(),
                            unseen_body.joints.float()[None].expand(T, -1, -1),
                            torch.from_numpy(res.root[kept]).float())
    mpjpe = np.linalg.norm(fk.joints.numpy() - np.stack(gt_joints), axis=-1).mean()
    assert mpjpe < 0.025, mpjpe  # measured 11.8 mm (the mean shape on an unseen body)
    # the knee bend is followed: the left ankle rises (by 9 cm in the truth)
    rise = float(fk.joints[-1, 7, 2] - fk.joints[0, 7, 2])
    truth = float(gt_joints[-1][7, 2] - gt_joints[0][7, 2])
    assert rise > 0.6 * truth, (rise, truth)


def test_pose_search_finds_an_arbitrary_pose_better_than_the_apose(shipped, unseen_body):
    from latenthuman.core.fitting.scan_prep import inliers
    from latenthuman.core.fitting.search import pose_search
    from latenthuman.core.model.kinematics import forward_kinematics
    from latenthuman.core.model.poses import casual_apose, sample_procedural

    rng = np.random.default_rng([9, 0, 7])
    theta = sample_procedural(1, rng, 0.4)[0]
    theta[0] = torch.tensor([0.0, 0.0, 2.1], dtype=torch.float64)
    pts, _, true_joints = _scan(unseen_body, theta, [0.3, -0.2, 1.0], 1000, 3)
    heading = [Rotation.from_rotvec([0, 0, 2 * np.pi * h / 12]).as_rotvec() for h in range(12)]
    found = pose_search(shipped, pts, heading, inliers(pts).mean(0), samples=512, keep=2)

    def mpjpe(th, root):
        j = forward_kinematics(torch.as_tensor(th)[None].double(), shipped.mean_joints[None].double(),
                               torch.as_tensor(root)[None].double()).joints[0].numpy()
        return float(np.linalg.norm(j - true_joints, axis=1).mean())

    a = casual_apose().numpy().reshape(24, 3).copy()
    a[0] = theta[0].numpy()  # even given the true heading and root, the A-pose is far off
    assert mpjpe(*found[0]) < 0.6 * mpjpe(a, true_joints[0]), (mpjpe(*found[0]), mpjpe(a, true_joints[0]))


def test_pose_search_keeps_its_best_candidate_facing_the_other_way(shipped, unseen_body):
    """Bone capsules barely tell front from back: the search's best candidates can all face one way. Then the best
    one facing the other way comes with them, last, for the fit's race (and, on open scans, its heading check)."""
    from latenthuman.core.fitting.quality import root_axis
    from latenthuman.core.fitting.scan_prep import inliers
    from latenthuman.core.fitting.search import pose_search
    from latenthuman.core.model.poses import casual_apose

    theta = casual_apose().double().reshape(24, 3).clone()
    theta[0] = torch.tensor([0.0, 0.0, 0.4], dtype=torch.float64)
    pts, _, _ = _scan(unseen_body, theta, [0.0, 0.0, 1.0], 1000, 3)
    headings = [Rotation.from_rotvec([0, 0, 0.4 + a]).as_rotvec() for a in (0.0, 0.3, np.pi)]

    def front(found):
        return [root_axis(th[0], (0.0, -1.0, 0.0)) for th, _ in found]

    found = pose_search(shipped, pts, headings, inliers(pts).mean(0), samples=64, keep=2, refine=16, refine_steps=20)
    f = front(found)
    assert len(found) == 3 and all(x @ f[0] > 0 for x in f[:2]) and f[2] @ f[0] < 0, f
    assert len(pose_search(shipped, pts, headings, inliers(pts).mean(0), samples=64, keep=2, refine=16,
                           refine_steps=20, rival=False)) == 2


@pytest.mark.slow
def test_a_dense_scan_seen_from_all_sides_is_not_fitted_backwards(shipped):
    """A dense whole-body cloud (40,000 points, 0.5 mm; bench finetune's dense capture, its fresh person 0's sixth
    scan, an arm raised): every candidate the pose search kept faced backwards, and the fit ended there, 5.2 mm from
    the scan with its feet pointing back (reported good). With the search's best body facing the other way raced
    and, within the search's margin of the winner, fitted to the end beside it: 1.2 mm."""
    from latenthuman.core.evaluation.finetune_bench import CAPTURES, FRESH_SEED
    from latenthuman.core.training.anny import AnnyRig
    from latenthuman.core.training.synthetic_scans import ScanConfig, held_out_body, simulate_scan

    cap = CAPTURES["dense"]
    held = held_out_body(AnnyRig(), 0, n=5, pose="any", seed=FRESH_SEED, rng=np.random.default_rng([FRESH_SEED, 0, 5, 36]))
    pts, _ = simulate_scan(held.vertices, held.body.faces, ScanConfig(views=cap.views, noise_m=cap.noise_m,
                                                                      holes=cap.holes, points=cap.points), held.rng)
    res = fit(shipped, pts, None, FitConfig())
    r = res.report
    assert r["d_s2m_median_m"] < 0.0025 and r["d_m2s_median_m"] < 0.0025, r
    assert r["initial_pose"] == "searched pose" and "heading_check" in r, r


@pytest.mark.slow
def test_fit_an_arbitrary_pose_scan(shipped):
    # bench fit's hardest any-pose body, built as the bench builds it (test identity 19, seed
    # [19, 1, 7]): the pose prior's latent alone cannot reach the pose the search finds (35 mm
    # measured); with per-joint corrections (the default) it fits (1.9 mm). A searched pose beats the aligned
    # A-pose by less than the search's margin here (0.472 against 0.493): the A-pose kept as the short race left
    # it ended 10.4 mm from the scan; the two refined further and judged again (FitConfig.search_tie_steps):
    # 2.0 mm, whichever wins
    from latenthuman.core.training.anny import AnnyRig
    from latenthuman.core.training.identities import test_identities
    from latenthuman.core.training.synthetic_scans import FIT_CONDITIONS, held_out_body, simulate_scan

    held = held_out_body(AnnyRig(), test_identities(3)[1], 1, "any")
    pts, _ = simulate_scan(held.vertices, held.body.faces, FIT_CONDITIONS["any_pose"][1], held.rng)
    hybrid = fit(shipped, pts, None, FitConfig(seed=1))
    assert hybrid.report["pose_space"] == "hybrid" and hybrid.report["initial_pose"] != "A-pose (explained: no search)"
    assert hybrid.report["d_s2m_m"] < 0.006, hybrid.report
    latent = fit(shipped, pts, None, FitConfig(seed=1, pose_space="latent"))
    assert latent.report["d_s2m_m"] > 2 * hybrid.report["d_s2m_m"], (latent.report, hybrid.report)


def test_a_known_person_keeps_their_shape(shipped):
    """FitConfig.person: a scan of a person the model knows (here a training identity) is fitted with
    their own code and skeleton, held near them: the fitted code stays close to theirs (the anyone-fit
    of the same scan lands farther off), the report names them and judges plausibility by the shift.
    An identity the model lacks is one clear error."""
    from latenthuman.core.model.poses import casual_apose
    from latenthuman.core.training.anny import AnnyRig
    from latenthuman.core.training.identities import sample_identity

    k = int(shipped.train_identities[3])
    rig = AnnyRig()
    ident = sample_identity(k, 0, rig.local_change_labels)
    body = rig.canonical(ident.phenotype, ident.local_changes)
    theta = casual_apose(np.random.default_rng(4), jitter=0.05)
    theta[0] = torch.from_numpy(Rotation.from_euler("z", 40, degrees=True).as_rotvec())
    pts, _, _ = _scan(body, theta, [0.1, -0.3, 0.95], 800, 3)
    quick = dict(headings=2, align_steps=15, pose_steps=40, shape_steps=30, joint_steps=40, pose_search=False,
                 batch_points=500)
    code, joints, _ = shipped.person(k)
    known = fit(shipped, pts, None, FitConfig(person=k, **quick), extract_mesh=False)
    anyone = fit(shipped, pts, None, FitConfig(**quick), extract_mesh=False)
    r = known.report
    assert r["person"] == k and r["plausible"] and r["person_shift_relative"] < 0.2, r
    # the report says in millimetres how far the surface moved from the person's own shape; a scan of
    # someone else under their name moves it more
    from latenthuman.core.fitting.fit import shape_gap_m

    assert 0 < r["person_moved_mm"] < 1000 * shape_gap_m(shipped, code, anyone.shape_code, known.joints) + 0.5
    other = shape_gap_m(shipped, code, shipped.train_codes[0], known.joints)
    assert other > 2e-3 and shape_gap_m(shipped, code, code, known.joints) < 2e-4, other
    moved = np.linalg.norm(known.shape_code - code.numpy())
    assert moved < 0.5 * np.linalg.norm(anyone.shape_code - code.numpy()), moved
    assert np.abs(known.joints - joints.numpy()).max() < 0.02
    with pytest.raises(UserInputError, match="not a training identity"):
        fit(shipped, pts, None, FitConfig(person=123_456_789), extract_mesh=False)


def test_a_stage_run_in_pieces_takes_the_same_steps():
    """fit's alignment runs its candidates' stages in two pieces (12 steps, then the survivors' other
    13): with one optimizer throughout, the pieces take exactly the steps of the whole stage (the
    learning rate and the robust scale follow the 25-step schedule, not two short ones)."""
    from latenthuman.core.fitting.stages import run_stage

    target = torch.tensor([0.3, -1.2, 2.0])

    def stage(spans):
        x = torch.zeros(3, requires_grad=True)
        opt = torch.optim.Adam([x], lr=0.05)

        def loss(scale):
            return torch.log1p(((x - target) / scale) ** 2).sum()

        for span in spans:
            run_stage(opt, 25, 0.05, 0.1, 0.015, 0.08, loss, span=span)
        return x.detach()

    whole = stage([None])
    assert torch.equal(stage([(0, 12), (12, 25)]), whole)
    assert not torch.allclose(stage([(0, 12), (0, 13)]), whole)  # two short schedules differ


def test_the_alignment_grid_is_the_rigidly_moved_body(shipped):
    """The alignment's grid (the mean A-pose body sampled once in its own frame) gives the network's
    SDF of the body moved by any rotation and root: within a few millimetres near the surface, the
    right sign everywhere but at the surface itself, a gradient that moves the body onto a point, and
    the distance to its box beyond it."""
    from latenthuman.core.fitting.body import Body, body_sdf, posed_state
    from latenthuman.core.fitting.rigid_grid import RigidBodyGrid, alignment_grid
    from latenthuman.core.model.poses import casual_apose
    from latenthuman.core.rotations import axis_angle_to_matrix

    _, jp = shipped.require_priors()
    with torch.no_grad():
        zj = jp.encode(shipped.mean_joints[None].float())[0][0]
    apose = casual_apose().float()
    grid = alignment_grid(shipped, Body(shipped, "hybrid", np.zeros(3), np.zeros(3), apose, shipped.mean_code, zj))
    assert isinstance(grid, RigidBodyGrid)
    assert alignment_grid(shipped, Body(shipped, "hybrid", np.zeros(3), np.zeros(3), apose, shipped.mean_code, zj)) is grid
    orient, trans = torch.tensor([0.4, -1.9, 0.7]), torch.tensor([0.3, 1.2, -0.5])
    moved = Body(shipped, "hybrid", orient.numpy(), trans.numpy(), apose, shipped.mean_code, zj)
    g = torch.Generator().manual_seed(0)
    with torch.no_grad():
        posed = posed_state(shipped, moved)
        ends = torch.cat([posed[3], posed[4]])
        pts = ends[torch.randint(len(ends), (3000,), generator=g)] + 0.08 * torch.randn(3000, 3, generator=g)
        true = body_sdf(shipped, moved, posed, pts)[0]
        got = grid(pts, axis_angle_to_matrix(orient), trans)
    near = true.abs() < 0.05
    err = (got - true).abs()
    assert near.sum() > 500
    assert float(err[near].median()) < 0.003 and float(err[near].quantile(0.9)) < 0.008
    assert ((got > 0) == (true > 0))[true.abs() > 0.01].float().mean() > 0.99
    # the gradient in the root: the network's (central differences of the moved body) at points 4-10 cm out
    few = pts[(true > 0.04) & (true < 0.10)][:20]
    t = trans.clone().requires_grad_(True)
    grid(few, axis_angle_to_matrix(orient), t).sum().backward()
    with torch.no_grad():
        fd = torch.stack([(body_sdf(shipped, moved, posed_state(shipped, moved, trans=trans + 0.01 * e), few)[0]
                           - body_sdf(shipped, moved, posed_state(shipped, moved, trans=trans - 0.01 * e), few)[0]).sum()
                          / 0.02 for e in torch.eye(3)])
    assert float(torch.nn.functional.cosine_similarity(t.grad, fd, dim=0)) > 0.95, (t.grad, fd)
    far = torch.tensor([[50.0, 0.0, 0.0]])  # beyond the box: its face's value plus the distance to it
    assert 50.0 - float(grid.hi[0]) < float(grid(far, torch.eye(3), torch.zeros(3))) < 50.0 - float(grid.lo[0])


def test_a_stage_holds_what_it_does_not_optimise(shipped):
    """A stage's fixed part of the body (the skeleton while the pose is fitted) is decoded once and
    kept, without a gradient, until its parameter changes; while it is optimised it is decoded anew."""
    from latenthuman.core.fitting.body import Body
    from latenthuman.core.model.poses import casual_apose

    body = Body(shipped, "hybrid", np.zeros(3), np.zeros(3), casual_apose().float(), shipped.mean_code,
                torch.zeros(shipped.require_priors()[1].cfg.latent))
    live = body.joints()
    assert live.requires_grad and body.joints() is not live
    body.z_joint.requires_grad_(False)
    kept = body.joints()
    assert not kept.requires_grad and body.joints() is kept
    with torch.no_grad():
        body.z_joint.add_(0.5)
    changed = body.joints()
    assert changed is not kept and not torch.allclose(changed, kept)
    body.z_joint.requires_grad_(True)
    assert body.joints().requires_grad


@pytest.mark.slow
def test_a_rest_pose_meshs_vertices_fit_standing_up(shipped):
    """An open, noisy photogrammetry mesh in Anny's rest pose (arms out) fitted from its vertices
    alone, as a cloud: the vertices are ~10x denser on the hands and face, and fitted as they came
    the body lay on its side along the arms (36 mm from the points); evened, it stands (z up) and
    fits within a few millimetres, and the report says how many points evening dropped."""
    pytest.importorskip("anny")
    from latenthuman.core.training.anny import AnnyRig
    from latenthuman.core.training.synthetic_scans import held_out_body, open_mesh_scan

    rng = np.random.default_rng([0, 89, 2, 36])
    h = held_out_body(AnnyRig(), 89, n=2, pose="rest", rng=rng)
    v, _ = open_mesh_scan(h.vertices, h.body.faces, 0.15, 0.003, h.rng)
    r = fit(shipped, v, None, FitConfig(threads=1))
    rep = r.report
    assert rep["evened_points"] > 1000 and not rep["poor_fit"], rep["poor_fit_reasons"]
    assert rep["d_s2m_median_m"] < 0.005 and rep["up_axis"][2] > 0.95, (rep["d_s2m_median_m"], rep["up_axis"])
