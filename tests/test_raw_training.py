"""Training and fine-tuning on raw, non-watertight scans (paper section 3.3; core.training.raw_data,
import_scans, finetune): the three commands on a tiny raw dataset made here."""

import json
import subprocess
import sys

import numpy as np
import pytest
import torch


def cli(*args, timeout=900):
    return subprocess.run([sys.executable, "-m", "latenthuman", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout)


def test_raw_supervision_has_the_papers_inputs_and_no_signed_distance():
    from latenthuman.core.training.raw_data import estimate_normals, is_raw, raw_supervision
    from latenthuman.core.training.sdf_samples import SamplingConfig

    rng = np.random.default_rng(0)
    # a holed sphere of radius 10 cm (a one-sided, open cloud), weights on two "parts" by height
    p = rng.normal(size=(3000, 3))
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    p = p[p[:, 2] < 0.7] * 0.1
    n = estimate_normals(p, reference=p)  # turned outward by the reference
    assert np.mean(np.abs((n * p / 0.1).sum(1))) > 0.98 and (n * p).sum(1).min() > 0
    w = np.zeros((len(p), 24))
    w[:, 0] = p[:, 2] < 0
    w[:, 3] = 1 - w[:, 0]
    sup = raw_supervision(p, n, w, SamplingConfig(surface_points=500, box_points=48), rng)
    assert sup["surf_points"].shape == (500, 3) and sup["box_points"].shape == (48, 3)
    assert np.isnan(sup["near_sdf"]).all() and np.isnan(sup["box_sdf"]).all()
    assert set(np.unique(sup["box_parts"])) == {0, 3}  # the parts the scan has share the boxes
    assert is_raw({k: v[None] for k, v in sup.items()}).all()
    # a scan with fewer points than M gives every point before repeating any (drawing M with
    # replacement would leave e^-1 of a scan of M points out)
    small = raw_supervision(p[:300], n[:300], w[:300], SamplingConfig(surface_points=500, box_points=48), rng)
    rows = {tuple(x) for x in small["surf_points"].round(6).tolist()}
    assert len(rows) == 300


@pytest.fixture(scope="module")
def scans(tmp_path_factory):
    """Raw scans as a studio has them: three of one person (depth views, holes, noise, in mm, PLY and
    NPY) and a broken file among them, one of another."""
    pytest.importorskip("anny")
    import trimesh
    from latenthuman.core.training.anny import AnnyRig
    from latenthuman.core.training.synthetic_scans import ScanConfig, held_out_body, simulate_scan

    d = tmp_path_factory.mktemp("scans")
    (d / "anna").mkdir()
    rig = AnnyRig()
    cfg = ScanConfig(views=3, noise_m=0.002, holes=2, points=6000)
    for i, (identity, where) in enumerate(((0, "anna/a.ply"), (0, "anna/b.npy"), (0, "anna/d.npy"), (1, "ben.ply"))):
        h = held_out_body(rig, identity, n=i, rng=np.random.default_rng(i))
        pts, nrm = simulate_scan(h.vertices, h.body.faces, cfg, h.rng)
        if where.endswith(".npy"):
            np.save(d / where, pts * 1000)
        else:
            trimesh.PointCloud(pts * 1000).export(d / where)
    (d / "anna" / "c.ply").write_bytes(b"ply\nformat nonsense\n")
    return d


@pytest.fixture(scope="module")
def imported(scans, tmp_path_factory):
    out = tmp_path_factory.mktemp("raw") / "studio"
    r = cli("data", "import-scans", scans, "--out", out, "--surface-points", 1000, "--box-points", 240)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-3000:]
    return out, r


@pytest.mark.slow
def test_import_scans_fits_each_scan_and_skips_the_broken_one(imported):
    out, r = imported
    m = json.loads((out / "manifest.json").read_text())
    assert m["supervision"] == "raw" and m["samples"] == 3 and m["complete"]
    assert [s["source"] for s in m["skipped"]] == ["anna/c.ply"] and "skipped anna/c.ply" in r.stderr
    assert sorted(m["identities"]) == ["anna", "ben"] and m["identities"]["anna"]["scans"] == 2
    # anna's last imported scan (not the broken one) is kept aside to judge the fine-tune; ben has one scan
    assert [s["source"] for s in m["aside"]] == ["anna/d.npy"] and "1 kept aside" in r.stdout
    assert m["identities"]["anna"]["aside"] == 1 and m["identities"]["ben"]["aside"] == 0
    assert all(s["fit_d_s2m_m"] < 0.01 for s in m["shards"]), m["shards"]
    with np.load(out / m["shards"][0]["file"]) as z:
        assert np.isnan(z["near_sdf"]).all() and z["surf_points"].shape == (1, 1000, 3)
        assert np.abs(z["theta"][0, 0]).max() == 0  # the dataset's root placement
        # the scan in metres around the fitted skeleton (it was in millimetres)
        assert 1.2 < np.ptp(z["surf_points"][0, :, 2]) < 2.1
    # resumed: nothing is fitted again
    r2 = cli("data", "import-scans", m["params"]["import"]["folder"], "--out", out, "--surface-points", 1000, "--box-points", 240)
    assert r2.returncode == 0 and "fitted at" not in r2.stderr, r2.stderr[-1000:]


@pytest.mark.slow
def test_training_on_raw_data_uses_only_the_losses_it_allows(imported, tiny_dataset, tmp_path):
    from latenthuman.core.model.checkpoint import load_checkpoint

    out, _ = imported
    cfg = tmp_path / "raw.json"
    cfg.write_text(json.dumps({"data": str(out), "steps": 3, "bodies_per_step": 2, "surface_per_body": 50,
                               "near_per_body": 30, "box_per_body": 20, "far_parts": 2, "threads": 1}))
    r = cli("train", "--config", cfg, "--out", tmp_path / "run")
    assert r.returncode == 0, r.stderr[-2000:]
    _, header = load_checkpoint(tmp_path / "run" / "latenthuman.safetensors")
    sup = header["supervision"]
    assert sup["kind"] == "raw" and sup["raw_samples"] == 3 and sup["watertight_samples"] == 0
    assert "sdf" not in sup["losses"] and {"manifold", "normal", "eikonal", "non_manifold", "one_sided"} <= set(sup["losses"])
    # raw and Anny data mix when their point counts agree, and say why not when they do not
    r = cli("train", "--config", cfg, "--out", tmp_path / "mixed", "--data", f"{out},{tiny_dataset}")
    assert r.returncode == 0, r.stderr[-2000:]
    assert load_checkpoint(tmp_path / "mixed" / "latenthuman.safetensors")[1]["supervision"]["kind"] == "mixed"
    other = tmp_path / "other"
    assert cli("data", "build", "--out", other, "--identities", 1, "--poses-per-identity", 1, "--surface-points", 500,
               "--box-points", 240).returncode == 0
    r = cli("train", "--config", cfg, "--out", tmp_path / "bad", "--data", f"{out},{other}")
    assert r.returncode == 1 and "cannot be mixed" in r.stderr and "Traceback" not in r.stderr, r.stderr[-1000:]


@pytest.mark.slow
def test_finetune_adds_the_new_people_and_loads_everywhere(imported, shipped, tmp_path):
    from latenthuman.core.model.bundle import ModelBundle

    out, _ = imported
    model = tmp_path / "studio.safetensors"
    r = cli("finetune", "--data", out, "--out", model, "--steps", 4, "--threads", 1)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "fine-tuned 2 identities" in r.stdout and "raw" in r.stdout
    assert "held-out scans (1)" in r.stdout and "kept the base" not in r.stdout  # 4 steps: the codes alone
    assert "anna = 1000000" in r.stdout and "--person ID" in r.stdout  # how to fit them next
    b = ModelBundle.load(model)
    assert len(b.train_codes) == len(shipped.train_codes) + 2 and b.train_joints.shape[0] == len(b.train_codes)
    assert b.pose_prior is not None and b.joint_prior is not None  # a complete model, as the shipped one
    assert b.header["finetune"]["supervision"]["kind"] == "raw"
    assert b.header["finetune"]["anchored_points"] > 0  # where the three views saw nothing, the base model holds
    assert b.header["finetune"]["tangent_points"] > 0  # near the scans, the distance to their tangent planes
    anna = b.identity_code(1_000_000)
    assert not np.allclose(anna.numpy(), shipped.mean_code.numpy())  # started from the scans' fits
    code, joints, latent = b.person(1_000_000)  # what fit --person starts from
    assert torch.equal(code, anna) and joints.shape == (24, 3) and latent.shape == (b.joint_prior.cfg.latent,)
    # every command loads it: a body of the new person, written as a code file
    r = cli("codes", "--checkpoint", model, "--identity", 1_000_000, "--out", tmp_path / "anna.npz")
    assert r.returncode == 0, r.stderr[-1000:]
    # resumable: a second run with more steps continues from the state beside the output
    r = cli("finetune", "--data", out, "--out", model, "--steps", 6, "--threads", 1)
    assert r.returncode == 0 and "for 6 steps" in r.stdout, r.stdout + r.stderr[-1000:]


def test_tangent_plane_targets_are_the_signed_distance_near_the_scan():
    """finetune's near-point targets (Hoppe et al.'s distance to the scan's tangent planes, averaged
    over the nearest points) on a noisy, holed sphere: within half a millimetre (median) of the true
    signed distance near the scan, and none beyond the hole's edge."""
    from types import SimpleNamespace

    from latenthuman.core.training.finetune import tangent_targets

    rng = np.random.default_rng(3)
    r = 0.1
    d = rng.normal(size=(6000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    d = d[d[:, 2] < 0.8]  # a hole at the top
    pts = d * r + rng.normal(scale=0.001, size=(len(d), 1)) * d  # 1 mm noise
    near_dir = rng.normal(size=(3000, 3))
    near_dir /= np.linalg.norm(near_dir, axis=1, keepdims=True)
    near = near_dir * (r + rng.normal(scale=0.01, size=(3000, 1)))
    t = {"surf_points": torch.from_numpy(pts[None]).float(), "surf_normals": torch.from_numpy(d[None]).float(),
         "near_points": torch.from_numpy(near[None]).float(), "near_sdf": torch.full((1, 3000), float("nan"))}
    count = tangent_targets(SimpleNamespace(t=t, raw=np.array([True])), 0.005)
    got = t["near_sdf"][0].numpy()
    has = np.isfinite(got)
    assert count == has.sum() and 0.2 * 3000 < count < 0.6 * 3000  # |offset| within ~5 mm, outside the hole
    true = np.linalg.norm(near, axis=1) - r
    assert np.median(np.abs(got[has] - true[has])) < 5e-4 and np.abs(got[has] - true[has]).max() < 2.5e-3
    assert not has[near_dir[:, 2] > 0.9].any()  # over the hole: no scan point near, no target


def test_the_held_out_judge_keeps_the_best_state_and_the_base_network_when_training_hurts(shipped, tmp_path):
    """The fine-tune's judge (core.training.held_out) on a real network: a held-out scan of a known
    body scores low with the true network, higher with a damaged one; a network that only got worse
    after the codes phase is thrown away (the base network kept, and said), one that got better is
    kept; the run stops after ``patience`` scores without progress; a resumed judge remembers."""
    import copy
    from types import SimpleNamespace

    from latenthuman.core.model.network import LatentHumanSDF
    from latenthuman.core.model.posed_sdf import BodyEvaluator
    from latenthuman.core.training.held_out import HeldOutJudge

    code, joints = shipped.train_codes[3], shipped.train_joints[3]
    theta = torch.zeros(24, 3)
    pts = BodyEvaluator(shipped.sdf, code, joints, theta).surface_points()
    aside = [{"identity": np.int32(7), "surf_points": pts.numpy(), "joints": joints.numpy(), "theta": theta.numpy()}]

    def network(damage: float):
        net = LatentHumanSDF(shipped.sdf.cfg)
        net.load_state_dict(copy.deepcopy(shipped.sdf.state_dict()))
        with torch.no_grad():
            for p in net.parameters():
                p.add_(damage * torch.randn(p.shape, generator=torch.Generator().manual_seed(p.numel())))
        return net

    run = SimpleNamespace(step=0, cfg=SimpleNamespace(steps=60), model=network(0.0), codes=code[None].clone())
    judge = HeldOutJudge(aside, np.array([7]), every=10, frozen_steps=10, patience=2, state_dir=tmp_path / "a")
    stops = []
    for step, damage in ((0, 0.0), (10, 0.0), (20, 0.02), (30, 0.04), (40, 0.08)):
        run.step, run.model = step, network(damage)
        stops.append(judge(run))
    assert stops == [False, False, False, True, True]  # two scores after the best without a better one
    h = {s: v[0] for s, v in judge.history}
    assert h[0] < 0.002 and h[20] > h[10] and h[30] > h[20]  # on the surface: ~0; the damage shows
    chosen, why = judge.choose()
    assert chosen["step"] <= 10 and why and "kept the base model's network" in why
    assert all(torch.equal(chosen["model"][k], v) for k, v in shipped.sdf.state_dict().items())
    # resumed: the history and the best state come back from the state folder
    again = HeldOutJudge(aside, np.array([7]), every=10, frozen_steps=10, patience=2, state_dir=tmp_path / "a")
    assert len(again.history) == 5 and again.choose()[0]["step"] == chosen["step"]

    # a network that starts damaged and is mended after the codes phase: the mended one is kept
    judge = HeldOutJudge(aside, np.array([7]), every=10, frozen_steps=10, patience=2, state_dir=tmp_path / "b")
    for step, damage in ((0, 0.04), (10, 0.04), (20, 0.01), (30, 0.0)):
        run.step, run.model = step, network(damage)
        assert not judge(run)
    chosen, why = judge.choose()
    assert chosen["step"] == 30 and why is None
    assert judge.report()["chosen_mm"] < judge.report()["start_mm"]


def test_an_open_mesh_scan_misses_patches_and_is_noisy():
    """The benchmark's photogrammetry meshes (core.training.synthetic_scans.open_mesh_scan): 15 % of
    the triangles gone in patches (the rest still in one piece mostly), no unreferenced vertex, the
    vertices moved by the asked noise."""
    import trimesh
    from latenthuman.core.training.synthetic_scans import open_mesh_scan

    sphere = trimesh.creation.icosphere(subdivisions=5, radius=0.3)
    v, f = open_mesh_scan(sphere.vertices, sphere.faces, 0.15, 0.003, np.random.default_rng(0))
    assert 0.15 <= 1 - len(f) / len(sphere.faces) < 0.25
    assert f.max() == len(v) - 1 and len(np.unique(f)) == len(v)
    r = np.linalg.norm(v, axis=1) - 0.3
    assert abs(r.std() - 0.003) < 3e-4 and abs(r.mean()) < 3e-4  # a vertex moves 3 mm along any axis
    mesh = trimesh.Trimesh(v, f, process=False)
    assert not mesh.is_watertight and len(mesh.split(only_watertight=False)) < 10  # patches, not confetti


def test_the_import_keeps_each_persons_last_imported_scan_aside():
    """set_aside: of a person with three or more imported scans the last imported one (never a
    skipped file) moves to the manifest's aside list; two scans keep none; asking again moves no more."""
    from latenthuman.core.training.import_scans import set_aside

    shards = [{"source": f"anna/{i}.ply", "identity": 1} for i in range(3)] + \
        [{"source": f"ben/{i}.ply", "identity": 2} for i in range(2)]
    m = {"shards": list(shards), "aside": [], "skipped": [{"source": "anna/9.ply"}]}
    moved = set_aside(m, 1)
    assert [s["source"] for s in moved] == ["anna/2.ply"] and m["aside"] == moved
    assert [s["source"] for s in m["shards"]] == ["anna/0.ply", "anna/1.ply", "ben/0.ply", "ben/1.ply"]
    assert set_aside(m, 1) == [] and set_aside(m, 0) == []


def test_the_finetune_benchmarks_halves_each_hold_every_capture_kind_and_both_kinds_of_people():
    """bench finetune's design (core.evaluation.finetune_bench): settings are chosen on one half and
    reported on the other, so each half must hold every capture kind, test-split identities and
    freshly drawn people, none in both; the summary's worst person is the one with the largest change."""
    from latenthuman.core.errors import UserInputError
    from latenthuman.core.evaluation.finetune_bench import CAPTURES, FRESH_SEED, people, summary

    tune, report = people("tune"), people("report")
    assert not {p.label for p in tune} & {p.label for p in report} and len(people("all")) == len(tune) + len(report)
    for half in (tune, report):
        assert {p.capture for p in half} == set(CAPTURES) and {p.seed for p in half} == {0, FRESH_SEED}
        assert all(p.index % 10 == 9 for p in half if p.seed == 0)  # test-split identities only
    assert CAPTURES["mesh"].mesh and CAPTURES["mesh"].noise_m == 0.003 and CAPTURES["mesh"].missing == 0.15
    with pytest.raises(UserInputError, match="unknown people"):
        people(labels=["nobody"])
    rows = [{"person": "a", "capture": "mesh", "base_mm": 2.0, "finetuned_mm": 1.5, "change": -0.25},
            {"person": "b", "capture": "depth", "base_mm": 2.0, "finetuned_mm": 2.1, "change": 0.05}]
    s = summary(rows)
    assert s["worst_person"] == "b" and abs(s["mean_change"] + 0.1) < 1e-12 and set(s["captures"]) == {"mesh", "depth"}


def test_a_failed_fit_is_told_from_a_good_one_and_from_loose_clothes():
    """import-scans' rule (failed_fit): a good fit's points lie ~2 mm from the body, a person in a coat
    has most points 1-3 cm off but the face and hands close, a fit lying on its side is off everywhere
    (measured: 34.8 mm median, 8.7 mm its closest quarter)."""
    from latenthuman.core.training.import_scans import failed_fit

    rng = np.random.default_rng(0)
    good = np.abs(rng.normal(scale=0.0025, size=5000))
    coat = np.concatenate([np.abs(rng.normal(scale=0.002, size=1500)), rng.uniform(0.01, 0.03, size=3500)])
    lying = np.concatenate([rng.uniform(0.0, 0.009, size=1300), rng.uniform(0.02, 0.08, size=3700)])
    assert failed_fit(good) is None and failed_fit(coat) is None
    why = failed_fit(lying)
    assert why and "median" in why and "closest quarter" in why
