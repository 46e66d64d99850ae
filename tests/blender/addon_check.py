"""Headless scenario on the installed extension (run as a subprocess by test_addon.py):
bodies, theta round trips, swap, motion round trip, fit to a scan, undo and bad input.
Prints one JSON line starting with RESULT."""

import json
import os
import sys
import tempfile

import numpy as np
from addon_worker_checks import injected_failures, thread_checks
from scenario_utils import refused, snapshot


def refused_scan(bpy, scene, name: str, n: int) -> tuple[str, bool]:
    """Fit to Scan on a point object of n random vertices: (its report, scene unchanged)."""
    me = bpy.data.meshes.new(name)
    me.vertices.add(n)
    if n:
        me.vertices.foreach_set("co", np.random.default_rng(0).uniform(-1, 1, 3 * n).astype(np.float32))
    obj = bpy.data.objects.new(name, me)
    scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    before = snapshot(bpy)
    report = refused(bpy.ops.latenthuman.fit_scan)
    unchanged = snapshot(bpy) == before
    bpy.data.objects.remove(obj)
    bpy.data.meshes.remove(me)
    return report, unchanged


def shape_checks(bpy, bodies) -> dict:
    """Set Shape on a posed, animated template body with what an artist adds (a material, a vertex group, shape
    keys): height and weight asked twice, then undone through Blender's undo stack."""
    import importlib
    import time

    controls = importlib.import_module("bl_ext.user_default.latenthuman.blender.shape_controls")
    measure_body = importlib.import_module("bl_ext.user_default.latenthuman.core.model.phenotypes").measure_body
    out: dict = {}
    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.ops.latenthuman.add_body(source="MEAN", name="S")
    arm = bpy.data.objects["S"]
    body = bodies.body_mesh(arm)
    rng = np.random.default_rng(4)
    theta = rng.normal(scale=0.2, size=(3, 24, 3))
    bodies.key_motion(arm, theta, np.array([[0.0, 0.0, 0.95]] * 3), 1, "wave")
    body.vertex_groups.new(name="artist_group")
    body.shape_key_add(name="Basis")
    key = body.shape_key_add(name="Artist")
    key.data[0].co.z += 0.01
    extra = bpy.data.materials.new("Artist material")
    body.data.materials.append(extra)

    def state() -> dict:
        a = bpy.data.objects["S"]
        me = bodies.body_mesh(a).data
        return {"vertices": len(me.vertices), "faces": len(me.polygons), "uvs": [u.name for u in me.uv_layers],
                "groups": sorted(g.name for g in bodies.body_mesh(a).vertex_groups),
                "materials": [m.name for m in me.materials],
                "keys": [k.name for k in me.shape_keys.key_blocks] if me.shape_keys else [],
                "action": a.animation_data.action.name if a.animation_data and a.animation_data.action else None,
                "head_z": float(a.data.bones["head"].head_local.z),
                "code": [round(float(x), 5) for x in a["latenthuman_shape_code"]],
                "measured": measure_body(*bodies.rest_geometry(me))}

    bpy.context.view_layer.objects.active = arm
    bpy.context.view_layer.update()
    bpy.ops.ed.undo_push(message="before shaping")
    out["before"] = state()
    out["estimate"] = controls.describe(arm, controls.phenotype_map(bpy.context))
    for name, height, weight in (("tall", 180.0, 85.0), ("short", 160.0, 55.0)):
        t0 = time.perf_counter()
        out[f"{name}_result"] = sorted(bpy.ops.latenthuman.set_shape("EXEC_DEFAULT", True, height_cm=height,
                                                                      weight_kg=weight, age_years=40, gender=0.5))
        out[f"{name}_seconds"] = time.perf_counter() - t0
        out[name] = state()
        a = bpy.data.objects["S"]
        poses = []
        for frame in (1, 3):  # the animation still plays on the new rest
            bpy.context.scene.frame_set(frame)
            poses.append(np.array(a.pose.bones["left_elbow"].matrix_basis).tolist())
        out[f"{name}_animates"] = not np.allclose(poses[0], poses[1])
    # Shape 1..8: one slider moved from where the body is (Shape 2, a direction the training people's heights
    # vary along), the others kept
    components = importlib.import_module("bl_ext.user_default.latenthuman.core.model.shape_components")
    template = importlib.import_module("bl_ext.user_default.latenthuman.core.model.template").shipped_template()
    bundle = importlib.import_module("bl_ext.user_default.latenthuman.blender.model_cache").get_bundle(bpy.context)
    a = bpy.data.objects["S"]
    now = components.component_values(bundle, np.array(a["latenthuman_shape_code"]), template)
    values = {f"shape_{k + 1}": float(v) for k, v in enumerate(now)}
    values["shape_2"] = float(np.clip(now[1] - 1.5, -3, 3))
    t0 = time.perf_counter()
    out["components_result"] = sorted(bpy.ops.latenthuman.shape_components("EXEC_DEFAULT", True, **values))
    out["components_seconds"] = time.perf_counter() - t0
    out["components"] = state()
    after = components.component_values(bundle, np.array(bpy.data.objects["S"]["latenthuman_shape_code"]), template)
    out["components_moved"] = (after - now).tolist()
    bpy.ops.ed.undo()
    out["undo_components"] = state()
    bpy.ops.ed.undo()
    out["undo_one"] = state()
    bpy.ops.ed.undo()
    out["undo_two"] = state()
    # a value dragged in the redo panel: Blender undoes the operator and runs it again with the next value, so
    # the body's own mesh is the one from before the drag; the next step starts from the last value's mesh
    body_ops = importlib.import_module("bl_ext.user_default.latenthuman.blender.body_edits")
    bpy.context.view_layer.objects.active = bpy.data.objects["S"]
    bpy.ops.ed.undo_push(message="before the drag")
    drag = []
    for height in (172.0, 173.0):
        bpy.ops.latenthuman.set_shape("EXEC_DEFAULT", True, height_cm=height, weight_kg=70, age_years=40, gender=0.5)
        drag.append({"warm": body_ops.last_reshape_warm, "measured": state()["measured"]})
        bpy.ops.ed.undo()
        bpy.context.view_layer.objects.active = bpy.data.objects["S"]
    out["drag"] = drag
    out["after_drag"] = state()
    # morph targets for engines: the semantic directions as shape keys, deltas on the body's own vertices
    a = bpy.data.objects["S"]
    bpy.context.view_layer.objects.active = a
    out["semantic_keys"] = sorted(bpy.ops.latenthuman.add_shape_keys(semantic=True, components=True))
    me = bodies.body_mesh(a).data
    _, faces = bodies.rest_geometry(me)
    measured = {}
    for kb in me.shape_keys.key_blocks:
        co = np.empty(3 * len(me.vertices), dtype=np.float32)
        kb.data.foreach_get("co", co)
        measured[kb.name] = measure_body(co.reshape(-1, 3), faces)
    out["semantic_measured"] = measured
    return out


def undo_checks(bpy) -> dict:
    """Undo and redo through Blender's own stack: operators called from Python push an undo step
    when asked to (the call's third positional argument), as the UI does for UNDO operators.
    Objects are looked up again after every undo (memfile undo replaces the data-blocks)."""
    out: dict = {}
    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.ops.ed.undo_push(message="empty scene")
    empty = snapshot(bpy)
    # marching-cubes bodies: their vertex counts tell the shapes apart (template bodies: template_checks)
    mc = {"resolution": 32, "body_mesh": "MARCHING_CUBES"}
    bpy.ops.latenthuman.add_body("EXEC_DEFAULT", True, source="MEAN", name="U", **mc)
    one = snapshot(bpy)
    bpy.ops.latenthuman.add_body("EXEC_DEFAULT", True, source="RANDOM", seed=3, name="V", **mc)

    def code(name: str) -> list[float]:
        return [round(float(x), 6) for x in bpy.data.objects[name]["latenthuman_shape_code"]]

    def vertex_count(name: str) -> int:
        return len(next(c for c in bpy.data.objects[name].children if c.type == "MESH").data.vertices)

    code_u, code_v, verts_u = code("U"), code("V"), vertex_count("U")
    bpy.ops.object.select_all(action="DESELECT")
    for name in ("U", "V"):
        bpy.data.objects[name].select_set(True)
    bpy.context.view_layer.objects.active = bpy.data.objects["U"]
    bpy.ops.latenthuman.swap_shape("EXEC_DEFAULT", True, body_mesh="MARCHING_CUBES", resolution=32)
    out["swap_changed"] = code("U") == code_v and code("V") == code_u and vertex_count("U") != verts_u
    bpy.ops.ed.undo()
    out["swap_undone"] = code("U") == code_u and code("V") == code_v and vertex_count("U") == verts_u
    bpy.ops.ed.undo()
    out["second_add_undone"] = snapshot(bpy) == one and "V" not in bpy.data.objects
    bpy.ops.ed.undo()
    out["first_add_undone"] = snapshot(bpy) == empty
    bpy.ops.ed.redo()
    out["redo_restores"] = snapshot(bpy) == one and code("U") == code_u
    return out


def template_checks(bpy, bodies) -> dict:
    """Bodies on the template (the default Body Mesh): two shapes, the same vertices, faces and
    UVs; a material and a vertex group the artist added, and a shape key, survive Swap Shape."""
    out: dict = {}
    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.ops.latenthuman.add_body(source="MEAN", name="P")
    bpy.ops.latenthuman.add_body(source="RANDOM", seed=5, name="Q")
    p, q = bpy.data.objects["P"], bpy.data.objects["Q"]
    mp, mq = bodies.body_mesh(p), bodies.body_mesh(q)

    def coords(obj) -> np.ndarray:
        co = np.empty(3 * len(obj.data.vertices), dtype=np.float32)
        obj.data.vertices.foreach_get("co", co)
        return co.reshape(-1, 3)

    def uvs(obj) -> np.ndarray:
        layer = obj.data.uv_layers.get("UVMap")
        if layer is None:
            return np.zeros(0)
        uv = np.empty(2 * len(layer.data), dtype=np.float32)
        layer.data.foreach_get("uv", uv)
        return uv

    out["vertices"] = [len(mp.data.vertices), len(mq.data.vertices)]
    out["same_uvs"] = bool(len(uvs(mp)) > 0 and np.array_equal(uvs(mp), uvs(mq)))
    out["shapes_differ_m"] = float(np.linalg.norm(coords(mp) - coords(mq), axis=1).mean())
    out["default_material"] = [m.name for m in mp.data.materials]
    # what an artist adds to P
    mat = bpy.data.materials.new("Skin")
    mp.data.materials.append(mat)
    group = mp.vertex_groups.new(name="paint_mask")
    group.add(list(range(100)), 0.7, "REPLACE")
    mp.shape_key_add(name="Basis")
    key = mp.shape_key_add(name="Smile")
    co = np.empty(3 * len(key.data), dtype=np.float32)
    key.data.foreach_get("co", co)
    co[:3] += 0.01  # vertex 0 moved 1 cm in the key
    key.data.foreach_set("co", co)
    def select(active, *others) -> None:
        for o in bpy.context.selected_objects:
            o.select_set(False)
        for o in (active, *others):
            o.select_set(True)
        bpy.context.view_layer.objects.active = active

    before_uv, before_q = uvs(mp), coords(mq)
    select(p, q)
    out["swap"] = sorted(bpy.ops.latenthuman.swap_shape())
    out["after_vertices"] = [len(mp.data.vertices), len(mq.data.vertices)]
    out["p_took_q_shape_m"] = float(np.abs(coords(mp) - before_q).max())
    out["uvs_kept"] = bool(np.array_equal(uvs(mp), before_uv))
    out["material_kept"] = [m.name for m in mp.data.materials]
    pm = mp.vertex_groups.get("paint_mask")
    out["group_kept"] = pm is not None and all(abs(pm.weight(i) - 0.7) < 1e-6 for i in (0, 50, 99))
    out["part_groups"] = sum(1 for g in mp.vertex_groups if g.name in bodies.JOINT_NAMES)
    keys = mp.data.shape_keys.key_blocks if mp.data.shape_keys else []
    out["shape_keys"] = [k.name for k in keys]
    if len(keys) == 2:
        basis, smile = (np.array([v.co[:] for v in k.data[:1]]) for k in keys)
        out["shape_key_offset_m"] = float(np.linalg.norm(smile - basis))
    # Add Shape Keys: Q's shape (now P's old one) as a key on P, for an interpolation that plays
    q_rest = coords(mq)
    select(p, q)
    out["add_keys"] = sorted(bpy.ops.latenthuman.add_shape_keys())
    keys = mp.data.shape_keys.key_blocks
    out["keys_after"] = [k.name for k in keys]
    kq = np.empty(3 * len(keys["Q"].data), dtype=np.float32)
    keys["Q"].data.foreach_get("co", kq)
    out["key_is_q_m"] = float(np.abs(kq.reshape(-1, 3) - q_rest).max())
    # Blender's glTF and FBX exporters and importers: an armature with a skinned, UV-mapped mesh and the keys
    folder = tempfile.mkdtemp(prefix="lh_export_")
    for fmt, export, load in (
            ("gltf", lambda path: bpy.ops.export_scene.gltf(filepath=path, use_selection=True, export_format="GLB"),
             lambda path: bpy.ops.import_scene.gltf(filepath=path)),
            ("fbx", lambda path: bpy.ops.export_scene.fbx(filepath=path, use_selection=True, add_leaf_bones=False),
             lambda path: bpy.ops.import_scene.fbx(filepath=path))):
        path = os.path.join(folder, f"body.{'glb' if fmt == 'gltf' else 'fbx'}")
        select(p, mp)
        out[f"{fmt}_export"] = sorted(export(path))
        before = set(bpy.data.objects)
        out[f"{fmt}_import"] = sorted(load(path))
        new_objects = [o for o in bpy.data.objects if o not in before]
        arms = [o for o in new_objects if o.type == "ARMATURE"]
        meshes = [o for o in new_objects if o.type == "MESH" and len(o.vertex_groups)]  # (glTF adds a bone shape)
        out[f"{fmt}_armatures"], out[f"{fmt}_meshes"] = len(arms), len(meshes)
        if meshes:
            gm = meshes[0]
            out[f"{fmt}_skinned"] = any(mod.type == "ARMATURE" and mod.object in arms for mod in gm.modifiers)
            out[f"{fmt}_uv"] = len(gm.data.uv_layers) > 0
            out[f"{fmt}_groups"] = sum(1 for g in gm.vertex_groups if g.name in bodies.JOINT_NAMES)
            out[f"{fmt}_keys"] = [k.name for k in gm.data.shape_keys.key_blocks] if gm.data.shape_keys else []
            out[f"{fmt}_vertices"] = len(gm.data.vertices)
            out[f"{fmt}_bones"] = sorted(b.name for b in arms[0].data.bones) if arms else []
        for o in new_objects:
            bpy.data.objects.remove(o)
    out["refine"] = refine_checks(bpy, bodies, q)
    # a marching-cubes body cannot take keys: refused, nothing changed
    bpy.ops.latenthuman.add_body(source="MEAN", name="M", body_mesh="MARCHING_CUBES", resolution=32)
    m = bpy.data.objects["M"]
    q.select_set(True)
    bpy.context.view_layer.objects.active = m
    out["keys_refused"] = refused(bpy.ops.latenthuman.add_shape_keys)
    out["m_has_no_keys"] = bodies.body_mesh(m).data.shape_keys is None
    return out


def refine_checks(bpy, bodies, q) -> dict:
    """Refine Pose on a template body: the same vertices moved onto the posed SDF as shape keys,
    measured on the mesh Blender itself deforms (depsgraph: keys, then the Armature modifier)."""
    import torch
    from latenthuman.core.model.bundle import ModelBundle
    from latenthuman.core.model.posed_sdf import BodyEvaluator
    from latenthuman.core.model.poses import casual_apose

    out: dict = {}
    mq = bodies.body_mesh(q)
    bundle = ModelBundle.load()
    code, joints = (np.array(q[k], dtype=np.float32) for k in ("latenthuman_shape_code", "latenthuman_joints"))
    a_pose = casual_apose().numpy()
    bent = a_pose.copy()
    bent[5] = (1.2, 0.0, 0.0)  # the left knee bent (a deep bend: skinning alone leaves the knee off the SDF)
    bent[16] = (0.0, 0.0, -1.0)  # the left shoulder
    scene = bpy.context.scene
    for frame, theta in ((1, a_pose), (3, bent)):
        scene.frame_set(frame)
        bodies.write_theta(q, theta, np.array([0.0, 0.0, 0.95]))
        for pb in q.pose.bones:
            pb.keyframe_insert("rotation_quaternion" if pb.rotation_mode == "QUATERNION" else "rotation_euler",
                               frame=frame)
            pb.keyframe_insert("location", frame=frame)
    for o in bpy.context.selected_objects:
        o.select_set(False)
    q.select_set(True)
    bpy.context.view_layer.objects.active = q
    vertices = len(mq.data.vertices)
    out["op"] = sorted(bpy.ops.latenthuman.refine_pose(frame_start=1, frame_end=3))
    keys = mq.data.shape_keys.key_blocks if mq.data.shape_keys else []
    out["keys"] = [k.name for k in keys]
    out["same_vertices"] = len(mq.data.vertices) == vertices and all(len(k.data) == vertices for k in keys)

    def deformed_sdf(frame: int, mute: bool) -> np.ndarray:
        scene.frame_set(frame)
        for k in keys[1:]:
            k.mute = mute
        dg = bpy.context.evaluated_depsgraph_get()
        em = mq.evaluated_get(dg)
        co = np.empty(3 * len(em.data.vertices), dtype=np.float32)
        em.data.vertices.foreach_get("co", co)
        theta, root = bodies.read_theta(q)
        ev = BodyEvaluator(bundle.sdf, code, joints.reshape(24, 3), theta.astype(np.float32), root.astype(np.float32))
        return ev.sdf(torch.from_numpy(co.reshape(-1, 3))).abs().numpy()

    for frame in (2, 3):
        scene.frame_set(frame)
        out[f"values_{frame}"] = {k.name: round(k.value, 3) for k in keys[1:]}
        on, off = deformed_sdf(frame, False), deformed_sdf(frame, True)
        out[f"frame_{frame}"] = {"median_mm": 1000 * float(np.median(on)), "p99_mm": 1000 * float(np.quantile(on, 0.99)),
                                 "skinned_p99_mm": 1000 * float(np.quantile(off, 0.99))}
    for k in keys[1:]:
        k.mute = False
    return out


def main() -> None:
    zip_path, work = os.path.abspath(sys.argv[1]), sys.argv[2]
    os.environ["BLENDER_USER_RESOURCES"] = tempfile.mkdtemp(prefix="lh_blender_user_")
    import bpy

    bpy.ops.extensions.package_install_files(filepath=zip_path, repo="user_default", enable_on_install=True)
    import importlib

    bodies = importlib.import_module("bl_ext.user_default.latenthuman.blender.bodies")
    out: dict = {}
    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    # -- add bodies ----------------------------------------------------------------------------
    import time

    t0 = time.perf_counter()
    out["add_mean"] = sorted(bpy.ops.latenthuman.add_body(source="MEAN", name="A"))
    out["add_seconds"] = time.perf_counter() - t0
    a = bpy.data.objects["A"]
    mesh_a = bodies.body_mesh(a)
    out["bones"] = [b.name for b in a.data.bones]
    out["vertex_groups"] = len(mesh_a.vertex_groups)
    out["armature_modifier"] = [m.type for m in mesh_a.modifiers]
    out["codes_stored"] = len(a["latenthuman_shape_code"])
    bpy.ops.latenthuman.add_body(source="RANDOM", seed=3, name="B")
    b = bpy.data.objects["B"]
    # -- theta round trip in every rotation mode ----------------------------------------------
    rng = np.random.default_rng(0)
    theta = rng.normal(scale=0.4, size=(24, 3))
    root = np.array([0.2, -0.1, 0.9])
    errs = {}
    for mode in ("QUATERNION", "XYZ", "ZXY", "AXIS_ANGLE"):
        for pb in a.pose.bones:
            pb.rotation_mode = mode
        bodies.write_theta(a, theta, root)
        t2, r2 = bodies.read_theta(a)
        from scipy.spatial.transform import Rotation

        d = (Rotation.from_rotvec(t2) * Rotation.from_rotvec(theta).inv()).magnitude().max()
        errs[mode] = float(max(d, np.abs(r2 - root).max()))
    out["theta_roundtrip"] = errs
    # the armature pose equals forward kinematics of theta: compare the left wrist position
    import torch
    from latenthuman.core.model.kinematics import forward_kinematics

    joints = np.array(a["latenthuman_joints"]).reshape(24, 3)
    fk = forward_kinematics(torch.from_numpy(theta)[None], torch.from_numpy(joints)[None], torch.from_numpy(root)[None])
    bpy.context.view_layer.update()
    wrist = np.array(a.matrix_world @ a.pose.bones["left_wrist"].head)
    out["fk_match_m"] = float(np.linalg.norm(wrist - fk.joints[0, 20].numpy()))
    # -- swap keeps poses, changes meshes --------------------------------------------------------
    theta_b = rng.normal(scale=0.3, size=(24, 3))
    bodies.write_theta(b, theta_b, np.zeros(3) + [1.0, 0, 0.9])
    pose_a, pose_b = bodies.read_theta(a), bodies.read_theta(b)
    va = np.array([v.co[:] for v in bodies.body_mesh(a).data.vertices])
    vb = np.array([v.co[:] for v in bodies.body_mesh(b).data.vertices])
    code_a, code_b = list(a["latenthuman_shape_code"]), list(b["latenthuman_shape_code"])
    for o in bpy.context.selected_objects:
        o.select_set(False)
    a.select_set(True)
    b.select_set(True)
    bpy.context.view_layer.objects.active = a
    out["swap"] = sorted(bpy.ops.latenthuman.swap_shape())
    out["swap_codes_exchanged"] = list(a["latenthuman_shape_code"]) == code_b and list(b["latenthuman_shape_code"]) == code_a
    va2 = np.array([v.co[:] for v in bodies.body_mesh(a).data.vertices])
    out["swap_mesh_changed"] = va2.shape != va.shape or float(np.abs(va2 - va).max()) > 1e-3
    out["swap_b_mesh_like_old_a"] = abs(len(bodies.body_mesh(b).data.vertices) - len(va)) <= 0.02 * len(va)
    pa2, pb2 = bodies.read_theta(a), bodies.read_theta(b)
    out["swap_pose_kept"] = float(max(np.abs(pa2[0] - pose_a[0]).max(), np.abs(pb2[0] - pose_b[0]).max()))
    del vb
    # -- motion npz import -> export round trip ---------------------------------------------------
    from latenthuman.core.model.poses import sample_procedural

    T = 12
    poses = sample_procedural(T, np.random.default_rng(1)).numpy()
    poses[:, 0] = rng.normal(scale=0.5, size=(T, 3))
    trans = np.cumsum(rng.normal(scale=0.02, size=(T, 3)), axis=0)
    src = os.path.join(work, "motion_in.npz")
    np.savez(src, poses=poses.reshape(T, 72), trans=trans, mocap_framerate=np.float64(60))
    bpy.context.view_layer.objects.active = a
    out["import_motion"] = sorted(bpy.ops.latenthuman.import_smpl_motion(filepath=src))
    out["frame_range"] = [scene.frame_start, scene.frame_end]
    dst = os.path.join(work, "motion_out.npz")
    out["export_motion"] = sorted(bpy.ops.latenthuman.export_smpl_motion(filepath=dst))
    z = np.load(dst)
    from scipy.spatial.transform import Rotation

    rel = Rotation.from_rotvec(z["poses"].reshape(-1, 3)) * Rotation.from_rotvec(poses.reshape(-1, 3)).inv()
    out["motion_roundtrip_rad"] = float(rel.magnitude().max())
    out["motion_trans_err_m"] = float(np.abs(z["trans"] - trans).max())
    out["motion_fps"] = float(z["mocap_framerate"])
    # -- code files ----------------------------------------------------------------------------------
    codes_path = os.path.join(work, "a_codes.npz")
    out["export_codes"] = sorted(bpy.ops.latenthuman.export_codes(filepath=codes_path))
    # -- bad input changes nothing ------------------------------------------------------------------
    bad = {}
    before = snapshot(bpy)
    for o in bpy.context.selected_objects:
        o.select_set(False)
    bpy.context.view_layer.objects.active = None
    bad["fit_nothing_selected"] = refused(bpy.ops.latenthuman.fit_scan)
    wrong = os.path.join(work, "wrong.npz")
    np.savez(wrong, poses=np.zeros((5, 10)))
    bpy.context.view_layer.objects.active = a
    bad["motion_wrong_shape"] = refused(bpy.ops.latenthuman.import_smpl_motion, filepath=wrong)
    corrupt = os.path.join(work, "corrupt.npz")
    with open(corrupt, "wb") as fh:
        fh.write(b"PK\x03\x04 not really a zip")
    bad["codes_corrupt"] = refused(bpy.ops.latenthuman.add_body, source="FILE", filepath=corrupt)
    bpy.context.view_layer.objects.active = bpy.data.objects["A_mesh"]
    bad["swap_wrong_type"] = refused(bpy.ops.latenthuman.swap_shape, mode="EXCHANGE")
    # an empty scan, and one over the 5M-vertex limit: refused before anything is read or made
    bad["fit_empty_scan"], bad["unchanged_empty"] = refused_scan(bpy, scene, "empty_scan", 0)
    bad["fit_huge_scan"], bad["unchanged_huge"] = refused_scan(bpy, scene, "huge_scan", 5_000_001)
    bad["unchanged"] = snapshot(bpy) == before
    out["bad"] = bad
    # -- fit to a scan: an unseen identity, as a scaled (cm) and rotated object ---------------------
    from latenthuman.core.model.poses import casual_apose
    from latenthuman.core.training.anny import AnnyRig
    from latenthuman.core.training.identities import sample_identity, test_identities

    rig = AnnyRig()
    ident = sample_identity(test_identities(2)[1], 0, rig.local_change_labels)
    body = rig.canonical(ident.phenotype, ident.local_changes)
    verts, _ = body.pose(casual_apose(np.random.default_rng(4), jitter=0.04), torch.tensor([0.0, 0.0, 0.0]).double())
    from latenthuman.core.geometry import sample_surface

    # a 20,000-point scan (the Fit to Scan size), in centimetres
    surf = sample_surface(verts[0].numpy(), body.faces, body.weights.numpy(), 20_000, np.random.default_rng(5))
    me = bpy.data.meshes.new("scan")
    me.from_pydata((surf["points"] * 100).tolist(), [], [])
    scan = bpy.data.objects.new("scan", me)
    scene.collection.objects.link(scan)
    scan.scale = (0.01, 0.01, 0.01)  # ... whose object transform brings it back to metres
    scan.rotation_euler = (0.0, 0.0, 1.2)
    scan.location = (0.5, 0.3, 0.0)
    bpy.context.view_layer.update()
    bpy.context.view_layer.objects.active = scan
    prefs = importlib.import_module("bl_ext.user_default.latenthuman.blender.extension").get_preferences(bpy.context)
    prefs.cpu_threads = 1  # the fit runs on the preference's count
    t0 = time.perf_counter()
    out["fit"] = sorted(bpy.ops.latenthuman.fit_scan(heat_map=True))
    out["fit_seconds"] = time.perf_counter() - t0
    prefs.cpu_threads = 0
    fitted = bpy.context.view_layer.objects.active
    out["fit_threads"] = int(fitted["latenthuman_fit_threads"]) if fitted else None
    out["threads"] = thread_checks(bpy)
    out["fit_body"] = fitted.name if fitted else None
    out["fit_d_s2m_m"] = float(fitted["latenthuman_fit_d_s2m_m"]) if fitted else None
    # independent check: scan world points -> the fitted body's posed mesh (evaluated with the modifier)
    dg = bpy.context.evaluated_depsgraph_get()
    fm = bodies.body_mesh(fitted).evaluated_get(dg)
    fv = np.array([fm.matrix_world @ v.co for v in fm.data.vertices])
    world = np.array([scan.matrix_world @ v.co for v in scan.data.vertices])
    from scipy.spatial import cKDTree

    out["fit_world_nn_m"] = float(cKDTree(fv).query(world)[0].mean())
    out["heat_map"] = "LatentHuman distance" in scan.data.color_attributes
    out["injected"] = injected_failures(bpy, scan)
    # -- every scene-changing operator is registered with UNDO (the UI pushes a step for it);
    # undo itself is exercised on a fresh scene at the end (undo_checks)
    out["undo_flags"] = {name: sorted(getattr(bpy.types, cls).bl_options) for name, cls in (
        ("add_body", "LATENTHUMAN_OT_add_body"), ("fit_scan", "LATENTHUMAN_OT_fit_scan"),
        ("swap_shape", "LATENTHUMAN_OT_swap_shape"), ("refine_pose", "LATENTHUMAN_OT_refine_pose"),
        ("import_smpl_motion", "LATENTHUMAN_OT_import_smpl_motion"), ("import_codes", "LATENTHUMAN_OT_import_codes"))}
    # -- refine at the current pose (timed) -------------------------------------------------------
    bpy.context.view_layer.objects.active = a
    t0 = time.perf_counter()
    out["refine"] = sorted(bpy.ops.latenthuman.refine_pose())
    out["refine_seconds"] = time.perf_counter() - t0
    out["template"] = template_checks(bpy, bodies)
    out["shape"] = shape_checks(bpy, bodies)
    out["undo"] = undo_checks(bpy)
    print("RESULT " + json.dumps(out))


if __name__ == "__main__":
    main()
