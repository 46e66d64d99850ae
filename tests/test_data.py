"""Shapes, poses, supervision sampling and the dataset build (issue: training data)."""

import json
import subprocess
import sys

import numpy as np
import pytest
import torch
from latenthuman.core.model import poses
from latenthuman.core.model.skeleton import JOINT_INDEX as J
from latenthuman.core.training import identities as shapes
from latenthuman.core.training.sdf_samples import SamplingConfig, sample_body

pytest.importorskip("anny")


def test_identity_splits_are_disjoint_and_every_tenth_is_held_out():
    train, test = set(shapes.train_identities(200)), set(shapes.test_identities(20))
    assert not train & test
    assert all(k % 10 == 9 for k in test) and len(test) == 20


def test_identities_are_deterministic_and_adults_by_default():
    a = shapes.sample_identity(3, 7, ["x", "y", "z"])
    b = shapes.sample_identity(3, 7, ["x", "y", "z"])
    c = shapes.sample_identity(4, 7, ["x", "y", "z"])
    assert a == b and a.phenotype != c.phenotype
    ages = [shapes.sample_identity(k, 0, []).age_years for k in range(30)]
    assert min(ages) >= 18
    kids = [shapes.sample_identity(k, 0, [], children=True).age_years for k in range(60)]
    assert min(kids) < 18


def test_procedural_poses_stay_in_limits_and_vary():
    theta = poses.sample_procedural(200, np.random.default_rng(1))
    assert theta.shape == (200, 24, 3)
    assert torch.allclose(theta[:, 0], torch.zeros(200, 3, dtype=theta.dtype))
    clipped = poses.clip_to_limits(theta)
    np.testing.assert_allclose(clipped.numpy(), theta.numpy(), atol=1e-6)
    assert theta[:, J["left_knee"]].std(0).max() > 0.2
    apose = poses.casual_apose()
    assert apose[J["left_shoulder"]].norm() > 0.5


@pytest.fixture(scope="module")
def posed_body():
    from latenthuman.core.training.anny import AnnyRig

    body = AnnyRig().canonical({"age": 0.6})
    verts, _ = body.pose(poses.sample_procedural(1, np.random.default_rng(2))[0])
    return verts[0].numpy(), body


def test_supervision_sampling(posed_body):
    from latenthuman.core.geometry import signed_distance

    verts, body = posed_body
    cfg = SamplingConfig(surface_points=2000, box_points=240)
    s = sample_body(verts, body.faces, body.weights.numpy(), cfg, np.random.default_rng(0))
    assert s["surf_points"].shape == (2000, 3) and s["box_points"].shape == (240, 3)
    # surface points lie on the mesh; normals are unit and point outwards
    assert np.abs(signed_distance(s["surf_points"], verts, body.faces)).max() < 1e-5
    np.testing.assert_allclose(np.linalg.norm(s["surf_normals"], axis=1), 1.0, atol=1e-5)
    out = s["surf_points"] + 0.002 * s["surf_normals"]
    assert (signed_distance(out, verts, body.faces) > 0).mean() > 0.97
    # top-2 weights are sorted, labels differ where the second weight is non-zero
    assert (s["surf_weights"][:, 0] >= s["surf_weights"][:, 1]).all()
    both = s["surf_weights"][:, 1] > 0
    assert (s["surf_parts"][both, 0] != s["surf_parts"][both, 1]).all()
    # near points: the exact SDF has the sign of the normal offset for small offsets
    assert np.abs(s["near_sdf"]).mean() < 0.02
    assert set(np.unique(s["box_parts"])) == set(range(24))
    assert (s["box_sdf"] > 0).any() and (s["box_sdf"] < 0).any()


def _build(out, *extra):
    cmd = [sys.executable, "-m", "latenthuman", "data", "build", "--out", str(out), "--identities", "2",
           "--poses-per-identity", "2", "--surface-points", "500", "--box-points", "96", "--samples-per-shard", "3",
           *extra]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=600)


@pytest.mark.slow  # ~40 s of two builds and a resume (make test-all)
def test_data_build_is_deterministic_and_resumable(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    r = _build(a)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "samples/s" in r.stdout
    manifest = json.loads((a / "manifest.json").read_text())
    assert manifest["complete"] and manifest["samples"] == 4 and len(manifest["shards"]) == 2
    # interrupt: drop the last shard from the manifest, then resume into the same folder
    r = _build(b)
    assert r.returncode == 0
    mb = json.loads((b / "manifest.json").read_text())
    (b / mb["shards"][-1]["file"]).unlink()
    mb["shards"] = mb["shards"][:-1]
    mb["complete"] = False
    (b / "manifest.json").write_text(json.dumps(mb))
    r = _build(b)
    assert r.returncode == 0 and "made 1 " in r.stdout
    for shard in manifest["shards"]:
        za, zb = np.load(a / shard["file"]), np.load(b / shard["file"])
        assert za.files == zb.files
        for k in za.files:
            np.testing.assert_array_equal(za[k], zb[k])
    # a build with other parameters into the same folder is refused
    r = _build(a, "--seed", "5")
    assert r.returncode == 1 and "other parameters" in r.stderr
    # data show renders a picture
    png = tmp_path / "show.png"
    r = subprocess.run([sys.executable, "-m", "latenthuman", "data", "show", str(a), "--index", "1", "--out", str(png)],
                       capture_output=True, text=True)
    assert r.returncode == 0 and png.stat().st_size > 10_000


def test_data_build_refuses_unwritable_output(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    r = _build(blocker / "sub")
    assert r.returncode == 1
    assert "cannot write" in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_raw_scan_simulation(posed_body):
    from latenthuman.core.geometry import signed_distance
    from latenthuman.core.training.synthetic_scans import ScanConfig, simulate_scan

    verts, body = posed_body
    rng = np.random.default_rng(3)
    full, _ = simulate_scan(verts, body.faces, ScanConfig(points=3000), rng)
    view, view_n = simulate_scan(verts, body.faces, ScanConfig(views=1, points=3000), rng)
    # one depth view sees one side: its points face the camera, and it misses about half the body
    d_full = np.abs(signed_distance(full, verts, body.faces))
    assert d_full.max() < 1e-4 and len(full) == 3000
    from scipy.spatial import cKDTree

    covered = cKDTree(view).query(full)[0] < 0.03
    assert 0.25 < covered.mean() < 0.8
    clothed, _ = simulate_scan(verts, body.faces, ScanConfig(points=2000, clothing_m=0.02), rng)
    s = signed_distance(clothed, verts, body.faces)
    # offsets go outward, up to 2 cm (a few land inside another part where the body folds)
    assert (s > -1e-4).mean() > 0.95 and 0.005 < np.median(s) < 0.02
    noisy, _ = simulate_scan(verts, body.faces, ScanConfig(points=2000, outliers=0.05, holes=3), rng)
    assert len(noisy) == 2100
    assert (np.abs(signed_distance(noisy, verts, body.faces)) > 0.05).sum() >= 50  # the outliers are off the body
