"""Body operators: Add Body, Swap Shape, Refine Pose, Import/Export Codes."""

from __future__ import annotations

import time

import bpy
import numpy as np
from bpy.props import EnumProperty, IntProperty, StringProperty

from ..blender import bodies
from ..blender.bodies import canonical_mesh
from ..blender.model_cache import get_bundle
from ..core.errors import UserInputError
from ..core.io.codes import BodyCodes, load_codes, save_codes
from ..core.model.extract import ExtractConfig, extract
from ..core.progress import notify
from .common import NpzFileOperator, WorkerOperator, begin_progress, guarded, progress


def codes_from_source(bundle, source: str, seed: int, identity: int, filepath: str) -> BodyCodes:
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


def selected_bodies(context) -> list[bpy.types.Object]:
    return [o for o in context.selected_objects if bodies.is_body(o)]


class LATENTHUMAN_OT_add_body(bpy.types.Operator):
    """Add a LatentHuman body: an armature whose bone rotations are SMPL pose parameters, with its mesh"""

    bl_idname = "latenthuman.add_body"
    bl_label = "Add Body"
    bl_options = {"REGISTER", "UNDO"}

    source: EnumProperty(  # type: ignore[valid-type]
        name="Shape",
        items=(("MEAN", "Mean", "The mean shape"), ("RANDOM", "Random", "A random sample of the shape space"),
               ("IDENTITY", "Training identity", "One of the model's training identities"),
               ("FILE", "Code file", "A .npz code file")),
        default="MEAN",
    )
    seed: IntProperty(name="Seed", default=0, min=0)  # type: ignore[valid-type]
    identity: IntProperty(name="Identity", default=0, min=0)  # type: ignore[valid-type]
    filepath: StringProperty(name="Code File", subtype="FILE_PATH")  # type: ignore[valid-type]
    resolution: IntProperty(name="Resolution", default=128, min=16, max=1024)  # type: ignore[valid-type]
    body_mesh: EnumProperty(name="Body Mesh", items=bodies.TOPOLOGIES, default="TEMPLATE")  # type: ignore[valid-type]
    name: StringProperty(name="Name", default="Body")  # type: ignore[valid-type]

    @guarded
    def execute(self, context):
        t0 = time.perf_counter()
        begin_progress(context)
        bundle = get_bundle(context)
        codes = codes_from_source(bundle, self.source, self.seed, self.identity, self.filepath)
        progress(context, 0.2)
        mesh = canonical_mesh(bundle, codes, self.resolution, self.body_mesh)
        progress(context, 0.8)
        arm = bodies.create_body(context, self.name, codes, mesh.vertices, mesh.faces, mesh.weights,
                                 uvs=mesh.uvs)
        if codes.theta is not None:
            bodies.write_theta(arm, codes.theta, codes.root)
        for o in context.selected_objects:
            o.select_set(False)
        arm.select_set(True)
        context.view_layer.objects.active = arm
        self.report({"INFO"}, f"Added {arm.name} ({codes.source}, {len(mesh.vertices)} vertices) "
                              f"in {time.perf_counter() - t0:.1f} s")
        return {"FINISHED"}


class LATENTHUMAN_OT_swap_shape(bpy.types.Operator):
    """Exchange the shapes of two selected bodies, or copy the active body's shape to the others; poses are kept"""

    bl_idname = "latenthuman.swap_shape"
    bl_label = "Swap Shape"
    bl_options = {"REGISTER", "UNDO"}

    mode: EnumProperty(  # type: ignore[valid-type]
        name="Mode",
        items=(("AUTO", "Auto", "Exchange when two bodies are selected, else copy from the active one"),
               ("EXCHANGE", "Exchange", "Swap the shapes of exactly two bodies"),
               ("COPY", "Copy from Active", "Give every selected body the active body's shape")),
        default="AUTO",
    )
    resolution: IntProperty(name="Resolution", default=128, min=16, max=1024)  # type: ignore[valid-type]
    body_mesh: EnumProperty(name="Body Mesh", items=bodies.TOPOLOGIES, default="TEMPLATE")  # type: ignore[valid-type]

    @guarded
    def execute(self, context):
        chosen = selected_bodies(context)
        active = context.active_object if bodies.is_body(context.active_object) else None
        mode = self.mode
        if mode == "AUTO":
            mode = "EXCHANGE" if len(chosen) == 2 else "COPY"
        if mode == "EXCHANGE" and len(chosen) != 2:
            raise UserInputError(f"select exactly two LatentHuman bodies to exchange shapes ({len(chosen)} selected)")
        if mode == "COPY" and (active is None or len(chosen) < 2):
            raise UserInputError("select the bodies to change and make the one whose shape to copy active")
        bundle = get_bundle(context)
        begin_progress(context)
        if mode == "EXCHANGE":
            a, b = chosen
            plan = [(a, bodies.codes_of(b)), (b, bodies.codes_of(a))]
        else:
            src = bodies.codes_of(active)
            plan = [(o, src) for o in chosen if o != active]
        meshes = []
        for i, (_, codes) in enumerate(plan):  # compute everything before touching the scene
            meshes.append(canonical_mesh(bundle, codes, self.resolution, self.body_mesh))
            progress(context, (i + 1) / (len(plan) + 1))
        for (obj, codes), mesh in zip(plan, meshes, strict=True):
            bodies.rebuild_body(context, obj, codes, mesh.vertices, mesh.faces, mesh.weights, mesh.uvs)
        names = ", ".join(o.name for o, _ in plan)
        self.report({"INFO"}, f"{'Exchanged shapes of' if mode == 'EXCHANGE' else 'Copied the shape to'} {names}")
        return {"FINISHED"}


class LATENTHUMAN_OT_refine_pose(WorkerOperator, bpy.types.Operator):
    """Re-extract the body's SDF at its current pose (pose-dependent shape); over a frame range, bake a mesh sequence"""

    bl_idname = "latenthuman.refine_pose"
    bl_label = "Refine Pose"
    bl_options = {"REGISTER", "UNDO"}
    busy_label = "refining"

    resolution: IntProperty(name="Resolution", default=96, min=16, max=1024)  # type: ignore[valid-type]
    frame_start: IntProperty(name="Start", default=-1, description="-1: the current frame only")  # type: ignore[valid-type]
    frame_end: IntProperty(name="End", default=-1)  # type: ignore[valid-type]

    def prepare(self, context):
        arm = bodies.require_active_body(context)
        bundle = get_bundle(context)
        codes = bodies.codes_of(arm)
        scene = context.scene
        frames = [scene.frame_current] if self.frame_start < 0 else list(range(self.frame_start, self.frame_end + 1))
        if not frames:
            raise UserInputError(f"empty frame range {self.frame_start}..{self.frame_end}")
        # the poses are read here, on the main thread; the extraction runs in the worker
        current = scene.frame_current
        poses = []
        try:
            for f in frames:
                scene.frame_set(f)
                poses.append((f, *bodies.read_theta(arm)))
        finally:
            scene.frame_set(current)
        self._arm = arm
        cfg = ExtractConfig(resolution=self.resolution)

        def work(progress):
            results = []
            for i, (f, theta, root) in enumerate(poses):
                results.append((f, extract(bundle.sdf, codes.shape_code, codes.joints, theta.astype(np.float32),
                                           root.astype(np.float32), cfg=cfg)))
                notify(progress, i + 1, len(poses), f"frame {f}")
            return results

        return work

    def finish(self, context, results):
        arm = self._arm
        coll = bpy.data.collections.new(f"{arm.name}_refined")
        context.scene.collection.children.link(coll)
        for f, m in results:
            me = bpy.data.meshes.new(f"{arm.name}_refined_{f:04d}")
            bodies.fill_mesh(me, m.vertices, m.faces)
            obj = bpy.data.objects.new(me.name, me)
            coll.objects.link(obj)
            obj.matrix_world = arm.matrix_world
            if len(results) > 1:  # a mesh sequence: each mesh visible on its own frame only
                for frame, hidden in ((f - 1, True), (f, False), (f + 1, True)):
                    obj.hide_viewport = obj.hide_render = hidden
                    obj.keyframe_insert("hide_viewport", frame=frame)
                    obj.keyframe_insert("hide_render", frame=frame)
        self.report({"INFO"}, f"Refined {len(results)} frame(s) of {arm.name} into {coll.name}")
        return {"FINISHED"}


class LATENTHUMAN_OT_export_codes(NpzFileOperator, bpy.types.Operator):
    """Write the active body's codes (and current pose) to a .npz code file"""

    bl_idname = "latenthuman.export_codes"
    bl_label = "Export Codes"
    bl_options = {"REGISTER"}

    @guarded
    def execute(self, context):
        arm = bodies.require_active_body(context)
        path = self.output_path()
        codes = bodies.codes_of(arm)
        codes.theta, codes.root = (v.astype(np.float32) for v in bodies.read_theta(arm))
        save_codes(path, codes)
        self.report({"INFO"}, f"Wrote the codes of {arm.name} to {path}")
        return {"FINISHED"}


class LATENTHUMAN_OT_import_codes(NpzFileOperator, bpy.types.Operator):
    """Apply a .npz code file to the active body (shape and pose), or add a new body from it"""

    bl_idname = "latenthuman.import_codes"
    bl_label = "Import Codes"
    bl_options = {"REGISTER", "UNDO"}

    resolution: IntProperty(name="Resolution", default=128, min=16, max=1024)  # type: ignore[valid-type]
    body_mesh: EnumProperty(name="Body Mesh", items=bodies.TOPOLOGIES, default="TEMPLATE")  # type: ignore[valid-type]

    @guarded
    def execute(self, context):
        bundle = get_bundle(context)
        codes = load_codes(bpy.path.abspath(self.filepath), bundle.sdf.cfg.shape_dim)
        mesh = canonical_mesh(bundle, codes, self.resolution, self.body_mesh)
        arm = context.active_object
        if bodies.is_body(arm):
            bodies.rebuild_body(context, arm, codes, mesh.vertices, mesh.faces, mesh.weights, mesh.uvs)
            verb = "Applied"
        else:
            arm = bodies.create_body(context, "Body", codes, mesh.vertices, mesh.faces, mesh.weights,
                                     uvs=mesh.uvs)
            context.view_layer.objects.active = arm
            verb = "Added"
        if codes.theta is not None:
            bodies.write_theta(arm, codes.theta, codes.root)
        self.report({"INFO"}, f"{verb} {self.filepath} to {arm.name}")
        return {"FINISHED"}


class LATENTHUMAN_OT_add_shape_keys(bpy.types.Operator):
    """Add the other selected bodies' shapes (or a code file's) to the active template body as shape keys, so that a
    shape interpolation plays in the viewport and exports"""

    bl_idname = "latenthuman.add_shape_keys"
    bl_label = "Add Shape Keys"
    bl_options = {"REGISTER", "UNDO"}

    filepath: StringProperty(name="Code File", subtype="FILE_PATH",  # type: ignore[valid-type]
                             description="A .npz code file to add as a key as well (optional)")

    @guarded
    def execute(self, context):
        from ..core.model.template import shipped_template

        arm = bodies.require_active_body(context, "to add shape keys to")
        mesh_obj = bodies.body_mesh(arm)
        template = shipped_template()
        if mesh_obj is None or not bodies.same_topology(mesh_obj.data, template.vertices, template.faces):
            raise UserInputError(f"{arm.name} is not on the body template (Body Mesh: Template): shape keys need "
                                 "the same vertices in every shape; make it again with Body Mesh set to Template")
        bundle = get_bundle(context)
        sources = [(o.name, bodies.codes_of(o)) for o in selected_bodies(context) if o != arm]
        if self.filepath:
            path = bpy.path.abspath(self.filepath)
            sources.append((bpy.path.display_name_from_filepath(path), load_codes(path, bundle.sdf.cfg.shape_dim)))
        if not sources:
            raise UserInputError("select the bodies whose shapes to add (and make the one to receive them active), "
                                 "or give a code file")
        begin_progress(context)
        keys = []
        for i, (_, codes) in enumerate(sources):  # everything computed before the mesh is touched
            keys.append(canonical_mesh(bundle, codes, 0, "TEMPLATE").vertices)
            progress(context, (i + 1) / (len(sources) + 1))
        me = mesh_obj.data
        if me.shape_keys is None:
            mesh_obj.shape_key_add(name="Basis", from_mix=False)
        for (name, _), verts in zip(sources, keys, strict=True):
            kb = mesh_obj.shape_key_add(name=name, from_mix=False)
            kb.data.foreach_set("co", np.asarray(verts, dtype=np.float32).reshape(-1))
        me.update()
        self.report({"INFO"}, f"Added {len(sources)} shape key(s) to {arm.name}: {', '.join(n for n, _ in sources)}; "
                              "the skeleton stays the active body's")
        return {"FINISHED"}


CLASSES = (LATENTHUMAN_OT_add_body, LATENTHUMAN_OT_swap_shape, LATENTHUMAN_OT_refine_pose,
           LATENTHUMAN_OT_export_codes, LATENTHUMAN_OT_import_codes, LATENTHUMAN_OT_add_shape_keys)
