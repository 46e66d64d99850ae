"""The fit a user could do instead with free tools: Anny's own parametric body fitted to a scan.

The peer of :func:`latenthuman.core.fitting.fit.fit` in ``latenthuman bench fit``: Anny (PyPI ``anny``,
the body model our training data comes from) has 6 phenotype parameters (gender, age, muscle,
weight, height, proportions), 254 local shape changes and a skeleton; a parametric fit
optimises them with the pose by gradient descent on a robust two-sided Chamfer distance between
the scan's points and the body's vertices, as fitting tools for SMPL-like models do. The body is
posed by linear blend skinning of Anny's rest mesh (its A-pose) with Anny's skinning weights
summed over our 24 parts. Same points, the same up/heading candidates and the same time budget as
our fit; the bench reports both on the same metrics.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import torch

from ..model.kinematics import forward_kinematics, skin_points
from ..model.skeleton import JOINT_NAMES


@dataclass
class AnnyFitResult:
    vertices: np.ndarray  #: (V, 3) the fitted posed body, metres
    faces: np.ndarray
    joints: np.ndarray  #: (24, 3) posed joints
    phenotype: dict
    seconds: float
    steps: int


def _robust(d: torch.Tensor, scale: float) -> torch.Tensor:
    return torch.log1p((d / scale) ** 2).mean()


def fit_anny(rig, points: np.ndarray, seconds: float, up_candidates: list[np.ndarray], headings: int = 4,
             seed: int = 0, batch: int = 1000, lr: float = 0.02) -> AnnyFitResult:
    """Fit Anny's phenotype, local changes, pose, orientation and translation to ``points``
    (metres) within ``seconds``: a short alignment for every up x heading (rest shape, A-pose),
    then everything jointly; the robust scale shrinks from 8 cm to 1.5 cm over the budget."""
    from scipy.spatial.transform import Rotation

    t0 = time.perf_counter()
    g = torch.Generator().manual_seed(seed)
    pts = torch.from_numpy(np.asarray(points, dtype=np.float32))
    model = rig.model
    labels = list(model.phenotype_labels)
    weights = rig.weights.float()
    faces = rig.faces
    centroid = pts.mean(0)

    def body(ph_logit, lc, theta, orient, trans):
        out = model(phenotype_kwargs={k: torch.sigmoid(ph_logit[i])[None] for i, k in enumerate(labels)},
                    local_changes_kwargs={k: torch.tanh(lc[i])[None] for i, k in enumerate(rig.local_change_labels)})
        verts = out["rest_vertices"][0][rig._keep].float()
        heads = out["rest_bone_heads"][0].float()
        joints = torch.stack([rig._joint_position(name, heads) for name in JOINT_NAMES])
        th = torch.cat([orient[None], theta[1:]], 0)
        # rotate about the rest pelvis so that ``trans`` is the pelvis position
        skel = forward_kinematics(th[None], (joints - joints[0])[None], trans[None])
        return skin_points(verts[None] - joints[0], weights, skel.bone_transforms)[0], skel.joints[0]

    target = pts[torch.randperm(len(pts), generator=g)[:5000]]

    def loss_of(v, scale):
        i = torch.randint(len(pts), (min(batch, len(pts)),), generator=g)
        j = torch.randint(len(v), (min(2 * batch, len(v)),), generator=g)
        s2m = torch.cdist(pts[i], v).min(1).values  # every scan point near the body
        m2s = torch.cdist(v[j], target).min(1).values  # every body vertex near the scan
        return _robust(s2m, scale) + _robust(m2s, scale)

    ph0 = torch.zeros(len(labels))
    lc0 = torch.zeros(len(rig.local_change_labels))
    best = None
    align_budget = 0.3 * seconds
    orients = []
    for up in up_candidates:
        axis = np.cross([0.0, 0.0, 1.0], up)
        s, c = np.linalg.norm(axis), float(np.dot([0.0, 0.0, 1.0], up))
        r_up = (Rotation.from_rotvec(axis / s * np.arctan2(s, c)) if s > 1e-9 else
                Rotation.identity() if c > 0 else Rotation.from_rotvec([np.pi, 0, 0]))
        for h in range(headings):
            orients.append((r_up * Rotation.from_rotvec([0, 0, 2 * np.pi * h / headings])).as_rotvec())
    steps = 0
    for o in orients:
        orient = torch.tensor(o, dtype=torch.float32, requires_grad=True)
        trans = centroid.clone().requires_grad_(True)
        theta = torch.zeros(24, 3)
        opt = torch.optim.Adam([orient, trans], lr=0.03)
        t_start = time.perf_counter()
        last = None
        while time.perf_counter() - t_start < align_budget / len(orients):
            v, _ = body(ph0, lc0, theta, orient, trans)
            loss = loss_of(v, 0.08)
            opt.zero_grad()
            loss.backward()
            opt.step()
            steps += 1
            last = float(loss)
        if last is not None and (best is None or last < best[0]):
            best = (last, orient.detach().clone(), trans.detach().clone())
    ph = ph0.clone().requires_grad_(True)
    lc = lc0.clone().requires_grad_(True)
    theta = torch.zeros(24, 3, requires_grad=True)
    orient = best[1].clone().requires_grad_(True)
    trans = best[2].clone().requires_grad_(True)
    opt = torch.optim.Adam([ph, lc, theta, orient, trans], lr=lr)
    t_start = time.perf_counter()
    budget = max(1.0, seconds - (t_start - t0))
    while (elapsed := time.perf_counter() - t_start) < budget:
        frac = min(1.0, elapsed / (0.6 * budget))
        scale = 0.08 * (0.015 / 0.08) ** frac
        v, _ = body(ph, lc, theta, orient, trans)
        loss = loss_of(v, scale) + 1e-3 * (lc**2).sum() + 1e-2 * (theta[1:] ** 2).sum()
        opt.zero_grad()
        loss.backward()
        opt.step()
        steps += 1
    with torch.no_grad():
        v, joints = body(ph, lc, theta, orient, trans)
    return AnnyFitResult(vertices=v.numpy().astype(np.float64), faces=faces, joints=joints.numpy(),
                         phenotype={k: float(torch.sigmoid(ph[i])) for i, k in enumerate(labels)},
                         seconds=time.perf_counter() - t0, steps=steps)
