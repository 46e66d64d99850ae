"""The leading principal directions of the shape space as sliders ("Shape 1..8", as the SMPL add-on's betas).

The paper's shape code z_s (section 3.1) has no names; the principal components of the training codes
(:class:`.shape_space.ShapeSpace`) order its directions by how much the training people differ along
them. A slider value is a coordinate in standard deviations: moving it changes the code along that
direction only (the code's part along the other directions, and outside the leading ones, stays), and the
skeleton by what the template's regression from shape coordinates to joints (core.training.template_source)
predicts for the change, so that the rest bones follow the surface. Values beyond the training people's
spread (:data:`LIMIT_STD`) are kept at it and the answer says so.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from ..errors import UserInputError

#: the sliders shown (the leading components)
COMPONENTS = 8
#: a slider's range in standard deviations of the training people along its direction
LIMIT_STD = 3.0


@dataclass
class ComponentShape:
    code: np.ndarray  #: (64,) the moved code
    joints: np.ndarray  #: (24, 3) the moved skeleton
    values: np.ndarray  #: (COMPONENTS,) the coordinates used (after clamping)
    clamped: list[str] = field(default_factory=list)
    joints_follow: bool = True  #: False where the template's regression belongs to another model


def _space(bundle, template):
    """The shape space the template's joint regression reads (its component count), or the default one."""
    if template is not None and template.regression is not None:
        return bundle.shape_space(template.regression.shape[0] - 1)
    return bundle.shape_space()


def component_values(bundle, code, template=None) -> np.ndarray:
    """(COMPONENTS,) a code's coordinates along the leading directions, in standard deviations."""
    c = _space(bundle, template).coefficients(torch.as_tensor(np.asarray(code), dtype=torch.float64).reshape(1, -1))
    return c[0, :COMPONENTS].numpy()


def with_components(bundle, code, joints, values, template=None) -> ComponentShape:
    """The body (``code``, ``joints``) with its leading coordinates set to ``values`` (a sequence of up to
    :data:`COMPONENTS`, or a {index: value} dict of the ones to change, 0-based)."""
    from .template import codes_fingerprint

    space = _space(bundle, template)
    code_t = torch.as_tensor(np.asarray(code), dtype=torch.float64).reshape(1, -1)
    now = space.coefficients(code_t)[0].numpy()
    new = now.copy()
    items = values.items() if isinstance(values, dict) else enumerate(np.asarray(values, np.float64).reshape(-1))
    clamped = []
    for k, value in items:
        if not 0 <= int(k) < min(COMPONENTS, space.components):
            raise UserInputError(f"shape component {int(k) + 1} does not exist; use 1-{min(COMPONENTS, space.components)}")
        if not np.isfinite(value):
            raise UserInputError(f"shape component {int(k) + 1} is not a number")
        if abs(value) > LIMIT_STD:
            clamped.append(f"Shape {int(k) + 1} {value:+.1f} beyond the training people's +/-{LIMIT_STD:g} std")
            value = float(np.clip(value, -LIMIT_STD, LIMIT_STD))
        new[int(k)] = value
    delta = torch.from_numpy((new - now) * space.std.numpy()) @ space.basis
    moved = (code_t[0] + delta).numpy().astype(np.float32)
    joints = np.asarray(joints, np.float64).reshape(-1, 3)
    follow = (template is not None and template.regression is not None
              and template.model_id == codes_fingerprint(bundle))
    if follow:  # the skeleton by the predicted change of the joints
        joints = joints + template.start(new)[1] - template.start(now)[1]
    return ComponentShape(code=moved, joints=joints.astype(np.float32), values=new[:COMPONENTS], clamped=clamped,
                          joints_follow=follow)
