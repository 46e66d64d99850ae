"""Blender bodies: an armature with the 24 SMPL bones and a mesh child with 24 vertex groups.

Arrays in (from ``core``), Blender data out, in one short pass each (the glTF importer's way):
:func:`create_body` builds the objects, :func:`rebuild_body` replaces skeleton and mesh after a
shape change keeping pose and animation, :func:`read_theta` / :func:`write_theta` convert pose
bones to and from SMPL parameters, :func:`key_motion` writes a whole motion through Blender 5.0's
slotted actions in bulk.
"""

from __future__ import annotations

import bpy
import numpy as np
from mathutils import Matrix

from ..core.io.codes import BodyCodes
from ..core.model.bone_rotations import (
    bone_tails,
    local_from_theta,
    root_from_location,
    root_location,
    sparse_weights,
    theta_from_local,
)
from ..core.model.skeleton import JOINT_NAMES, NUM_JOINTS, PARENTS
from . import anim

CODE_KEYS = ("latenthuman_shape_code", "latenthuman_joints", "latenthuman_joint_latent")


def is_body(obj) -> bool:
    return obj is not None and obj.type == "ARMATURE" and obj.latenthuman.is_body


def require_active_body(context, purpose: str = "") -> bpy.types.Object:
    """The active object if it is a LatentHuman body, else a user error saying what to select."""
    from ..core.errors import UserInputError

    arm = context.active_object
    if not is_body(arm):
        raise UserInputError("make a LatentHuman body active" + (f" {purpose}" if purpose else ""))
    return arm


def body_mesh(arm: bpy.types.Object) -> bpy.types.Object | None:
    for child in arm.children:
        if child.type == "MESH" and child.get("latenthuman_body_mesh"):
            return child
    return None


def codes_of(arm: bpy.types.Object) -> BodyCodes:
    from ..core.errors import UserInputError

    missing = [k for k in CODE_KEYS[:2] if k not in arm]
    if missing:
        raise UserInputError(f"{arm.name} has no stored codes ({', '.join(missing)}); it is not a complete body")
    latent = np.array(arm[CODE_KEYS[2]], dtype=np.float32) if CODE_KEYS[2] in arm else None
    return BodyCodes(shape_code=np.array(arm[CODE_KEYS[0]], dtype=np.float32),
                     joints=np.array(arm[CODE_KEYS[1]], dtype=np.float32).reshape(NUM_JOINTS, 3),
                     joint_latent=latent, source=arm.latenthuman.source, checkpoint=arm.latenthuman.checkpoint_id)


def store_codes(arm: bpy.types.Object, codes: BodyCodes) -> None:
    arm[CODE_KEYS[0]] = [float(v) for v in codes.shape_code]
    arm[CODE_KEYS[1]] = [float(v) for v in np.asarray(codes.joints).reshape(-1)]
    if codes.joint_latent is not None:
        arm[CODE_KEYS[2]] = [float(v) for v in codes.joint_latent]
    arm.latenthuman.is_body = True
    arm.latenthuman.source = codes.source
    arm.latenthuman.checkpoint_id = codes.checkpoint


def _build_bones(context, arm: bpy.types.Object, joints: np.ndarray) -> None:
    tails = bone_tails(joints)
    view_layer = context.view_layer
    prev_active = view_layer.objects.active
    view_layer.objects.active = arm
    bpy.ops.object.mode_set(mode="EDIT")
    try:
        ebs = arm.data.edit_bones
        for eb in list(ebs):
            ebs.remove(eb)
        made = []
        for j, name in enumerate(JOINT_NAMES):
            eb = ebs.new(name)
            eb.head = joints[j].tolist()
            eb.tail = tails[j].tolist()
            eb.roll = 0.0
            made.append(eb)
        for j, eb in enumerate(made):
            if PARENTS[j] >= 0:
                eb.parent = made[PARENTS[j]]
                eb.use_connect = False
    finally:
        bpy.ops.object.mode_set(mode="OBJECT")
        view_layer.objects.active = prev_active


def rest_rotations(arm: bpy.types.Object) -> np.ndarray:
    """(24, 3, 3) bone rest rotations (``bone.matrix_local``) in armature space."""
    return np.stack([np.array(arm.data.bones[n].matrix_local.to_3x3()) for n in JOINT_NAMES])


def fill_mesh(me: bpy.types.Mesh, vertices: np.ndarray, faces: np.ndarray, uvs: np.ndarray | None = None) -> None:
    """Replace the mesh's geometry; ``uvs`` (F, 3, 2) per face corner become the "UVMap" layer."""
    me.clear_geometry()
    me.vertices.add(len(vertices))
    me.vertices.foreach_set("co", np.asarray(vertices, dtype=np.float32).reshape(-1))
    me.loops.add(faces.size)
    me.loops.foreach_set("vertex_index", np.asarray(faces, dtype=np.int32).reshape(-1))
    me.polygons.add(len(faces))
    me.polygons.foreach_set("loop_start", np.arange(0, faces.size, 3, dtype=np.int32))
    if uvs is not None:
        layer = me.uv_layers.get("UVMap") or me.uv_layers.new(name="UVMap")
        layer.data.foreach_set("uv", np.asarray(uvs, dtype=np.float32).reshape(-1))
    me.update()
    me.validate(clean_customdata=False)


SKIN = (0.80, 0.62, 0.52, 1.0)  #: a neutral skin tone (linear RGBA)


def skin_material(name: str = "LatentHuman Skin") -> bpy.types.Material:
    """A neutral procedural skin (Principled BSDF: skin tone, roughness 0.5, a little subsurface
    scattering where the node has it), made once per file and shared; Anny ships no skin texture."""
    mat = bpy.data.materials.get(name)
    if mat is not None:
        return mat
    mat = bpy.data.materials.new(name)
    mat.diffuse_color = SKIN  # the viewport's Solid mode and Workbench renders
    mat.use_nodes = True
    bsdf = mat.node_tree.nodes.get("Principled BSDF")
    if bsdf is not None:
        bsdf.inputs["Base Color"].default_value = SKIN
        bsdf.inputs["Roughness"].default_value = 0.5
        for key in ("Subsurface Weight", "Subsurface"):  # Blender 4+ / 3.x names
            if key in bsdf.inputs:
                bsdf.inputs[key].default_value = 0.15
                break
    return mat


def same_topology(me: bpy.types.Mesh, vertices: np.ndarray, faces: np.ndarray) -> bool:
    """Whether the mesh already has these vertices' count and these triangles (the body template)."""
    if len(me.vertices) != len(vertices) or len(me.loops) != faces.size or len(me.polygons) != len(faces):
        return False
    idx = np.empty(faces.size, dtype=np.int32)
    me.loops.foreach_get("vertex_index", idx)
    return bool(np.array_equal(idx, np.asarray(faces, dtype=np.int32).reshape(-1)))


def move_vertices(me: bpy.types.Mesh, vertices: np.ndarray) -> None:
    """New rest positions for the same vertices: UVs, materials, vertex groups and shape keys stay;
    each shape key keeps its offset from the basis."""
    new = np.asarray(vertices, dtype=np.float32).reshape(-1)
    keys = me.shape_keys.key_blocks if me.shape_keys else []
    if len(keys):
        basis = np.empty(new.size, dtype=np.float32)
        keys[0].data.foreach_get("co", basis)
        for kb in keys:
            co = np.empty(new.size, dtype=np.float32)
            kb.data.foreach_get("co", co)
            kb.data.foreach_set("co", co - basis + new)
    me.vertices.foreach_set("co", new)
    me.update()


def rest_geometry(me: bpy.types.Mesh) -> tuple[np.ndarray, np.ndarray]:
    """((V, 3) rest vertices: the basis shape key's when there are keys, (F, 3) triangles)."""
    co = np.empty(3 * len(me.vertices), dtype=np.float32)
    (me.shape_keys.key_blocks[0].data if me.shape_keys else me.vertices).foreach_get("co", co)
    loops = np.empty(len(me.loops), dtype=np.int32)
    me.loops.foreach_get("vertex_index", loops)
    return co.reshape(-1, 3).astype(np.float64), loops.reshape(-1, 3).astype(np.int64)


def read_weights(obj: bpy.types.Object) -> np.ndarray:
    """(V, 24) the mesh's weights in the 24 part groups, as the Armature modifier reads them
    (an artist's weight painting included; other groups ignored)."""
    index = {g.index: JOINT_NAMES.index(g.name) for g in obj.vertex_groups if g.name in JOINT_NAMES}
    w = np.zeros((len(obj.data.vertices), NUM_JOINTS))
    for v in obj.data.vertices:
        for g in v.groups:
            j = index.get(g.group)
            if j is not None:
                w[v.index, j] = g.weight
    return w


def bone_transforms(arm: bpy.types.Object) -> np.ndarray:
    """(24, 4, 4) each bone's rest -> posed transform in armature space (what the Armature
    modifier applies: pose matrix times inverse rest matrix), at the current frame."""
    return np.stack([np.array(arm.pose.bones[n].matrix @ arm.data.bones[n].matrix_local.inverted())
                     for n in JOINT_NAMES])


def add_pose_keys(obj: bpy.types.Object, keys: list[tuple[int, np.ndarray]], keyed: bool) -> list[str]:
    """Shape keys "Pose NNNN" (rest coordinates, one per frame; a key of that name is replaced);
    ``keyed``: each at 1 on its own frame and 0 on the frames beside it, else simply on."""
    if obj.data.shape_keys is None:
        obj.shape_key_add(name="Basis", from_mix=False)
    names = []
    for frame, co in keys:
        name = f"Pose {frame:04d}"
        kb = obj.data.shape_keys.key_blocks.get(name) or obj.shape_key_add(name=name, from_mix=False)
        kb.data.foreach_set("co", np.asarray(co, dtype=np.float32).reshape(-1))
        if keyed:
            for f, value in ((frame - 1, 0.0), (frame + 1, 0.0), (frame, 1.0)):
                kb.value = value
                kb.keyframe_insert("value", frame=f)
        else:
            kb.value = 1.0
        names.append(name)
    obj.data.update()
    return names


def _set_groups(obj: bpy.types.Object, weights: np.ndarray) -> None:
    """The 24 part groups (named as the bones) from ``weights``; groups the user added stay."""
    for name in JOINT_NAMES:
        vg = obj.vertex_groups.get(name)
        if vg is not None:
            obj.vertex_groups.remove(vg)
    w = sparse_weights(weights)
    q = np.round(w * 200) / 200  # weights in steps of 0.005: few vg.add calls per group
    for j, name in enumerate(JOINT_NAMES):
        vg = obj.vertex_groups.new(name=name)
        col = q[:, j]
        for value in np.unique(col[col > 0]):
            vg.add(np.flatnonzero(col == value).tolist(), float(value), "REPLACE")


def create_body(context, name: str, codes: BodyCodes, vertices: np.ndarray, faces: np.ndarray,
                weights: np.ndarray, collection=None, uvs: np.ndarray | None = None) -> bpy.types.Object:
    """A new body: armature (rest = canonical skeleton) + canonical mesh child, codes stored."""
    collection = collection or context.scene.collection
    arm_data = bpy.data.armatures.new(name)
    arm = bpy.data.objects.new(name, arm_data)
    collection.objects.link(arm)
    arm_data.display_type = "STICK"
    arm.show_in_front = True
    _build_bones(context, arm, np.asarray(codes.joints, dtype=np.float64))
    store_codes(arm, codes)
    me = bpy.data.meshes.new(name + "_mesh")
    fill_mesh(me, vertices, faces, uvs)
    if uvs is not None:  # a template body: ready for a texture, with a neutral skin until then
        me.materials.append(skin_material())
    mesh_obj = bpy.data.objects.new(name + "_mesh", me)
    collection.objects.link(mesh_obj)
    mesh_obj.parent = arm
    mesh_obj["latenthuman_body_mesh"] = True
    _set_groups(mesh_obj, weights)
    mod = mesh_obj.modifiers.new("Armature", "ARMATURE")
    mod.object = arm
    for poly in me.polygons:
        poly.use_smooth = True
    return arm


def rebuild_body(context, arm: bpy.types.Object, codes: BodyCodes, vertices: np.ndarray, faces: np.ndarray,
                 weights: np.ndarray, uvs: np.ndarray | None = None) -> None:
    """New shape for an existing body: skeleton and mesh rebuilt, pose and animation kept
    (they live on pose bones by name and are SMPL parameters: the same theta on the new rest).
    A body already on the template (the same vertices and triangles) only has its vertices moved:
    its UVs, materials, the vertex groups and shape keys the artist added all stay."""
    theta, root = read_theta(arm)
    _build_bones(context, arm, np.asarray(codes.joints, dtype=np.float64))
    store_codes(arm, codes)
    write_theta(arm, theta, root)
    mesh_obj = body_mesh(arm)
    if same_topology(mesh_obj.data, vertices, faces):
        move_vertices(mesh_obj.data, vertices)
    else:
        if mesh_obj.data.shape_keys:  # a new topology cannot keep them
            mesh_obj.shape_key_clear()
        fill_mesh(mesh_obj.data, vertices, faces, uvs)
        if uvs is not None and not len(mesh_obj.data.materials):
            mesh_obj.data.materials.append(skin_material())
    _set_groups(mesh_obj, weights)


def read_theta(arm: bpy.types.Object) -> tuple[np.ndarray, np.ndarray]:
    """(theta (24, 3), root (3,)) of the armature's current pose, in armature space; works in
    every rotation mode (``matrix_basis`` is mode independent)."""
    rest = rest_rotations(arm)
    local = np.stack([np.array(arm.pose.bones[n].matrix_basis.to_3x3()) for n in JOINT_NAMES])
    theta = theta_from_local(rest, local)
    joints = np.array(arm[CODE_KEYS[1]], dtype=np.float64).reshape(NUM_JOINTS, 3)
    loc = np.array(arm.pose.bones[JOINT_NAMES[0]].matrix_basis.translation)
    return theta, root_from_location(rest[0], joints[0], loc)


def write_theta(arm: bpy.types.Object, theta: np.ndarray, root: np.ndarray | None = None) -> None:
    rest = rest_rotations(arm)
    local = local_from_theta(rest, np.asarray(theta, dtype=np.float64))
    joints = np.array(arm[CODE_KEYS[1]], dtype=np.float64).reshape(NUM_JOINTS, 3)
    for j, name in enumerate(JOINT_NAMES):
        m = Matrix(local[j].tolist()).to_4x4()
        if j == 0 and root is not None:
            m.translation = root_location(rest[0], joints[0], np.asarray(root, dtype=np.float64)).tolist()
        arm.pose.bones[name].matrix_basis = m


def key_motion(arm: bpy.types.Object, theta: np.ndarray, root: np.ndarray, frame_start: int, name: str) -> bpy.types.Action:
    """Key a motion (T, 24, 3) + (T, 3) as quaternions and root location into a new Action,
    written in bulk (``keyframe_points.add`` + ``foreach_set``) through a slot's channelbag."""
    from scipy.spatial.transform import Rotation

    rest = rest_rotations(arm)
    joints = np.array(arm[CODE_KEYS[1]], dtype=np.float64).reshape(NUM_JOINTS, 3)
    local = local_from_theta(rest, np.asarray(theta, dtype=np.float64))  # (T, 24, 3, 3)
    T = local.shape[0]
    quat = Rotation.from_matrix(local.reshape(-1, 3, 3)).as_quat().reshape(T, NUM_JOINTS, 4)  # x y z w
    quat = quat[..., [3, 0, 1, 2]]
    quat = continuous_quaternions(quat)
    loc = root_location(rest[0], joints[0], np.asarray(root, dtype=np.float64))
    frames = np.arange(frame_start, frame_start + T, dtype=np.float64)
    action, slot, bag = new_action(arm, name)
    anim.assign(arm, action, slot)

    def curve(path: str, index: int, values: np.ndarray, group: str) -> None:
        add_curve(bag, frames, path, index, values, group)

    for j, bone in enumerate(JOINT_NAMES):
        pb = arm.pose.bones[bone]
        pb.rotation_mode = "QUATERNION"
        for i in range(4):
            curve(f'pose.bones["{bone}"].rotation_quaternion', i, quat[:, j, i], bone)
    for i in range(3):
        curve(f'pose.bones["{JOINT_NAMES[0]}"].location', i, loc[:, i], JOINT_NAMES[0])
    return action


def new_action(obj: bpy.types.Object, name: str):
    """A new Action for ``obj``, not yet assigned: (action, slot or None, channelbag-like), on
    every supported Blender (:mod:`.anim`)."""
    return anim.new_action(obj, name)


def add_curve(bag, frames: np.ndarray, path: str, index: int, values: np.ndarray, group: str) -> None:
    """One F-curve in a channelbag, keyed at ``frames`` with ``values`` in bulk (linear keys)."""
    fc = anim.new_fcurve(bag, path, index, group)
    fc.keyframe_points.add(len(frames))
    fc.keyframe_points.foreach_set("co", np.stack([frames, values], axis=1).reshape(-1))
    fc.keyframe_points.foreach_set("interpolation", np.full(len(frames), 2, dtype=np.int32))  # LINEAR
    fc.update()


def continuous_quaternions(q: np.ndarray) -> np.ndarray:
    """Flip quaternion signs along the first (time) axis so consecutive keys interpolate the
    short way; ``q`` is (T, ..., 4)."""
    q = np.array(q, copy=True)
    flat = q.reshape(len(q), -1, 4)  # a view of the copy
    for t in range(1, len(flat)):
        flat[t, (flat[t] * flat[t - 1]).sum(-1) < 0] *= -1
    return q


def sample_motion(arm: bpy.types.Object, frame_start: int, frame_end: int) -> tuple[np.ndarray, np.ndarray]:
    """theta (T, 24, 3) and root (T, 3) of the armature over a frame range."""
    scene = bpy.context.scene
    current = scene.frame_current
    thetas, roots = [], []
    try:
        for f in range(frame_start, frame_end + 1):
            scene.frame_set(f)
            t, r = read_theta(arm)
            thetas.append(t)
            roots.append(r)
    finally:
        scene.frame_set(current)
    return np.stack(thetas), np.stack(roots)


#: the body mesh kinds an operator can make (Body Mesh): the template keeps one topology and UVs
TOPOLOGIES = (("TEMPLATE", "Template (UV-mapped)", "Anny's base mesh with its UVs carried onto the body's surface: "
               "the same vertices for every shape, so textures, materials, vertex groups and shape keys survive "
               "a shape change"),
              ("MARCHING_CUBES", "Marching Cubes", "The SDF's zero level set at the chosen resolution (a new mesh "
               "for every shape, no UVs)"))


def canonical_mesh(bundle, codes: BodyCodes, resolution: int, topology: str = "TEMPLATE", previous=None):
    """The body's mesh in the canonical T-pose (the rigged mesh): the body template
    (core.model.template, with ``uvs``; ``previous``: (vertices, shape code, joints) of the body's current
    template mesh, to start from) or marching cubes at ``resolution`` (``uvs`` None)."""
    if topology == "TEMPLATE":
        from ..core.model.template import template_body

        return template_body(bundle, codes.shape_code, codes.joints, previous=previous, measure=previous is None)
    from ..core.model.extract import ExtractConfig, extract

    return extract(bundle.sdf, codes.shape_code, codes.joints, np.zeros((24, 3), np.float32),
                   cfg=ExtractConfig(resolution=resolution))
