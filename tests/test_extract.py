"""Mesh extraction: agreement with evaluating every part, completeness, closedness, bad input."""

import numpy as np
import pytest
import torch
import trimesh
from latenthuman.core.errors import UserInputError
from latenthuman.core.evaluation.metrics import mesh_chamfer_l1
from latenthuman.core.model.extract import ExtractConfig, extract
from latenthuman.core.model.network import LatentHumanSDF, ModelConfig
from latenthuman.core.model.skeleton import JOINT_INDEX as J

pytest.importorskip("anny")


@pytest.fixture(scope="module")
def body():
    from latenthuman.core.model.poses import sample_procedural
    from latenthuman.core.training.anny import AnnyRig

    b = AnnyRig().canonical({"age": 0.7})
    return b, sample_procedural(1, np.random.default_rng(11))[0].float()


def _per_part_counts(mesh) -> np.ndarray:
    return np.bincount(mesh.weights.argmax(1), minlength=24)


def _compare(model, code, joints, theta):
    ours = extract(model, code, joints, theta, cfg=ExtractConfig(resolution=128))
    # the reference: every part at every point of MISE's (looser) narrow band
    every = extract(model, code, joints, theta, cfg=ExtractConfig(resolution=128, candidates=24, narrow_band="mise"))
    chamfer = mesh_chamfer_l1(ours.vertices, ours.faces, every.vertices, every.faces, count=50_000)
    return ours, every, chamfer


def test_ours_matches_every_part_on_the_shipped_model(shipped, body):
    b, theta = body
    ours, every, chamfer = _compare(shipped.sdf, shipped.mean_code, b.joints.float(), theta)
    assert chamfer <= 0.5e-3, chamfer
    assert ours.stats["evaluations"] * 12 < every.stats["evaluations"]  # measured 18x at 128^3
    c_ours, c_all = _per_part_counts(ours), _per_part_counts(every)
    assert (np.abs(c_ours - c_all) <= np.maximum(0.02 * c_all, 3)).all()
    for part in ("left_hand", "right_hand", "left_foot", "right_foot", "head"):
        assert c_ours[J[part]] > 20, f"{part} is missing from the mesh"
    # a closed SDF gives a closed mesh, with outward normals and unit-sum part weights
    tm = trimesh.Trimesh(ours.vertices, ours.faces, process=False)
    assert tm.is_watertight and tm.volume > 0.03
    np.testing.assert_allclose(ours.weights.sum(1), 1.0, atol=1e-5)
    centre = ours.vertices.mean(0)
    assert ((ours.vertices - centre) * ours.normals).sum(1).mean() > 0


def test_ours_matches_every_part_on_a_random_network(body):
    b, theta = body
    torch.manual_seed(0)
    model = LatentHumanSDF(ModelConfig())
    model.part_radius.fill_(0.06)
    model.eval()
    ours, every, chamfer = _compare(model, torch.zeros(64), b.joints.float(), theta)
    assert chamfer <= 0.5e-3, chamfer
    assert len(ours.faces) > 1000


def test_the_grown_band_finds_the_same_surface_as_mise(shipped, body):
    # every part at every point under both rules: only the choice of points differs
    b, theta = body
    cfg = {"resolution": 128, "candidates": 24}
    grown = extract(shipped.sdf, shipped.mean_code, b.joints.float(), theta, cfg=ExtractConfig(**cfg))
    mise = extract(shipped.sdf, shipped.mean_code, b.joints.float(), theta, cfg=ExtractConfig(**cfg, narrow_band="mise"))
    np.testing.assert_array_equal(grown.faces, mise.faces)
    np.testing.assert_allclose(grown.vertices, mise.vertices, atol=1e-6)
    np.testing.assert_allclose(grown.weights, mise.weights, atol=1e-5)
    assert grown.stats["evaluations"] * 1.3 < mise.stats["evaluations"]  # measured 1.5x (this body), 1.7x (bench)
    with pytest.raises(UserInputError, match="narrow band"):
        extract(shipped.sdf, shipped.mean_code, b.joints.float(), theta, cfg=ExtractConfig(narrow_band="dense"))


def test_extraction_is_deterministic_and_canonical_pose_works(shipped, body):
    b, theta = body
    a = extract(shipped.sdf, shipped.mean_code, b.joints.float(), theta, cfg=ExtractConfig(resolution=64))
    c = extract(shipped.sdf, shipped.mean_code, b.joints.float(), theta, cfg=ExtractConfig(resolution=64))
    np.testing.assert_array_equal(a.vertices, c.vertices)
    np.testing.assert_array_equal(a.faces, c.faces)
    t = extract(shipped.sdf, shipped.mean_code, b.joints.float(), torch.zeros(24, 3), cfg=ExtractConfig(resolution=64))
    # canonical T-pose: the hands are far out along +-X
    hands = t.vertices[t.weights.argmax(1) == J["left_hand"]]
    assert hands[:, 0].mean() > 0.6


def test_bad_input_is_refused(shipped, body):
    b, theta = body
    with pytest.raises(UserInputError, match="resolution"):
        extract(shipped.sdf, shipped.mean_code, b.joints, theta, cfg=ExtractConfig(resolution=8))
    with pytest.raises(UserInputError, match="resolution"):
        extract(shipped.sdf, shipped.mean_code, b.joints, theta, cfg=ExtractConfig(resolution=2048))
    with pytest.raises(UserInputError, match="NaN"):
        extract(shipped.sdf, torch.full((64,), float("nan")), b.joints, theta)
    with pytest.raises(UserInputError, match="64 values"):
        extract(shipped.sdf, torch.zeros(10), b.joints, theta)
    empty = LatentHumanSDF(ModelConfig())
    with torch.no_grad():
        empty.mlps.b[-1].fill_(50.0)  # positive everywhere: no surface
    with pytest.raises(UserInputError, match="no zero crossing"):
        extract(empty, torch.zeros(64), b.joints, theta, cfg=ExtractConfig(resolution=32))
    full = LatentHumanSDF(ModelConfig())
    with torch.no_grad():
        full.mlps.b[-1].fill_(-50.0)
        for v in full.mlps.v:
            v.mul_(1e-6)
    with pytest.raises(UserInputError, match="no zero crossing"):
        extract(full, torch.zeros(64), b.joints, theta, cfg=ExtractConfig(resolution=32))


@pytest.mark.slow
def test_ours_matches_dense_every_part_at_128(shipped, body):
    b, theta = body
    ours = extract(shipped.sdf, shipped.mean_code, b.joints.float(), theta, cfg=ExtractConfig(resolution=128))
    dense = extract(shipped.sdf, shipped.mean_code, b.joints.float(), theta,
                    cfg=ExtractConfig(resolution=128, candidates=24, dense=True))
    assert mesh_chamfer_l1(ours.vertices, ours.faces, dense.vertices, dense.faces, count=50_000) <= 0.5e-3


def test_sparse_narrow_band_helpers_match_dense_masks():
    """The finer levels look only at cells near the coarse surface (extract's sparse band): the
    helpers agree with dense references on random grids."""
    from latenthuman.core.model import sparse_grid as ex

    g = torch.Generator().manual_seed(0)
    values = torch.randn(9, 7, 8, generator=g) * 0.3
    th = 0.2
    # dense reference: a sign change or any corner within th
    corners = torch.stack([values[a:a + 8, b:b + 6, c:c + 7] for a, b, c in np.ndindex(2, 2, 2)])
    want = ((corners > 0).any(0) & (corners <= 0).any(0)) | (corners.abs().amin(0) < th)
    assert torch.equal(ex.near_or_crossing(values, th), want)
    assert torch.equal(ex.near_or_crossing(values, 0.0), (corners > 0).any(0) & (corners <= 0).any(0))
    cells = ex.ravel(want.nonzero(), values.shape)  # cell sets are linear indices into the points' grid
    flat = values.reshape(-1)
    cv = ex.values_at_corners(flat, cells, values.shape)
    assert torch.equal(cv, corners.reshape(8, -1).T[ex.ravel(want.nonzero(), (8, 6, 7))])
    assert torch.equal(ex.crossing_cells(cv), ((corners > 0).any(0) & (corners <= 0).any(0))[want])
    pts = torch.tensor([[0, 0, 0], [3, 4, 5], [8, 6, 7], [8, 0, 3]])
    touching = ex.touching_cells(pts, ex.ravel(pts, values.shape), values.shape)
    dense = torch.zeros(8, 6, 7, dtype=torch.bool)
    for p in pts.tolist():
        for o in np.ndindex(2, 2, 2):
            c = [p[i] - o[i] for i in range(3)]
            if all(0 <= c[i] < dense.shape[i] for i in range(3)):
                dense[tuple(c)] = True
    assert torch.equal(ex.unravel(touching, values.shape), dense.nonzero())
    pts_of = ex.unravel(ex.corners(touching, values.shape), values.shape)
    assert len(pts_of) == len({tuple(x) for x in pts_of.tolist()}) and {(3, 4, 5)} <= {tuple(x) for x in pts_of.tolist()}
    fine_shape = (17, 13, 15)
    fine = ex.unravel(ex.fine_cells(torch.tensor([[1, 2, 3]]), fine_shape), fine_shape)
    assert sorted(map(tuple, fine.tolist())) == [(2 + a, 4 + b, 6 + c) for a, b, c in np.ndindex(2, 2, 2)]
    # the dense helpers: the cells' corner range (two poolings) and the trilinear upsampling
    pool = torch.nn.functional.max_pool3d
    lo, hi = ex.cell_range(values)
    assert torch.equal(hi, pool(values[None, None], 2, stride=1)[0, 0])
    assert torch.equal(lo, -pool(-values[None, None], 2, stride=1)[0, 0])
    up = torch.nn.functional.interpolate(values[None, None], size=fine_shape, mode="trilinear", align_corners=True)
    assert torch.allclose(ex.upsample(values), up[0, 0], atol=1e-6, rtol=0)


def test_every_crossing_cell_is_meshed(shipped, body):
    """The marching-cubes mask marks every corner of every crossing cell: the mesh equals marching
    cubes without a mask on the same grid values."""
    from skimage import measure

    b, theta = body
    cfg = ExtractConfig(resolution=64, largest_component=False)
    captured = {}
    real = measure.marching_cubes

    def spy(vol, **kw):
        captured["vol"] = vol
        return real(vol, **kw)

    measure.marching_cubes = spy
    try:
        ours = extract(shipped.sdf, shipped.mean_code, b.joints, theta, cfg=cfg)
    finally:
        measure.marching_cubes = real
    unmasked = real(captured["vol"], level=0.0)[0]
    assert len(ours.vertices) == len(unmasked)
