"""Supervision sampling per posed body (paper section 3.3, "Supervision Sampling").

For each posed mesh: M surface points (normals, part labels, top-2 skinning weights for the
dual weighting), M near-surface points, and Q points in the parts' bounding boxes (Q in total,
spread evenly over the 24 parts, as the paper's {x_i}^{2M+Q} reads). Because our training meshes
are watertight, near and box points also carry their exact signed distance (libigl, sign from
the generalised winding number); the paper's losses do not need it, our optional SDF term does.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..geometry import inside, sample_surface, signed_distance
from ..model.skeleton import NUM_JOINTS


@dataclass
class SamplingConfig:
    surface_points: int = 4000  #: M
    box_points: int = 800  #: Q, in total over all parts
    near_sigma_m: float = 0.01  #: std of the near-surface offsets
    box_padding_m: float = 0.05  #: each part box is grown by this on every side


def sample_body(
    vertices: np.ndarray, faces: np.ndarray, weights: np.ndarray, cfg: SamplingConfig, rng: np.random.Generator
) -> dict[str, np.ndarray]:
    """All supervision of one posed body, as float32/uint8 arrays ready for a shard."""
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    weights = np.asarray(weights, dtype=np.float64)
    m = cfg.surface_points
    surf = sample_surface(vertices, faces, weights, m, rng)
    # near-surface: another M surface samples pushed off along the normal
    near_src = sample_surface(vertices, faces, weights, m, rng)
    offset = rng.normal(scale=cfg.near_sigma_m, size=(m, 1))
    near = near_src["points"] + offset * near_src["normals"]
    # part boxes: bounding boxes of the vertices each part owns, padded
    labels = weights.argmax(axis=1)
    per_part = np.full(NUM_JOINTS, cfg.box_points // NUM_JOINTS)
    per_part[: cfg.box_points - per_part.sum()] += 1
    box, box_parts = [], []
    for b in range(NUM_JOINTS):
        own = vertices[labels == b]
        if len(own) == 0 or per_part[b] == 0:
            continue
        lo, hi = own.min(0) - cfg.box_padding_m, own.max(0) + cfg.box_padding_m
        box.append(rng.uniform(lo, hi, size=(per_part[b], 3)))
        box_parts.append(np.full(per_part[b], b))
    box_pts = np.concatenate(box)
    sdf = signed_distance(np.concatenate([near, box_pts]), vertices, faces)
    return {
        "surf_points": surf["points"].astype(np.float32),
        "surf_normals": surf["normals"].astype(np.float32),
        "surf_parts": surf["parts"].astype(np.uint8),
        "surf_weights": surf["part_weights"].astype(np.float32),
        "near_points": near.astype(np.float32),
        "near_sdf": sdf[:m].astype(np.float32),
        "near_parts": near_src["parts"][:, 0].astype(np.uint8),
        "box_points": box_pts.astype(np.float32),
        "box_sdf": sdf[m:].astype(np.float32),
        "box_parts": np.concatenate(box_parts).astype(np.uint8),
    }


def evaluation_ground_truth(
    vertices: np.ndarray, faces: np.ndarray, rng: np.random.Generator, count: int = 100_000, padding: float = 1.1
) -> dict[str, np.ndarray]:
    """Evaluation targets (paper section 4.2, NASA's protocol): ``count`` points uniform in the
    bounding box scaled by ``padding`` about its centre with exact inside labels, and ``count``
    area-uniform surface points. The mesh must be closed (the caller checks)."""
    vertices = np.asarray(vertices, dtype=np.float64)
    lo, hi = vertices.min(0), vertices.max(0)
    centre, half = (lo + hi) / 2, (hi - lo) / 2 * padding
    uniform = rng.uniform(centre - half, centre + half, size=(count, 3))
    occ = inside(uniform, vertices, faces)
    surf = sample_surface(vertices, np.asarray(faces), np.zeros((len(vertices), 1)), count, rng)["points"]
    return {"uniform_points": uniform, "uniform_inside": occ, "surface_points": surf,
            "box": np.stack([centre - half, centre + half])}
