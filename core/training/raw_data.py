"""Raw, non-watertight scans as training data (paper section 3.3: "trained and fine-tuned directly
on non-watertight raw data").

The paper's losses need only surface points with normals and each point's parts: the manifold
terms (Eqs. 5, 10), the normals (Eq. 6), the eikonal term (Eq. 7) everywhere, the non-manifold
term (Eq. 8) at points off the surface and the one-sided term (Eq. 9). A raw scan gives exactly
those; it gives no signed distance (no inside where there are holes or one view). So a raw sample
has the shards' usual arrays with the signed distances NaN: the trainer's SDF regression and the
part bound's hinge (ours, for watertight data) see no known value there and vanish, and every
term of the paper stays (:func:`latenthuman.core.training.losses.training_losses`).

Two sources: simulated raw scans of Anny bodies (``latenthuman data build --raw``: depth views,
holes, noise; the body's pose and joints known, as a registration gives them) and a folder of
real scans (``latenthuman data import-scans``: each fitted with the shipped model for its pose,
joints and a first code; :mod:`.import_scans`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..model.skeleton import NUM_JOINTS
from .sdf_samples import SamplingConfig


@dataclass
class RawScanConfig:
    """How ``data build --raw`` simulates a raw scan (core.training.synthetic_scans.ScanConfig)."""

    views: int = 3  #: depth views around the body (0: the whole surface, still holed and noisy)
    pixels: int = 200
    noise_m: float = 0.003
    holes: int = 3
    points: int = 20_000


def estimate_normals(points: np.ndarray, k: int = 16, reference: np.ndarray | None = None) -> np.ndarray:
    """(N, 3) unit normals of a point cloud: the smallest principal direction of each point's k
    nearest neighbours (scipy's KD-tree), turned to agree with ``reference`` (the scanner's own
    normals, or the fitted body's SDF gradient) where given."""
    from scipy.spatial import cKDTree

    pts = np.asarray(points, np.float64)
    k = min(k, len(pts))
    _, idx = cKDTree(pts).query(pts, k=k)
    nb = pts[idx] - pts[idx].mean(1, keepdims=True)
    _, vecs = np.linalg.eigh(np.einsum("nki,nkj->nij", nb, nb))
    n = vecs[:, :, 0]
    if reference is not None:
        n = np.where(((n * reference).sum(1) < 0)[:, None], -n, n)
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)


def every_point(n: int, m: int, rng: np.random.Generator) -> np.ndarray:
    """(m,) indices into n points that use each point as evenly as m allows: a random subset when
    m <= n, else every point floor(m / n) or ceil(m / n) times. Drawing m with replacement from n
    leaves e^(-m/n) of the points out (a third of a scan at m = n)."""
    reps = -(-m // n)
    return np.concatenate([rng.permutation(n) for _ in range(reps)])[:m]


def raw_supervision(points: np.ndarray, normals: np.ndarray, weights: np.ndarray, cfg: SamplingConfig,
                    rng: np.random.Generator) -> dict[str, np.ndarray]:
    """The supervision of one raw scan, in a shard's arrays (as :func:`.sdf_samples.sample_body`):
    ``points`` (N, 3) in the body's canonical root placement, ``normals`` (N, 3), ``weights``
    (N, 24) each point's part weights. Surface points are drawn from the scan (with repetition when
    it has fewer than M: every point once before any twice, :func:`every_point`); near points are
    other scan points moved N(0, sigma) along their normals;
    box points are uniform in the padded boxes of the points each part owns (parts the scan missed
    give their share to the others). Signed distances are unknown: NaN."""
    pts, nrm, w = (np.asarray(a, np.float64) for a in (points, normals, weights))
    m, n = cfg.surface_points, len(pts)
    top = np.argsort(-w, axis=1)[:, :2]
    top_w = np.take_along_axis(w, top, axis=1)
    sel, near_sel = every_point(n, m, rng), every_point(n, m, rng)
    near = pts[near_sel] + rng.normal(scale=cfg.near_sigma_m, size=(m, 1)) * nrm[near_sel]
    labels = top[:, 0]
    present = [b for b in range(NUM_JOINTS) if (labels == b).sum() >= 8]
    per_part = np.full(len(present), cfg.box_points // len(present))
    per_part[: cfg.box_points - per_part.sum()] += 1
    box, box_parts = [], []
    for b, count in zip(present, per_part, strict=True):
        own = pts[labels == b]
        lo, hi = own.min(0) - cfg.box_padding_m, own.max(0) + cfg.box_padding_m
        box.append(rng.uniform(lo, hi, size=(count, 3)))
        box_parts.append(np.full(count, b))
    return {
        "surf_points": pts[sel].astype(np.float32),
        "surf_normals": nrm[sel].astype(np.float32),
        "surf_parts": top[sel].astype(np.uint8),
        "surf_weights": top_w[sel].astype(np.float32),
        "near_points": near.astype(np.float32),
        "near_sdf": np.full(m, np.nan, np.float32),
        "near_parts": labels[near_sel].astype(np.uint8),
        "box_points": np.concatenate(box).astype(np.float32),
        "box_sdf": np.full(cfg.box_points, np.nan, np.float32),
        "box_parts": np.concatenate(box_parts).astype(np.uint8),
    }


def simulated_raw_sample(vertices: np.ndarray, faces: np.ndarray, weights: np.ndarray, raw: RawScanConfig,
                         cfg: SamplingConfig, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """A raw scan of a posed body (depth views, holes, noise: core.training.synthetic_scans) as
    training supervision: normals estimated from the noisy points (turned toward the side the
    camera saw), part weights of the nearest body vertex (what a registration gives)."""
    from scipy.spatial import cKDTree

    from .synthetic_scans import ScanConfig, simulate_scan

    pts, seen = simulate_scan(vertices, faces, ScanConfig(views=raw.views, pixels=raw.pixels, noise_m=raw.noise_m,
                                                          holes=raw.holes, points=raw.points), rng)
    nrm = estimate_normals(pts, reference=seen)
    _, nearest = cKDTree(np.asarray(vertices)).query(pts)
    return raw_supervision(pts, nrm, np.asarray(weights)[nearest], cfg, rng)


def is_raw(arrays: dict[str, np.ndarray]) -> np.ndarray:
    """(S,) which samples of a shard (or a loaded dataset) carry no signed distances."""
    return ~np.isfinite(arrays["near_sdf"]).any(axis=1)
