"""Raw-scan simulation for robustness work (data issue, item 5): virtual depth-camera views,
holes, noise, outliers and loose "clothing", giving non-watertight clouds with normals.

A view is a pinhole depth camera looking at the body's centre from a distance: dense surface
samples are projected into a ``pixels`` x ``pixels`` image and only the nearest sample per
pixel that faces the camera survives (a z-buffer), which is what a depth sensor records.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .sampling import sample_surface


@dataclass
class ScanConfig:
    views: int = 0  #: 0 = the complete surface; k = k depth views around the body
    pixels: int = 160
    noise_m: float = 0.0
    holes: int = 0  #: spheres of radius ~5-12 cm removed
    outliers: float = 0.0  #: fraction of points added uniformly in the padded box
    clothing_m: float = 0.0  #: max outward offset of a smooth "loose clothing" field
    points: int = 1000  #: points returned (subsampled)
    dense: int = 150_000  #: surface samples before visibility


def _views(points: np.ndarray, normals: np.ndarray, k: int, pixels: int, rng: np.random.Generator) -> np.ndarray:
    centre = points.mean(0)
    radius = np.linalg.norm(points - centre, axis=1).max()
    keep = np.zeros(len(points), dtype=bool)
    start = rng.uniform(0, 2 * np.pi)
    for v in range(k):
        ang = start + 2 * np.pi * v / k
        cam = centre + 3.0 * radius * np.array([np.sin(ang), -np.cos(ang), 0.15])
        fwd = centre - cam
        fwd /= np.linalg.norm(fwd)
        right = np.cross(fwd, [0, 0, 1.0])
        right /= np.linalg.norm(right)
        up = np.cross(right, fwd)
        rel = points - cam
        depth = rel @ fwd
        facing = (normals * -rel).sum(1) > 0
        x, y = rel @ right / depth, rel @ up / depth
        span = max(np.abs(x).max(), np.abs(y).max()) * 1.01
        px = ((x / span + 1) / 2 * (pixels - 1)).round().astype(int)
        py = ((y / span + 1) / 2 * (pixels - 1)).round().astype(int)
        pix = py * pixels + px
        order = np.lexsort((depth, pix))  # per pixel, nearest first
        first = np.ones(len(order), dtype=bool)
        first[1:] = pix[order][1:] != pix[order][:-1]
        visible = np.zeros(len(points), dtype=bool)
        visible[order[first]] = True
        keep |= visible & facing
    return keep


def simulate_scan(vertices: np.ndarray, faces: np.ndarray, cfg: ScanConfig, rng: np.random.Generator):
    """(points (N, 3), normals (N, 3)) of a simulated raw scan of a posed mesh."""
    s = sample_surface(np.asarray(vertices, np.float64), np.asarray(faces), np.zeros((len(vertices), 1)),
                       cfg.dense if cfg.views else max(cfg.points * 4, 4000), rng)
    pts, nrm = s["points"], s["normals"]
    if cfg.clothing_m > 0:
        # a smooth offset field: a few random low-frequency waves, clipped to [0, clothing_m]
        field = np.zeros(len(pts))
        for _ in range(4):
            k = rng.normal(size=3) * 6.0
            field += np.sin(pts @ k + rng.uniform(0, 2 * np.pi))
        field = (field / 4 + 1) / 2
        pts = pts + nrm * (cfg.clothing_m * field)[:, None]
    if cfg.views:
        keep = _views(pts, nrm, cfg.views, cfg.pixels, rng)
        pts, nrm = pts[keep], nrm[keep]
    for _ in range(cfg.holes):
        c = pts[rng.integers(len(pts))]
        r = rng.uniform(0.05, 0.12)
        keep = np.linalg.norm(pts - c, axis=1) > r
        pts, nrm = pts[keep], nrm[keep]
    if len(pts) > cfg.points:
        sel = rng.choice(len(pts), cfg.points, replace=False)
        pts, nrm = pts[sel], nrm[sel]
    if cfg.noise_m > 0:
        pts = pts + rng.normal(scale=cfg.noise_m, size=pts.shape)
    if cfg.outliers > 0:
        n_out = int(round(cfg.outliers * len(pts)))
        lo, hi = pts.min(0) - 0.2, pts.max(0) + 0.2
        out = rng.uniform(lo, hi, size=(n_out, 3))
        out_n = rng.normal(size=(n_out, 3))
        out_n /= np.linalg.norm(out_n, axis=1, keepdims=True)
        pts, nrm = np.concatenate([pts, out]), np.concatenate([nrm, out_n])
    return pts, nrm


#: the fitting benchmark's conditions (issue 6): name -> (pose kind, scan config)
FIT_CONDITIONS: dict[str, tuple[str, ScanConfig]] = {
    "apose_1000": ("apose", ScanConfig(points=1000)),
    "any_pose": ("procedural", ScanConfig(points=1000)),
    "partial_view": ("apose", ScanConfig(views=1, points=1000, noise_m=0.002)),
    "clothed": ("apose", ScanConfig(points=1000, clothing_m=0.02, noise_m=0.002, outliers=0.02, holes=2)),
}
