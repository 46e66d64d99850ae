"""Reconstruction metrics as NASA/LEAP/LatentHuman report them (paper section 4.2).

* IoU: on points uniform in the padded bounding box, inside by the prediction vs the truth.
* Chamfer-L1: (mean pred->gt + mean gt->pred) / 2 of nearest-neighbour Euclidean distances
  between surface samples (metres).
* F-score at a threshold tau: harmonic mean of precision (pred points within tau of gt) and
  recall (gt points within tau of pred), in percent.
* MPJPE: mean Euclidean joint error.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from ..geometry import point_to_mesh_distance, sample_mesh_surface


def iou(pred_inside: np.ndarray, gt_inside: np.ndarray) -> float:
    """Percent."""
    pred_inside, gt_inside = np.asarray(pred_inside, bool), np.asarray(gt_inside, bool)
    union = np.logical_or(pred_inside, gt_inside).sum()
    return 100.0 * float(np.logical_and(pred_inside, gt_inside).sum()) / max(int(union), 1)


def chamfer_fscore(pred: np.ndarray, gt: np.ndarray, tau_m: float = 0.01) -> tuple[float, float]:
    """(Chamfer-L1 in metres, F-score at ``tau_m`` in percent) between two point samples."""
    d_pg = cKDTree(gt).query(pred, workers=-1)[0]
    d_gp = cKDTree(pred).query(gt, workers=-1)[0]
    chamfer = 0.5 * (d_pg.mean() + d_gp.mean())
    precision, recall = (d_pg < tau_m).mean(), (d_gp < tau_m).mean()
    f = 0.0 if precision + recall == 0 else 2 * precision * recall / (precision + recall)
    return float(chamfer), 100.0 * float(f)


def one_sided_distance(points: np.ndarray, surface: np.ndarray) -> np.ndarray:
    """Per-point distance (m) from ``points`` to the nearest of ``surface`` samples (D_s2m)."""
    return cKDTree(surface).query(points, workers=-1)[0]


def mpjpe(pred_joints: np.ndarray, gt_joints: np.ndarray) -> float:
    return float(np.linalg.norm(np.asarray(pred_joints) - np.asarray(gt_joints), axis=-1).mean())


def mesh_chamfer_l1(va, fa, vb, fb, count: int = 100_000, seed: int = 0) -> float:
    """Chamfer-L1 between two meshes with exact point-to-surface distances (no sampling floor)."""
    rng = np.random.default_rng(seed)
    pa = sample_mesh_surface(va, fa, count, rng)
    pb = sample_mesh_surface(vb, fb, count, rng)
    return 0.5 * float(point_to_mesh_distance(pa, vb, fb).mean() + point_to_mesh_distance(pb, va, fa).mean())
