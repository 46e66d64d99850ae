"""Procedural humanoid rigs for the demo, the tests and the retargeting benchmark.

A rig is a list of :class:`BoneSpec` (name, parent, head, tail, roll) in Blender's world axes
(Z up, the character facing -Y, its left at +X) - what Blender's edit bones take. The cartoon
rig is deliberately unlike SMPL: a big head, short legs, long arms, an A-pose rest, a 4-bone
spine, a floor-level root bone, in-chain upper-arm twist bones, fingers, jaw, eyes and a hat
(60 bones), every bone rolled differently.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation


@dataclass(frozen=True)
class BoneSpec:
    name: str
    parent: str | None
    head: tuple[float, float, float]
    tail: tuple[float, float, float]
    roll: float = 0.0


def cartoon_rig(height: float = 1.2, arm_down_deg: float = 40.0, seed: int = 0) -> list[BoneSpec]:
    rng = np.random.default_rng(seed)
    h = height
    bones: list[BoneSpec] = []

    def add(name, parent, head, tail):
        bones.append(BoneSpec(name, parent, tuple(float(v) for v in head), tuple(float(v) for v in tail),
                              float(rng.uniform(-np.pi, np.pi))))

    pelvis = np.array([0.0, 0.0, 0.36 * h])  # short legs
    add("Root", None, [0, 0, 0], [0, 0.15 * h, 0])
    spine_top = np.array([0.0, 0.01 * h, 0.66 * h])
    add("Hips", "Root", pelvis, pelvis + [0, 0, 0.06 * h])
    spine = [pelvis + (spine_top - pelvis) * k / 4 + [0, 0, 0.06 * h * (1 - k / 4)] for k in range(5)]
    names = ["Spine01", "Spine02", "Spine03", "Spine04"]
    for k, n in enumerate(names):
        add(n, "Hips" if k == 0 else names[k - 1], spine[k], spine[k + 1])
    neck = spine_top + [0, 0, 0.05 * h]
    add("Neck", "Spine04", spine_top, neck)
    head_top = neck + [0, 0, 0.42 * h]  # big head
    add("Head", "Neck", neck, head_top)
    add("Jaw", "Head", neck + [0, -0.05 * h, 0.08 * h], neck + [0, -0.2 * h, 0.05 * h])
    add("Hat", "Head", head_top, head_top + [0, 0, 0.12 * h])
    for side, s in (("L", 1.0), ("R", -1.0)):
        add(f"Eye.{side}", "Head", neck + [s * 0.08 * h, -0.17 * h, 0.25 * h], neck + [s * 0.08 * h, -0.25 * h, 0.25 * h])
        # arms: A-pose, long
        collar = spine_top + [s * 0.03 * h, -0.01 * h, -0.02 * h]
        shoulder = collar + [s * 0.13 * h, 0.01 * h, 0.0]
        a = np.radians(arm_down_deg)
        out = np.array([s * np.cos(a), 0.0, -np.sin(a)])
        elbow = shoulder + out * 0.27 * h
        wrist = elbow + out * 0.25 * h + [0, -0.02 * h, 0]
        mid = 0.5 * (shoulder + elbow)
        hand_end = wrist + out * 0.06 * h
        add(f"Clavicle.{side}", "Spine04", collar, shoulder)
        add(f"UpperArm.{side}", f"Clavicle.{side}", shoulder, mid)
        add(f"UpperArm_twist.{side}", f"UpperArm.{side}", mid, elbow)
        add(f"LowerArm.{side}", f"UpperArm_twist.{side}", elbow, wrist)
        add(f"Hand.{side}", f"LowerArm.{side}", wrist, hand_end)
        for f, finger in enumerate(("Thumb", "Index", "Middle", "Ring", "Pinky")):
            base = hand_end + [0, (f - 2) * 0.018 * h, 0]
            prev = f"Hand.{side}"
            for k in range(3):
                p0 = base + out * 0.025 * h * k
                add(f"{finger}{k + 1}.{side}", prev, p0, p0 + out * 0.025 * h)
                prev = f"{finger}{k + 1}.{side}"
        # legs: short
        hip = pelvis + [s * 0.09 * h, 0, -0.03 * h]
        knee = hip + [0, -0.01 * h, -0.16 * h]
        ankle = np.array([hip[0], 0.0, 0.05 * h])
        toe = ankle + [0, -0.12 * h, -0.04 * h]
        add(f"Thigh.{side}", "Hips", hip, knee)
        add(f"Shin.{side}", f"Thigh.{side}", knee, ankle)
        add(f"Foot.{side}", f"Shin.{side}", ankle, toe)
        add(f"Toe.{side}", f"Foot.{side}", toe, toe + [0, -0.05 * h, 0])
    return bones


def rest_matrix(spec: BoneSpec) -> np.ndarray:
    """The bone's rest matrix as Blender builds it: Y along head -> tail, then the roll about Y."""
    head, tail = np.asarray(spec.head), np.asarray(spec.tail)
    d = (tail - head) / np.linalg.norm(tail - head)
    y = np.array([0.0, 1.0, 0.0])
    axis = np.cross(y, d)
    s, c = np.linalg.norm(axis), float(d @ y)
    if s < 1e-9:
        align = np.eye(3) if c > 0 else np.diag([-1.0, -1.0, 1.0])
    else:
        align = Rotation.from_rotvec(axis / s * np.arctan2(s, c)).as_matrix()
    m = np.eye(4)
    m[:3, :3] = align @ Rotation.from_rotvec([0, spec.roll, 0]).as_matrix()
    m[:3, 3] = head
    return m


def as_arrays(specs: list[BoneSpec]) -> tuple[list[str], list[int], np.ndarray]:
    """(names, parents, rest matrices (B, 4, 4)) in the specs' order (parents first)."""
    names = [b.name for b in specs]
    parents = [names.index(b.parent) if b.parent else -1 for b in specs]
    return names, parents, np.stack([rest_matrix(b) for b in specs])
