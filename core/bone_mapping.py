"""Automatic mapping of a humanoid rig's bone names onto the 24 SMPL joints.

One small module knows sides and naming conventions (Rigify's ``naming`` is the model): names
are normalised (namespace and deform/mechanism prefixes stripped, separators removed, side
tokens taken out), then matched against keyword tables. Ambiguities are settled by what else
the rig has: "shoulder" is the collar when the rig also has an upper-arm bone (CMU, Mixamo,
Rigify) and the upper arm when it has a collar/clavicle (3ds Max BVH); "leg" is the thigh when
nothing else is and the shin when an "upleg"/"thigh" exists. Spine bones between the pelvis and
the neck are spread over spine1..spine3 by their order, so 1 to 6 spine bones all map.

Conventions covered by name: SMPL, Mixamo (``mixamorig:``), Rigify meta-rig and generated rigs
(``DEF-``/``ORG-``), MakeHuman/MPFB, CMU/MotionBuilder BVH and FBX, 3ds Max BVH, the Unreal
mannequin, and generic ``.L/.R``, ``_l/_r``, ``Left/Right`` sides.
"""

from __future__ import annotations

import re
from collections.abc import Sequence

from .skeleton import JOINT_NAMES, PARENTS

_PREFIXES = re.compile(r"^(mixamorig\d*:|.*:|def[-_.]|org[-_.]|mch[-_.]|bip0?1[ _]?|b_|j_|jnt_|bn_|cc_base_)",
                       re.IGNORECASE)
_LIMB = r"(?=(hand|thumb|finger|hipjoint|toe|foot|arm|leg|shoulder|collar|clavicle|upleg|thigh))"
_SIDE_PATTERNS = (
    (re.compile(r"^(?i:left)|^L(?=[A-Z_.\-\s])|^l(?=[_.\-\s])|^(?i:l)" + _LIMB), "left"),
    (re.compile(r"^(?i:right)|^R(?=[A-Z_.\-\s])|^r(?=[_.\-\s])|^(?i:r)" + _LIMB), "right"),
    (re.compile(r"([_.\-\s](l|left)|left)(\.\d+)?$", re.IGNORECASE), "left"),
    (re.compile(r"([_.\-\s](r|right)|right)(\.\d+)?$", re.IGNORECASE), "right"),
)

#: role -> keywords of the normalised, side-free base name (first match wins, in this order)
_ROLES: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("foot", ("toebase", "toes", "toe", "ball", "toe1")),
    ("ankle", ("foot", "ankle")),
    ("knee", ("lowerleg", "shin", "calf", "knee", "crus")),
    ("hip", ("upleg", "upperleg", "thigh", "femur")),
    ("hand", ("fingerbase", "handindex1", "palm", "metacarpal")),
    ("wrist", ("hand", "wrist")),
    ("elbow", ("forearm", "lowerarm", "elbow")),
    ("shoulder", ("upperarm", "humerus")),
    ("collar", ("collar", "clavicle", "clav")),
    ("head", ("head",)),
    ("neck", ("neck",)),
    ("pelvis", ("hips", "pelvis", "hip", "root")),
    ("spine", ("spine", "chest", "back", "torso", "abdomen", "lowerback", "waist")),
)
_IGNORE = re.compile(r"(end|twist|roll|ik|pole|target|helper|nub|finger\d|index|middle|ring|pinky|thumb|eye|jaw|"
                     r"hipjoint|breast|toe[2-9]|bend)", re.IGNORECASE)


def normalise(name: str) -> tuple[str, str | None]:
    """(side-free lower-case base, 'left' / 'right' / None)."""
    n = _PREFIXES.sub("", name.strip())
    side = None
    for pat, s in _SIDE_PATTERNS:
        m = pat.search(n)
        if m:
            side = s
            n = n[: m.start()] + n[m.end() :]
            break
    base = re.sub(r"[^a-z0-9]", "", n.lower())
    return base, side


def _role(base: str, names: set[str]) -> str | None:
    if base in ("shoulder",):
        return "collar" if names & {"arm", "upperarm"} else "shoulder"
    if base == "hand" and "wrist" in names:
        return "hand"
    if base in ("arm",):
        return "shoulder"
    if base == "leg":
        return "knee" if names & {"upleg", "upperleg", "thigh"} else "hip"
    if base in ("hip",) and "upleg" not in names and "thigh" not in names:
        return "hip"
    for role, keys in _ROLES:
        for k in keys:
            if base == k or (len(k) > 3 and base.startswith(k) and not base[len(k) :].isalpha()):
                return role
    return None


def auto_map(bone_names: Sequence[str], parents: Sequence[int]) -> dict[str, str]:
    """SMPL joint name -> bone name for the bones that could be matched.

    ``parents`` gives each bone's parent index (-1 for roots), used to order spine bones and
    to resolve the pelvis as the ancestor of both legs.
    """
    info = [normalise(n) for n in bone_names]
    sided: dict[str, set[str]] = {"left": set(), "right": set(), None: set()}
    for base, side in info:
        sided[side].add(base)
    found: dict[str, str] = {}
    spine: list[int] = []
    for i, (name, (base, side)) in enumerate(zip(bone_names, info, strict=True)):
        if _IGNORE.search(base) and base not in ("lowerback",):
            continue
        role = _role(base, sided[side] | sided[None] if side else sided[None] | sided["left"])
        if role is None:
            continue
        if role == "spine":
            spine.append(i)
            continue
        if role in ("pelvis", "spine", "neck", "head"):
            if side is None and role not in found:
                found[role] = name
            elif side is None and role in ("neck",):
                pass  # keep the lowest neck bone
            continue
        if side is None:
            continue
        key = f"{side}_{role}"
        found.setdefault(key, name)
    # spine bones between pelvis and neck, ordered from the pelvis up
    if "pelvis" not in found and spine:
        found["pelvis"] = bone_names[_depth_sorted(spine, parents)[0]]
        spine = _depth_sorted(spine, parents)[1:]
    spine = [i for i in _depth_sorted(spine, parents) if bone_names[i] != found.get("pelvis")]
    if spine:
        picks = _spread(len(spine))
        for joint, k in zip(("spine1", "spine2", "spine3"), picks, strict=True):
            if k is not None:
                found[joint] = bone_names[spine[k]]
    return {j: found[j] for j in JOINT_NAMES if j in found}


def _depth(i: int, parents: Sequence[int]) -> int:
    d = 0
    while parents[i] >= 0:
        i = parents[i]
        d += 1
    return d


def _depth_sorted(idx: list[int], parents: Sequence[int]) -> list[int]:
    return sorted(idx, key=lambda i: _depth(i, parents))


def _spread(n: int) -> tuple[int | None, int | None, int | None]:
    """Which of n spine bones (bottom to top) become spine1, spine2, spine3."""
    if n == 1:
        return None, 0, None
    if n == 2:
        return 0, None, 1
    return 0, n // 2 if n > 3 else 1, n - 1


def missing_joints(mapping: dict[str, str], required: Sequence[str] | None = None) -> list[str]:
    """Joints a retarget needs that the mapping lacks (by default: all but hands and feet)."""
    required = required or [j for j in JOINT_NAMES if not j.endswith(("_hand", "_foot"))]
    return [j for j in required if j not in mapping]


__all__ = ["normalise", "auto_map", "missing_joints", "PARENTS"]
