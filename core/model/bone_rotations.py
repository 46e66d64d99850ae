"""The body as a Blender-style armature, in arrays (bpy-free; docs/design.md, "Conventions").

A body's armature has the 24 SMPL-named bones; each bone's head is its canonical joint and its
tail points toward its child (:data:`~latenthuman.core.model.skeleton.BONE_TAIL_CHILD`), leaves
continuing their parent's direction. Blender gives every bone a rest rotation L_j (its Y axis
along the bone); a pose bone's local rotation B_j converts to the joint's theta exactly through
R_theta = L_j B_j L_j^-1, and the root bone's location to the root translation through
root = J_0 + L_0 loc. Everything here is numpy so the operators only copy numbers.
"""

from __future__ import annotations

import numpy as np

from .skeleton import BONE_TAIL_CHILD, NUM_JOINTS, PARENTS


def bone_tails(joints: np.ndarray, leaf_fraction: float = 0.5) -> np.ndarray:
    """(24, 3) tails: the child joint, or for leaves the head plus ``leaf_fraction`` of the
    parent bone along its direction (head 0.4 of the neck length, upward)."""
    tails = np.empty_like(joints)
    for j in range(NUM_JOINTS):
        c = BONE_TAIL_CHILD[j]
        if c >= 0:
            tails[j] = joints[c]
        else:
            p = PARENTS[j]
            d = joints[j] - joints[p]
            if np.linalg.norm(d) < 1e-6:
                d = np.array([0.0, 0.0, 0.1])
            tails[j] = joints[j] + d * (leaf_fraction if j != 15 else 1.5)
    return tails


def theta_from_local(rest: np.ndarray, local: np.ndarray) -> np.ndarray:
    """rest (24, 3, 3) bone rest rotations, local (..., 24, 3, 3) pose-bone rotations -> theta (..., 24, 3)."""
    m = rest @ local @ np.swapaxes(rest, -1, -2)
    from scipy.spatial.transform import Rotation  # here, not at load: the add-on enables without scipy

    return Rotation.from_matrix(m.reshape(-1, 3, 3)).as_rotvec().reshape(*m.shape[:-2], 3)


def local_from_theta(rest: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """theta (..., 24, 3) -> pose-bone local rotation matrices (..., 24, 3, 3)."""
    from scipy.spatial.transform import Rotation

    r = Rotation.from_rotvec(theta.reshape(-1, 3)).as_matrix().reshape(*theta.shape[:-1], 3, 3)
    return np.swapaxes(rest, -1, -2) @ r @ rest


def root_location(rest_root: np.ndarray, joint0: np.ndarray, root: np.ndarray) -> np.ndarray:
    """Root translation (..., 3) -> the root pose bone's ``location`` (in its rest frame)."""
    return (root - joint0) @ rest_root


def root_from_location(rest_root: np.ndarray, joint0: np.ndarray, location: np.ndarray) -> np.ndarray:
    return joint0 + location @ rest_root.T


def sparse_weights(weights: np.ndarray, threshold: float = 0.01, max_influences: int = 4) -> np.ndarray:
    """Per-vertex weights for vertex groups: at most ``max_influences`` parts above ``threshold``,
    renormalised (Blender's Armature modifier normalises too, but vertex groups stay light)."""
    w = np.asarray(weights, dtype=np.float64).copy()
    if w.shape[1] > max_influences:
        cut = np.partition(w, -max_influences, axis=1)[:, -max_influences][:, None]
        w[w < cut] = 0.0
    w[w < threshold] = 0.0
    w /= w.sum(1, keepdims=True).clip(1e-12)
    return w
