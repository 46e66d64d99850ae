"""Anny bodies on the SMPL-24 skeleton (training data, docs/design.md "Data").

Anny (PyPI ``anny``, Apache-2.0, CC0 MakeHuman assets) is posed here by *our* forward
kinematics, not by Anny's own rig: its 104 bones are grouped into the 24 SMPL joints
(:data:`BONE_GROUPS`), the per-vertex weights are summed per group, its A-pose rest mesh is
turned into an SMPL-compatible T-pose once per shape, and every posed body is linear blend
skinning of that T-pose with the 24-joint weights. So one theta means the same for an Anny body
and for the LatentHuman model, and a posed wrist matches forward kinematics exactly.

Only the largest connected piece of Anny's mesh is kept: the eyes are separate closed shells
inside the head, which would give the SDF surface samples that are not on the outer surface.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import torch

from ..errors import MissingDependencyError, UserInputError
from ..model.kinematics import PosedSkeleton, forward_kinematics, skin_points
from ..model.skeleton import JOINT_INDEX, JOINT_NAMES, NUM_JOINTS, PARENTS
from ..rotations import axis_angle_to_matrix, matrix_to_axis_angle

_FINGERS = [f"finger{i}-{k}" for i in range(1, 6) for k in range(1, 4)]
_TOES = ["toe1-1", "toe1-2"] + [f"toe{i}-{k}" for i in range(2, 6) for k in range(1, 4)]

#: SMPL joint -> the Anny bones whose skinning weights it takes. The joint's position is the
#: head of the first bone listed, except for the hands and feet (see :data:`JOINT_POSITION`).
#: Choices: spine05 (lower lumbar, head at the root) stays with the pelvis, spine04+03 form
#: spine1, spine02 spine2, spine01 (chest) spine3, so the segment lengths follow SMPL's;
#: shoulder01 (deltoid helper) follows the collar; upperarm/lowerarm/upperleg/lowerleg 01+02
#: are a limb bone and its twist bone; metacarpals form the palm with the wrist (SMPL's wrist
#: part is the palm), fingers and thumb are the hand part; toes are the foot part.
BONE_GROUPS: dict[str, tuple[str, ...]] = {
    "pelvis": ("root", "pelvis.L", "pelvis.R", "spine05"),
    "spine1": ("spine04", "spine03"),
    "spine2": ("spine02",),
    "spine3": ("spine01",),
    "neck": ("neck01", "neck02", "neck03"),
    "head": ("head", "eye.L", "eye.R"),
    **{
        f"{side}_{joint}": tuple(f"{b}.{s}" for b in bones)
        for side, s in (("left", "L"), ("right", "R"))
        for joint, bones in (
            ("hip", ("upperleg01", "upperleg02")),
            ("knee", ("lowerleg01", "lowerleg02")),
            ("ankle", ("foot",)),
            ("foot", tuple(_TOES)),
            ("collar", ("clavicle", "shoulder01")),
            ("shoulder", ("upperarm01", "upperarm02")),
            ("elbow", ("lowerarm01", "lowerarm02")),
            ("wrist", ("wrist", "metacarpal1", "metacarpal2", "metacarpal3", "metacarpal4")),
            ("hand", tuple(_FINGERS)),
        )
    },
}

#: joints placed at the mean head of several bones (knuckles, ball of the foot)
JOINT_POSITION: dict[str, tuple[str, ...]] = {
    f"{side}_{j}": tuple(f"{b}.{s}" for b in bones)
    for side, s in (("left", "L"), ("right", "R"))
    for j, bones in (
        ("hand", ("finger2-1", "finger3-1", "finger4-1", "finger5-1")),
        ("foot", ("toe1-1", "toe2-1", "toe3-1", "toe4-1", "toe5-1")),
    )
}

PHENOTYPES: tuple[str, ...] = ("gender", "age", "muscle", "weight", "height", "proportions")


def _require_anny():
    try:
        import anny  # noqa: F401
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise MissingDependencyError(
            "the Anny body model is not installed; install the training extra: pip install -e '.[train]'"
        ) from exc
    return anny


def _rotation_between(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """The smallest rotation (3, 3) taking direction a to direction b."""
    a = a / a.norm()
    b = b / b.norm()
    axis = torch.linalg.cross(a, b)
    s, c = axis.norm(), torch.dot(a, b)
    if s < 1e-12:
        if c > 0:
            return torch.eye(3, dtype=a.dtype)
        perp = torch.linalg.cross(a, torch.tensor([1.0, 0, 0], dtype=a.dtype))
        if perp.norm() < 1e-6:
            perp = torch.linalg.cross(a, torch.tensor([0, 1.0, 0], dtype=a.dtype))
        return axis_angle_to_matrix(perp / perp.norm() * math.pi)
    return axis_angle_to_matrix(axis / s * torch.atan2(s, c))


@dataclass
class CanonicalBody:
    """One Anny identity in the canonical T-pose (project frame, metres)."""

    vertices: torch.Tensor  #: (V, 3) T-pose vertices
    faces: np.ndarray  #: (F, 3) int triangles, one closed surface
    weights: torch.Tensor  #: (V, 24) skinning weights, rows sum to 1
    joints: torch.Tensor  #: (24, 3) canonical joints
    phenotype: dict[str, float]
    apose_theta: torch.Tensor  #: (24, 3) the pose that takes this T-pose back to Anny's A-pose

    def pose(self, theta: torch.Tensor, root: torch.Tensor | None = None) -> tuple[torch.Tensor, PosedSkeleton]:
        """theta (24, 3) or (B, 24, 3), root (3,) or (B, 3) -> posed vertices (B, V, 3), skeleton."""
        if theta.ndim == 2:
            theta = theta.unsqueeze(0)
        if root is not None and root.ndim == 1:
            root = root.unsqueeze(0)
        theta = theta.to(self.vertices.dtype)
        batch = theta.shape[0]
        joints = self.joints.unsqueeze(0).expand(batch, -1, -1)
        skel = forward_kinematics(theta, joints, None if root is None else root.to(theta.dtype))
        verts = skin_points(self.vertices.unsqueeze(0).expand(batch, -1, -1), self.weights, skel.bone_transforms)
        return verts, skel

    @cached_property
    def part_labels(self) -> np.ndarray:
        """(V,) the joint with the largest weight for each vertex."""
        return self.weights.argmax(dim=1).numpy()


class AnnyRig:
    """Loads Anny once and turns phenotypes into :class:`CanonicalBody` objects."""

    def __init__(self, local_changes: bool = True) -> None:
        anny = _require_anny()
        self.model = anny.Anny(local_changes="default" if local_changes else "none")
        self.model.eval()
        labels = list(self.model.bone_labels)
        self.bone_index = {name: i for i, name in enumerate(labels)}
        missing = [b for bones in BONE_GROUPS.values() for b in bones if b not in self.bone_index]
        if missing:
            raise UserInputError(f"this Anny version lacks the bones {missing}; pin anny==0.6.2")
        grouped = {b for bones in BONE_GROUPS.values() for b in bones}
        if grouped != set(labels):
            raise UserInputError(f"Anny bones not grouped: {sorted(set(labels) - grouped)}")
        # (104,) -> SMPL joint index
        self.bone_to_joint = torch.empty(len(labels), dtype=torch.long)
        for joint, bones in BONE_GROUPS.items():
            for b in bones:
                self.bone_to_joint[self.bone_index[b]] = JOINT_INDEX[joint]
        faces = self.model.get_triangular_faces().numpy()
        self._keep, self.faces, self.face_keep = _largest_component(faces, self.model.template_vertices.shape[0])
        # per-vertex 24-joint weights (fixed for all shapes: Anny's weights do not change)
        w104 = torch.zeros(self.model.template_vertices.shape[0], len(labels), dtype=torch.float64)
        w104.scatter_add_(1, self.model.vertex_bone_indices.long(), self.model.vertex_bone_weights.double())
        w24 = torch.zeros(w104.shape[0], NUM_JOINTS, dtype=torch.float64)
        w24.index_add_(1, self.bone_to_joint, w104)
        w24 = w24[self._keep]
        self.weights = w24 / w24.sum(dim=1, keepdim=True)
        self.local_change_labels = list(self.model.local_change_labels)

    def canonical(self, phenotype: dict[str, float], local_changes: dict[str, float] | None = None) -> CanonicalBody:
        """A shape in the canonical T-pose. Phenotype values are in [0, 1] (Anny's ranges)."""
        validate_phenotype(phenotype)
        if local_changes:
            unknown = set(local_changes) - set(self.local_change_labels)
            if unknown:
                raise UserInputError(f"unknown Anny local changes: {sorted(unknown)[:5]}")
        with torch.no_grad():
            out = self.model(
                phenotype_kwargs={k: float(v) for k, v in phenotype.items()},
                local_changes_kwargs={k: float(v) for k, v in (local_changes or {}).items()} or None,
            )
        verts_a = out["rest_vertices"][0][self._keep].double()
        heads = out["rest_bone_heads"][0].double()
        joints_a = torch.stack([self._joint_position(name, heads) for name in JOINT_NAMES])
        apose_to_t = tpose_correction(joints_a)
        skel = forward_kinematics(apose_to_t.unsqueeze(0), joints_a.unsqueeze(0))
        verts_t = skin_points(verts_a.unsqueeze(0), self.weights, skel.bone_transforms)[0]
        joints_t = skel.joints[0]
        # the pose taking the T-pose back to the A-pose: inverse global rotations, made local
        glob = skel.global_rotations[0]
        inv_glob = glob.transpose(-1, -2)
        local = [inv_glob[0]] + [inv_glob[PARENTS[j]].T @ inv_glob[j] for j in range(1, NUM_JOINTS)]
        apose = matrix_to_axis_angle(torch.stack(local))
        return CanonicalBody(
            vertices=verts_t, faces=self.faces, weights=self.weights, joints=joints_t,
            phenotype=dict(phenotype), apose_theta=apose,
        )

    def canonical_joints(self, phenotypes: list[dict[str, float]], local_changes: list[dict[str, float]]) -> torch.Tensor:
        """(S, 24, 3) canonical T-pose joints of many shapes at once, without their meshes."""
        for ph in phenotypes:
            validate_phenotype(ph)
        ph_t = torch.tensor([[ph.get(k, 0.5) for k in self.model.phenotype_labels] for ph in phenotypes],
                            dtype=torch.float64)
        lc_t = torch.tensor([[lc.get(k, 0.0) for k in self.local_change_labels] for lc in local_changes],
                            dtype=torch.float64).reshape(len(phenotypes), len(self.local_change_labels))
        with torch.no_grad():
            out = self.model(phenotype_kwargs=ph_t, local_changes_kwargs=lc_t if lc_t.shape[1] else None)
        result = []
        for heads in out["rest_bone_heads"].double():
            joints_a = torch.stack([self._joint_position(name, heads) for name in JOINT_NAMES])
            skel = forward_kinematics(tpose_correction(joints_a).unsqueeze(0), joints_a.unsqueeze(0))
            result.append(skel.joints[0])
        return torch.stack(result)

    def _joint_position(self, name: str, heads: torch.Tensor) -> torch.Tensor:
        bones = JOINT_POSITION.get(name, BONE_GROUPS[name][:1])
        return heads[[self.bone_index[b] for b in bones]].mean(dim=0)


def tpose_correction(joints_a: torch.Tensor) -> torch.Tensor:
    """Local rotations (24, 3) that take a rest pose with bent arms/legs to SMPL's T-pose.

    Arms: the shoulder, elbow and wrist chains point along +-X (the smallest rotation, so the
    palms keep facing down as in SMPL). Legs: knee and ankle segments continue the thigh's
    direction (straight legs), the thigh itself is left at its natural splay.
    """
    glob = [torch.eye(3, dtype=joints_a.dtype) for _ in range(NUM_JOINTS)]
    chains = []
    for side, sign in (("left", 1.0), ("right", -1.0)):
        target = torch.tensor([sign, 0.0, 0.0], dtype=joints_a.dtype)
        chains += [(f"{side}_shoulder", f"{side}_elbow", target), (f"{side}_elbow", f"{side}_wrist", target),
                   (f"{side}_wrist", f"{side}_hand", target)]
        chains += [(f"{side}_knee", f"{side}_ankle", None)]
    fixed: dict[int, torch.Tensor] = {}
    for joint, child, target in chains:
        j, c = JOINT_INDEX[joint], JOINT_INDEX[child]
        parent_glob = _global_of(PARENTS[j], fixed)
        current = parent_glob @ (joints_a[c] - joints_a[j])
        if target is None:  # continue the parent segment's direction
            p = PARENTS[j]
            target = parent_glob @ (joints_a[j] - joints_a[p])
        fixed[j] = _rotation_between(current, target) @ parent_glob
    for j in range(NUM_JOINTS):
        glob[j] = _global_of(j, fixed)
    local = [glob[0]] + [glob[PARENTS[j]].T @ glob[j] for j in range(1, NUM_JOINTS)]
    return matrix_to_axis_angle(torch.stack(local))


def _global_of(j: int, fixed: dict[int, torch.Tensor]) -> torch.Tensor:
    """Global rotation of joint j when only the joints in ``fixed`` rotate (globally)."""
    while j >= 0:
        if j in fixed:
            return fixed[j]
        j = PARENTS[j]
    return torch.eye(3, dtype=torch.float64)


def _largest_component(faces: np.ndarray, num_vertices: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Vertex indices of the largest face-connected piece, its faces re-indexed, and which of
    ``faces`` those are (a mask: the per-face data that goes with them, such as texture coordinates)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    rows = np.concatenate([faces[:, 0], faces[:, 1], faces[:, 2]])
    cols = np.concatenate([faces[:, 1], faces[:, 2], faces[:, 0]])
    graph = coo_matrix((np.ones_like(rows), (rows, cols)), shape=(num_vertices, num_vertices))
    _, labels = connected_components(graph, directed=False)
    used = np.unique(faces)
    biggest = np.bincount(labels[used]).argmax()
    keep = np.flatnonzero(labels == biggest)
    remap = -np.ones(num_vertices, dtype=np.int64)
    remap[keep] = np.arange(len(keep))
    face_keep = labels[faces[:, 0]] == biggest
    return keep, remap[faces[face_keep]], face_keep


def validate_phenotype(phenotype: dict[str, float]) -> None:
    unknown = set(phenotype) - set(PHENOTYPES)
    if unknown:
        raise UserInputError(f"unknown phenotype names {sorted(unknown)}; use {list(PHENOTYPES)}")
    for k, v in phenotype.items():
        if not (isinstance(v, int | float) and math.isfinite(v) and 0.0 <= v <= 1.0):
            raise UserInputError(f"phenotype {k}={v!r} is out of range; values are in [0, 1]")
