"""What the Body panel's buttons do, as functions the operators, the CLI and the demo share: a body from a
shape source, shapes exchanged or copied between bodies, a body given a new shape, an AMASS motion keyed on a body."""

from __future__ import annotations

from pathlib import Path

import bpy
import numpy as np

from ..core.errors import UserInputError
from ..core.io.codes import BodyCodes, load_codes
from . import bodies
from .model_cache import get_bundle


def codes_from_source(bundle, source: str, seed: int = 0, identity: int = 0, filepath: str = "") -> BodyCodes:
    """A body's codes from the Add Body choices: MEAN, RANDOM (``seed``), IDENTITY (``identity``), FILE (``filepath``)."""
    if source == "MEAN":
        return BodyCodes(bundle.mean_code.numpy(), bundle.mean_joints.numpy(), source="mean").validate()
    if source == "RANDOM":
        code, joints = bundle.sample_shape(seed)
        return BodyCodes(code.numpy(), joints.numpy(), source=f"random:{seed}").validate()
    if source == "IDENTITY":
        return BodyCodes(bundle.identity_code(identity).numpy(), bundle.identity_joints(identity).numpy(),
                         source=f"identity:{identity}").validate()
    if source == "FILE":
        if not filepath:
            raise UserInputError("choose a code file (.npz)")
        return load_codes(bpy.path.abspath(filepath), bundle.sdf.cfg.shape_dim)
    raise UserInputError(f"unknown source {source}")


def add_body(context, bundle, codes: BodyCodes, name: str = "Body", resolution: int = 128,
             topology: str = "TEMPLATE", progress=None):
    """A new body (armature + mesh) of ``codes``, posed as they say, selected and active: (armature, mesh data)."""
    mesh = bodies.canonical_mesh(bundle, codes, resolution, topology)
    if progress is not None:
        progress(0.8)
    arm = bodies.create_body(context, name, codes, mesh.vertices, mesh.faces, mesh.weights, uvs=mesh.uvs)
    if codes.theta is not None:
        bodies.write_theta(arm, codes.theta, codes.root)
    make_active(context, arm)
    return arm, mesh


def make_active(context, obj) -> None:
    """``obj`` alone selected and active."""
    for o in context.selected_objects:
        o.select_set(False)
    obj.select_set(True)
    context.view_layer.objects.active = obj


def shape_plan(chosen: list, active, mode: str = "AUTO") -> tuple[str, list[tuple[bpy.types.Object, BodyCodes]]]:
    """Which body gets which codes: EXCHANGE (two bodies swap), COPY (the active body's shape to the others), AUTO
    (exchange when two are chosen): (the mode used, [(body, codes)])."""
    if mode == "AUTO":
        mode = "EXCHANGE" if len(chosen) == 2 else "COPY"
    if mode == "EXCHANGE" and len(chosen) != 2:
        raise UserInputError(f"select exactly two LatentHuman bodies to exchange shapes ({len(chosen)} selected)")
    if mode == "COPY" and (active is None or len(chosen) < 2):
        raise UserInputError("select the bodies to change and make the one whose shape to copy active")
    if mode == "EXCHANGE":
        a, b = chosen
        return mode, [(a, bodies.codes_of(b)), (b, bodies.codes_of(a))]
    src = bodies.codes_of(active)
    return mode, [(o, src) for o in chosen if o != active]


def apply_shapes(context, bundle, plan, resolution: int = 128, topology: str = "TEMPLATE", progress=None) -> None:
    """Every body of ``plan`` rebuilt with its new codes (poses kept); every mesh is made before the scene changes."""
    meshes = []
    for i, (_, codes) in enumerate(plan):
        meshes.append(bodies.canonical_mesh(bundle, codes, resolution, topology))
        if progress is not None:
            progress((i + 1) / (len(plan) + 1))
    for (obj, codes), mesh in zip(plan, meshes, strict=True):
        bodies.rebuild_body(context, obj, codes, mesh.vertices, mesh.faces, mesh.weights, mesh.uvs)


def import_amass_motion(scene, arm, path: str) -> tuple[bpy.types.Action, int, float]:
    """An AMASS-style .npz keyed on ``arm`` from the scene's first frame (SMPL -> project frame), the scene's rate
    and range set to the clip's: (action, frames, fps)."""
    import torch

    from ..core.io.amass import read_amass
    from ..core.io.frames import amass_trans_to_root, smpl_pose_to_project

    smpl, trans, fps = read_amass(bpy.path.abspath(path))
    smpl_t = torch.from_numpy(smpl)
    theta = smpl_pose_to_project(smpl_t, world="amass").numpy()
    root = amass_trans_to_root(torch.from_numpy(trans), smpl_t).numpy()
    start = scene.frame_start
    action = bodies.key_motion(arm, np.asarray(theta), np.asarray(root), start, Path(path).stem)
    scene.render.fps = max(1, int(round(fps)))
    scene.render.fps_base = scene.render.fps / fps
    scene.frame_end = start + len(theta) - 1
    return action, len(theta), fps


#: body name -> (vertices, shape code, joints) of the template mesh :func:`reshape` made last: Blender's redo panel
#: undoes an operator before it runs it again with the changed value, so while a value is dragged the body's own
#: mesh is the one from before the drag; the last value's mesh is the nearer start
_LAST_MADE: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
#: whether the last :func:`reshape` started from a mesh of a nearby shape (a drag's small step)
last_reshape_warm = False


def reshape(context, arm, codes: BodyCodes):
    """Give the body ``arm`` the shape ``codes``: a template body's mesh moved from its current vertices (its
    basis shape: the artist's keys stay offsets), or from the mesh this made last for the body when that shape
    is nearer (a value dragged in the redo panel: a small change each time, about one network pass), another
    body's mesh made anew by marching cubes; the rest skeleton follows, the pose and animation play on.
    Returns the mesh made."""
    from ..core.model.template import shipped_template

    bundle = get_bundle(context)
    mesh_obj = bodies.body_mesh(arm)
    template = shipped_template()
    on_template = mesh_obj is not None and bodies.same_topology(mesh_obj.data, template.vertices, template.faces)
    previous = None
    if on_template:
        old = bodies.codes_of(arm)
        previous = (bodies.rest_geometry(mesh_obj.data)[0], old.shape_code, old.joints)
        last = _LAST_MADE.get(arm.name_full)
        target = np.asarray(codes.shape_code, np.float64)
        if last is not None and len(last[0]) == len(template.vertices) and \
                np.linalg.norm(last[1] - target) < np.linalg.norm(np.asarray(old.shape_code, np.float64) - target):
            previous = last
    mesh = bodies.canonical_mesh(bundle, codes, 128, "TEMPLATE" if on_template else "MARCHING_CUBES", previous)
    bodies.rebuild_body(context, arm, codes, mesh.vertices, mesh.faces, mesh.weights, mesh.uvs)
    global last_reshape_warm
    last_reshape_warm = bool(on_template and mesh.fit.warm)
    if on_template:
        if len(_LAST_MADE) > 16:
            _LAST_MADE.clear()
        _LAST_MADE[arm.name_full] = (np.asarray(mesh.vertices), np.asarray(codes.shape_code, np.float64),
                                     np.asarray(codes.joints))
    return mesh
