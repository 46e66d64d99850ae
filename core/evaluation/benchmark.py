"""``latenthuman eval``: reconstruction quality on our splits (paper section 4.2, Table 1).

Splits (see :mod:`latenthuman.core.training.identities`): ``seen`` = training identities in held-out poses
(pose indices from 1000 on; like AMASS/DFaust), evaluated with their learned codes; ``unseen`` =
every 10th identity (like AMASS/MoVi), with the paper's protocol: the shape code is optimised on
the first frame of the identity's sequence, then every other frame is evaluated with it fixed.
Ground truth per frame is recomputed from Anny (identity + theta are stored in the dataset):
100k points uniform in the 1.1x box with exact inside labels, 100k surface points.

``--baseline rigid``: the honest floor - the canonical T-pose mesh of the same identity cut into
its 24 parts (each triangle to the part of its largest weight) and moved rigidly by the bone
transforms (no pose-dependent shape, no blending).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import torch

from ..errors import UserInputError
from ..geometry import sample_mesh_surface
from ..model.bundle import ModelBundle
from ..model.extract import ExtractConfig, extract
from ..model.posed_sdf import BodyEvaluator
from ..progress import Progress, notify
from ..training.anny import AnnyRig
from ..training.dataset import load_all
from ..training.identities import sample_identity
from ..training.sdf_samples import evaluation_ground_truth
from .metrics import chamfer_fscore, iou


@dataclass
class EvalConfig:
    points: int = 100_000
    resolution: int = 128
    fscore_tau_m: float = 0.01
    code_steps: int = 300  #: shape-code optimisation steps on an unseen identity's first frame
    seed: int = 0


def fit_shape_code(bundle: ModelBundle, frame: dict[str, np.ndarray], steps: int, seed: int = 0) -> torch.Tensor:
    """Optimise z_s (network frozen) to one frame's supervision: surface points on the zero set,
    near/box points at their signed distance (the paper's auto-decoder inference)."""
    model = bundle.sdf
    code = bundle.mean_code.clone().requires_grad_(True)
    opt = torch.optim.Adam([code], lr=5e-3)
    g = torch.Generator().manual_seed(seed)
    surf = torch.from_numpy(frame["surf_points"]).float()
    off = torch.from_numpy(np.concatenate([frame["near_points"], frame["box_points"]])).float()
    off_sdf = torch.from_numpy(np.concatenate([frame["near_sdf"], frame["box_sdf"]])).float()
    joints = torch.from_numpy(frame["joints"]).float()
    theta = torch.from_numpy(frame["theta"]).float()
    for _ in range(steps):
        i = torch.randint(len(surf), (1024,), generator=g)
        j = torch.randint(len(off), (1024,), generator=g)
        ev = BodyEvaluator(model, code.detach(), joints, theta)
        pts = torch.cat([surf[i], off[j]])
        parts = ev.parts_for(pts)
        s, _ = model.part_sdf(pts, torch.zeros(len(pts), dtype=torch.long), parts, code[None], ev.joints,
                              ev.skel.bone_transforms, ev.feat)
        blend = model.blend(s)[0]
        target = torch.cat([torch.zeros(len(i)), off_sdf[j]])
        loss = (blend - target).abs().mean() / model.cfg.coord_scale_m + 1e-3 * (code**2).sum()
        opt.zero_grad()
        loss.backward()
        opt.step()
    return code.detach()


def _ground_truth(rig: AnnyRig, frame: dict, seed: int, count: int, cache: dict):
    ident = int(frame["identity"])
    if ident not in cache:
        ph = sample_identity(ident, seed, rig.local_change_labels)
        cache.clear()
        cache[ident] = rig.canonical(ph.phenotype, ph.local_changes)
    body = cache[ident]
    verts, _ = body.pose(torch.from_numpy(frame["theta"]).double())
    verts = verts[0].numpy()
    rng = np.random.default_rng([seed, ident, int(frame["pose_index"]), 99])
    return body, verts, evaluation_ground_truth(verts, body.faces, rng, count=count)


def rigid_baseline_mesh(body, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Canonical mesh cut into parts (triangle -> part of its vertices' summed weights), each part
    moved rigidly by its bone transform."""
    faces = body.faces
    w = body.weights.numpy()
    face_part = w[faces].sum(1).argmax(1)
    _, skel = body.pose(torch.from_numpy(theta).double())
    bones = skel.bone_transforms[0].numpy()
    verts, out_faces = [], []
    base = 0
    v_canon = body.vertices.numpy()
    for b in range(24):
        f = faces[face_part == b]
        if not len(f):
            continue
        used, inv = np.unique(f, return_inverse=True)
        verts.append(v_canon[used] @ bones[b, :3, :3].T + bones[b, :3, 3])
        out_faces.append(inv.reshape(-1, 3) + base)
        base += len(used)
    return np.concatenate(verts), np.concatenate(out_faces)


def evaluate(
    bundle: ModelBundle | None,
    data_dir: str,
    split: str,
    limit: int | None = None,
    cfg: EvalConfig | None = None,
    baseline: str | None = None,
    progress: Progress | None = None,
    data_seed: int = 0,
) -> dict:
    cfg = cfg or EvalConfig()
    if split not in ("seen", "unseen"):
        raise UserInputError(f"unknown split {split!r}; use seen or unseen")
    data = load_all(data_dir)
    n = len(data["identity"])
    order = np.lexsort((data["pose_index"], data["identity"]))
    frames = [{k: v[i] for k, v in data.items()} for i in order]
    rig = AnnyRig()
    codes: dict[int, torch.Tensor] = {}
    first_seen: set[int] = set()
    eval_frames = []
    for f in frames:
        if limit and len(eval_frames) >= limit:
            break
        ident = int(f["identity"])
        if split == "unseen" and ident not in first_seen:
            # the first frame of an unseen identity fits its code; the rest of the sequence is
            # evaluated (the baseline skips the same frames so both see the same ones)
            first_seen.add(ident)
            if baseline is None:
                codes[ident] = fit_shape_code(bundle, f, cfg.code_steps, cfg.seed)
            continue
        if baseline is None and split == "seen":
            codes.setdefault(ident, bundle.identity_code(ident))
        eval_frames.append(f)
    if not eval_frames:
        raise UserInputError(f"{data_dir} gives no frame to evaluate ({n} samples)")
    cache: dict = {}
    ious, chamfers, fscores, times = [], [], [], []
    for i, f in enumerate(eval_frames):
        t0 = time.perf_counter()
        body, verts, gt = _ground_truth(rig, f, data_seed, cfg.points, cache)
        rng = np.random.default_rng([cfg.seed, i])
        if baseline == "rigid":
            pv, pf = rigid_baseline_mesh(body, f["theta"].astype(np.float64))
            from ..geometry import inside

            pred_in = inside(gt["uniform_points"], pv, pf)
            pred_surf = sample_mesh_surface(pv, pf, cfg.points, rng)
        else:
            ident = int(f["identity"])
            ev = BodyEvaluator(bundle.sdf, codes[ident], f["joints"], f["theta"])
            pred_in = (ev.sdf(torch.from_numpy(gt["uniform_points"]).float()) < 0).numpy()
            mesh = extract(bundle.sdf, codes[ident], f["joints"], f["theta"],
                           cfg=ExtractConfig(resolution=cfg.resolution))
            pred_surf = sample_mesh_surface(mesh.vertices, mesh.faces, cfg.points, rng)
        ious.append(iou(pred_in, gt["uniform_inside"]))
        c, fs = chamfer_fscore(pred_surf, gt["surface_points"], cfg.fscore_tau_m)
        chamfers.append(c)
        fscores.append(fs)
        times.append(time.perf_counter() - t0)
        notify(progress, i + 1, len(eval_frames), "frames")
    return {"iou": float(np.mean(ious)), "chamfer_l1": float(np.mean(chamfers)), "fscore": float(np.mean(fscores)),
            "frames": len(eval_frames), "split": split, "baseline": baseline or "none",
            "seconds_per_frame": float(np.mean(times)),
            "per_frame": {"iou": ious, "chamfer_l1": chamfers, "fscore": fscores}}
