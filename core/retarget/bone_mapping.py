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
mannequin, VRM humanoids (``J_Bip_L_UpperLeg``), Auto-Rig Pro's deform bones (``thigh.l``,
``spine_01.x``), Character Creator / ActorCore (``CC_Base_L_Thigh``), HumanIK (``Character1_LeftUpLeg``), 3ds Max
Biped (``Bip01 L Thigh``), Daz Genesis 8 (``lThighBend``, ``abdomenLower``) and 9 (``l_thigh``), MMD's Japanese
names (``左足``, ``上半身``), and generic ``.L/.R``, ``_l/_r``, ``Left/Right`` sides.
"""

from __future__ import annotations

import re
from collections.abc import Sequence

import numpy as np

from ..model.skeleton import JOINT_NAMES, PARENTS

_PREFIXES = re.compile(r"^(mixamorig\d*:|.*:|def[-_.]|org[-_.]|mch[-_.]|bip0?0?1[ _]?|b_|j_|jnt_|bn_|cc_base_|"
                       r"character\d*_)", re.IGNORECASE)
_LIMB = r"(?=(hand|thumb|finger|hipjoint|toe|foot|arm|leg|shoulder|collar|clavicle|upleg|thigh))"
_SIDE_PATTERNS = (
    (re.compile(r"^(?i:left)|^L(?=[A-Z_.\-\s])|^l(?=[A-Z_.\-\s])|^(?i:l)" + _LIMB), "left"),  # lThighBend: Daz
    (re.compile(r"^(?i:right)|^R(?=[A-Z_.\-\s])|^r(?=[A-Z_.\-\s])|^(?i:r)" + _LIMB), "right"),
    (re.compile(r"([_.\-\s](l|left)|left)(\.\d+)?$", re.IGNORECASE), "left"),
    (re.compile(r"([_.\-\s](r|right)|right)(\.\d+)?$", re.IGNORECASE), "right"),
)

#: role -> keywords of the normalised, side-free base name (first match wins, in this order)
_ROLES: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("foot", ("toebase", "toes", "toe", "ball", "toe0", "toe1")),
    ("ankle", ("foot", "ankle")),
    ("knee", ("lowerleg", "shin", "calf", "knee", "crus")),
    ("hip", ("upleg", "upperleg", "thigh", "femur")),
    ("hand", ("fingerbase", "handindex1", "palm", "metacarpal")),
    ("wrist", ("hand", "wrist")),
    ("elbow", ("forearm", "lowerarm", "elbow")),
    ("shoulder", ("upperarm", "humerus", "shldr")),
    ("collar", ("collar", "clavicle", "clav")),
    ("head", ("head",)),
    ("neck", ("neck", "necklower")),
    ("pelvis", ("hips", "pelvis", "hip", "root")),
    ("spine", ("spine", "chest", "upperchest", "back", "torso", "abdomen", "lowerback", "waist", "abdomenlower",
               "abdomenupper", "chestlower", "chestupper")),
)
_IGNORE = re.compile(r"(end|twist|roll|ik|pole|target|helper|nub|finger\d|index|middle|ring|pinky|thumb|eye|jaw|"
                     r"hipjoint|breast|toe[2-9]|bend)", re.IGNORECASE)


_VRM = re.compile(r"^(?:j_)?bip_([lrc])_", re.IGNORECASE)  # VRM humanoids: J_Bip_L_UpperLeg, J_Bip_C_Hips
_CENTRE = re.compile(r"\.x$", re.IGNORECASE)  # Auto-Rig Pro's mid-line suffix: spine_01.x, root.x


#: MMD's Japanese bone names, longest first -> the English words the keyword tables know
_MMD_WORDS = (("上半身2", "Chest"), ("上半身", "Spine"), ("下半身", "Hips"), ("センター", "Center"), ("つま先", "Toe"),
              ("手首", "Hand"), ("足首", "Foot"), ("ひじ", "Forearm"), ("ひざ", "Knee"), ("親指", "Thumb"), ("人指", "Index"),
              ("中指", "Middle"), ("薬指", "Ring"), ("小指", "Pinky"), ("首", "Neck"), ("頭", "Head"), ("肩", "Shoulder"),
              ("腕", "Arm"), ("足", "Leg"), ("目", "Eye"))
_DAZ_BEND = re.compile(r"^(shldr|forearm|thigh|shin)bend$")  # Daz Genesis 8: the Bend bone deforms, the Twist rolls


def _from_mmd(name: str) -> str:
    """An MMD (Japanese) bone name in English words: 左足首 -> LeftFoot, 上半身2 -> Chest; others unchanged."""
    import unicodedata

    n = unicodedata.normalize("NFKC", name)  # full-width ＩＫ -> IK
    if not any("\u3040" <= c <= "\u30ff" or "\u4e00" <= c <= "\u9fff" for c in n):
        return n
    side = "Left" if n.startswith("左") else "Right" if n.startswith("右") else ""
    n = n[1:] if side else n
    for jp, en in _MMD_WORDS:
        n = n.replace(jp, en)
    return side + n


def normalise(name: str) -> tuple[str, str | None]:
    """(side-free lower-case base, 'left' / 'right' / None)."""
    name = _from_mmd(name)
    vrm = _VRM.match(name.strip())
    if vrm:
        base = re.sub(r"[^a-z0-9]", "", name.strip()[vrm.end():].lower())
        return base, {"l": "left", "r": "right"}.get(vrm.group(1).lower())
    n = _CENTRE.sub("", _PREFIXES.sub("", name.strip()))
    side = None
    for pat, s in _SIDE_PATTERNS:
        m = pat.search(n)
        if m:
            side = s
            n = n[: m.start()] + n[m.end() :]
            break
    base = _DAZ_BEND.sub(r"\1", re.sub(r"[^a-z0-9]", "", n.lower()))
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


def auto_map(bone_names: Sequence[str], parents: Sequence[int], heads: np.ndarray | None = None,
             tails: np.ndarray | None = None) -> dict[str, str]:
    """SMPL joint name -> bone name (see :func:`auto_map_detail`, which also says how each joint
    was found)."""
    return auto_map_detail(bone_names, parents, heads, tails)[0]


def auto_map_detail(bone_names: Sequence[str], parents: Sequence[int], heads: np.ndarray | None = None,
                    tails: np.ndarray | None = None) -> tuple[dict[str, str], dict[str, str]]:
    """(SMPL joint name -> bone name for the bones that could be matched, joint -> how it was
    found: "name" or "shape" - the hierarchy's geometry, a guess worth checking in the Bone Map).

    ``parents`` gives each bone's parent index (-1 for roots): it orders spine bones, makes the
    pelvis the common ancestor of both thighs, and splits a numbered spine chain (Rigify's
    ``spine.001`` ... ``spine.006``) at the bone the arms hang from into spine and neck/head.
    With ``heads`` (rest head positions, Z up, the character's left at +X as Blender rigs are
    built) joints that names could not place are found from the hierarchy's shape
    (:func:`structural_map`).
    """
    exact = {n.lower(): n for n in bone_names}
    if sum(j in exact for j in JOINT_NAMES) >= len(JOINT_NAMES) - 4:  # SMPL's own names
        smpl = {j: exact[j] for j in JOINT_NAMES if j in exact}
        return smpl, {j: "name" for j in smpl}
    info = [normalise(n) for n in bone_names]
    sided: dict[str, set[str]] = {"left": set(), "right": set(), None: set()}
    for base, side in info:
        sided[side].add(base)
    candidates: dict[str, list[int]] = {}
    spine: list[int] = []
    for i, (base, side) in enumerate(info):
        if _MECHANISM.match(bone_names[i]) or (_IGNORE.search(base) and base not in ("lowerback",)):
            continue
        role = _role(base, sided[side] | sided[None] if side else sided[None] | sided["left"])
        if role is None:
            continue
        if role == "spine":
            if side is None:
                spine.append(i)
            continue
        if role in ("pelvis", "neck", "head"):
            if side is None:
                candidates.setdefault(role, []).append(i)
            continue
        if side is not None:
            candidates.setdefault(f"{side}_{role}", []).append(i)
    found = {key: min(idx, key=lambda i: _rank(i, bone_names, parents)) for key, idx in candidates.items()}
    for side in ("left", "right"):  # a palm (or toe) straight under the forearm (or shin) is the wrist (or ankle):
        for end, joint, limb in (("hand", "wrist", "elbow"), ("foot", "ankle", "knee")):  # the joint that turns it
            e, j, k = (found.get(f"{side}_{r}") for r in (end, joint, limb))
            if e is not None and j is None and k is not None and parents[e] == k:
                found[f"{side}_{joint}"] = found.pop(f"{side}_{end}")
    if heads is not None:
        _settle_by_geometry(found, candidates, info, parents, np.asarray(heads, dtype=np.float64))
    if "pelvis" in found:  # "hips" / "pelvis" before a floor-level "root"
        found["pelvis"] = min(candidates["pelvis"], key=lambda i: (_PELVIS_WORDS.index(_pelvis_word(info[i][0])),
                                                                    _rank(i, bone_names, parents)))
    if "left_hip" in found and "right_hip" in found:
        lca = _common_ancestor(found["left_hip"], found["right_hip"], parents)
        while lca is not None and info[lca][1] is not None:
            lca = parents[lca] if parents[lca] >= 0 else None
        if lca is not None:
            found["pelvis"] = lca
    spine = _depth_sorted(spine, parents)
    if "pelvis" in found and spine and not any(_is_ancestor(found["pelvis"], i, parents) for i in spine):
        # the spine hangs beside the legs' bone, not under it (MMD: センター carries 下半身 and 上半身; Daz: hip carries
        # pelvis and the abdomen): the pelvis is where both legs and the spine meet
        meet = _common_ancestor(found["pelvis"], spine[0], parents)
        if meet is not None:
            found["pelvis"] = meet
    if "pelvis" not in found and spine:
        found["pelvis"] = spine.pop(0)
    if "pelvis" in found:
        spine = [i for i in spine if i != found["pelvis"] and _is_ancestor(found["pelvis"], i, parents)]
    branch = _arm_branch(found, parents)
    if branch is not None and branch in spine:
        above = [i for i in spine if i != branch and _is_ancestor(branch, i, parents)]
        spine = [i for i in spine if i not in above]
        if above and "neck" not in found:
            found["neck"] = above[0]
        if len(above) > 1 and "head" not in found:
            found["head"] = above[-1]
    if spine:
        for joint, k in zip(("spine1", "spine2", "spine3"), _spread(len(spine)), strict=True):
            if k is not None:
                found[joint] = spine[k]
    how = {j: "name" for j in found}
    if heads is not None:
        helpers = [i for i, (base, _) in enumerate(info) if re.search("twist|roll|bend", base)]
        shape = structural_map(parents, heads, skip=helpers, tails=tails)
        by_name = dict(found)
        _confirm_by_structure(found, shape, parents)
        how = {j: "name" if by_name.get(j) == i else ("shape" if j not in by_name else "shape, overriding the name")
               for j, i in found.items()}
        for joint, i in shape.items():
            if joint not in found and i not in found.values():
                found[joint] = i
                how[joint] = "shape"
    return {j: bone_names[found[j]] for j in JOINT_NAMES if j in found}, {j: how.get(j, "name") for j in found}


_TRUNK = ("pelvis", "spine1", "spine2", "spine3", "neck", "head")


def _confirm_by_structure(found: dict[str, int], shape: dict[str, int], parents: Sequence[int]) -> None:
    """Names are hints that the skeleton must agree with (changes ``found`` in place; returns the
    joints it overrode). The pelvis is the bone where both leg chains and the spine meet, whatever
    the names say: a rig whose chest is called ``torso_joint_3`` above a root ``Skeleton_torso_joint_1``
    that carries the legs had its chest taken for the pelvis, the legs hanging from a bone that no
    longer moved with the hips, and its skin torn. When the structure's pelvis differs, its whole trunk
    (pelvis, spine, neck, head) replaces the names'; then every named leg joint must hang below the
    pelvis and every named arm joint below the chest (the bone both arms hang from), or the
    structure's bone replaces it."""
    overridden: list[str] = []
    if "pelvis" not in shape:
        return overridden

    def put(joint: str, bone: int | None) -> None:
        if found.get(joint) == bone:
            return
        if joint in found:
            overridden.append(joint)
        if bone is None:
            found.pop(joint, None)
        else:
            for other in [j for j, b in found.items() if b == bone and j != joint]:
                found.pop(other)  # a bone plays one joint
                overridden.append(other)
            found[joint] = bone

    if found.get("pelvis") != shape["pelvis"]:
        for joint in _TRUNK:
            put(joint, shape.get(joint))
    pelvis = found["pelvis"]
    chest = shape.get("spine3")
    for joint in [j for j in found if j.endswith(("_hip", "_knee", "_ankle", "_foot"))]:
        if not _is_ancestor(pelvis, found[joint], parents):
            put(joint, shape.get(joint))
    if chest is not None:
        for joint in [j for j in found if j.endswith(("_collar", "_shoulder", "_elbow", "_wrist", "_hand"))]:
            if found[joint] != chest and not _is_ancestor(chest, found[joint], parents):
                put(joint, shape.get(joint))


def _settle_by_geometry(found: dict[str, int], candidates: dict[str, list[int]], info, parents: Sequence[int],
                        heads: np.ndarray) -> None:
    """Where names mislead: of several "hip" bones the thigh is the one whose head is out at the
    side (a chibi's ``hip_L`` runs from the pelvis centre to ``leg_L``); an arm's only named bone
    hanging straight from the trunk (``hand_L`` on a one-bone arm) is its upper arm."""
    for side in ("left", "right"):
        hips = candidates.get(f"{side}_hip", [])
        if len(hips) > 1:
            lateral = np.abs(heads[hips, 0])
            found[f"{side}_hip"] = min((i for i, lat in zip(hips, lateral, strict=True) if lat >= 0.5 * lateral.max()),
                                      key=lambda i: _depth(i, parents))
        if f"{side}_shoulder" in found:
            continue
        for role in ("collar", "elbow", "wrist"):
            i = found.get(f"{side}_{role}")
            if i is not None and parents[i] >= 0 and info[parents[i]][1] is None and role != "collar":
                found[f"{side}_shoulder"] = found.pop(f"{side}_{role}")
                break


_MECHANISM = re.compile(r"^(mch|vis|wgt|ctrl)[-_.]", re.IGNORECASE)
_PELVIS_WORDS = ("hips", "pelvis", "hip", "root")


def _pelvis_word(base: str) -> str:
    return next((w for w in _PELVIS_WORDS if base.startswith(w)), "root")


def _rank(i: int, names: Sequence[str], parents: Sequence[int]) -> tuple[int, int, str]:
    """Deform bones first (Rigify's DEF- over ORG-), then the bone nearest the root."""
    prefix = names[i][:4].lower()
    return ({"def-": 0, "def_": 0, "org-": 2, "org_": 2}.get(prefix, 1), _depth(i, parents), names[i])


def ancestors(i: int, parents: Sequence[int]) -> list[int]:
    """Bone i's parent, grandparent ... up to the root (indices; parents[root] = -1)."""
    out = []
    while parents[i] >= 0:
        i = parents[i]
        out.append(i)
    return out


def _is_ancestor(a: int, i: int, parents: Sequence[int]) -> bool:
    return a in ancestors(i, parents)


def _common_ancestor(a: int, b: int, parents: Sequence[int]) -> int | None:
    up = set(ancestors(a, parents))
    return next((i for i in ancestors(b, parents) if i in up), None)


def _arm_branch(found: dict[str, int], parents: Sequence[int]) -> int | None:
    """The bone both arm chains hang from (the parent of the collars, or of the upper arms)."""
    for role in ("collar", "shoulder"):
        if f"left_{role}" in found and f"right_{role}" in found:
            return _common_ancestor(found[f"left_{role}"], found[f"right_{role}"], parents)
    return None


def structural_map(parents: Sequence[int], heads: np.ndarray, up: Sequence[float] = (0.0, 0.0, 1.0),
                   skip: Sequence[int] = (), tails: np.ndarray | None = None) -> dict[str, int]:
    """SMPL joint -> bone index from the hierarchy's shape alone, for rigs whose names say nothing
    ("Bone.017"). The pelvis is the bone with two subtrees reaching the floor (legs) and one
    reaching up (the spine); along the spine the bone with two subtrees reaching out sideways
    carries the arms (legs and arms are measured by where the pelvis and the floor are, so
    chibis with short legs and a tall head qualify); each limb is its main chain (the child whose subtree reaches farthest),
    ended at a hand where it fans into fingers. Sides from the lateral axis (+X = left).
    Limb chains are labelled by their geometry, not by their bone count: a leg's leading bones
    that run sideways (hip sockets from the pelvis centre) are not the thigh; an arm's first bone
    is a collar only when it is short beside the rest of the arm (under 35 % of the path from its
    head to the arm's end); the elbow is the bone whose head lies nearest half-way from the
    shoulder to the arm's end, and a hand (wrist) only a bone past 80 % of that path - so 3-bone
    arms without hands and 2-bone arms map right. ``tails`` (rest tail positions) give the limbs'
    ends; without them a chain ends where its last bone's children start, or at its last head plus
    its last segment.
    In-chain helper bones (twist, roll) cannot be told from a limb segment by shape alone: pass
    them as ``skip`` (auto_map skips bones whose names say so; twist bones beside the limb, as
    Unreal and Rigify place them, are off the main chain anyway).
    Returns what it could place (nothing for a rig without that shape)."""
    heads = np.asarray(heads, dtype=np.float64)
    n = len(parents)
    if n < 10:
        return {}
    up = np.asarray(up, dtype=np.float64)
    h = heads @ up
    x = heads[:, 0]
    # a bone's extent: head and tail (one-bone limbs reach the floor or the hand only with their tails)
    lo, hi, reach = h, h, x
    if tails is not None:
        tails = np.asarray(tails, dtype=np.float64)
        lo, hi = np.minimum(h, tails @ up), np.maximum(h, tails @ up)
        reach = np.where(np.abs(tails[:, 0]) > np.abs(x), tails[:, 0], x)
    kids: list[list[int]] = [[] for _ in range(n)]
    for i, p in enumerate(parents):
        if p >= 0:
            kids[p].append(i)
    sub: list[list[int]] = [[] for _ in range(n)]
    for i in sorted(range(n), key=lambda i: -_depth(i, parents)):
        sub[i] = [i] + [k for c in kids[i] for k in sub[c]]
    height = float(hi.max() - lo.min())
    if height <= 0:
        return {}

    def chain(start: int, score, fan_stop: bool = False) -> list[int]:
        out = [start]
        while kids[out[-1]]:
            if fan_stop and len(kids[out[-1]]) >= 3 and len(out) > 2:  # a hand fanning into fingers
                break
            out.append(max(kids[out[-1]], key=lambda c: max(score(k) for k in sub[c])))
        return out

    def distinct(c: list[int]) -> list[int]:
        c = [b for b in c if b not in skip] or c[:1]
        return [b for k, b in enumerate(c) if k == 0 or np.linalg.norm(heads[b] - heads[c[k - 1]]) > 1e-3 * height]

    floor = float(lo.min())
    for pelvis in sorted(range(n), key=lambda i: _depth(i, parents)):
        # a leg reaches the floor (arms hanging from the chest reach far down, but not that far)
        legs = [c for c in kids[pelvis] if lo[sub[c]].min() < floor + 0.15 * (h[pelvis] - floor)
                and h[pelvis] - floor > 0.1 * height and hi[sub[c]].max() <= h[pelvis] + 0.15 * height]
        ups = [c for c in kids[pelvis] if hi[sub[c]].max() > h[pelvis] + 0.3 * height]
        if len(legs) >= 2 and ups:
            break
    else:
        return {}
    out: dict[str, int] = {"pelvis": pelvis}
    legs = sorted(legs, key=lambda c: lo[sub[c]].min())[:2]
    def end_of(c: list[int]) -> np.ndarray:
        if tails is not None:
            return np.asarray(tails[c[-1]], dtype=np.float64)
        if kids[c[-1]]:  # a hand fanning into fingers ends where they start
            return heads[kids[c[-1]]].mean(0)
        return heads[c[-1]] + (heads[c[-1]] - heads[c[-2]] if len(c) > 1 else 0.0)

    def points(c: list[int]) -> np.ndarray:
        return np.vstack([heads[c], end_of(c)[None]])

    for c in legs:
        side = "left" if x[sub[c]].mean() > x[pelvis] else "right"
        lc = distinct(chain(c, lambda k: -lo[k]))
        while len(lc) > 1:  # sideways leading bones are hip sockets, not the thigh
            seg = points(lc)[1] - points(lc)[0]
            if abs(seg @ up) >= np.linalg.norm(seg - (seg @ up) * up):
                break
            lc = lc[1:]
        out.update({f"{side}_{r}": b for r, b in zip(("hip", "knee", "ankle", "foot"), lc[:4], strict=False)})
    trunk = chain(max(ups, key=lambda c: hi[sub[c]].max()), lambda k: h[k])
    for k, b in enumerate(trunk):  # noqa: B007 (k and b are used after the loop)
        arms = [c for c in kids[b] if c not in trunk and np.abs(reach[sub[c]] - x[b]).max() > 0.2 * height]
        if len(arms) >= 2:
            break
    else:
        return out
    spine, rest = trunk[: k + 1], trunk[k + 1 :]
    for joint, s in zip(("spine1", "spine2", "spine3"), _spread(len(spine)), strict=True):
        if s is not None:
            out[joint] = spine[s]
    if rest:
        out["neck"] = rest[0]
        if len(rest) > 1:
            fans = [b for b in rest[1:] if len(kids[b]) >= 2]  # a head carrying jaw, eyes ...
            out["head"] = fans[0] if fans else rest[-1]
    for c in sorted(arms, key=lambda c: -np.abs(reach[sub[c]] - x[b]).max())[:2]:
        side = "left" if reach[sub[c]].mean() > x[b] else "right"
        outward = float(np.sign(reach[sub[c]].mean() - x[b]))
        ac = distinct(chain(c, lambda k, s=outward: s * reach[k], fan_stop=True))
        out.update({f"{side}_{r}": a for r, a in label_arm(ac, points(ac)).items()})
    return out


def label_arm(chain: Sequence[int], points: np.ndarray) -> dict[str, int]:
    """Roles of an arm chain's bones (trunk outward) from its geometry: ``points`` are the bones'
    heads then the arm's end (structural_map explains the rules)."""
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    out: dict[str, int] = {}
    k = 0
    if len(chain) >= 2 and seg[0] < 0.35 * seg.sum():
        out["collar"], k = chain[0], 1
    if k >= len(chain):
        return out
    out["shoulder"] = chain[k]
    path = np.concatenate([[0.0], np.cumsum(seg[k:])])  # from the shoulder's head
    frac = path / max(path[-1], 1e-12)
    rest = list(range(k + 1, len(chain)))
    if rest:
        e = min(rest, key=lambda i: abs(frac[i - k] - 0.5))
        if 0.3 <= frac[e - k] <= 0.7:
            out["elbow"] = chain[e]
            after = [i for i in rest if i > e and frac[i - k] >= 0.8]
            if after:
                out["wrist"] = chain[after[0]]
    return out


def _depth(i: int, parents: Sequence[int]) -> int:
    return len(ancestors(i, parents))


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


PRESET_FORMAT = "latenthuman-bone-map/1"


def save_preset(path, mapping: dict[str, str], rig: str = "") -> None:
    """A bone mapping as a small JSON preset (written whole or not at all)."""
    from ..io.files import write_json

    _check_mapping(mapping)
    write_json(path, {"format": PRESET_FORMAT, "rig": rig, "mapping": {j: mapping[j] for j in JOINT_NAMES if j in mapping}})


def load_preset(path) -> dict[str, str]:
    import json
    from pathlib import Path

    from ..errors import UserInputError

    try:
        data = json.loads(Path(path).read_text())
    except (OSError, ValueError) as e:
        raise UserInputError(f"{path}: not a readable bone-map preset ({e})") from None
    if not isinstance(data, dict) or data.get("format") != PRESET_FORMAT or not isinstance(data.get("mapping"), dict):
        raise UserInputError(f"{path}: not a LatentHuman bone-map preset (expected format {PRESET_FORMAT!r})")
    _check_mapping(data["mapping"])
    return dict(data["mapping"])


def _check_mapping(mapping: dict) -> None:
    from ..errors import UserInputError

    unknown = [j for j in mapping if j not in JOINT_NAMES]
    if unknown:
        raise UserInputError(f"unknown joints in the bone map: {unknown} (joints are SMPL names: {JOINT_NAMES[:3]} ...)")
    bad = [j for j, b in mapping.items() if not isinstance(b, str) or not b]
    if bad:
        raise UserInputError(f"the bone map names no bone for {bad}")


__all__ = ["normalise", "auto_map", "auto_map_detail", "ancestors", "structural_map", "label_arm", "missing_joints",
           "save_preset", "load_preset", "PARENTS"]
