"""Mesh extraction from the body SDF (issue: fast extraction; paper section 4 meshes).

Coarse-to-fine narrow-band evaluation, as Occupancy Networks' MISE but with the SDF's own
distance bound: start on a ``start_resolution`` grid over the posed body's capsule box; at each
level, upsample the values trilinearly, and evaluate the network only at the grid points of
cells that may hold the surface (|s| at a corner below ``band`` cell diagonals); repeat until the
target resolution. Points never evaluated keep their interpolated value, which lies far from
the zero level, so only the sign matters there. Each point is evaluated on its K nearest parts
(:class:`~latenthuman.core.evaluator.BodyEvaluator`). scikit-image's marching cubes then runs
on the masked narrow band only. Deterministic: no randomness anywhere.

Part culling is hierarchical: the coarsest grid evaluates each point on its K nearest parts (by
capsule distance); a point of a finer level inherits the parts of an evaluated point of the
level above (a corner of its parent cell) and keeps those whose value there is within
``cull_margin_m`` + 2 x (the distance between the two points) of the smallest (SDFs are ~1-Lipschitz,
so a part cannot come closer than that). A dropped part lies at least ``cull_margin_m`` above
the minimum, so it would change the SoftMin by at most (1/lambda) exp(-lambda * margin) each
(0.37 mm at lambda = 50 and 0.08 m; measured against every part: < 0.3 mm Chamfer). The
default margin is therefore 4 / lambda: the same bound for a model trained with a sharper SoftMin,
which needs fewer parts per point.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import torch

from .errors import UserInputError
from .evaluator import BodyEvaluator
from .model import LatentHumanSDF, candidate_parts


@dataclass
class ExtractConfig:
    resolution: int = 128  #: cells along the longest side of the box
    start_resolution: int = 32
    band: float = 1.0  #: refine cells whose corner |s| < band * cell diagonal
    candidates: int | None = None  #: parts per point (None: the model's K; 24: every part)
    dense: bool = False  #: evaluate every grid point (reference, slow)
    hierarchical_culling: bool = True  #: inherit candidate parts from the coarser level
    cull_margin_m: float | None = None  #: None: 4 / the model's SoftMin lambda (0.08 m at the paper's 50)
    coarse_candidates: int = 6  #: K on the coarsest grid
    largest_component: bool = True
    #: with largest_component False: drop components with fewer faces than this fraction of the
    #: largest (floaters); 0 keeps everything. A body in an extreme pose can come out in pieces
    #: (a hand pinched off at the wrist): fitting reports keep the pieces that matter.
    min_component_fraction: float = 0.0
    padding_m: float = 0.08


@dataclass
class Mesh:
    vertices: np.ndarray  #: (V, 3) float32, metres, posed space
    faces: np.ndarray  #: (F, 3) int64
    normals: np.ndarray  #: (V, 3) unit outward normals
    weights: np.ndarray  #: (V, 24) part weights from the SoftMin (rows sum to 1)
    stats: dict = field(default_factory=dict)


def _grid_shape(lo: np.ndarray, hi: np.ndarray, resolution: int) -> tuple[float, np.ndarray]:
    extent = hi - lo
    h = float(extent.max()) / resolution
    cells = np.maximum(np.ceil(extent / h).astype(int), 1)
    return h, cells


def _cell_mask(values: torch.Tensor, threshold: float) -> torch.Tensor:
    """Cells (n-1)^3 with any corner |value| < threshold (or a sign change)."""
    v = values
    mn = torch.full([s - 1 for s in v.shape], float("inf"))
    sgn_pos = torch.zeros(mn.shape, dtype=torch.bool)
    sgn_neg = torch.zeros(mn.shape, dtype=torch.bool)
    for dx in (0, 1):
        for dy in (0, 1):
            for dz in (0, 1):
                c = v[dx : v.shape[0] - 1 + dx, dy : v.shape[1] - 1 + dy, dz : v.shape[2] - 1 + dz]
                mn = torch.minimum(mn, c.abs())
                sgn_pos |= c > 0
                sgn_neg |= c <= 0
    return (mn < threshold) | (sgn_pos & sgn_neg)


def _corners_of(cells: torch.Tensor) -> torch.Tensor:
    """Boolean mask of the grid points touching any marked cell: shape = cells + 1."""
    pts = torch.zeros([s + 1 for s in cells.shape], dtype=torch.bool)
    for dx in (0, 1):
        for dy in (0, 1):
            for dz in (0, 1):
                pts[dx : dx + cells.shape[0], dy : dy + cells.shape[1], dz : dz + cells.shape[2]] |= cells
    return pts


def extract(
    model: LatentHumanSDF,
    shape_code,
    joints,
    theta,
    root=None,
    cfg: ExtractConfig | None = None,
) -> Mesh:
    """Extract the body surface as a mesh with normals and per-vertex 24-part weights."""
    cfg = cfg or ExtractConfig()
    if not 16 <= cfg.resolution <= 1024:
        raise UserInputError(f"resolution {cfg.resolution} is out of range; use 16 to 1024")
    t0 = time.perf_counter()
    ev = BodyEvaluator(model, shape_code, joints, theta, root, candidates=cfg.candidates)
    lo, hi = (b.numpy().astype(np.float64) for b in ev.bounds(cfg.padding_m))
    h, cells = _grid_shape(lo, hi, cfg.resolution)
    start = min(cfg.start_resolution, cfg.resolution)
    levels = 0 if cfg.dense else max(0, int(np.floor(np.log2(cfg.resolution / start))))
    # the coarsest grid divides the final one by 2^levels exactly
    coarse_cells = np.ceil(cells / 2**levels).astype(int)
    cells = coarse_cells * 2**levels
    hc = h * 2**levels

    def grid_points(n_cells: np.ndarray, step: float) -> torch.Tensor:
        axes = [torch.arange(n + 1, dtype=torch.float64) * step + lo[i] for i, n in enumerate(n_cells)]
        g = torch.stack(torch.meshgrid(*axes, indexing="ij"), dim=-1)
        return g.to(torch.float32)

    pts = grid_points(coarse_cells, hc).reshape(-1, 3)
    cull = cfg.hierarchical_culling and not cfg.dense and (cfg.candidates or 0) < model.cfg.num_parts
    k0 = min(cfg.coarse_candidates if cull else ev.k, model.cfg.num_parts)
    parts0 = None
    if cull:
        parts0 = candidate_parts(pts, ev.seg_start, ev.seg_end, model.part_radius, k0)
    flat, parts_prev, vals_prev = _evaluate(ev, model, pts, parts0)
    values = flat.reshape([int(c) + 1 for c in coarse_cells])
    rows_prev = torch.arange(values.numel(), dtype=torch.int64).reshape(values.shape)
    step = hc
    for _ in range(levels):
        step /= 2
        values = torch.nn.functional.interpolate(
            values[None, None], size=[2 * s - 1 for s in values.shape], mode="trilinear", align_corners=True
        )[0, 0]
        near = _cell_mask(values, cfg.band * step * np.sqrt(3))
        todo = _corners_of(near)
        idx = todo.nonzero()
        rows = torch.full(values.shape, -1, dtype=torch.int64)
        if len(idx):
            p = (idx.to(torch.float64) * step + torch.from_numpy(lo)).to(torch.float32)
            parts = None
            if cull:
                margin = cfg.cull_margin_m if cfg.cull_margin_m is not None else 4.0 / model.cfg.softmin_lambda
                parts = _inherit_parts(idx, rows_prev, parts_prev, vals_prev, margin, step)
            new_vals, parts_prev, vals_prev = _evaluate(ev, model, p, parts)
            values[todo] = new_vals
            rows[todo] = torch.arange(len(idx))
        rows_prev = rows
    vol = values.numpy()
    if not (vol < 0).any() or not (vol > 0).any():
        raise UserInputError("the SDF has no zero crossing in the body's box (an empty or a full volume); "
                             "check the shape code and pose")
    mask = _cell_mask(values, step * np.sqrt(3)).numpy()
    mask_pts = np.zeros(vol.shape, dtype=bool)
    mask_pts[:-1, :-1, :-1] = mask
    from skimage import measure

    try:
        # with scikit-image's default winding the faces of our negative-inside field face outward
        # (tests check a positive volume and normals that agree with the face winding)
        verts, faces, normals, _ = measure.marching_cubes(vol, level=0.0, spacing=(step,) * 3, mask=mask_pts)
    except (ValueError, RuntimeError) as exc:
        raise UserInputError(f"marching cubes failed: {exc}") from exc
    verts = verts + lo
    normals = -normals  # skimage's normals point down the field; ours point outward (up the SDF)
    if len(faces) and (cfg.largest_component or cfg.min_component_fraction > 0):
        verts, faces, normals = _components(verts, faces, normals, 1.0 if cfg.largest_component
                                            else cfg.min_component_fraction)
    # part weights from the K0 nearest parts (as the coarse level): the labels then agree with
    # evaluating every part, also where several torso parts meet
    wk = ev if ev.k >= k0 else BodyEvaluator(model, shape_code, joints, theta, root, candidates=k0)
    weights = wk.part_weights(torch.from_numpy(verts.astype(np.float32))).numpy()
    ev.evaluations += wk.evaluations if wk is not ev else 0
    stats = {"seconds": time.perf_counter() - t0, "evaluations": int(ev.evaluations), "grid": cells.tolist(),
             "voxel_m": step, "vertices": len(verts), "faces": len(faces)}
    return Mesh(vertices=verts.astype(np.float32), faces=faces.astype(np.int64), normals=normals.astype(np.float32),
                weights=weights, stats=stats)


def _evaluate(ev: BodyEvaluator, model: LatentHumanSDF, points: torch.Tensor, parts: torch.Tensor | None,
              chunk: int = 32768):
    """Blended SDF, the parts evaluated and their values, chunk by chunk, without gradients."""
    vals, part_out, part_vals = [], [], []
    with torch.no_grad():
        for i in range(0, len(points), chunk):
            s, pp, _ = ev.part_values(points[i : i + chunk], parts=None if parts is None else parts[i : i + chunk])
            vals.append(model.blend(s)[0])
            part_out.append(pp)
            part_vals.append(s)
    return torch.cat(vals), torch.cat(part_out), torch.cat(part_vals)


def _inherit_parts(idx: torch.Tensor, rows_prev: torch.Tensor, parts_prev: torch.Tensor, vals_prev: torch.Tensor,
                   margin: float, step: float) -> torch.Tensor:
    """Candidate parts (M, K) of fine grid points ``idx`` (M, 3) from an evaluated corner of their
    parent cell one level up (-1 where a part is dropped)."""
    row = torch.full((len(idx),), -1, dtype=torch.int64)
    dist = torch.zeros(len(idx))
    shape = torch.tensor(rows_prev.shape)
    for off in ((0, 0, 0), (1, 0, 0), (0, 1, 0), (0, 0, 1), (1, 1, 0), (1, 0, 1), (0, 1, 1), (1, 1, 1)):
        parent = torch.minimum((idx + torch.tensor(off)) // 2, shape - 1)
        r = rows_prev[parent[:, 0], parent[:, 1], parent[:, 2]]
        take = (row < 0) & (r >= 0)
        row[take] = r[take]
        dist[take] = ((parent[take] * 2 - idx[take]).double().norm(dim=1) * step).float()
    missing = row < 0
    row = row.clamp_min(0)
    pp, pv = parts_prev[row], vals_prev[row]
    best = pv.min(dim=1, keepdim=True).values
    keep = (pv <= best + margin + 2 * dist[:, None]) & (pp >= 0)
    keep[missing] = True  # no evaluated parent: keep the parent's full list (conservative)
    return torch.where(keep, pp, torch.full_like(pp, -1))


def _components(verts: np.ndarray, faces: np.ndarray, normals: np.ndarray, fraction: float):
    """Keep the connected components with at least ``fraction`` of the largest one's faces
    (1.0: the largest only)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    n = len(verts)
    r = np.concatenate([faces[:, 0], faces[:, 1], faces[:, 2]])
    c = np.concatenate([faces[:, 1], faces[:, 2], faces[:, 0]])
    _, lab = connected_components(coo_matrix((np.ones_like(r), (r, c)), shape=(n, n)), directed=False)
    face_lab = lab[faces[:, 0]]
    counts = np.bincount(face_lab)
    big = np.flatnonzero(counts >= fraction * counts.max()) if fraction < 1.0 else [counts.argmax()]
    keep_f = faces[np.isin(face_lab, big)]
    used = np.unique(keep_f)
    remap = -np.ones(n, dtype=np.int64)
    remap[used] = np.arange(len(used))
    return verts[used], remap[keep_f], normals[used]
