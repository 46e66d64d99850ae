"""The fixed-topology body (core.model.template): Anny's base mesh with its UVs carried onto the SDF
of any shape; every body has the same vertices, faces and texture coordinates."""

import numpy as np
import pytest
import torch
from latenthuman.core.errors import UserInputError
from latenthuman.core.model.posed_sdf import BodyEvaluator
from latenthuman.core.model.template import Template, fit_template, folded_faces, triangle_quality


@pytest.fixture(scope="module")
def template():
    return Template.load()


def test_the_shipped_template_is_one_closed_uv_mapped_surface(template):
    v, f = template.vertices, template.faces
    assert v.shape == (13348, 3) and f.shape == (26692, 3) and template.uvs.shape == (len(f), 3, 2)
    assert (template.uvs >= 0).all() and (template.uvs <= 1).all()
    edges = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    _, count = np.unique(edges, axis=0, return_counts=True)
    assert (count == 2).all()  # closed: every edge between two triangles
    tri = v[f]
    volume = np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6
    assert 0.04 < volume < 0.15  # outward winding, a person's volume in m^3
    np.testing.assert_allclose(template.weights.sum(1), 1.0, atol=2e-3)
    with pytest.raises(UserInputError, match="template"):
        Template.load("/nonexistent/template.npz")


def test_every_shape_gets_the_same_mesh_on_its_own_surface(shipped, template):
    bodies = [(shipped.train_codes[3], shipped.train_joints[3]), shipped.sample_shape(7)]
    fitted = []
    for code, joints in bodies:
        code, joints = code.float(), joints.float()
        coef = template.coefficients(shipped, code)
        assert coef is not None  # the shipped template was made for the shipped model
        res = fit_template(shipped.sdf, code, joints, template, coef)
        start = res.start
        ev = BodyEvaluator(shipped.sdf, code, joints, np.zeros((24, 3), np.float32))
        before = ev.sdf(torch.from_numpy(start).float()).abs().numpy()
        after = ev.sdf(torch.from_numpy(res.vertices).float()).abs().numpy()
        assert np.median(after) <= 0.0005 and np.quantile(after, 0.99) <= 0.002, (np.median(after), np.quantile(after, 0.99))
        assert np.quantile(after, 0.99) < 0.5 * np.quantile(before, 0.99)  # the projection did the work
        assert folded_faces(start, res.vertices, template.faces) == 0
        q = triangle_quality(res.vertices, template.faces)
        assert q["degenerate"] == 0 and q["min_angle_deg_median"] > 30, q
        fitted.append(res.vertices)
    assert fitted[0].shape == fitted[1].shape  # one topology: the same vertices, faces and UVs
    assert np.linalg.norm(fitted[0] - fitted[1], axis=1).mean() > 0.005  # two shapes, two bodies
