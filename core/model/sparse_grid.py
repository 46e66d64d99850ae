"""The sparse grid of the narrow-band extraction (core.model.extract): cells and points as linear indices, a
grid's cell ranges, trilinear upsampling, the cells inside coarse cells, the cells touching points, unique
sorted index sets (torch, bpy-free)."""

from __future__ import annotations

import numpy as np
import torch


def grid_shape(lo: np.ndarray, hi: np.ndarray, resolution: int) -> tuple[float, np.ndarray]:
    extent = hi - lo
    h = float(extent.max()) / resolution
    cells = np.maximum(np.ceil(extent / h).astype(int), 1)
    return h, cells


CORNER_OFFSETS = torch.tensor(list(np.ndindex(2, 2, 2)), dtype=torch.int64)  # (8, 3) a cell's corner offsets


def cell_range(values: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Dense (n-1)^3 minimum and maximum of every cell's 2x2x2 corners: pairwise along each axis in
    turn (six elementwise passes; measured at 256^3 a fifth of the time of two max poolings, which
    also compute their indices)."""
    lo = hi = values
    for axis in range(3):
        n = lo.shape[axis]
        lo = torch.minimum(lo.narrow(axis, 0, n - 1), lo.narrow(axis, 1, n - 1))
        hi = torch.maximum(hi.narrow(axis, 0, n - 1), hi.narrow(axis, 1, n - 1))
    return lo, hi


def near_or_crossing(values: torch.Tensor, threshold: float) -> torch.Tensor:
    """Dense (n-1)^3 cell mask: a sign change, or a corner with |value| < threshold."""
    lo, hi = cell_range(values)
    # a crossing cell has lo <= 0 < hi; otherwise the nearest |value| is lo (all positive) or -hi (all
    # non-positive): every case is one test on lo and one on hi
    return ((lo < threshold) | (lo <= 0)) & (hi > -threshold)


def upsample(values: torch.Tensor) -> torch.Tensor:
    """Trilinear upsampling of a grid of values to the grid twice as fine (2n - 1 points along each
    axis, the old points kept), one axis at a time: a new point is the mean of its two neighbours
    along the axis. Equal to ``interpolate(..., mode="trilinear", align_corners=True)`` up to float
    rounding (the values it makes are only compared with the band's thresholds and signs)."""
    out = values
    for axis in range(3):
        n = out.shape[axis]
        shape = list(out.shape)
        shape[axis] = 2 * n - 1
        fine = out.new_empty(shape)
        even, odd = [slice(None)] * 3, [slice(None)] * 3
        even[axis], odd[axis] = slice(0, None, 2), slice(1, None, 2)
        fine[tuple(even)] = out
        torch.add(out.narrow(axis, 0, n - 1), out.narrow(axis, 1, n - 1), out=fine[tuple(odd)]).mul_(0.5)
        out = fine
    return out


def offsets(shape) -> torch.Tensor:
    """(8,) a cell's corner offsets as linear indices into a grid of ``shape`` (cells are indexed
    by their first corner, in the points' grid: every cell set below is a set of linear indices)."""
    return ravel(CORNER_OFFSETS, shape)


def fine_cells(coarse_cells: torch.Tensor, shape) -> torch.Tensor:
    """(M, 3) cells of a grid -> (8M,) the cells of the grid twice as fine (``shape``: its points)
    inside them."""
    return (ravel(coarse_cells * 2, shape)[:, None] + offsets(shape)[None]).reshape(-1)


def ravel(idx: torch.Tensor, shape) -> torch.Tensor:
    return (idx[..., 0] * shape[1] + idx[..., 1]) * shape[2] + idx[..., 2]


def unravel(lin: torch.Tensor, shape) -> torch.Tensor:
    return torch.stack([lin // (shape[1] * shape[2]), (lin // shape[2]) % shape[1], lin % shape[2]], dim=1)


def values_at_corners(flat_values: torch.Tensor, cells: torch.Tensor, shape) -> torch.Tensor:
    """(M,) cells -> (M, 8) the values at their corners."""
    return flat_values[cells[:, None] + offsets(shape)[None]]


def crossing_cells(corner_values: torch.Tensor) -> torch.Tensor:
    """(M, 8) corner values -> (M,) whether the surface crosses each cell (a sign change)."""
    return (corner_values > 0).any(1) & (corner_values <= 0).any(1)


def unique(lin: torch.Tensor, shape) -> torch.Tensor:
    """Sorted unique linear indices into a grid of ``shape``: sorted when they are few, else marked
    in a dense boolean grid (measured on a 257^3 grid: 300,000 indices sort in 21 ms, the dense mark
    and its nonzero take 118 ms; at 1.5 million the two are equal)."""
    size = int(np.prod(shape))
    if len(lin) * 16 < size:
        return torch.unique(lin)
    mark = torch.zeros(size, dtype=torch.bool)
    mark[lin] = True
    return mark.nonzero()[:, 0]


def touching_cells(points: torch.Tensor, lin: torch.Tensor, shape) -> torch.Tensor:
    """Grid points ((M, 3) and their (M,) linear indices) -> the cells that have one of them as a
    corner (unique, sorted)."""
    # the cell p - o exists when, along every axis, p - o >= 0 (o = 1: p >= 1) and p - o < n - 1
    # (o = 0: p < n - 1)
    ok = torch.stack([points < torch.tensor(shape) - 1, points >= 1], dim=2)  # (M, 3, [o = 0, o = 1])
    valid = ok[:, torch.arange(3)[None, :], CORNER_OFFSETS].all(2)  # (M, 8)
    return unique((lin[:, None] - offsets(shape)[None])[valid], shape)


def union(a: torch.Tensor, b: torch.Tensor, shape) -> torch.Tensor:
    return unique(torch.cat([a, b]), shape)


def corners(cells: torch.Tensor, shape) -> torch.Tensor:
    """(M,) cells -> the sorted, unique linear indices of their corner points."""
    return unique((cells[:, None] + offsets(shape)[None]).reshape(-1), shape)
