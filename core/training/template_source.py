"""Making the shipped body template (core.model.template) from Anny's CC0 base mesh.

The template's start mesh for a shape code is predicted, not fixed: the T-pose Anny meshes of the
model's training identities (the bodies whose codes the auto-decoder learnt) are reduced to a
mean and principal components, and a ridge regression maps a code's coordinates in the model's
shape space (core.model.shape_space) to those components and to the body's joints. A code then
starts from the Anny mesh most like its body (a nearest-in-shape start, made continuous),
and the projection onto its SDF has millimetres, not centimetres, to go.
"""

from __future__ import annotations

import numpy as np

from ..model.template import Template, codes_fingerprint


def anny_uv_faces(rig) -> tuple[np.ndarray, np.ndarray]:
    """(F, 3) triangles of the outer surface (eyes left out, re-indexed as AnnyRig's vertices) and
    (F, 3, 2) their corners' texture coordinates, from Anny's own mesh data."""
    m = rig.model
    uv_index = m.face_texture_coordinate_indices.numpy().astype(np.int64)
    uv = m.texture_coordinates.numpy().astype(np.float32)
    # the texture indices follow Anny's own faces; the rig's come from its triangulation
    if not np.array_equal(m.faces.numpy(), m.get_triangular_faces().numpy()):
        raise RuntimeError("Anny's textured faces do not match the rig's triangles; pin anny==0.6.2")
    return rig.faces, uv[uv_index[rig.face_keep]]


def build_template(bundle, rig, seed: int = 0, components: int = 24, ridge: float = 1.0) -> tuple[Template, dict]:
    """(the template of the mean training body with the shape-predicting basis, a report)."""
    from .identities import sample_identity

    ids = [int(k) for k in bundle.train_identities]
    verts, joints = [], []
    for k in ids:
        ident = sample_identity(k, seed, rig.local_change_labels)
        body = rig.canonical(ident.phenotype, ident.local_changes)
        verts.append(body.vertices.numpy())
        joints.append(body.joints.numpy())
    verts, joints = np.stack(verts), np.stack(joints)  # (I, V, 3), (I, 24, 3)
    faces, uvs = anny_uv_faces(rig)
    n = len(ids)
    flat = verts.reshape(n, -1)
    mean = flat.mean(0)
    _, s, vt = np.linalg.svd(flat - mean, full_matrices=False)
    k = min(components, n - 1)
    basis = vt[:k]  # (k, V*3)
    coeff = (flat - mean) @ basis.T  # (I, k)
    space = bundle.shape_space()
    x = space.coefficients(bundle.train_codes.float()).numpy().astype(np.float64)  # (I, c)
    x1 = np.c_[x, np.ones(n)]
    targets = np.c_[coeff, joints.reshape(n, -1)]
    reg = np.eye(x1.shape[1]) * ridge
    reg[-1, -1] = 0.0
    w = np.linalg.solve(x1.T @ x1 + reg, x1.T @ targets)  # (c + 1, k + 72)
    pred = x1 @ w
    vert_err = np.linalg.norm((mean + pred[:, :k] @ basis).reshape(n, -1, 3) - verts, axis=2)
    report = {"identities": n, "components": k, "explained": float((s[:k] ** 2).sum() / (s**2).sum()),
              "fit_vertex_error_median_m": float(np.median(vert_err)),
              "fit_vertex_error_p99_m": float(np.quantile(vert_err, 0.99))}
    template = Template(vertices=mean.reshape(-1, 3), faces=faces, uvs=uvs, joints=joints.mean(0),
                        weights=rig.weights.numpy().astype(np.float32),
                        basis=basis.reshape(k, -1, 3).astype(np.float32), regression=w.astype(np.float32),
                        model_id=codes_fingerprint(bundle))
    return template, report

