"""Sensor data at full size (core.fitting.sensor, core.fitting.supports, core.evaluation.sensor_frames): a
Kinect v1 frame of a person in a room as PCL writes it, dense clouds, bounded neighbourhoods, and the
two-sided verdict of the report. Fast and bpy-free; the full fits are in `latenthuman bench sensor`."""

import json
import subprocess
import sys

import numpy as np
import pytest
from latenthuman.core.errors import UserInputError
from latenthuman.core.fitting.config import FitConfig
from latenthuman.core.fitting.quality import poor_fit_reasons
from latenthuman.core.fitting.sensor import sensor_units, thin_cloud, up_from_planes
from latenthuman.core.fitting.supports import cluster_labels


@pytest.fixture(scope="module")
def frame(tmp_path_factory):
    """A 640 x 480 Kinect frame of a held-out body in a room, written as an organised ASCII PCD with rgb."""
    pytest.importorskip("anny")
    from latenthuman.core.evaluation.sensor_frames import kinect_frame
    from latenthuman.core.io.scans import write_pcd
    from latenthuman.core.training.anny import AnnyRig
    from latenthuman.core.training.synthetic_scans import held_out_body

    hb = held_out_body(AnnyRig(), 9, 0, "apose", on_floor=True, placed=False)
    fr = kinect_frame(hb.vertices, hb.body.faces, np.random.default_rng(0))
    path = tmp_path_factory.mktemp("kinect") / "frame.pcd"
    write_pcd(path, fr.points, rgb=fr.rgb, width=fr.width, height=fr.height)
    return fr, path


def test_a_kinect_frame_is_read_and_prepared_in_bounded_memory(frame):
    """The frame that grew the fit to 17 GB: read as PCL writes it (organised, NaN where no return, rgb),
    recognised as a depth view in metres (not centimetres: the room makes it 4 m across), the room
    removed (walls, floor, table, flying pixels), upright from the room's planes, in a few hundred MB."""
    fr, path = frame
    code = f"""
import json, resource
from latenthuman.core.io.scans import read_scan
from latenthuman.core.fitting.config import FitConfig
from latenthuman.core.fitting.scan_prep import prepare_scan
sc = read_scan({str(path)!r})
prep = prepare_scan(sc.points, sc.normals, FitConfig(), None, sc.viewpoint)
import numpy as np
np.save({str(path.with_suffix(".npy"))!r}, prep.all_points)
info = {{k: v for k, v in prep.info.items() if not k.startswith("_") and k != "planes"}}
# this process's own peak: VmHWM (ru_maxrss after fork and exec also holds the parent's pages: pytest's)
status = open("/proc/self/status").read() if __import__("os").path.exists("/proc/self/status") else ""
hwm = [ln for ln in status.splitlines() if ln.startswith("VmHWM:")]
rss_mb = int(hwm[0].split()[1]) / 1024 if hwm else resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
print("RESULT " + json.dumps({{**info, "up": prep.up_hint.tolist(), "rss_mb": rss_mb}}))
"""
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    info = json.loads(next(ln for ln in r.stdout.splitlines() if ln.startswith("RESULT "))[7:])
    assert info["input_points"] == 640 * 480 and info["depth_view"] and info["units"] == "m", info
    assert info["units_from"] == "sensor depth" and info["flying_pixels"] > 0, info
    assert info["rss_mb"] < 1500, info
    assert len(info["supports"]["planes"]) >= 3, info  # back wall, side wall, floor or the table's faces
    up_err = np.degrees(np.arccos(np.clip(np.dot(info["up"], fr.up), -1, 1)))
    assert up_err < 5, (up_err, info["up_from"])  # the camera is pitched down ~30 degrees: its -y is not up
    kept = np.load(path.with_suffix(".npy"))
    from scipy.spatial import cKDTree

    person = fr.points[fr.person]
    d, _ = cKDTree(person).query(kept)
    assert (d < 0.01).mean() > 0.95, (d < 0.01).mean()  # what is left is the person
    d2, _ = cKDTree(kept).query(person[::7])
    assert (d2 < 0.02).mean() > 0.97, (d2 < 0.02).mean()  # and all of the person is left


def test_the_frame_as_a_depth_image_with_its_intrinsics(frame, tmp_path):
    """The same frame as a camera records it: a 16-bit PNG of millimetres and the intrinsics beside it
    (frame.json; or intrinsics.json for a folder of frames; or given). It reads as the same organised cloud, to the
    millimetre the image stores, and is a depth view in metres; without intrinsics it is refused with what to give."""
    from latenthuman.core.fitting.scan_prep import prepare_scan
    from latenthuman.core.io.depth import Intrinsics, write_depth_image
    from latenthuman.core.io.scans import read_cloud_folder, read_scan

    fr, _ = frame
    intr = Intrinsics(*fr.intrinsics)
    png = tmp_path / "frame.png"
    write_depth_image(png, fr.points, fr.width, fr.height, intr)
    sc = read_scan(png)
    assert sc.points.shape == (640 * 480, 3) and sc.viewpoint is not None
    ok = np.isfinite(fr.points[:, 2])
    assert (np.isfinite(sc.points[:, 2]) == ok).all()
    assert np.abs(sc.points[ok] - fr.points[ok]).max() < 1.5e-3  # the image's millimetre steps
    prep = prepare_scan(sc.points[::4], None, FitConfig(), None, sc.viewpoint)
    assert prep.info["depth_view"] and prep.info["units"] == "m", prep.info
    png.with_suffix(".json").unlink()
    with pytest.raises(UserInputError, match="intrinsics"):
        read_scan(png)
    given = read_scan(png, Intrinsics(*fr.intrinsics))
    np.testing.assert_array_equal(given.points[ok], sc.points[ok])
    # a folder: depth frames with intrinsics.json, the colour images beside them left out
    from PIL import Image

    (tmp_path / "intrinsics.json").write_text(json.dumps(dict(zip(("fx", "fy", "cx", "cy"), fr.intrinsics, strict=True))))
    Image.fromarray(np.zeros((4, 4, 3), np.uint8)).save(tmp_path / "frame_color.png")
    clouds = read_cloud_folder(tmp_path)
    assert len(clouds) == 1 and clouds[0].shape == (640 * 480, 3)


def test_depth_frames_are_prepared_for_tracking(frame):
    """A sequence's depth frames (camera coordinates, the room around) get their units from their depth, lose the
    room's planes and their flying pixels and are thinned: what is left is the person. A whole-body cloud in a world
    frame passes unchanged."""
    from latenthuman.core.fitting.track import prepare_frames
    from scipy.spatial import cKDTree

    fr, _ = frame
    body = np.random.default_rng(1).normal(size=(3000, 3)) * [0.2, 0.15, 0.5] + [0.0, 0.0, 1.0]
    out, depth = prepare_frames([fr.points * 1000.0, body, None])  # the frame in millimetres, as a driver writes it
    assert depth == [0] and out[1] is body and out[2] is None
    pts = out[0]
    assert 2_000 <= len(pts) <= 20_000 and np.isfinite(pts).all()
    assert 0.3 < np.median(pts[:, 2]) < 4.5  # metres
    person = fr.points[fr.person]
    d = cKDTree(person).query(pts)[0]
    assert ((d > 0.04) & (d < 0.25)).mean() < 0.03  # the room's planes gone: none left within the tracker's gate
    assert (cKDTree(pts).query(person[::7])[0] < 0.03).mean() > 0.97  # the person is not
    flying = fr.points[fr.flying]
    d, _ = cKDTree(pts).query(flying[np.isfinite(flying).all(1)])
    assert (d > 1e-6).mean() > 0.5  # most flying pixels gone


def test_a_fixed_cameras_room_is_found_in_its_frames_together():
    """From 2.9 m a Kinect's noise band holds a table's front and a person's chest as one surface: that frame alone
    does not show the room apart from the person. The sequence's frames together do (the camera stands still), and
    the room goes from every frame; a camera that moved keeps its frame."""
    pytest.importorskip("anny")
    from latenthuman.core.evaluation.depth_sequence_bench import depth_sequence
    from latenthuman.core.fitting.supports import on_room, room_planes
    from latenthuman.core.fitting.track import prepare_frames, sequence_room
    from latenthuman.core.training.anny import AnnyRig
    from latenthuman.core.training.synthetic_scans import held_out_body
    from scipy.spatial import cKDTree

    hb = held_out_body(AnnyRig(), 12, 0, "apose", on_floor=True, placed=False)
    seq, _, _ = depth_sequence(hb.body, 6, np.random.default_rng([12, 44]))
    clouds = [fr.points for fr in seq]

    def room_left(prepared, fr):
        return float((cKDTree(fr.points[fr.person]).query(prepared)[0] > 0.04).mean())

    alone = prepare_frames(clouds[:1])[0][0]
    room = sequence_room(clouds, looks=3)
    together = prepare_frames(clouds, room=room)[0]
    assert room_left(alone, seq[0]) > 0.2, room_left(alone, seq[0])
    left = [room_left(p, fr) for p, fr in zip(together, seq, strict=True)]
    assert max(left) < 0.05, left
    covered = cKDTree(together[0]).query(seq[0].points[seq[0].person][::5])[0] < 0.03
    assert covered.mean() > 0.95, covered.mean()
    # a wall and a floor; then the camera sees only a blob where the wall was
    rng = np.random.default_rng(0)
    wall = np.c_[rng.uniform(-1, 1, 20_000), rng.uniform(-1, 1, 20_000), 3.0 + rng.normal(0, 0.005, 20_000)]
    floor = np.c_[rng.uniform(-1, 1, 20_000), np.full(20_000, 1.2) + rng.normal(0, 0.005, 20_000), rng.uniform(1, 3, 20_000)]
    planes = room_planes(np.concatenate([wall, floor]), np.full(40_000, 0.01))
    assert len(planes) == 2
    again = np.concatenate([wall, floor]) + rng.normal(0, 0.003, (40_000, 3))
    assert on_room(again, np.full(40_000, 0.01), planes).mean() > 0.97
    pitched = again @ np.array([[1, 0, 0], [0, np.cos(0.3), np.sin(0.3)], [0, -np.sin(0.3), np.cos(0.3)]])
    assert on_room(pitched, np.full(40_000, 0.01), planes).mean() < 0.1  # a camera that moved keeps its frame


@pytest.mark.slow
def test_a_person_turning_in_front_of_a_depth_camera_is_tracked():
    """bench depth-sequence at 30 frames: a held-out person turns half around while stepping from 2.9 m to 1.5 m in
    front of one Kinect in a room (the upper body alone in half the frames), fitted on the first frame and tracked:
    the joints in view within 30 mm (MPJPE), no frame turned more than 30 degrees about the vertical from the truth."""
    pytest.importorskip("anny")
    from latenthuman.core.evaluation.depth_sequence_bench import run

    r = run(frames=30)
    assert not r["first_frame_poor_fit"], r
    assert r["upper_body_only_frames"] >= 10, r
    assert r["mpjpe_visible_m"] <= 0.03 and r["heading_error_max_deg"] <= 30.0, r
    assert r["carried"] == [] or all(isinstance(t, int) for t in r["carried"]), r


def test_a_depth_driver_in_millimetres_and_its_no_return_pixels():
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(5000, 3)) * [300, 400, 0] + [0, 0, 1500]  # millimetres, 1.5 m away
    pts[:, 2] += 100 * np.sin(pts[:, 0] / 300) + rng.normal(scale=2.0, size=5000)  # one surface, as a depth image
    assert sensor_units(pts, np.zeros(3)) == (0.001, "mm")
    assert sensor_units(pts / 1000, np.zeros(3)) == (1.0, "m")
    with pytest.raises(UserInputError, match="depth sensor"):
        sensor_units(pts * 1000, np.zeros(3))
    from latenthuman.core.fitting.scan_prep import prepare_scan

    person = np.concatenate([pts, np.zeros((3000, 3))])  # a driver's (0, 0, 0) rows
    prep = prepare_scan(person, None, FitConfig(remove_supports=False))
    assert prep.info["depth_view"] and prep.info["units"] == "mm" and prep.info["dropped_nonfinite"] == 3000


def test_a_whole_body_cloud_above_the_origin_is_no_depth_view(frame):
    """A standing person's complete cloud whose feet float above the origin lies in front of the origin
    along +z like a camera's cloud, but has a front and a back along most directions; a depth frame has
    one surface per pixel (flying pixels at its edges aside). Taken for a view, it was fitted lying down."""
    import torch
    from latenthuman.core.fitting.sensor import BEHIND_MAX, behind_fraction, sensor_viewpoint
    from latenthuman.core.geometry import sample_surface
    from latenthuman.core.model.poses import casual_apose
    from latenthuman.core.training.anny import AnnyRig
    from latenthuman.core.training.identities import sample_identity

    rig = AnnyRig()
    ident = sample_identity(69, 0, rig.local_change_labels)
    own = rig.canonical(ident.phenotype, ident.local_changes)
    verts, _ = own.pose(casual_apose().double(), torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64))
    for n in (1000, 20_000):
        cloud = sample_surface(verts[0].numpy(), own.faces, own.weights.numpy(), n, np.random.default_rng(0))["points"]
        assert cloud[:, 2].min() > 0.05  # the old test alone took it for a camera's cloud
        assert behind_fraction(cloud) > BEHIND_MAX + 0.1
        assert sensor_viewpoint(cloud) == (None, None)
    fr, _ = frame
    pts = fr.points[np.isfinite(fr.points).all(1)]
    assert behind_fraction(pts) < BEHIND_MAX - 0.15
    centre, _ = sensor_viewpoint(pts)
    assert np.allclose(centre, 0)


def test_dense_clouds_are_thinned_evenly_before_anything_else():
    rng = np.random.default_rng(1)
    # a dense patch near the camera and a sparse one far away, as a depth frame has them
    near = np.c_[rng.uniform(0, 1, (400_000, 2)), np.zeros(400_000)]
    far = np.c_[rng.uniform(2, 3, (40_000, 2)), np.zeros(40_000)]
    pts = np.concatenate([near, far])
    thin, _, voxel = thin_cloud(pts, None, 20_000)
    assert 16_000 <= len(thin) <= 20_000 and voxel is not None
    share_far = (thin[:, 0] >= 2).mean()
    assert 0.4 < share_far < 0.6, share_far  # equal areas, equal shares: the density bias is gone
    same, _, none = thin_cloud(pts[:1000], None, 20_000)
    assert none is None and len(same) == 1000


def test_clusters_join_within_the_radius_with_bounded_work():
    """A dense sheet (1 mm apart: ~2,800 points in a 3 cm disc) is one cluster without building every
    pair; two sheets 2.5 cm apart join at 3 cm, 6 cm apart stay two."""
    g = np.arange(0, 0.6, 0.001)
    sheet = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)
    a = np.c_[sheet, np.zeros(len(sheet))]
    for gap, clusters in ((0.025, 1), (0.06, 2)):
        b = a + [0.6 + gap - 0.001, 0, 0]
        labels = cluster_labels(np.concatenate([a, b]), 0.03)
        assert len(np.unique(labels)) == clusters, (gap, np.unique(labels))


def test_up_from_the_rooms_planes():
    up = np.array([0.0, -1.0, 0.0])  # the camera's up; the true up is pitched 30 degrees from it
    true = np.array([0.0, -np.cos(np.radians(30)), -np.sin(np.radians(30))])
    wall = np.cross(true, [1.0, 0.0, 0.0])
    side = np.array([1.0, 0.0, 0.0])
    planes = [{"normal": -true, "points": 900}, {"normal": wall, "points": 5000}, {"normal": side, "points": 100}]
    got, source = up_from_planes(planes, up)
    assert source == "walls" and np.degrees(np.arccos(got @ true)) < 0.1
    got, source = up_from_planes(planes[:1], up)
    assert source == "floor" and np.allclose(got, true)
    assert up_from_planes([], up)[1] == "camera"


def test_a_fit_is_poor_when_either_direction_says_so():
    cfg = FitConfig()
    good = {"d_s2m_median_m": 0.002, "d_s2m_p25_m": 0.001, "d_m2s_median_m": 0.004, "plausible": True}
    assert poor_fit_reasons(good, cfg) == []
    # the Kinect frame read as centimetres: every scan point on the body, the body 245 mm from the scan
    wrong = {**good, "d_s2m_median_m": 0.0015, "d_m2s_median_m": 0.245}
    assert any("245 mm from the scan" in r for r in poor_fit_reasons(wrong, cfg))
    assert poor_fit_reasons({**good, "d_m2s_median_m": None}, cfg)  # a body nowhere near the scan
    # a body inside a loose coat stands off it: twice the bar
    assert poor_fit_reasons({**good, "clothed": True, "d_m2s_median_m": 0.045}, cfg) == []
    assert poor_fit_reasons({**good, "clothed": True, "d_m2s_median_m": 0.07}, cfg)


def test_a_depth_views_body_is_no_plane():
    """The noise-wide inlier band of a depth view must not take a torso's front for a plane (it took 58 % of this
    view's points before the flatness test: the fit then lay 3 mm off with 23 % of its body outside the view)."""
    pytest.importorskip("anny")
    from latenthuman.core.fitting.scan_prep import prepare_scan
    from latenthuman.core.training.anny import AnnyRig
    from latenthuman.core.training.synthetic_scans import held_out_body, scene_scan

    hb = held_out_body(AnnyRig(), 9, 0, "apose", on_floor=True)
    scene = scene_scan(hb.vertices, hb.body.faces, hb.body.part_labels, "depth_view", hb.rng)
    from latenthuman.core.fitting.sensor import thin_depth_view

    prep = prepare_scan(scene.vertices, None, FitConfig(seed=0))
    assert prep.info["depth_view"] and prep.info["supports"]["planes"] == [], prep.info["supports"]
    thinned = thin_depth_view(scene.vertices, None, np.zeros(3), np.eye(3), FitConfig().prep_points)[0]
    assert len(prep.all_points) > 0.95 * len(thinned)


def test_a_depth_view_thins_alike_at_any_resolution():
    """A noisy far wall as a Kinect sees it at 2.5-3 m (depth noise along the rays, several cm): a cubic grid cuts
    it into layers and keeps more cells the denser the frame (the same scene came to the fit as 18,768, 10,506 and
    7,599 person points at 0.5x, 1x and 4x); the view's own grid keeps one cell per column at every density."""
    from latenthuman.core.fitting.sensor import noise_at_depth, thin_depth_view

    rng = np.random.default_rng(3)
    clouds = []
    for n in (150_000, 600_000, 2_400_000):  # 0.5x, 1x, 4x of one 1.5 x 1 m wall patch (4-64 points a column)
        xy = rng.uniform([-0.75, -0.5], [0.75, 0.5], (n, 2))
        z = 2.75 + 0.2 * xy[:, 0]  # a wall at an angle to the view
        z = z + rng.normal(size=n) * noise_at_depth(z) / 3.0
        clouds.append(np.c_[xy * z[:, None] / 2.75, z])
    counts = []
    for c in clouds:
        thin, _, cell = thin_depth_view(c, None, np.zeros(3), np.eye(3), 150_000)
        assert cell == pytest.approx(0.006)
        counts.append(len(thin))
    assert max(counts) < 1.1 * min(counts), counts
    # the cubic grid's cells: what the old thinning kept grew with the density (here unbounded)
    from latenthuman.core.fitting.sensor import voxel_keys

    layered = [len(np.unique(voxel_keys(c - c.min(0), 0.01))) for c in clouds]
    assert layered[2] > 1.5 * layered[0], layered
    # bounded: a count below the cells widens them
    thin, _, cell = thin_depth_view(clouds[2], None, np.zeros(3), np.eye(3), 5_000)
    assert len(thin) <= 5_000 and cell > 0.006


def test_planes_of_a_room_seen_by_a_depth_camera():
    """The support search's pieces on what a depth camera gives: a noise-wide band whose plain least-squares plane
    leans towards a neighbouring surface (refitted with Tukey's weights), a floor cut in two by the person's shadow
    (one plane, not a second that ends the search), a face seen obliquely (fills its outline, not its box), a ring
    where a plane slices a body (fills neither)."""
    from latenthuman.core.fitting.supports import _extent_and_fill, _tukey_plane, find_planes, same_surface

    rng = np.random.default_rng(4)
    # a table top 0.9 x 0.5 m, 1 cm noise, with its front edge's vertical face below it inside the 3 cm band
    top = np.c_[rng.uniform(0, 0.9, 4000), rng.uniform(0, 0.5, 4000), rng.normal(0, 0.006, 4000)]
    edge = np.c_[rng.uniform(0, 0.9, 1500), np.zeros(1500), rng.uniform(-0.3, 0.0, 1500)]
    pts = np.concatenate([top, edge])
    tol = np.full(len(pts), 0.03)
    inl = np.flatnonzero(np.abs(pts[:, 2]) < 0.03)
    c = pts[inl].mean(0)
    n_ls = np.linalg.svd(pts[inl] - c, full_matrices=False)[2][2]
    n, d, kept = _tukey_plane(pts, tol, inl, n_ls, float(n_ls @ c))
    assert np.degrees(np.arccos(abs(n[2]))) < 1.0 and abs(d * np.sign(n[2])) < 0.005
    assert np.median(np.abs(pts[kept] @ n - d)) < 0.3 * 0.03  # flat enough to be a plane
    # the same surface found twice (sign flipped) is one; a parallel one 10 cm above is not
    planes = [{"normal": np.array([0.0, 0.0, 1.0]), "offset": 0.0}]
    assert same_surface(planes, np.array([0.0, 0.02, -1.0]) / np.linalg.norm([0, 0.02, 1]), 0.01, 0.03) is planes[0]
    assert same_surface(planes, np.array([0.0, 0.0, 1.0]), 0.10, 0.03) is None
    # a trapezoid (a face seen obliquely) against a ring of the same outline
    u, v = rng.uniform(0, 1, (2, 20_000))
    trap = np.c_[u * 1.4, v * (0.2 + 0.5 * u), np.zeros_like(u)]
    _, fill_trap = _extent_and_fill(trap, 0.03)
    t = rng.uniform(0, 2 * np.pi, 3000)
    ring = np.c_[0.2 * np.cos(t), 0.35 * np.sin(t), np.zeros_like(t)] + rng.normal(0, 0.004, (3000, 3)) * [1, 1, 0]
    _, fill_ring = _extent_and_fill(ring, 0.03)
    assert fill_trap > 0.8 and fill_ring < 0.45, (fill_trap, fill_ring)
    # a floor in two pieces (the person's shadow between them) is found as one plane
    a = np.c_[rng.uniform(0, 2, 6000), rng.uniform(0, 1, 6000), rng.normal(0, 0.003, 6000)]
    b = np.c_[rng.uniform(0, 0.8, 1500), rng.uniform(1.3, 1.55, 1500), rng.normal(0, 0.003, 1500)]
    wall = np.c_[rng.uniform(0, 2, 4000), np.full(4000, 2.0) + rng.normal(0, 0.003, 4000), rng.uniform(0, 1, 4000)]
    found = find_planes(np.concatenate([a, b, wall]), threshold_m=0.01)
    assert len(found) == 2, [(p["normal"].round(2), len(p["inliers"])) for p in found]
    floor = next(p for p in found if abs(p["normal"][2]) > 0.99)
    assert len(floor["inliers"]) > 7000  # both pieces


def _track_cli(*args):
    return subprocess.run([sys.executable, "-m", "latenthuman", "track", *map(str, args)], capture_output=True,
                          text=True, timeout=900)


def test_tracking_without_a_body_needs_a_depth_cameras_frames(tmp_path):
    """Without --shape only a depth camera's frames (or markers, which fit the body themselves) can give the body; other
    clouds are refused with what to do, and nothing is written."""
    rng = np.random.default_rng(0)
    for i in range(2):
        np.save(tmp_path / f"f{i}.npy", rng.normal(size=(2000, 3)) * [0.2, 0.15, 0.5] + [0.0, 0.0, 1.0])
    r = _track_cli(tmp_path, "--out", tmp_path / "motion.npz")
    assert r.returncode != 0 and "Traceback" not in r.stderr, r.stderr
    assert "--shape" in r.stderr and "depth camera" in r.stderr, r.stderr
    assert not (tmp_path / "motion.npz").exists()
    r = _track_cli("--markers", tmp_path / "f0.npy", "--out", tmp_path / "motion.npz")  # a cloud, not markers
    assert r.returncode != 0 and "(frames, markers, 3)" in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert not (tmp_path / "motion.npz").exists()


@pytest.mark.slow
def test_a_folder_of_depth_frames_is_tracked_without_a_body_given(tmp_path):
    """``latenthuman track FOLDER`` on a depth camera's PCDs and no --shape: the body fitted to the first frame with
    the sequence's room taken out (from 2.9 m, where that frame alone keeps half the room), then tracked."""
    pytest.importorskip("anny")
    from latenthuman.core.evaluation.depth_sequence_bench import depth_sequence
    from latenthuman.core.io.codes import load_codes
    from latenthuman.core.io.scans import write_pcd
    from latenthuman.core.training.anny import AnnyRig
    from latenthuman.core.training.synthetic_scans import held_out_body

    hb = held_out_body(AnnyRig(), 12, 0, "apose", on_floor=True, placed=False)
    seq, _, _ = depth_sequence(hb.body, 4, np.random.default_rng([12, 44]))
    folder = tmp_path / "frames"
    folder.mkdir()
    for i, fr in enumerate(seq):
        write_pcd(folder / f"frame_{i:03d}.pcd", fr.points, rgb=fr.rgb, width=fr.width, height=fr.height)
    r = _track_cli(folder, "--out", tmp_path / "motion.npz", "--save-shape", tmp_path / "body.npz")
    assert r.returncode == 0, r.stderr[-3000:]
    assert "fitted the body to frame 0" in r.stdout and "not flagged poor" in r.stdout, r.stdout
    motion = np.load(tmp_path / "motion.npz")
    assert motion["poses"].shape[0] == 4 and np.isfinite(motion["poses"]).all()
    assert load_codes(tmp_path / "body.npz").shape_code.shape == (64,)
