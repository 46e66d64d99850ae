"""The 24-joint SMPL skeleton: names, order and parent table (docs/design.md, "Conventions").

Everything in the project that says "joint j" means index j of :data:`JOINT_NAMES`. Body parts
are one per joint (B = 24, paper section 3.2).
"""

from __future__ import annotations

JOINT_NAMES: tuple[str, ...] = (
    "pelvis",
    "left_hip",
    "right_hip",
    "spine1",
    "left_knee",
    "right_knee",
    "spine2",
    "left_ankle",
    "right_ankle",
    "spine3",
    "left_foot",
    "right_foot",
    "neck",
    "left_collar",
    "right_collar",
    "head",
    "left_shoulder",
    "right_shoulder",
    "left_elbow",
    "right_elbow",
    "left_wrist",
    "right_wrist",
    "left_hand",
    "right_hand",
)

NUM_JOINTS = len(JOINT_NAMES)

#: SMPL's kinematic tree; -1 marks the root. Parents always precede children.
PARENTS: tuple[int, ...] = (-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 21)

JOINT_INDEX: dict[str, int] = {name: i for i, name in enumerate(JOINT_NAMES)}


def children(joint: int) -> list[int]:
    """Indices of the joints whose parent is ``joint``."""
    return [j for j, p in enumerate(PARENTS) if p == joint]


def mirror_index(joint: int) -> int:
    """The joint on the other side of the body (itself for joints on the mid-line)."""
    name = JOINT_NAMES[joint]
    if name.startswith("left_"):
        return JOINT_INDEX["right_" + name[5:]]
    if name.startswith("right_"):
        return JOINT_INDEX["left_" + name[6:]]
    return joint


#: The child a bone points at when drawn as a Blender bone (head at the joint, tail toward it);
#: leaves (-1) get a tail along their parent's direction.
BONE_TAIL_CHILD: tuple[int, ...] = tuple(
    {0: 3, 9: 12}.get(j, (children(j) or [-1])[0]) for j in range(NUM_JOINTS)
)

assert all(PARENTS[j] < j for j in range(1, NUM_JOINTS))


def _depth_levels() -> tuple[tuple[int, ...], ...]:
    depth = [0] * NUM_JOINTS
    for j in range(1, NUM_JOINTS):
        depth[j] = depth[PARENTS[j]] + 1
    return tuple(tuple(j for j in range(NUM_JOINTS) if depth[j] == d) for d in range(1, max(depth) + 1))


#: The non-root joints by depth in the tree (8 levels: the hands are 8 bones from the pelvis).
#: Forward kinematics composes one level at a time, a batched product per level instead of one
#: per joint.
DEPTH_LEVELS: tuple[tuple[int, ...], ...] = _depth_levels()

