"""``bench track``: tracking an unseen motion from noisy point clouds (paper section 4.5, Tables 2 and 4)."""

from __future__ import annotations

import numpy as np
import torch

from .fit_bench import iou_against


def run(checkpoint: str | None, frames: int, points: list[int], shape_source: str = "fit",
        settings: dict | None = None, log=print) -> dict:
    """A held-out person (``shape_source`` "fit": fitted on a dense first frame; "train": a training identity's learnt
    code) in an unseen procedural motion of ``frames`` frames, tracked from ``points``-point clouds with 5 mm noise
    (paper Table 2) and in both pose spaces at 1000 points (Table 4); ``settings``: TrackConfig fields to override.
    Per run: IoU against the true body, MPJPE, frames/s and threads."""
    from ..fitting.config import FitConfig, TrackConfig
    from ..fitting.fit import fit
    from ..fitting.track import track
    from ..geometry import sample_surface
    from ..model.bundle import ModelBundle
    from ..model.kinematics import forward_kinematics
    from ..model.poses import smooth_motion
    from ..training.anny import AnnyRig
    from ..training.identities import sample_identity, test_identities

    bundle = ModelBundle.load(checkpoint)
    rig = AnnyRig()
    person = test_identities(2)[1] if shape_source == "fit" else int(bundle.train_identities[1])
    ident = sample_identity(person, 0, rig.local_change_labels)
    body = rig.canonical(ident.phenotype, ident.local_changes)
    motion = smooth_motion(frames, 123)  # an unseen motion: procedural keys, slerped
    root = np.stack([np.zeros(frames), -np.linspace(0, 0.3, frames), np.full(frames, 1.0)], axis=1)
    rng = np.random.default_rng(5)
    # the shape: fitted once on a dense first frame (the person is unseen)
    v0, _ = body.pose(torch.from_numpy(motion[0]), torch.from_numpy(root[0]))
    s0 = sample_surface(v0[0].numpy(), body.faces, body.weights.numpy(), 4000, rng)
    shape = fit(bundle, s0["points"], s0["normals"], FitConfig(), extract_mesh=False)
    if shape_source == "train":  # the learnt code and skeleton; the fit only gives the first pose
        shape.shape_code = bundle.identity_code(person).numpy()
        shape.joints = bundle.identity_joints(person).numpy()
    gt_verts, gt_joints = [], []
    for t in range(frames):
        v, skel = body.pose(torch.from_numpy(motion[t]), torch.from_numpy(root[t]))
        gt_verts.append(v[0].numpy())
        gt_joints.append(skel.joints[0].numpy())
    out: dict = {}
    # the point-count rows use the default tracker (TrackConfig: direct 6D rotations); the two
    # pose-space rows are the paper's Table 4 comparison at 1000 points
    default_space = TrackConfig().pose_space
    runs = [(str(p), p, default_space) for p in points] + [("direct_1000", 1000, "direct"), ("latent_1000", 1000, "latent")]
    for name, n_points, space in runs:
        clouds = []
        for t in range(frames):
            s = sample_surface(gt_verts[t], body.faces, body.weights.numpy(), n_points, rng)
            clouds.append(s["points"] + rng.normal(scale=0.005, size=s["points"].shape))  # paper: sigma 0.005
        tcfg = TrackConfig(pose_space=space)
        for key, value in (settings or {}).items():
            setattr(tcfg, key, value)
        res = track(bundle, clouds, shape.shape_code, shape.joints, tcfg,
                    init_theta=shape.theta, init_root=shape.root)
        fk = forward_kinematics(torch.from_numpy(res.theta).float(),
                                torch.from_numpy(shape.joints)[None].expand(frames, -1, -1),
                                torch.from_numpy(res.root).float())
        mpjpe = float(np.linalg.norm(fk.joints.numpy() - np.stack(gt_joints), axis=-1).mean())
        ious = [iou_against(bundle, shape.shape_code, shape.joints, res.theta[t], res.root[t], gt_verts[t],
                            body.faces, rng, n=20_000) for t in range(frames)]
        out[name] = {"iou": float(np.mean(ious)), "mpjpe_m": mpjpe, "fps": res.fps, "threads": res.threads}
        log(f"{name}: IoU {out[name]['iou']:.2f} %, MPJPE {mpjpe * 1000:.1f} mm, {res.fps:.2f} frames/s "
            f"({res.threads_chosen})")
    return out


