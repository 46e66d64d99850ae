"""Geometry helpers every layer shares (numpy/torch, bpy-free; the one copy of each): the distance from
points to line segments (the bones' capsules, the pose search), signed volume, inside tests and signed
distances of closed meshes, closedness, face areas, area-uniform surface samples and the exact distance
from points to a triangle mesh."""

from __future__ import annotations

import numpy as np
import torch


def point_segment_distance(x: torch.Tensor, a: torch.Tensor, b: torch.Tensor, eps: float = 1e-12) -> torch.Tensor:
    """Distances from points ``x`` to the segments ``a`` -> ``b``, all (..., 3) and broadcast against each
    other (x (N, 1, 3) against a, b (N, P, 3) gives (N, P))."""
    ab = b - a
    t = ((x - a) * ab).sum(-1) / (ab * ab).sum(-1).clamp_min(eps)
    return (x - (a + t.clamp(0, 1)[..., None] * ab)).norm(dim=-1)


def point_segment_distance_batched(p: torch.Tensor, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Distances (C, N, S) from points p (N, 3) to segments a -> b (C, S, 3), written with dot products
    (batched matrix products over (C, N, S)) instead of the (C, N, S, 3) differences:
    |p - a - t ab|^2 = |p - a|^2 - 2 t (p - a).ab + t^2 |ab|^2 (measured 3x faster; the candidate pose
    search scores thousands of skeletons)."""
    ab = b - a  # (C, S, 3)
    ab2 = (ab * ab).sum(-1).clamp_min(1e-9)  # (C, S)
    pa = torch.einsum("nk,csk->cns", p, a)  # p.a
    pab = torch.einsum("nk,csk->cns", p, ab)  # p.ab
    ap_ab = pab - (a * ab).sum(-1)[:, None]  # (p - a).ab
    ap2 = (p * p).sum(-1)[None, :, None] - 2 * pa + (a * a).sum(-1)[:, None]  # |p - a|^2
    t = (ap_ab / ab2[:, None]).clamp(0, 1)
    return (ap2 - 2 * t * ap_ab + t * t * ab2[:, None]).clamp_min(1e-12).sqrt()


def signed_volume(vertices: np.ndarray, faces: np.ndarray, chunk: int = 1 << 20) -> float:
    """The signed volume of a closed mesh (positive when its faces wind outward), chunked."""
    total = 0.0
    for i in range(0, len(faces), chunk):
        t = vertices[faces[i:i + chunk]]
        total += float(np.einsum("ij,ij->", t[:, 0], np.cross(t[:, 1], t[:, 2])))
    return total / 6.0

def inside(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Exact inside test of a closed mesh by the fast generalised winding number (bool (N,))."""
    import igl

    w = igl.fast_winding_number(np.asarray(vertices, dtype=np.float64), np.asarray(faces, dtype=np.int64),
                                np.ascontiguousarray(points, dtype=np.float64))
    return np.asarray(w) > 0.5


def face_areas(vertices: np.ndarray, faces: np.ndarray, chunk: int = 1 << 20) -> np.ndarray:
    """(F,) twice the area of each triangle (the norm of its edge cross product), a million faces at
    a time: a 7 M-face photogrammetry mesh's (F, 3, 3) corner array alone is 500 MB."""
    out = np.empty(len(faces))
    for i in range(0, len(faces), chunk):
        t = vertices[faces[i:i + chunk]]
        out[i:i + chunk] = np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1)
    return out


def closed_and_consistent(faces: np.ndarray, n_vertices: int) -> bool:
    """Whether a triangle mesh is watertight and consistently wound: every directed edge occurs once
    and its reverse once (trimesh's is_watertight and is_winding_consistent, in 1-D integer sorts:
    a 7 M-face mesh in ~0.5 GB where trimesh's edge grouping took several)."""
    f = np.asarray(faces, dtype=np.int64)
    a = np.concatenate([f[:, 0], f[:, 1], f[:, 2]])
    b = np.concatenate([f[:, 1], f[:, 2], f[:, 0]])
    directed = np.sort(a * n_vertices + b)
    if len(directed) == 0 or (directed[1:] == directed[:-1]).any():
        return False
    return bool(np.array_equal(directed, np.sort(b * n_vertices + a)))


def signed_distance(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Signed distance (m, < 0 inside) from points to a closed mesh (libigl; sign from the fast winding
    number)."""
    import igl

    dist, _, _, _ = igl.signed_distance(
        np.ascontiguousarray(points, dtype=np.float64), vertices, faces,
        sign_type=igl.SIGNED_DISTANCE_TYPE_FAST_WINDING_NUMBER,
    )
    return np.asarray(dist)


def sample_surface(
    vertices: np.ndarray, faces: np.ndarray, weights: np.ndarray, count: int, rng: np.random.Generator
) -> dict[str, np.ndarray]:
    """Area-uniform surface points with face normals and barycentric skinning weights (only the
    sampled faces' corners are gathered: memory grows with ``count``, not with the mesh)."""
    faces = np.asarray(faces)
    area = face_areas(vertices, faces)
    face = rng.choice(len(faces), size=count, p=area / area.sum())
    tri = vertices[faces[face]]  # (count, 3, 3)
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    u, v = rng.random(count), rng.random(count)
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    bary = np.stack([1 - u - v, u, v], axis=1)
    points = np.einsum("nk,nkd->nd", bary, tri)
    normals = cross / np.maximum(area[face, None], 1e-20)
    w = np.einsum("nk,nkj->nj", bary, weights[faces[face]])
    top = np.argsort(-w, axis=1)[:, :2]
    top_w = np.take_along_axis(w, top, axis=1)
    return {"points": points, "normals": normals, "parts": top, "part_weights": top_w}


def sample_mesh_surface(vertices: np.ndarray, faces: np.ndarray, count: int, rng: np.random.Generator) -> np.ndarray:
    """(count, 3) area-uniform points on a mesh."""
    return sample_surface(np.asarray(vertices, np.float64), np.asarray(faces), np.zeros((len(vertices), 1)),
                          count, rng)["points"]


def point_to_mesh_distance(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Exact Euclidean distance (m) from points to a triangle mesh (libigl's AABB tree)."""
    import igl

    d2, _, _ = igl.point_mesh_squared_distance(np.ascontiguousarray(points, dtype=np.float64),
                                              np.asarray(vertices, dtype=np.float64), np.asarray(faces, dtype=np.int64))
    return np.sqrt(np.maximum(d2, 0))
