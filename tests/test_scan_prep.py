"""Preparing real scans (core.fitting.scan_prep, core.model.shape_space): scale by human size, depth-sensor
clouds, floors and props, free space, plausibility. Fast and bpy-free."""

import numpy as np
import pytest
import torch
from latenthuman.core.errors import UserInputError
from latenthuman.core.fitting.scan_prep import (
    PreparedScan,
    detect_scale,
    free_space_points,
    surface_samples,
    view_silhouette,
)
from latenthuman.core.fitting.sensor import sensor_viewpoint
from latenthuman.core.fitting.supports import remove_supports
from latenthuman.core.io.scans import read_scan, write_pcd


def _capsule_person(rng: np.random.Generator, n: int = 6000) -> np.ndarray:
    """Points on a crude standing person 1.75 m tall (trunk, head, legs, arms as capsules), feet at z = 0."""
    segs = [((0, 0, 0.9), (0, 0, 1.45), 0.15), ((0, 0, 1.55), (0, 0, 1.72), 0.1),
            ((-0.1, 0, 0.05), (-0.1, 0, 0.9), 0.07), ((0.1, 0, 0.05), (0.1, 0, 0.9), 0.07),
            ((-0.2, 0, 1.4), (-0.45, 0, 0.95), 0.045), ((0.2, 0, 1.4), (0.45, 0, 0.95), 0.045)]
    out = []
    for a, b, r in segs:
        a, b = np.array(a), np.array(b)
        t = rng.random(n // len(segs))[:, None]
        d = rng.normal(size=(len(t), 3))
        axis = (b - a) / np.linalg.norm(b - a)
        d -= (d @ axis)[:, None] * axis
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        out.append(a + t * (b - a) + r * d)
    return np.concatenate(out)


def _box_surface(lo, hi, rng, per_m2: float = 8000) -> np.ndarray:
    lo, hi = np.array(lo, float), np.array(hi, float)
    out = []
    for axis in range(3):
        for side in (lo[axis], hi[axis]):
            other = [i for i in range(3) if i != axis]
            area = np.prod(hi[other] - lo[other])
            p = rng.uniform(lo, hi, size=(int(area * per_m2), 3))
            p[:, axis] = side
            out.append(p)
    return np.concatenate(out)


def test_scale_is_found_by_human_size():
    body = _capsule_person(np.random.default_rng(0))
    assert detect_scale(body) == (1.0, "m")
    assert detect_scale(body * 100) == (0.01, "cm")
    assert detect_scale(body * 1000) == (0.001, "mm")
    assert detect_scale(body * 0.01)[0] == 100.0  # an FBX imported at 0.01: the 1.75 m body is 0.0175 units
    assert detect_scale(body * 0.01, "0.5")[0] == 0.5  # an explicit factor wins
    with pytest.raises(UserInputError, match=r"--units 0\.(099|1)"):  # 17 units: neither m nor cm; says the factor
        detect_scale(body * 10)


def test_a_statue_larger_than_life_is_fitted_at_life_size():
    from latenthuman.core.fitting.config import FitConfig
    from latenthuman.core.fitting.scan_prep import prepare_scan

    life = _capsule_person(np.random.default_rng(0))
    body = life * 0.01 * 1.6  # a statue 1.6 x life (2.8 m: no person's size), FBX at 0.01
    prep = prepare_scan(body, None, FitConfig(statue_scale=1.6, remove_supports=False))
    assert prep.scale_to_m == pytest.approx(100.0 / 1.6) and "statue x1.6" in prep.units
    assert np.ptp(prep.all_points[:, 2]) == pytest.approx(np.ptp(life[:, 2]))  # the person's own height
    with pytest.raises(UserInputError, match="statue scale"):
        prepare_scan(body, None, FitConfig(statue_scale=0.0))


def test_floor_and_pedestal_are_removed_and_the_person_kept():
    rng = np.random.default_rng(1)
    person = _capsule_person(rng) + [0, 0, 0.4]  # standing on the pedestal's top
    pedestal = _box_surface((-0.35, -0.35, 0.0), (0.35, 0.35, 0.4), rng)
    floor = np.c_[rng.uniform(-1, 1, (16000, 2)), np.zeros(16000)]
    stray = rng.normal(size=(60, 3)) * 0.02 + [1.5, 1.5, 1.0]  # a small object far away
    cloud = np.concatenate([person, pedestal, floor, stray])
    keep, report = remove_supports(cloud)
    n = len(person)
    assert keep[:n].mean() > 0.97, keep[:n].mean()  # only the soles touching the top may go
    assert keep[n:].mean() < 0.05, keep[n:].mean()
    assert len(report["planes"]) >= 4 and report["removed_points"] > 0.9 * (len(cloud) - n)


def _cylinder(centre, radius, z0, z1, rng, per_m2=8000, caps=(True, True), holes=()):
    """Points and outward normals on a closed vertical cylinder; a cap loses the discs ``holes``
    ((x, y, r): where legs leave a coat's hem)."""
    c = np.array(centre, float)
    n_side = int(2 * np.pi * radius * (z1 - z0) * per_m2)
    a = rng.uniform(0, 2 * np.pi, n_side)
    d = np.c_[np.cos(a), np.sin(a), np.zeros(n_side)]
    pts, nrm = [c + radius * d + np.c_[np.zeros((n_side, 2)), rng.uniform(z0, z1, n_side)]], [d]
    for z, up, on in ((z0, -1.0, caps[0]), (z1, 1.0, caps[1])):
        if not on:
            continue
        r = radius * np.sqrt(rng.random(int(np.pi * radius**2 * per_m2)))
        a = rng.uniform(0, 2 * np.pi, len(r))
        p = c + np.c_[r * np.cos(a), r * np.sin(a), np.full(len(r), z)]
        for hx, hy, hr in holes:
            p = p[np.hypot(p[:, 0] - hx, p[:, 1] - hy) > hr]
        pts.append(p)
        nrm.append(np.tile([0.0, 0.0, up], (len(p), 1)))
    return np.concatenate(pts), np.concatenate(nrm)


def test_a_garments_hem_is_not_a_support():
    # a long coat (a closed cylinder to 35 cm above the feet) with the bare lower legs below its
    # flat hem, on a floor slab: the hem is a large flat patch like the floor, but it faces
    # down with the legs hanging from it; removing it as a support cut the legs off as strays
    rng = np.random.default_rng(7)
    coat, coat_n = _cylinder((0, 0, 0), 0.33, 0.35, 1.45, rng, caps=(True, False),
                             holes=((-0.1, 0, 0.06), (0.1, 0, 0.06)))
    legs = [_cylinder((x, 0, 0), 0.06, 0.0, 0.35, rng, caps=(True, False)) for x in (-0.1, 0.1)]
    person = np.concatenate([coat, *(p for p, _ in legs)]) + [0, 0, 0.4]
    person_n = np.concatenate([coat_n, *(n for _, n in legs)])
    import trimesh

    slab = trimesh.creation.box((2.0, 2.0, 0.05))
    ped, face = trimesh.sample.sample_surface_even(slab, 40000, seed=7)
    ped, ped_n = ped + [0, 0, 0.375], slab.face_normals[face]  # a floor slab, its top at the soles
    cloud, normals = np.concatenate([person, ped]), np.concatenate([person_n, ped_n])
    n_coat, n = len(coat), len(person)
    keep, report = remove_supports(cloud, normals=normals)
    # the legs below the hem (at 0.75), above the soles; the hem's own points go
    z = cloud[:, 2]
    shins = np.arange(n_coat, n)[(z[n_coat:n] > 0.42) & (z[n_coat:n] < 0.73)]
    hem = np.flatnonzero(np.abs(z[:n_coat] - 0.75) < 0.001)
    assert report["garment_hems"] == 1 and len(hem) > 1000 and keep[hem].mean() < 0.05
    assert keep[shins].mean() > 0.99, keep[shins].mean()
    body = np.setdiff1d(np.arange(n), hem)
    assert keep[body].mean() > 0.97 and keep[n:].mean() < 0.1, (keep[body].mean(), keep[n:].mean())
    # without normals the hem cannot be told from a prop's top: it goes, and the legs with it
    keep, report = remove_supports(cloud)
    assert keep[shins].mean() < 0.5 and report["garment_hems"] == 0


def test_a_person_alone_loses_nothing():
    person = _capsule_person(np.random.default_rng(2))
    keep, report = remove_supports(person)
    assert keep.mean() > 0.99 and not report["planes"]


def _seen_from_origin(points: np.ndarray, pixels: int = 96) -> np.ndarray:
    """What a camera at the origin looking along +z sees of a cloud: the nearest point along each of
    ``pixels`` x ``pixels`` directions (a z-buffer), and those within 1 cm behind it."""
    uv = points[:, :2] / points[:, 2:3]
    lo, hi = uv.min(0), uv.max(0)
    cell = np.minimum(((uv - lo) / (hi - lo) * pixels).astype(int), pixels - 1)
    key = cell[:, 0] * pixels + cell[:, 1]
    nearest = np.full(pixels * pixels, np.inf)
    np.minimum.at(nearest, key, points[:, 2])
    return points[points[:, 2] <= nearest[key] + 0.01]


def test_depth_sensor_clouds_are_recognised():
    rng = np.random.default_rng(3)
    body = _capsule_person(rng)
    # the same person seen by a camera 1.2 m in front: x right, y down, z forward
    cam = _seen_from_origin(np.c_[body[:, 0], -(body[:, 2] - 1.3), body[:, 1] + 1.2])
    centre, up = sensor_viewpoint(cam)
    assert np.allclose(centre, 0) and np.allclose(up, [0, -1, 0])
    assert sensor_viewpoint(body) == (None, None)  # a world-space scan around its origin
    # PCL's default VIEWPOINT proves nothing; a real one is the camera
    assert sensor_viewpoint(body, np.array([0, 0, 0, 1, 0, 0, 0.0])) == (None, None)
    c, _ = sensor_viewpoint(body, np.array([0.5, -2.0, 1.0, 1, 0, 0, 0]))
    assert np.allclose(c, [0.5, -2.0, 1.0])


def test_free_space_of_a_view_lies_in_front_of_what_was_seen():
    rng = np.random.default_rng(4)
    seen = rng.uniform([-0.3, -0.4, 1.0], [0.3, 0.4, 1.2], size=(2000, 3))
    prep = PreparedScan(points=seen, all_points=seen, normals=None, scale_to_m=1.0, units="m", viewpoint=np.zeros(3))
    free = free_space_points(prep, 500, rng)
    assert free.shape == (500, 3) and (free[:, 2] < 1.2 - 0.009).all() and (free[:, 2] > 0).all()
    # a scan from all sides without a closed surface gives none
    prep.viewpoint = None
    assert len(free_space_points(prep, 500, rng)) == 0


def _front_view(rng: np.random.Generator) -> np.ndarray:
    """The capsule person's camera-facing half seen from 1.2 m, in camera coordinates (x right, y
    down, z forward), off the image centre (the person stands right of the optical axis), with
    a hole in the chest and a bite out of the right arm's edge (patches a sensor misses)."""
    body = _capsule_person(rng, 30_000)
    front = body[body[:, 1] < 0.0]
    cam = np.c_[front[:, 0] + 0.25, -(front[:, 2] - 1.3), front[:, 1] + 1.2]
    hole = np.linalg.norm(cam[:, :2] - [0.25, 0.1], axis=1) < 0.06  # the chest, enclosed
    bite = np.linalg.norm(cam[:, :2] - [0.25 + 0.35, 0.13], axis=1) < 0.04  # the arm's outer edge
    return cam[~hole & ~bite]


def test_a_views_silhouette_frees_the_rays_that_saw_no_person():
    rng = np.random.default_rng(5)
    seen = _front_view(rng)
    sil = view_silhouette(seen, np.zeros(3), np.eye(3))
    framed, empty = sil.classify(seen)
    assert framed.mean() > 0.99 and not empty.any()  # what was seen is never free
    # the hole in the chest and the bite out of the arm are the person's, not free space
    patches = np.array([[0.25, 0.1, 1.05], [0.25 + 0.35, 0.13, 1.16]])
    assert not sil.classify(patches)[1].any()
    # beside the person, inside the frame, at any depth: free; left of the optical axis too (the
    # frame is symmetric about it), though nothing was observed there
    beside = np.array([[-0.35, -0.1, 1.1], [-0.35, -0.1, 1.9], [0.55, 0.3, 1.1]])  # left; far; between arm and trunk
    beside[:, :2] *= beside[:, 2:] / 1.2
    framed, empty = sil.classify(beside)
    assert framed.all() and empty.all(), (framed, empty)
    # beyond the frame (the observed extent mirrored about the axis: |u| <= 0.62) nothing is known
    framed, empty = sil.classify(np.array([[0.9 * 1.2, 0.0, 1.2], [-0.9 * 1.2, 0.0, 1.2]]))
    assert not framed.any() and not empty.any()
    # free points sampled from it lie on empty rays, never near the person
    from scipy.spatial import cKDTree

    prep = PreparedScan(points=seen, all_points=seen, normals=None, scale_to_m=1.0, units="m",
                        viewpoint=np.zeros(3), silhouette=sil)
    free = free_space_points(prep, 1000, rng)
    assert len(free) == 3000 and sil.classify(free[1000:])[1].all()
    assert (cKDTree(seen).query(free[1000:])[0] > 0.03).all()


def test_mesh_scans_are_sampled_by_area_and_closedness_known(tmp_path):
    import trimesh

    box = trimesh.creation.box((0.5, 0.4, 1.7))
    pts, nrm, closed = surface_samples(box.vertices, box.faces, 5000)
    assert closed and len(pts) == 5000  # 8 vertices would be no scan at all
    assert ((pts * nrm).sum(1) > 0).mean() > 0.99  # outward normals
    open_box = trimesh.Trimesh(box.vertices, box.faces[:-2])
    assert not surface_samples(open_box.vertices, open_box.faces, 100)[2]
    # marching cubes through grid points makes zero-area faces; the mesh is still closed (a
    # skirt-and-floor scan once lost its free space this way and a leg left the skirt)
    from skimage import measure

    g = np.arange(-8.0, 9.0)
    ball = np.linalg.norm(np.stack(np.meshgrid(g, g, g, indexing="ij")), axis=0) - 5.0
    mv, mf, _, _ = measure.marching_cubes(ball, 0.0)
    tri = mv[mf]
    assert (np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1) == 0).any()
    assert surface_samples(mv * 0.02, mf, 1000)[2]
    box.export(tmp_path / "box.ply")
    scan = read_scan(tmp_path / "box.ply")
    assert scan.faces is not None and len(scan.faces) == 12
    write_pcd(tmp_path / "view.pcd", pts, viewpoint=(0.1, 0.2, 0.3, 1, 0, 0, 0))
    view = read_scan(tmp_path / "view.pcd")
    assert view.faces is None and np.allclose(view.viewpoint, [0.1, 0.2, 0.3, 1, 0, 0, 0])


def test_shape_space_and_plausibility(shipped):
    from latenthuman.core.model.shape_space import bone_asymmetry, plausibility

    space = shipped.shape_space(32)
    code = shipped.train_codes[3]
    assert torch.allclose(space.code(space.coefficients(code).float()), code, atol=0.2)  # 32 of 64 directions
    joints = shipped.mean_joints
    ok = plausibility(space, space.code(space.coefficients(code).float()), joints, 1.25)
    assert ok["plausible"] and ok["shape_radius_relative"] <= 1.0 and ok["bone_asymmetry"] < 0.05
    far = shipped.mean_code + 3 * (code - shipped.mean_code) / (code - shipped.mean_code).norm() * space.train_radius
    assert not plausibility(space, far, joints, 1.25)["plausible"]
    bent = joints.clone()
    bent[18] = joints[16] + (joints[18] - joints[16]) * 1.3  # a left upper arm 30 % longer than the right
    assert float(bone_asymmetry(bent).max()) > 0.25
    assert not plausibility(space, code, bent, 1.25)["plausible"]


def test_a_cloud_ten_times_denser_on_its_hands_is_evened_and_a_scanners_is_not():
    """even_density: a person's cloud with two small dense clusters (a mesh's vertices: hands and
    face 10x denser than the trunk) loses points only there; an even cloud loses none."""
    from latenthuman.core.fitting.sensor import even_density

    rng = np.random.default_rng(0)
    body = _capsule_person(rng, 6000)
    assert even_density(body, None)[2] == 0
    hands = np.concatenate([c + rng.normal(scale=0.012, size=(1500, 3)) for c in ((-0.45, 0, 0.95), (0.45, 0, 0.95))])
    cloud = np.concatenate([body, hands])
    normals = np.tile([0.0, 0.0, 1.0], (len(cloud), 1))
    pts, nrm, dropped = even_density(cloud, normals)
    assert len(pts) == len(nrm) == len(cloud) - dropped and dropped > 1500
    near_hands = np.linalg.norm(np.abs(pts[:, None, :]) - np.array([[0.45, 0, 0.95]]), axis=2).min(1) < 0.08
    assert near_hands.sum() < 0.5 * 3000  # the clusters thinned ...
    far = np.linalg.norm(np.abs(body[:, None, :]) - np.array([[0.45, 0, 0.95]]), axis=2).min(1) >= 0.12
    kept = {tuple(p) for p in pts.round(9).tolist()}
    assert np.mean([tuple(p) in kept for p in body[far].round(9).tolist()]) > 0.98  # ... the body kept
