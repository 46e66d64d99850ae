"""Extraction is correct for every body, not only the training ones: a property test over bodies
far from the training shapes and poses (codes scaled 2-3x from the mean or in random directions,
poses from the prior, joint-limit extremes, crossed limbs, self-contact).

For each body the culled extraction must give finite vertices and agree with Occupancy Networks'
MISE evaluating every part at every point (Chamfer-L1 <= 0.5 mm). The default suite runs a cheap
subset (one body of every kind); the slow suite runs 200 bodies.
"""

import numpy as np
import pytest
import torch
from latenthuman.core.evaluation.metrics import mesh_chamfer_l1
from latenthuman.core.model.extract import ExtractConfig, extract
from latenthuman.core.model.poses import LIMITS, casual_apose
from latenthuman.core.model.skeleton import JOINT_INDEX as J
from scipy.spatial.transform import Rotation

CODE_KINDS = ("train", "scaled", "random_direction", "sampled")
POSE_KINDS = ("prior", "limits", "crossed", "contact")


def _code(bundle, kind: str, rng: np.random.Generator) -> torch.Tensor:
    codes = bundle.train_codes.double()
    mean = codes.mean(0)
    if kind == "train":
        return codes[rng.integers(len(codes))].float()
    if kind == "scaled":  # a training person's offset from the mean, 2-3x
        return (mean + (codes[rng.integers(len(codes))] - mean) * rng.uniform(2, 3)).float()
    if kind == "random_direction":  # 2-3x the typical distance from the mean, any direction
        d = torch.from_numpy(rng.normal(size=codes.shape[1]))
        return (mean + d / d.norm() * (codes - mean).norm(dim=1).mean() * rng.uniform(2, 3)).float()
    return bundle.sample_shape(int(rng.integers(1 << 30)))[0].float()


def _euler_pose(euler: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(Rotation.from_euler("XYZ", euler).as_rotvec()).float()


def _pose(bundle, kind: str, rng: np.random.Generator) -> torch.Tensor:
    pose_prior, _ = bundle.require_priors()
    if kind == "prior":
        with torch.no_grad():
            z = torch.from_numpy(rng.normal(size=(1, pose_prior.cfg.latent)) * rng.uniform(1, 2)).float()
            return pose_prior.decode(z)[0].float()
    euler = Rotation.from_rotvec(casual_apose().numpy()).as_euler("XYZ")
    if kind == "limits":  # every joint axis at one end of its range
        pick = rng.integers(0, 2, size=(24, 3))
        euler = np.take_along_axis(LIMITS, pick[..., None], axis=2)[..., 0]
    elif kind == "crossed":  # arms folded across the chest, legs crossed at the shins
        for side, s in (("left", 1.0), ("right", -1.0)):
            euler[J[f"{side}_shoulder"]] = (0.0, s * rng.uniform(0.2, 0.6), -s * rng.uniform(1.2, 1.5))
            euler[J[f"{side}_elbow"]] = (0.0, 0.0, -s * rng.uniform(1.8, 2.5))
            euler[J[f"{side}_hip"]] = (0.0, s * rng.uniform(0.25, 0.35), 0.0)
    else:  # self-contact: hands on the hips or the head, knees pressed together, a deep crouch
        for side, s in (("left", 1.0), ("right", -1.0)):
            if rng.random() < 0.5:
                euler[J[f"{side}_shoulder"]] = (0.0, s * 1.1, s * 0.3)
                euler[J[f"{side}_elbow"]] = (0.0, 0.0, -s * 2.4)
            else:
                euler[J[f"{side}_shoulder"]] = (0.0, -s * 1.2, -s * 0.4)
                euler[J[f"{side}_elbow"]] = (0.0, 0.0, -s * 2.5)
            euler[J[f"{side}_hip"]] = (-rng.uniform(0.8, 1.9), s * 0.3, 0.0)
            euler[J[f"{side}_knee"]] = (rng.uniform(1.5, 2.3), 0.0, 0.0)
    euler[0] = rng.uniform(-np.pi, np.pi, size=3) * (0.3, 0.3, 1.0)
    return _euler_pose(euler)


def _body(bundle, i: int):
    rng = np.random.default_rng(1000 + i)
    code = _code(bundle, CODE_KINDS[i % 4], rng)
    _, joint_prior = bundle.require_priors()
    with torch.no_grad():
        z = torch.from_numpy(rng.normal(size=(1, joint_prior.cfg.latent)) * rng.uniform(0.5, 2)).float()
        joints = joint_prior.decode(z)[0]
    return code, joints, _pose(bundle, POSE_KINDS[(i // 4) % 4], rng)


def _check(bundle, i: int, resolution: int = 128) -> float:
    code, joints, theta = _body(bundle, i)
    base = {"resolution": resolution, "largest_component": False}
    ours = extract(bundle.sdf, code, joints, theta, cfg=ExtractConfig(**base))
    every = extract(bundle.sdf, code, joints, theta, cfg=ExtractConfig(**base, candidates=24, narrow_band="mise"))
    assert np.isfinite(ours.vertices).all() and np.isfinite(ours.weights).all(), f"body {i}: non-finite vertices"
    assert len(ours.faces) > 1000, f"body {i}: {len(ours.faces)} faces"
    chamfer = mesh_chamfer_l1(ours.vertices, ours.faces, every.vertices, every.faces, count=30_000)
    assert chamfer <= 0.5e-3, f"body {i} ({CODE_KINDS[i % 4]} code, {POSE_KINDS[(i // 4) % 4]} pose): {chamfer * 1e3:.2f} mm"
    return chamfer


# one body of every code kind and every pose kind, including two that crashed before the fix
@pytest.mark.parametrize("i", [0, 5, 10, 15])
def test_extraction_agrees_with_every_part_on_unusual_bodies(shipped, i):
    _check(shipped, i)


@pytest.mark.slow
def test_extraction_agrees_with_every_part_on_200_bodies(shipped):
    failures = []
    for i in range(200):
        try:
            _check(shipped, i)
        except AssertionError as exc:
            failures.append(str(exc))
        print(f"body {i}: {'FAIL ' + failures[-1] if failures and failures[-1].startswith(f'body {i}') else 'ok'}",
              flush=True)  # progress with pytest -s
    assert not failures, failures
