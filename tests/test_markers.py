"""Optical mocap markers (core/fitting/markers.py, core/io/markers.py): skin-attached markers 8-12 mm off the skin,
2 % lost per frame, on a person in an unseen motion, tracked; the AMASS marker format read, and through the CLI.
The body's shape and skeleton from the markers alone (core/fitting/marker_body.py). `latenthuman bench markers`
measures held-out people with bodies fitted to a scan and to the markers."""

import subprocess
import sys

import numpy as np
import pytest
import torch
from latenthuman.core.errors import UserInputError
from latenthuman.core.io.markers import read_markers


@pytest.fixture(scope="module")
def capture():
    """A training identity (its learnt code: no fit needed here) in 10 frames of an unseen motion, 45 markers."""
    pytest.importorskip("anny")
    from latenthuman.core.evaluation.marker_bench import marker_sequence
    from latenthuman.core.model.bundle import ModelBundle
    from latenthuman.core.model.poses import smooth_motion
    from latenthuman.core.training.anny import AnnyRig
    from latenthuman.core.training.identities import sample_identity

    bundle = ModelBundle.load()
    rig = AnnyRig()
    person = int(bundle.train_identities[2])
    ident = sample_identity(person, 0, rig.local_change_labels)
    body = rig.canonical(ident.phenotype, ident.local_changes)
    frames = 10
    theta = smooth_motion(frames, 77)
    root = np.stack([np.zeros(frames), -np.linspace(0, 0.2, frames), np.full(frames, 1.0)], axis=1)
    markers, joints, _ = marker_sequence(body, theta, root, 45, np.random.default_rng(3))
    return bundle, person, markers, joints


def test_markers_track_a_person_in_motion(capture):
    """No initial pose given: the first frame's pose is searched from the markers; then every frame follows. Joint
    error within 25 mm, the markers within 5 mm of where the body carries them (median)."""
    from latenthuman.core.fitting.markers import track_markers
    from latenthuman.core.model.kinematics import forward_kinematics

    bundle, person, markers, true_joints = capture
    assert 0 < np.isnan(markers[..., 0]).mean() < 0.06
    code, joints = bundle.identity_code(person).numpy(), bundle.identity_joints(person).numpy()
    res = track_markers(bundle, markers, code, joints)
    fk = forward_kinematics(torch.from_numpy(res.theta).float(),
                            torch.from_numpy(joints).float()[None].expand(len(markers), -1, -1),
                            torch.from_numpy(res.root).float())
    mpjpe = float(np.linalg.norm(fk.joints.numpy() - true_joints, axis=-1).mean())
    assert mpjpe < 0.025, mpjpe
    assert np.nanmedian(res.residual_m) < 0.005 and np.nanmedian(res.surface_m) < 0.005, res.residual_m
    assert 0.004 < np.median(res.offsets_m) < 0.02  # calibrated near the 8-12 mm the markers stand off
    assert not res.skipped


def test_the_amass_marker_format_and_the_cli(capture, tmp_path):
    """An AMASS-style file (marker_data in millimetres, marker_labels, mocap_framerate; a lost marker written as
    zeros), tracked by `latenthuman track --markers` into an AMASS motion."""
    bundle, person, markers, _ = capture
    mm = np.nan_to_num(markers[:4] * 1000.0)  # lost markers at the origin, as some exporters write them
    labels = np.array([f"M{k:02d}" for k in range(markers.shape[1])])
    np.savez(tmp_path / "capture.npz", marker_data=mm, marker_labels=labels, mocap_framerate=np.float64(120))
    data = read_markers(tmp_path / "capture.npz")
    assert data.units == "mm" and data.fps == 120 and data.labels[3] == "M03"
    np.testing.assert_allclose(data.markers[np.isfinite(markers[:4])], markers[:4][np.isfinite(markers[:4])], atol=1e-9)
    from latenthuman.core.io.codes import BodyCodes, save_codes

    save_codes(tmp_path / "person.npz", BodyCodes(shape_code=bundle.identity_code(person).numpy(),
                                                  joints=bundle.identity_joints(person).numpy()))
    r = subprocess.run([sys.executable, "-m", "latenthuman", "track", "--markers", str(tmp_path / "capture.npz"),
                        "--shape", str(tmp_path / "person.npz"), "--out", str(tmp_path / "motion.npz"),
                        "--marker-units", "mm"], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "tracked 4 frames of 45 markers (mm)" in r.stdout, r.stdout
    with np.load(tmp_path / "motion.npz") as z:
        assert z["poses"].shape == (4, 72) and float(z["mocap_framerate"]) == 120.0


def test_the_markers_alone_move_the_mean_body_toward_the_person(capture):
    """A short fit from the markers (one round, few steps): the skeleton moves from the model's mean body toward the
    person's own (a training identity, so its skeleton is known), and the markers end nearer their offset off the
    skin than the report calls poor."""
    from latenthuman.core.fitting.marker_body import fit_marker_body
    from latenthuman.core.fitting.markers import MarkerConfig

    bundle, person, markers, _ = capture
    cfg = MarkerConfig(body_frames=5, key_frames=3, body_steps=100, body_rounds=1, first_frame_steps=60, headings=4,
                       probe_heights_m=(1.6, 1.75))
    mb = fit_marker_body(bundle, markers, cfg)
    own = bundle.identity_joints(person).numpy()
    mean = bundle.mean_joints.numpy()

    def rest_error(j):
        return float(np.linalg.norm((j - j[0]) - (own - own[0]), axis=1).mean())

    assert rest_error(mb.joints) < 0.7 * rest_error(mean), (rest_error(mb.joints), rest_error(mean))
    assert mb.surface_m < cfg.poor_body_m and len(mb.key_frames) == 3 and mb.markers_used > 100  # not reported poor
    assert mb.shape_code.shape == (64,) and np.isfinite(mb.shape_code).all()
    assert 0 <= mb.far_markers < mb.markers_used and mb.worst_m >= mb.surface_p90_m


@pytest.mark.slow
def test_a_held_out_persons_body_from_markers_alone(tmp_path):
    """A person no split of the model holds (a test identity), 45 markers, 30 frames: `latenthuman fit --markers` gives
    a skeleton within 15 mm of the person's (rest, from the pelvis; the mean body's is 76 mm off), and `latenthuman
    track --markers` without --shape tracks the capture within 25 mm MPJPE (the issue's bar)."""
    from latenthuman.core.evaluation.marker_bench import marker_sequence
    from latenthuman.core.io.amass import read_amass
    from latenthuman.core.io.codes import load_codes
    from latenthuman.core.io.frames import amass_trans_to_root, smpl_pose_to_project
    from latenthuman.core.model.kinematics import forward_kinematics
    from latenthuman.core.model.poses import smooth_motion
    from latenthuman.core.training.anny import AnnyRig
    from latenthuman.core.training.identities import sample_identity, test_identities

    pytest.importorskip("anny")
    rig = AnnyRig()
    person = test_identities(6)[5]  # 59: short, unlike the mean body; not a person the benchmark reports
    ident = sample_identity(person, 0, rig.local_change_labels)
    body = rig.canonical(ident.phenotype, ident.local_changes)
    frames = 30
    theta = smooth_motion(frames, 321 + person)
    root = np.stack([np.zeros(frames), -np.linspace(0, 0.4, frames), np.full(frames, 1.0)], axis=1)
    markers, true_joints, _ = marker_sequence(body, theta, root, 85, np.random.default_rng([person, 11]))
    np.save(tmp_path / "capture.npy", markers)
    r = subprocess.run([sys.executable, "-m", "latenthuman", "fit", "--markers", str(tmp_path / "capture.npy"),
                        "--out", str(tmp_path / "body.npz")], capture_output=True, text=True, timeout=1200)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "body from 85 markers" in r.stdout and "POOR" not in r.stdout, r.stdout
    joints = load_codes(tmp_path / "body.npz").joints
    _, rest = body.pose(torch.zeros(1, 24, 3, dtype=torch.float64), torch.zeros(1, 3, dtype=torch.float64))
    rest = rest.joints[0].numpy()
    assert np.linalg.norm((joints - joints[0]) - (rest - rest[0]), axis=1).mean() < 0.015
    r = subprocess.run([sys.executable, "-m", "latenthuman", "track", "--markers", str(tmp_path / "capture.npy"),
                        "--out", str(tmp_path / "motion.npz"), "--save-shape", str(tmp_path / "again.npz")],
                       capture_output=True, text=True, timeout=1200)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "body from 85 markers" in r.stdout and "tracked 30 frames" in r.stdout, r.stdout
    again = load_codes(tmp_path / "again.npz").joints
    poses, trans, _ = read_amass(tmp_path / "motion.npz")
    smpl = torch.from_numpy(poses)
    fk = forward_kinematics(smpl_pose_to_project(smpl).float(), torch.from_numpy(again).float()[None].expand(
        frames, -1, -1), amass_trans_to_root(torch.from_numpy(trans), smpl).float())
    assert np.linalg.norm(fk.joints.numpy() - true_joints, axis=-1).mean() < 0.025


@pytest.mark.filterwarnings("ignore:No analog data")  # the writer's: a marker file need not carry any
@pytest.mark.parametrize("storage, screen", [("float", ("+X", "+Z")), ("integer", ("+X", "+Y"))])
def test_a_c3d_file_as_mocap_systems_write_it(capture, tmp_path, storage, screen):
    """A C3D file written by the c3d package's own writer, as a capture system writes one: millimetres, 120 Hz,
    labels, markers the cameras lost flagged by a negative residual; floats (Vicon) or scaled 16-bit integers,
    Z up or Y up (Y_SCREEN). Read back in metres in the project frame (Z up), lost markers NaN."""
    c3d = pytest.importorskip("c3d")
    _, _, markers, _ = capture
    true = markers[:5]
    to_file = np.eye(3) if screen[1] == "+Z" else np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])  # Z-up -> Y-up
    writer = c3d.Writer(point_rate=120.0, point_scale=-1.0 if storage == "float" else 0.1, point_units="mm  ")
    frames = []
    for t in range(len(true)):
        pts = np.zeros((true.shape[1], 5), np.float32)
        seen = np.isfinite(true[t]).all(1)
        pts[seen, :3] = 1000.0 * true[t][seen] @ to_file.T
        pts[~seen, 3] = -1.0
        frames.append((pts, np.zeros((0, 0), np.float32)))
    writer.add_frames(frames)
    writer.set_point_labels([f"M{k:02d}" for k in range(true.shape[1])])
    writer.set_screen_axis(*screen)
    with open(tmp_path / "capture.c3d", "wb") as handle:
        writer.write(handle)
    data = read_markers(tmp_path / "capture.c3d")
    assert data.units == "mm" and data.fps == 120.0 and data.labels[3] == "M03"
    assert data.markers.shape == true.shape
    np.testing.assert_array_equal(np.isnan(data.markers), np.isnan(true))
    ok = np.isfinite(true)
    np.testing.assert_allclose(data.markers[ok], true[ok], atol=1e-4 if storage == "float" else 1e-4 + 0.5e-4)
    (tmp_path / "cut.c3d").write_bytes((tmp_path / "capture.c3d").read_bytes()[:700])
    with pytest.raises(UserInputError, match="cut.c3d"):
        read_markers(tmp_path / "cut.c3d")


def test_bad_marker_files_are_refused_with_a_reason(tmp_path):
    np.savez(tmp_path / "motion_only.npz", poses=np.zeros((3, 72)))
    with pytest.raises(UserInputError, match="marker_data"):
        read_markers(tmp_path / "motion_only.npz")
    np.save(tmp_path / "flat.npy", np.zeros((5, 3)))
    with pytest.raises(UserInputError, match=r"\(frames, markers, 3\)"):
        read_markers(tmp_path / "flat.npy")
    np.save(tmp_path / "lost.npy", np.full((5, 40, 3), np.nan))
    with pytest.raises(UserInputError, match="missing"):
        read_markers(tmp_path / "lost.npy")
