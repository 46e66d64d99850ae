"""One fixed-topology, UV-mapped body mesh for every shape (docs/design.md, "Production bodies").

A marching-cubes surface (:mod:`.extract`) changes its vertex count with every shape and has no
texture coordinates, so nothing an artist makes on it survives the next shape. Here Anny's CC0
base mesh (its 13,348 outer-surface vertices, triangles and texture coordinates; the eyes are
separate shells inside the head and are left out as in training) is carried onto the zero level
set of any body's canonical SDF:

1. **Start** (:meth:`Template.start`, :func:`retarget`): the Anny mesh predicted for the code
   (the training identities' meshes' principal components, regressed on the code's shape-space
   coordinates: core.training.template_source), each vertex then moved by the skinning-weighted
   translation of its joints to the body's own joints, so that it starts millimetres from its own
   part of the new surface.
2. **Project** (:func:`fit_template`): Newton steps along the SDF gradient, v <- v - s(v) g / |g|^2
   (clamped so that a vertex far from the surface cannot jump across a thin limb), the moves
   smoothed over the mesh so that the template's spacing is kept, halved where a triangle would
   fold; then a local repair of the slivers that projection makes where the SDF is smoother than
   the template.

The result is posed by the armature as every body is (its skinning weights are the model's part
weights at the vertices, :meth:`BodyEvaluator.part_weights`), and a shape swap moves the same
vertices: texture coordinates, materials, vertex groups and shape keys stay.

3. **Pose** (:func:`pose_template`): any body mesh skinned to a pose and projected the same way
   onto the posed SDF (the pose-dependent shape), returned also as rest coordinates that the same
   skinning carries onto it: a shape key (Refine Pose), never a new mesh.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np
import torch

from ..errors import UserInputError

#: the shipped template (made by ``latenthuman data template``, from Anny's CC0 assets)
TEMPLATE_PATH = Path(__file__).resolve().parents[2] / "weights" / "template.npz"


@dataclass
class Template:
    """Anny's base mesh in the canonical T-pose of one body (project frame, metres)."""

    vertices: np.ndarray  #: (V, 3) float64
    faces: np.ndarray  #: (F, 3) int64 triangles, one closed surface, outward winding
    uvs: np.ndarray  #: (F, 3, 2) float32 texture coordinates of each face corner
    joints: np.ndarray  #: (24, 3) the template body's canonical joints
    weights: np.ndarray  #: (V, 24) float32 Anny's skinning weights grouped into the 24 parts
    #: (K, V, 3) principal components of the training identities' Anny meshes about ``vertices``
    basis: np.ndarray | None = None
    #: (C + 1, K + 72) ridge regression from a code's shape-space coordinates (and 1) to the
    #: components' coefficients and the body's joints (core.training.template_source)
    regression: np.ndarray | None = None
    #: :func:`codes_fingerprint` of the model whose codes ``regression`` reads (another model's codes start from the mean)
    model_id: str = ""

    def save(self, path: str | Path) -> None:
        extra = {} if self.basis is None else {"basis": self.basis.astype(np.float16),
                                               "regression": self.regression.astype(np.float32),
                                               "model_id": np.array(self.model_id)}
        np.savez_compressed(path, vertices=self.vertices.astype(np.float32), faces=self.faces.astype(np.int32),
                            uvs=self.uvs.astype(np.float32), joints=self.joints.astype(np.float32),
                            weights=self.weights.astype(np.float16), **extra)

    @classmethod
    def load(cls, path: str | Path | None = None) -> Template:
        path = Path(path or TEMPLATE_PATH)
        if not path.is_file():
            raise UserInputError(f"no body template at {path}; make it with: latenthuman data template --out {path}")
        with np.load(path) as d:
            return cls(vertices=d["vertices"].astype(np.float64), faces=d["faces"].astype(np.int64),
                       uvs=d["uvs"].astype(np.float32), joints=d["joints"].astype(np.float64),
                       weights=d["weights"].astype(np.float32),
                       basis=d["basis"].astype(np.float32) if "basis" in d else None,
                       regression=d["regression"].astype(np.float64) if "regression" in d else None,
                       model_id=str(d["model_id"]) if "model_id" in d else "")

    def start(self, coefficients: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """((V, 3) vertices, (24, 3) joints) of the Anny mesh predicted for a code's shape-space
        ``coefficients`` (the mean template when None or without a basis)."""
        if coefficients is None or self.basis is None:
            return self.vertices, self.joints
        x = np.append(np.asarray(coefficients, np.float64).reshape(-1), 1.0)
        if len(x) != self.regression.shape[0]:
            raise UserInputError(f"the template predicts from {self.regression.shape[0] - 1} shape coordinates, "
                                 f"got {len(x) - 1}")
        y = x @ self.regression
        k = len(self.basis)
        verts = self.vertices + np.tensordot(y[:k], self.basis.astype(np.float64), axes=1)
        return verts, y[k:].reshape(-1, 3)

    def coefficients(self, bundle, shape_code) -> np.ndarray | None:
        """A code's coordinates in ``bundle``'s shape space, as :meth:`start` reads them; None when
        the template's regression was made for another model (the start is then the mean mesh)."""
        if self.regression is None or self.model_id != codes_fingerprint(bundle):
            return None
        code = torch.as_tensor(np.asarray(shape_code), dtype=torch.float32).reshape(1, -1)
        return bundle.shape_space(self.regression.shape[0] - 1).coefficients(code)[0].numpy()

    @cached_property
    def neighbours(self) -> tuple[np.ndarray, np.ndarray]:
        """(E, 2) the mesh's unique undirected edges and (V,) each vertex's valence (once per template)."""
        return mesh_neighbours(self.faces, len(self.vertices))


_ADJACENCY: dict[tuple[int, int], torch.Tensor] = {}


def mesh_adjacency(edges: np.ndarray, count: int) -> torch.Tensor:
    """(count, count) sparse (CSR) 0/1 matrix of a mesh's undirected ``edges``, both ways, made once per mesh:
    ``A @ x`` sums each vertex's neighbours' rows (6-17x faster than two ``index_add_`` on 13,348 vertices)."""
    import warnings

    key = (count, hash(np.ascontiguousarray(edges).tobytes()))
    if key not in _ADJACENCY:
        e = torch.from_numpy(np.asarray(edges, np.int64))
        idx = torch.cat([e, e.flip(1)]).T
        with warnings.catch_warnings():  # torch calls its CSR tensors beta; the product used here is plain
            warnings.simplefilter("ignore")
            a = torch.sparse_coo_tensor(idx, torch.ones(idx.shape[1]), (count, count), check_invariants=False)
            if len(_ADJACENCY) > 8:
                _ADJACENCY.clear()
            _ADJACENCY[key] = a.coalesce().to_sparse_csr()
    return _ADJACENCY[key]


def mesh_neighbours(faces: np.ndarray, count: int) -> tuple[np.ndarray, np.ndarray]:
    """(E, 2) a triangle mesh's unique undirected edges and (count,) each vertex's valence."""
    faces = np.asarray(faces, np.int64)
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    e = np.unique(np.sort(e, axis=1), axis=0)
    return e, np.bincount(e.ravel(), minlength=count)


@dataclass
class TemplateFit:
    vertices: np.ndarray  #: (V, 3) on the body's canonical surface
    start: np.ndarray  #: (V, 3) where they started (:func:`retarget`): what a fold is measured against
    seconds: float
    sdf_abs_median_m: float
    sdf_abs_p99_m: float
    steps: int
    warm: bool = False  #: started from the previous shape's mesh (a small change), not from the predicted mesh


def retarget(template: Template, joints: np.ndarray, coefficients: np.ndarray | None = None) -> np.ndarray:
    """(V, 3) the template's start mesh for a code (:meth:`Template.start`), its vertices moved by
    the skinning-weighted translations of its joints to ``joints``."""
    joints = np.asarray(joints, np.float64).reshape(-1, 3)
    if joints.shape != template.joints.shape:
        raise UserInputError(f"joints must be {template.joints.shape}, got {joints.shape}")
    verts, own = template.start(coefficients)
    return verts + template.weights.astype(np.float64) @ (joints - own)


def _face_normals(v: torch.Tensor, faces: torch.Tensor) -> torch.Tensor:
    tri = v[faces]
    return torch.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0], dim=1)


def vertex_normals(v: torch.Tensor, faces: torch.Tensor) -> torch.Tensor:
    """(V, 3) unit vertex normals: the sum of the adjacent triangles' area-weighted normals."""
    n = _face_normals(v, faces)
    out = torch.zeros_like(v)
    for k in range(3):
        out.index_add_(0, faces[:, k], n)
    return out / out.norm(dim=1, keepdim=True).clamp_min(1e-12)


def _min_angles(v: torch.Tensor, faces: torch.Tensor) -> torch.Tensor:
    """(F,) each triangle's smallest angle in degrees."""
    tri = v[faces]
    out = []
    for k in range(3):
        u, w = tri[:, (k + 1) % 3] - tri[:, k], tri[:, (k + 2) % 3] - tri[:, k]
        cos = (u * w).sum(1) / (u.norm(dim=1) * w.norm(dim=1)).clamp_min(1e-18)
        out.append(torch.rad2deg(torch.arccos(cos.clamp(-1, 1))))
    return torch.stack(out).min(0).values


def fit_template(model, shape_code, joints, template: Template, coefficients: np.ndarray | None = None,
                 previous: tuple[np.ndarray, np.ndarray, np.ndarray | None] | None = None, measure: bool = True,
                 **kwargs) -> TemplateFit:
    """Carry ``template`` onto the canonical (T-pose) surface of the body (``shape_code``, ``joints``);
    ``coefficients``: the code's shape-space coordinates, for the predicted start mesh; ``previous``:
    (vertices, joints, coefficients) of the same template on the body's previous shape (a slider's last
    value): where the change of the predicted start moves no vertex more than :data:`WARM_MAX_M`, the start is
    those vertices moved by it, so that only the residual is projected (warm start; :data:`WARM_PROJECTION`, else :data:`CANONICAL_PROJECTION`); ``measure``
    False leaves the |SDF| figures NaN (a caller that evaluates the vertices anyway fills them,
    :func:`template_body`); ``kwargs``: :func:`project_onto_sdf`'s settings over those."""
    from .posed_sdf import BodyEvaluator

    t0 = time.perf_counter()
    ev = BodyEvaluator(model, shape_code, joints, np.zeros((model.cfg.num_parts, 3), np.float32))
    start = retarget(template, np.asarray(joints), coefficients)
    warm = False
    if previous is not None:  # the change's own folds against the previous mesh halved away first
        old_vertices, old_joints, old_coefficients = previous
        change = start - retarget(template, np.asarray(old_joints), old_coefficients)
        warm = float(np.abs(change).max()) <= WARM_MAX_M
    if warm:
        start = _unfolded_offsets(np.asarray(old_vertices, np.float64), change, template.faces, halvings=10, drop=False,
                                  spread=SPREAD, neighbours=template.neighbours)
        kwargs = {"reference": old_vertices, **kwargs}  # a triangle turned over while dragging is judged by the last mesh
    settings = {**(WARM_PROJECTION if warm else CANONICAL_PROJECTION), **kwargs}
    if not warm:
        settings.pop("part_weights", None)
    v, steps = project_onto_sdf(ev, start, template.faces, template.neighbours, **settings)
    if not measure:
        return TemplateFit(vertices=v, start=start, seconds=time.perf_counter() - t0, sdf_abs_median_m=float("nan"),
                           sdf_abs_p99_m=float("nan"), steps=steps, warm=warm)
    return _measured(ev, v, start, t0, steps, warm=warm)


def _measured(ev, v: np.ndarray, start: np.ndarray, t0: float, steps: int, sdf: np.ndarray | None = None,
              warm: bool = False) -> TemplateFit:
    """The fit with its |SDF| at the vertices (``sdf``: their values, when already evaluated)."""
    a = np.abs(ev.sdf(torch.from_numpy(v).float()).numpy() if sdf is None else np.asarray(sdf))
    return TemplateFit(vertices=v, start=start, seconds=time.perf_counter() - t0, sdf_abs_median_m=float(np.median(a)),
                       sdf_abs_p99_m=float(np.quantile(a, 0.99)), steps=steps, warm=warm)


def project_onto_sdf(ev, start: np.ndarray, faces: np.ndarray, neighbours: tuple[np.ndarray, np.ndarray] | None = None,
                     steps: int = 4, smooth: int = 4,
                     max_step_m: float = 0.02, backtracks: int = 4, sliver_deg: float = 8.0, repairs: int = 6,
                     tol_m: float = 5e-5, directions: str = "gradient",
                     part_weights: torch.Tensor | None = None, polish: int = 0,
                     polish_m: float = 5e-4, polish_direction: str = "gradient",
                     reference: np.ndarray | None = None) -> tuple[np.ndarray, int]:
    """((V, 3) vertices, steps): a mesh's vertices (``start``, its triangles ``faces``; ``neighbours``:
    :func:`mesh_neighbours`, made when None) moved onto the zero level set of ``ev`` (a
    :class:`.posed_sdf.BodyEvaluator`, canonical or posed), its triangles kept.

    Each step moves every vertex along the SDF gradient by its Newton step, the moves smoothed
    over the mesh (``smooth`` Jacobi passes: neighbouring vertices move alike, so the template's
    spacing - dense at the face and hands, where its texture needs it - is kept); a triangle that
    the step would fold over (its normal reversed from the start mesh's: where the SDF fuses what
    the template keeps apart, between fingers, in an armpit) has its vertices' moves halved, up to
    ``backtracks`` times, then cancelled, until no triangle folds (a cancelled move leaves the
    triangle as it was, so this ends). Where the SDF is smoother than the template (ear folds,
    toes, fingertips: the network's resolution) projection squashes triangles into slivers; the
    vertices of triangles under ``sliver_deg`` then move toward their neighbours' mean within the
    tangent plane and are projected again (``repairs`` rounds; only there, so the texture does not
    slide elsewhere).

    ``directions``: "gradient", the SDF's own gradient (a network evaluation with its backward pass), or
    "normals", the mesh's area-weighted vertex normals with |g| = 1 (the eikonal term trains |grad s| to
    1) and only the SDF's values evaluated, about half the cost: for a mesh already within millimetres of
    the surface and shaped like it (a warm start: a slider's small step, an interpolation's next step),
    where the normal and the gradient agree to second order in the residual. With "normals", a (V, P)
    ``part_weights`` is filled with the SoftMin part weights of every vertex where a value-only step last
    evaluated it (the same pass: a warm start's skinning weights without a pass of their own). ``polish`` steps (along
    ``polish_direction``) follow where the steps before are expected to have left more than ``polish_m``
    (the evaluated SDF plus its first-order change by the move applied). ``reference``: the mesh whose
    triangles' orientation a fold is judged against (default: ``start``)."""
    plan = [directions] if isinstance(directions, str) else list(directions)
    if not plan or any(d not in ("gradient", "normals") for d in plan):
        raise ValueError(f"directions must be 'gradient' or 'normals' (or one per step), not {directions!r}")
    if part_weights is not None and "gradient" in plan:
        raise ValueError("part_weights are filled only with directions='normals'")
    v = torch.from_numpy(np.asarray(start, np.float64)).float()
    edges, valence = neighbours or mesh_neighbours(faces, len(v))
    faces = torch.from_numpy(np.asarray(faces, np.int64))
    val = torch.from_numpy(np.maximum(valence, 1)).float()[:, None]
    n_start = _face_normals(v.double() if reference is None else torch.from_numpy(np.asarray(reference, np.float64)), faces)

    adjacency = mesh_adjacency(edges, len(v))

    def neighbour_mean(x: torch.Tensor) -> torch.Tensor:
        return (adjacency @ x) / val

    def ring(mask: torch.Tensor) -> torch.Tensor:  # the vertices of ``mask`` and their neighbours
        return mask | ((adjacency @ mask.float()[:, None])[:, 0] > 0)

    off = torch.ones(len(v), dtype=torch.bool)  # vertices not yet on the surface (all, at first)
    residual = torch.full((len(v),), float("inf"))  # each vertex's |SDF| expected after its last step
    folded_before = _reversed(n_start, v, faces)  # a start that is already folded (a posed start's candy-wrapper): not ours to undo

    def step(v: torch.Tensor, active: torch.Tensor, direction: str, relax: bool = False,
             passes: int = smooth) -> torch.Tensor:
        # only the ``active`` vertices are evaluated (measured: after two steps 90 % are within
        # tol_m and need no network evaluation); the others do not move by themselves
        idx = torch.nonzero(active).squeeze(1)
        if direction == "normals":
            s, w = ev.sdf_and_part_weights(v[idx])
            g_a = vertex_normals(v, faces)[idx]
            if part_weights is not None:
                part_weights[idx] = w
        else:
            s, g_a = ev.sdf_and_gradient(v[idx])
        off[:] = False
        off[idx] = s.abs() > tol_m
        g = torch.zeros_like(v)
        g[idx] = g_a
        g2 = (g * g).sum(1, keepdim=True).clamp_min(1e-8)
        move = torch.zeros_like(v)
        move[idx] = (-s[:, None] * g_a / g2[idx]).clamp(-max_step_m, max_step_m)
        for _ in range(0 if relax else passes):
            move = 0.5 * move + 0.5 * neighbour_mean(move)
        if relax:  # the slivers' vertices: toward the neighbours' mean, in the tangent plane
            lap = neighbour_mean(v) - v
            n = g / g2.sqrt()
            tangential = torch.zeros_like(v)
            tangential[idx] = (lap - (lap * n).sum(1, keepdim=True) * n)[idx]
            move = move + 0.5 * tangential
        scale = torch.ones(len(v), 1)
        # only the triangles of moved vertices can fold (a sliver repair moves a few hundred)
        check = (move != 0).any(1)[faces].any(1)
        f_check, n_check, before_check = faces[check], n_start[check], folded_before[check]
        attempt = 0
        while True:
            trial = v + scale * move
            folded = _reversed(n_check, trial, f_check) & ~before_check
            if not folded.any():
                break
            bad = torch.unique(f_check[folded].reshape(-1))
            if attempt >= backtracks and not scale[bad].any():
                trial = v  # cannot happen with an unfolded v; kept so that the loop surely ends
                break
            scale[bad] = scale[bad] * 0.5 if attempt < backtracks else 0.0
            attempt += 1
        # what the step is expected to have left, to first order: where a move was smoothed away, halved at a
        # fold or clamped, more than the Newton step's own error (the polish steps go there)
        residual[idx] = (s + (g_a * (trial - v)[idx]).sum(1)).abs()
        return trial

    for i in range(steps):
        v = step(v, off if i == 0 else ring(off), plan[min(i, len(plan) - 1)])
    for _ in range(polish):  # steps where the ones before are expected to have left more than polish_m
        far = residual > polish_m
        if not far.any():
            break
        v = step(v, ring(far), polish_direction, passes=0)  # unsmoothed: a few vertices among unevaluated ones
    for r in range(repairs):
        sliver = _min_angles(v, faces) < sliver_deg
        if not sliver.any():
            break
        mask = torch.zeros(len(v), dtype=torch.bool)
        mask[torch.unique(faces[sliver].reshape(-1))] = True
        v = step(v, mask, plan[min(steps + r, len(plan) - 1)], relax=True)
    return v.numpy().astype(np.float64), steps


@dataclass
class PosedTemplate:
    """A template body at one pose, on the posed SDF (Refine Pose, posed renders)."""

    vertices: np.ndarray  #: (V, 3) on the posed surface (armature space)
    skinned: np.ndarray  #: (V, 3) where linear blend skinning alone puts them
    #: (V, 3) rest positions that the same skinning carries onto ``vertices``: a shape key's coordinates
    corrective: np.ndarray
    fit: TemplateFit


def blend_transforms(weights: np.ndarray, bone_transforms: np.ndarray) -> np.ndarray:
    """(V, 4, 4) each vertex's skinning transform: its weights' blend of the (24, 4, 4) bone
    transforms (canonical -> posed), as Blender's Armature modifier does it (weights normalised;
    a vertex without weights stays where it is)."""
    w = np.asarray(weights, np.float64)
    total = w.sum(1, keepdims=True)
    a = np.einsum("vj,jkl->vkl", w / np.maximum(total, 1e-12), np.asarray(bone_transforms, np.float64))
    a[total[:, 0] <= 1e-12] = np.eye(4)
    return a


def pose_template(model, shape_code, joints, theta, root, rest_vertices: np.ndarray, weights: np.ndarray,
                  faces: np.ndarray, bone_transforms: np.ndarray | None = None,
                  neighbours: tuple[np.ndarray, np.ndarray] | None = None,
                  previous: PosedTemplate | None = None, measure: bool = True, **kwargs) -> PosedTemplate:
    """A body mesh (``rest_vertices`` in the canonical pose, triangles ``faces``, skinned with
    ``weights``; the template or any other) at pose (``theta``, ``root``), moved from where skinning
    puts it onto the posed SDF: the paper's pose-dependent shape (section 3.2, the pose features'
    effect) on the same vertices, never a new mesh. ``kwargs``: :func:`project_onto_sdf`'s settings
    (here 8 steps, each smoothed twice: skinning leaves vertices centimetres off in deep bends).

    ``bone_transforms`` (24, 4, 4), canonical -> posed: the rig's own (Blender's pose matrices,
    so that the corrective matches the Armature modifier exactly); by default the model's
    kinematics of ``theta``. The corrective is each projected vertex taken back through its own
    blended transform: x_rest' = A_v^-1 x_posed (A_v invertible: a blend of near rotations).

    ``previous``: the same mesh posed for the body's previous shape at the same pose (an interpolation's
    last step): the start is then its projected vertices moved by the change of the skinned ones, and only
    that residual is projected (:data:`WARM_PROJECTION`); ``measure`` False leaves the |SDF| figures NaN."""
    from .kinematics import forward_kinematics
    from .posed_sdf import BodyEvaluator

    t0 = time.perf_counter()
    theta = np.asarray(theta, np.float32).reshape(-1, 3)
    root = None if root is None else np.asarray(root, np.float32).reshape(3)
    ev = BodyEvaluator(model, shape_code, joints, theta, root)
    if bone_transforms is None:
        fk = forward_kinematics(torch.from_numpy(theta)[None].double(),
                                torch.as_tensor(np.asarray(joints), dtype=torch.float64).reshape(1, -1, 3),
                                None if root is None else torch.from_numpy(root)[None].double())
        bone_transforms = fk.bone_transforms[0].numpy()
    a = blend_transforms(weights, bone_transforms)
    rest = np.asarray(rest_vertices, np.float64)
    skinned = np.einsum("vkl,vl->vk", a[:, :3, :3], rest) + a[:, :3, 3]
    if previous is None:
        start, settings = skinned, {"steps": 8, "smooth": 2, **kwargs}
    else:
        start = _unfolded_offsets(skinned, previous.vertices - previous.skinned, faces)
        settings = {**WARM_POSED_PROJECTION, "reference": skinned, **kwargs}
    v, steps = project_onto_sdf(ev, start, faces, neighbours, **settings)
    corrective = np.linalg.solve(a[:, :3, :3], (v - a[:, :3, 3])[..., None])[..., 0]
    if measure:
        fit = _measured(ev, v, skinned, t0, steps)
    else:
        fit = TemplateFit(vertices=v, start=skinned, seconds=time.perf_counter() - t0, sdf_abs_median_m=float("nan"),
                          sdf_abs_p99_m=float("nan"), steps=steps)
    return PosedTemplate(vertices=v, skinned=skinned, corrective=corrective, fit=fit)


def _unfolded_offsets(base: np.ndarray, offsets: np.ndarray, faces: np.ndarray, halvings: int = 5,
                      drop: bool = True, spread: int = 0,
                      neighbours: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """``base + offsets`` with the offsets of folded triangles' vertices halved (up to ``halvings`` times, then,
    with ``drop``, zeroed until none folds) where a triangle is reversed against ``base``'s: a warm start that
    carries the previous shape's posed corrections over, without the triangles that those corrections squashed
    flat in a crease and that the new shape's small change turns over. Without ``drop`` the halvings are all
    (a shape change's start: zeroing spreads, each zeroed vertex turning a neighbour over, and leaves whole
    regions behind; what still folds after the halvings is a sliver the projection's guard then keeps);
    ``spread``: each cut is spread over that many rings of neighbours (a scale no larger than their mean), so
    that a cut vertex does not turn its neighbours over in turn (``neighbours``: :func:`mesh_neighbours`)."""
    f = torch.from_numpy(np.asarray(faces, np.int64))
    b, off = torch.from_numpy(np.asarray(base, np.float64)), torch.from_numpy(np.asarray(offsets, np.float64))
    n_base = _face_normals(b, f)
    degenerate = _reversed(n_base, b, f)  # no orientation to keep
    if spread:
        edges, counts = neighbours or mesh_neighbours(np.asarray(faces), len(b))
        adjacency, valence = mesh_adjacency(edges, len(b)), torch.from_numpy(np.maximum(counts, 1)).float()[:, None]
    scale = torch.ones(len(b), 1, dtype=torch.float64)
    attempt = 0
    while drop or attempt < halvings:  # with drop it ends: each round after the halvings zeroes a vertex of each
        folded = _reversed(n_base, b + scale * off, f) & ~degenerate  # folded triangle, and at zero none folds
        if not folded.any():
            break
        bad = torch.unique(f[folded].reshape(-1))
        scale[bad] = scale[bad] * 0.5 if attempt < halvings else 0.0
        if spread:  # the cut spread over the neighbourhood, so that a cut vertex does not turn its neighbours over
            for _ in range(spread):
                scale = torch.minimum(scale, (adjacency @ scale.float()).double() / valence)
        attempt += 1
    return (b + scale * off).numpy()


def _reversed(reference_normals: torch.Tensor, v: torch.Tensor, faces: torch.Tensor) -> torch.Tensor:
    """(F,) which triangles of ``v`` face against ``reference_normals`` (folded over). In double
    precision: a near-degenerate triangle's float32 normal can flip by rounding."""
    return (_face_normals(v.double(), faces) * reference_normals.double()).sum(1) <= 0


def folded_faces(start: np.ndarray, fitted: np.ndarray, faces: np.ndarray) -> int:
    """Triangles whose normal reversed between the start mesh and the fitted one (folded over)."""
    f = torch.from_numpy(np.asarray(faces))
    return int(_reversed(_face_normals(torch.from_numpy(np.asarray(start, np.float64)), f),
                         torch.from_numpy(np.asarray(fitted, np.float64)), f).sum())


def triangle_quality(vertices: np.ndarray, faces: np.ndarray) -> dict:
    """Each triangle's smallest angle (degrees) and area: min, 1st percentile, median; degenerate count."""
    v, f = torch.from_numpy(np.asarray(vertices, np.float64)), torch.from_numpy(np.asarray(faces))
    min_angle = _min_angles(v, f).numpy()
    area = 0.5 * _face_normals(v, f).norm(dim=1).numpy()
    return {"min_angle_deg_min": float(min_angle.min()), "min_angle_deg_p01": float(np.quantile(min_angle, 0.01)),
            "min_angle_deg_median": float(np.median(min_angle)), "degenerate": int((area < 1e-10).sum())}


@dataclass
class TemplateBody:
    """A body on the template: what Blender builds its mesh from (like :class:`.extract.Mesh`)."""

    vertices: np.ndarray  #: (V, 3) float32 canonical T-pose
    faces: np.ndarray  #: (F, 3) int64, the template's
    uvs: np.ndarray  #: (F, 3, 2) the template's texture coordinates
    weights: np.ndarray  #: (V, 24) skinning weights: the model's part weights, smoothed over the mesh
    fit: TemplateFit


_LOADED: dict[str, Template] = {}


def codes_fingerprint(bundle) -> str:
    """A short fingerprint of a model's training codes (what a template's shape regression reads; not the
    model file's identifier, blender.model_cache.checkpoint_file_id)."""
    import hashlib

    return hashlib.sha1(bundle.train_codes.detach().float().numpy().tobytes()).hexdigest()[:16]


def shipped_template() -> Template:
    """The shipped template, loaded once per process."""
    key = str(TEMPLATE_PATH)
    if key not in _LOADED:
        _LOADED[key] = Template.load(TEMPLATE_PATH)
    return _LOADED[key]


def template_body(bundle, shape_code, joints, template: Template | None = None, smooth: int = 2,
                  previous: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None, measure: bool = True) -> TemplateBody:
    """The template carried onto the body (:func:`fit_template`, its start predicted from the code, or
    warm-started from ``previous``: (vertices, shape code, joints) of the body's last shape on the same
    template), with skinning weights from the model's SoftMin part weights at the vertices, averaged with
    their neighbours ``smooth`` times (the SoftMin switches parts within a few millimetres).

    A warm start (a change that moves no vertex more than :data:`WARM_MAX_M`) projects the residual of the
    predicted change in one value-only step along the mesh's normals, then gradient steps only where that
    left more than half a millimetre (:data:`WARM_PROJECTION`), and takes the skinning weights from the
    value-only evaluation (the vertices move a fraction of a millimetre after it: nothing a weight smoothed
    over the neighbours shows); ``measure`` False then skips the pass that measures |SDF| at the final
    vertices (the fit's figures are NaN): a slider's shape change in about one network pass over the mesh."""
    from .posed_sdf import BodyEvaluator

    t0 = time.perf_counter()
    template = template or shipped_template()
    code = torch.as_tensor(np.asarray(shape_code), dtype=torch.float32).reshape(-1)
    joints = np.asarray(joints, np.float32)
    warm = None
    if previous is not None:
        old_vertices, old_code, old_joints = previous
        old_code = torch.as_tensor(np.asarray(old_code), dtype=torch.float32).reshape(-1)
        warm = (old_vertices, np.asarray(old_joints, np.float32), template.coefficients(bundle, old_code))
    coefficients = template.coefficients(bundle, code)
    w = torch.zeros(len(template.vertices), bundle.sdf.cfg.num_parts)
    res = fit_template(bundle.sdf, code, joints, template, coefficients, previous=warm, measure=False, part_weights=w)
    if not res.warm or measure:  # cold (from the predicted mesh): the weights and figures in one pass at the end
        ev = BodyEvaluator(bundle.sdf, code, joints, np.zeros((bundle.sdf.cfg.num_parts, 3), np.float32))
        sdf, w_end = ev.sdf_and_part_weights(torch.from_numpy(res.vertices).float())
        w = w if res.warm else w_end
        res = _measured(ev, res.vertices, res.start, t0, res.steps, sdf.numpy(), warm=res.warm)
    w = smooth_weights(w, template.neighbours, smooth)
    res.seconds = time.perf_counter() - t0
    return TemplateBody(vertices=res.vertices.astype(np.float32), faces=template.faces, uvs=template.uvs,
                        weights=w.numpy(), fit=res)


#: :func:`fit_template`'s projection from the predicted mesh: value-only steps along the mesh's normals, then
#: unsmoothed gradient steps where they are expected to have left more than half a millimetre (measured on 3 training
#: identities and 3 sampled shapes, two runs interleaved, against four gradient steps and six repairs: 0.43-0.61 s
#: instead of 0.72-0.97 s, |SDF| median 0.013-0.038 mm instead of 0.12-0.14, 99 % 0.48-1.66 mm instead of
#: 1.10-1.68, no folded triangle instead of one; three value-only steps: 0.49-0.90 s, the same surface)
CANONICAL_PROJECTION = {"steps": 2, "repairs": 4, "directions": "normals", "polish": 2}
#: a warm start's cut offsets spread over this many rings of neighbours (:func:`_unfolded_offsets`): measured on 12
#: slider steps of 3 bodies, the start's folds against the last mesh 0-41 a step without, 0-13 with 4 rings
SPREAD = 4
#: the largest move of a vertex by the predicted change that is still a warm start (a slider's drag; a value typed
#: far from the last starts from the predicted mesh)
WARM_MAX_M = 0.02
#: :func:`project_onto_sdf`'s settings for a warm start (a small shape change from the body's current mesh)
WARM_PROJECTION = {"steps": 1, "repairs": 1, "directions": "normals", "polish": 2}
#: :func:`pose_template`'s settings from the previous shape's posed mesh (an interpolation's next step; measured on 11 steps
#: between two training identities in an A-pose: one step 0.18 s, 2.3 network passes, |SDF| 99 % 0.27-0.34 mm, no fold;
#: three steps: 0.35 s, 0.20-0.32 mm)
WARM_POSED_PROJECTION = {"steps": 1, "smooth": 2, "repairs": 1, "directions": "normals", "polish": 2}


def smooth_weights(weights: torch.Tensor, neighbours: tuple[np.ndarray, np.ndarray], passes: int) -> torch.Tensor:
    """(V, P) per-vertex weights averaged with their mesh neighbours ``passes`` times, rows renormalised."""
    edges, valence = neighbours
    adjacency = mesh_adjacency(edges, len(weights))
    w = weights.float()
    denominator = torch.from_numpy(1.0 + valence).float()[:, None]
    for _ in range(passes):
        w = (w + adjacency @ w) / denominator
    return w / w.sum(1, keepdim=True)
