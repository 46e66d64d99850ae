"""Mesh extraction from the body SDF (paper section 4 meshes), fast.

Coarse-to-fine narrow-band evaluation, as Occupancy Networks' MISE but with the SDF's own
distance bound: start on a ``start_resolution`` grid over the posed body's capsule box; at each
level, upsample the values trilinearly and evaluate the network only where the surface can be.
Our rule ("grow"): seed the cells whose every corner is within ``band`` cell diagonals of the
zero level (a 1-Lipschitz SDF that crosses a cell is within one diagonal of all its corners),
evaluate their corners, then grow along the sign changes of the new values until every cell
the surface crosses has all eight corners evaluated (a flood fill along the surface). MISE's
looser rule (any corner near) stays available as the benchmark's baseline. Points never
evaluated keep their interpolated value, which lies far from the zero level, so only the sign
matters there. scikit-image's marching cubes then runs on the masked narrow band only, and the
per-vertex part weights are interpolated from the finest grid's evaluated corners (no second
evaluation). Deterministic: no randomness anywhere. The band is kept sparse: a level looks only at
the fine cells inside coarse cells near the surface (trilinear upsampling keeps every other cell
away from it) and each growth step only at the cells touching the points just evaluated.

Part culling is hierarchical: the coarsest grid evaluates each point on its K nearest parts (by
capsule distance; points > ``far_m`` from every capsule on their nearest part only); a point of
a finer level inherits the parts of the evaluated corners of its parent cell one level up, and
drops every part that those corners prove distant: SDFs are ~1-Lipschitz, so each corner at
distance d gives a lower bound of the part's value (its value there - d) and an upper bound of
the minimum (the minimum there + d), and a part whose best lower bound is above the best upper
bound by ``cull_margin_m`` cannot come within the margin (_inherit_parts). A dropped part lies
at least ``cull_margin_m`` above the minimum, so it would change the SoftMin by at most
(1/lambda) exp(-lambda * margin) each (0.37 mm at lambda = 50 and 0.08 m; measured against every
part: 0.15 mm Chamfer at 256^3). The default
margin is therefore 4 / lambda: the same bound for a model trained with a sharper SoftMin, which
needs fewer parts per point.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import torch

from ..errors import UserInputError
from .capsules import candidate_parts, capsule_gaps, nearest_parts
from .network import LatentHumanSDF
from .posed_sdf import BodyEvaluator
from .sparse_grid import (
    CORNER_OFFSETS,
    corners,
    crossing_cells,
    fine_cells,
    grid_shape,
    near_or_crossing,
    ravel,
    touching_cells,
    union,
    unravel,
    upsample,
    values_at_corners,
)


@dataclass
class ExtractConfig:
    resolution: int = 128  #: cells along the longest side of the box
    start_resolution: int = 32
    #: refine cells whose corners' |s| < band * cell diagonal (see narrow_band); None: 0.5 for
    #: "grow" (its seeds only: the growth finds the rest; measured at 256^3, 0 / 0.25 / 0.5 give the
    #: same mesh) and 1.0 for "mise"
    band: float | None = None
    #: "grow" (ours): a cell is refined when *every* corner's upsampled |s| is below the band (a
    #: 1-Lipschitz SDF crossing the cell is within one diagonal of all its corners), then the band
    #: grows along sign changes of the new values until every cell the surface crosses has all its
    #: corners evaluated. "mise": when *any* corner is below the band, Occupancy Networks' MISE
    #: refinement rule (the benchmark's baseline; looser, about 3x the points at the finest level).
    narrow_band: str = "grow"
    #: the first levels (from the coarsest) seed "grow" by MISE's any-corner rule: a piece smaller than
    #: a coarse cell (a hand pinched off at the wrist, a thin fold of a swollen part) can have no cell
    #: with every corner near, and the growth never reaches it. Measured on the 200-body property test
    #: (tests/test_extract_bodies.py): without it two bodies of codes 2-3x outside the training ones
    #: lost such a piece (0.89 and 0.63 mm Chamfer to every part; with it 0.05 and 0.19 mm), at +3.5 %
    #: evaluations at 256^3 and +10 % at 128^3 (bench extract)
    any_corner_levels: int = 1
    candidates: int | None = None  #: parts per point (None: the model's K; 24: every part)
    dense: bool = False  #: evaluate every grid point (reference, slow)
    hierarchical_culling: bool = True  #: inherit candidate parts from the coarser level
    cull_margin_m: float | None = None  #: None: 4 / the model's SoftMin lambda (0.08 m at the paper's 50)
    #: K on the coarsest grid. Measured (tests/test_extract_bodies.py, codes 2-3x outside the training
    #: ones): 6 lost a swollen part (0.84 mm Chamfer to every part), 10 gives 0.24 mm, at +12 % evaluations
    coarse_candidates: int = 10
    #: coarsest-grid points farther than this from every part's capsule are evaluated on their nearest
    #: part only: they lie outside the body and only their sign and rough distance are used (to keep
    #: their cells out of the band); None evaluates them on coarse_candidates parts like the rest
    far_m: float | None = 0.1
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
    normals: np.ndarray | None  #: (V, 3) unit outward normals (None: not made, a render's template body)
    weights: np.ndarray  #: (V, 24) part weights from the SoftMin (rows sum to 1)
    stats: dict = field(default_factory=dict)
    uvs: np.ndarray | None = None  #: texture coordinates: none on a marching-cubes mesh (core.model.template has them)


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
    if cfg.narrow_band not in ("grow", "mise"):
        raise UserInputError(f"unknown narrow band rule {cfg.narrow_band!r}; use grow or mise")
    if not 16 <= cfg.resolution <= 1024:
        raise UserInputError(f"resolution {cfg.resolution} is out of range; use 16 to 1024")
    t0 = time.perf_counter()
    ev = BodyEvaluator(model, shape_code, joints, theta, root, candidates=cfg.candidates)
    lo, hi = (b.numpy().astype(np.float64) for b in ev.bounds(cfg.padding_m))
    h, cells = grid_shape(lo, hi, cfg.resolution)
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
        gaps = capsule_gaps(pts, ev.seg_start, ev.seg_end, model.part_radius)
        parts0 = nearest_parts(gaps, k0)
        if cfg.far_m is not None:
            parts0[gaps.min(1).values > cfg.far_m, 1:] = -1
    t_eval = time.perf_counter()
    flat, parts_prev, vals_prev = _evaluate(ev, model, pts, parts0)
    seconds = {"network": time.perf_counter() - t_eval, "culling": 0.0}
    # the range of every evaluated value: the others are interpolations of them, so the volume has a
    # zero crossing exactly when this range has one (no pass over the dense finest grid)
    v_range = [float(flat.min()), float(flat.max())]
    values = flat.reshape([int(c) + 1 for c in coarse_cells])
    rows_prev = torch.arange(values.numel(), dtype=torch.int64).reshape(values.shape)
    step = hc
    grow = cfg.narrow_band == "grow"
    band = cfg.band if cfg.band is not None else (0.5 if grow else 1.0)
    final_cells = None  # the cells the finest level's surface crosses (None: no level, use the whole grid)
    for level in range(levels):
        step /= 2
        coarse = values
        values = upsample(values)
        shape = values.shape
        flat_values = values.view(-1)
        seed_threshold = band * step * np.sqrt(3)
        # the narrow band is found among the fine cells inside coarse cells that cross the surface or
        # have a corner within the threshold: trilinear upsampling keeps every other fine value between
        # its coarse cell's corner values, so no other fine cell can be near or crossing
        # (only these cells are looked at: the dense 256^3 masks were most of the extraction's time)
        candidates = fine_cells(near_or_crossing(coarse, seed_threshold).nonzero(), shape)
        corner_values = values_at_corners(flat_values, candidates, shape)
        any_rule = not grow or level < cfg.any_corner_levels  # MISE's rule on the coarsest level(s)
        near = (corner_values.abs().amin(1) if any_rule else corner_values.abs().amax(1)) < seed_threshold
        crosses = crossing_cells(corner_values)
        crossing = candidates[crosses]
        seeds = candidates[near | crosses]
        todo = corners(seeds, shape)
        rows = torch.full(shape, -1, dtype=torch.int64)
        flat_rows = rows.view(-1)
        # grid points shared with the level above keep what was evaluated there (upsampling
        # reproduces those values exactly; their part lists are supersets of what they would
        # inherit): no point is evaluated twice, as in Occupancy Networks' MISE
        done = torch.zeros(shape, dtype=torch.bool)
        flat_done = done.view(-1)
        coarse_lin = (rows_prev.view(-1) >= 0).nonzero()[:, 0]  # row-major on both grids: the same order
        shared = rows_prev.view(-1)[coarse_lin]
        fine_lin = ravel(unravel(coarse_lin, rows_prev.shape) * 2, shape)  # no dense mask over the fine grid
        flat_rows[fine_lin] = torch.arange(len(shared))
        flat_done[fine_lin] = True
        level_parts, level_vals, touched = [parts_prev[shared]], [vals_prev[shared]], []
        while True:
            new = todo[~flat_done[todo]]  # sorted linear indices: row-major, as the rows above
            if not len(new):
                break
            idx = unravel(new, shape)
            p = (idx.to(torch.float64) * step + torch.from_numpy(lo)).to(torch.float32)
            parts = None
            t_cull = time.perf_counter()
            if cull:
                margin = cfg.cull_margin_m if cfg.cull_margin_m is not None else 4.0 / model.cfg.softmin_lambda
                parts, missing = _inherit_parts(idx, rows_prev, parts_prev, vals_prev, margin, step,
                                                model.cfg.num_parts)
                if missing.any():  # no evaluated parent (grown past the band above): nearest capsules
                    near_parts = candidate_parts(p[missing], ev.seg_start, ev.seg_end, model.part_radius,
                                                 min(k0, parts.shape[1]))
                    parts[missing] = torch.nn.functional.pad(near_parts, (0, parts.shape[1] - near_parts.shape[1]),
                                                             value=-1)
            t_eval = time.perf_counter()
            seconds["culling"] += t_eval - t_cull
            new_vals, pp, pv = _evaluate(ev, model, p, parts)
            seconds["network"] += time.perf_counter() - t_eval
            flat_values[new] = new_vals
            v_range = [min(v_range[0], float(new_vals.min())), max(v_range[1], float(new_vals.max()))]
            flat_rows[new] = torch.arange(len(new)) + sum(len(x) for x in level_parts)
            level_parts.append(pp)
            level_vals.append(pv)
            touched.append(touching_cells(idx, new, shape))  # the only cells whose corners changed
            flat_done[new] = True
            if not grow:
                break
            # every cell the evaluated values say the surface crosses gets all its corners evaluated:
            # only cells touching the new points can have changed (and, the first time, the cells the
            # upsampled values already had crossing)
            check = touched[-1] if len(touched) > 1 else union(crossing, touched[-1], shape)
            check = check[crossing_cells(values_at_corners(flat_values, check, shape))]
            todo = corners(check, shape)
        if level_parts:
            width = max(x.shape[1] for x in level_parts)
            parts_prev = torch.cat([torch.nn.functional.pad(x, (0, width - x.shape[1]), value=-1) for x in level_parts])
            vals_prev = torch.cat([torch.nn.functional.pad(x, (0, width - x.shape[1]), value=float("inf"))
                                   for x in level_vals])
        rows_prev = rows
    if levels:
        # the finest level's surface cells: crossing before (upsampled) or touching a new value
        final_cells = union(crossing, torch.cat(touched) if touched else crossing, shape)
        final_cells = final_cells[crossing_cells(values_at_corners(flat_values, final_cells, shape))]
    vol = values.numpy()
    if not (v_range[0] < 0 < v_range[1]):
        raise UserInputError("the SDF has no zero crossing in the body's box (an empty or a full volume); "
                             "check the shape code and pose")
    # marching cubes makes faces only in cells with a sign change; scikit-image's mask is on grid
    # points and wants every corner of such a cell marked
    if final_cells is None:
        final_cells = ravel(near_or_crossing(values, 0.0).nonzero(), values.shape)  # the sign changes
    mask_pts = np.zeros(vol.size, dtype=bool)
    mask_pts[corners(final_cells, vol.shape).numpy()] = True
    mask_pts = mask_pts.reshape(vol.shape)
    from skimage import measure

    t_mc = time.perf_counter()
    seconds["band"] = t_mc - t0 - seconds["network"] - seconds["culling"]
    try:
        # with scikit-image's default winding the faces of our negative-inside field face outward
        # (tests check a positive volume and normals that agree with the face winding)
        verts, faces, normals, _ = measure.marching_cubes(vol, level=0.0, spacing=(step,) * 3, mask=mask_pts)
    except (ValueError, RuntimeError) as exc:
        raise UserInputError(f"marching cubes failed: {exc}") from exc
    seconds["marching_cubes"] = time.perf_counter() - t_mc
    verts = verts + lo
    normals = -normals  # skimage's normals point down the field; ours point outward (up the SDF)
    if len(faces) and (cfg.largest_component or cfg.min_component_fraction > 0):
        verts, faces, normals = _components(verts, faces, normals, 1.0 if cfg.largest_component
                                            else cfg.min_component_fraction)
    t_w = time.perf_counter()
    seconds["components"] = t_w - t_mc - seconds["marching_cubes"]
    weights = _grid_weights(model, verts, lo, step, rows_prev, parts_prev, vals_prev)
    missing = np.flatnonzero(weights.sum(1) == 0)
    if len(missing):  # a vertex with no evaluated grid corner (MISE rule only): evaluate it
        wk = BodyEvaluator(model, shape_code, joints, theta, root, candidates=k0)
        weights[missing] = wk.part_weights(torch.from_numpy(verts[missing].astype(np.float32))).numpy()
        ev.evaluations += wk.evaluations
    seconds["weights"] = time.perf_counter() - t_w
    stats = {"seconds": time.perf_counter() - t0, "evaluations": int(ev.evaluations), "grid": cells.tolist(),
             "voxel_m": step, "vertices": len(verts), "faces": len(faces),
             "stage_seconds": {k: round(v, 4) for k, v in seconds.items()}}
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


def _grid_weights(model: LatentHumanSDF, verts: np.ndarray, lo: np.ndarray, step: float,
                  rows: torch.Tensor, parts: torch.Tensor, vals: torch.Tensor) -> np.ndarray:
    """Per-vertex 24-part SoftMin weights (Eq. 3), interpolated from the finest grid's evaluated
    corners instead of evaluating the network again. A marching-cubes vertex lies on a grid edge,
    between two corners of a cell the surface crosses: the linear interpolation of their weights
    along the edge (the other axes' fractions are zero up to rounding). The few vertices that
    Lewiner's ambiguity resolution puts inside a cell (3 of 8,151 at 128^3) take the trilinear
    interpolation of its eight corners. Corners that were not evaluated do not count; rows with
    no evaluated corner are 0."""
    f = (verts - lo) / step
    base = np.floor(f + 1e-6).astype(np.int64)
    frac = np.clip(f - base, 0.0, 1.0)
    shape = np.array(rows.shape)
    inside = np.flatnonzero((frac > 1e-5).sum(1) > 1)
    edge = np.setdiff1d(np.arange(len(verts)), inside)
    axis = frac[edge].argmax(1)  # the edge's axis (any, for a vertex on a grid point: its fraction is 0)
    t = frac[edge, axis]
    off = np.array(list(np.ndindex(2, 2, 2)))
    corners = np.concatenate([
        np.stack([base[edge], base[edge] + np.eye(3, dtype=np.int64)[axis]], axis=1).reshape(-1, 3),
        (base[inside][:, None, :] + off[None]).reshape(-1, 3)])
    weight = np.concatenate([
        np.stack([1.0 - t, t], axis=1).reshape(-1),
        np.prod(np.where(off[None], frac[inside][:, None, :], 1.0 - frac[inside][:, None, :]), axis=2).reshape(-1)])
    vertex = np.concatenate([np.repeat(edge, 2), np.repeat(inside, 8)])
    corners = np.minimum(corners, shape - 1)
    r = rows.numpy()[corners[:, 0], corners[:, 1], corners[:, 2]]  # their evaluated rows (-1: none)
    use = (r >= 0) & (weight > 0)
    r, weight, vertex = r[use], weight[use], vertex[use]
    # the weights of the evaluated points the vertices need only (two per vertex, not the whole band)
    need, at = np.unique(r, return_inverse=True)
    sel = torch.from_numpy(need)
    p_need = parts[sel]
    w = model.blend(vals[sel])[1]
    w = torch.where(p_need >= 0, w, torch.zeros_like(w)).double()
    pp = torch.zeros(len(need), model.cfg.num_parts, dtype=torch.float64).scatter_add_(1, p_need.clamp_min(0), w)
    wt = torch.from_numpy(weight)
    out = torch.zeros(len(verts), model.cfg.num_parts, dtype=torch.float64).index_add_(
        0, torch.from_numpy(vertex), wt[:, None] * pp[torch.from_numpy(at.reshape(-1))]).numpy()
    total = np.bincount(vertex, weights=weight, minlength=len(verts))
    ok = total > 0
    out[ok] /= total[ok, None]
    return out.astype(np.float32)


def _inherit_parts(idx: torch.Tensor, rows_prev: torch.Tensor, parts_prev: torch.Tensor, vals_prev: torch.Tensor,
                   margin: float, step: float, num_parts: int = 24) -> tuple[torch.Tensor, torch.Tensor]:
    """Candidate parts (M, K) of fine grid points ``idx`` (M, 3) from the evaluated corners of
    their parent cell one level up (-1 where a part is dropped). SDFs are ~1-Lipschitz, so every
    evaluated parent corner c at distance d bounds the fine point x: f_j(x) >= f_j(c) - d and
    min_i f_i(x) <= min_i f_i(c) + d. A part whose best lower bound exceeds the best upper bound
    of the minimum by ``margin`` cannot come within the margin of the minimum at x.

    The candidates are the *union* of the evaluated parents' lists less the dropped parts, nearest
    (lowest bound) first, and always include the part that gives the best upper bound. (Taking
    only the first parent's list, as before, let a point keep no part at all when the parts that
    prove its list distant were evaluated at another parent: its value became +inf and marching
    cubes returned NaN vertices, for bodies far from the training shapes.) Points with no
    evaluated parent are returned in ``missing`` (for capsule candidates).

    A fine point's distinct parents differ from it by one fine step along each axis where its index
    is odd (2, 4 or 8 of them, 3.7 on average), all at the same distance d = step sqrt(#odd axes),
    so the bounds are max_c f_j(c) - d and min_c min_i f_i(c) + d. The parents' part lists are
    gathered as one ragged list of (point, part, value) entries (the valid entries only: 2.6 a row
    where the padded width is 11) and reduced by scatters."""
    m, P = len(idx), num_parts
    odd = (idx & 1).bool()
    # (point, offset) pairs with the offset only along the point's odd axes: its distinct parents
    pt, off = (~(CORNER_OFFSETS.bool()[None] & ~odd[:, None, :]).any(2)).nonzero(as_tuple=True)
    r = rows_prev.reshape(-1)[ravel((idx[pt] >> 1) + CORNER_OFFSETS[off], rows_prev.shape)]
    evaluated = r >= 0
    pt, r = pt[evaluated], r[evaluated]
    seen = torch.zeros(m, dtype=torch.bool)
    seen[pt] = True
    d = (odd.sum(1).double().sqrt() * step).float()  # (M,)
    # the parents' valid entries (an evaluated row's valid parts come first, -1 padding after)
    count = (parts_prev >= 0).sum(1)[r]
    total = int(count.sum())
    first = torch.cumsum(count, 0) - count
    e_pt = pt.repeat_interleave(count, output_size=total)
    e_row = r.repeat_interleave(count, output_size=total)
    e_col = torch.arange(total) - first.repeat_interleave(count, output_size=total)
    e_part, e_val = parts_prev[e_row, e_col], vals_prev[e_row, e_col]
    lower = torch.full((m * P,), -float("inf")).scatter_reduce_(0, e_pt * P + e_part, e_val, "amax").view(m, P)
    member = lower > -float("inf")
    lower -= d[:, None]
    # the best upper bound and the part that gives it (the first such parent, in offset order)
    row_min, row_arg = vals_prev.min(dim=1)
    pair_min = row_min[r]
    upper = torch.full((m,), float("inf")).scatter_reduce_(0, pt, pair_min, "amin")
    pair = torch.arange(len(pt))
    first_best = torch.full((m,), len(pt)).scatter_reduce_(
        0, pt, torch.where(pair_min == upper[pt], pair, len(pt)), "amin")
    upper += d
    keep = member & ~(lower > upper[:, None] + margin)
    at = seen.nonzero()[:, 0]
    keep[at, parts_prev[r[first_best[at]], row_arg[r[first_best[at]]]]] = True
    width = max(int(keep.sum(1).max()), 1) if m else 1
    key = torch.where(keep, lower, torch.full_like(lower, float("inf")))
    order = key.topk(width, dim=1, largest=False).indices
    parts = torch.where(keep.gather(1, order), order, torch.full_like(order, -1))
    return parts, ~seen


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
