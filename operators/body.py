"""Body operators: Add Body, Swap Shape, Set Shape (height, weight, age ...), Shape Components (Shape 1..8), Refine
Pose, Import/Export Codes."""

from __future__ import annotations

import time

import bpy
import numpy as np
from bpy.props import BoolProperty, EnumProperty, FloatProperty, IntProperty, StringProperty

from ..blender import bodies
from ..blender.bodies import canonical_mesh
from ..blender.body_edits import add_body, apply_shapes, codes_from_source, reshape, shape_plan
from ..blender.model_cache import checkpoint_file_id, get_bundle
from ..core.errors import UserInputError
from ..core.io.codes import BodyCodes, load_codes, save_codes
from ..core.progress import notify
from .common import NpzFileOperator, WorkerOperator, begin_progress, guarded, progress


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
        arm, mesh = add_body(context, bundle, codes, self.name, self.resolution, self.body_mesh,
                             lambda f: progress(context, f))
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
        mode, plan = shape_plan(chosen, active, self.mode)
        bundle = get_bundle(context)
        begin_progress(context)
        apply_shapes(context, bundle, plan, self.resolution, self.body_mesh, lambda f: progress(context, f))
        names = ", ".join(o.name for o, _ in plan)
        self.report({"INFO"}, f"{'Exchanged shapes of' if mode == 'EXCHANGE' else 'Copied the shape to'} {names}")
        return {"FINISHED"}


class LATENTHUMAN_OT_refine_pose(WorkerOperator, bpy.types.Operator):
    """Move the body's own vertices onto its SDF at the current pose (the pose-dependent shape) as a shape key;
    over a frame range, one key per frame, each on its own frame. The mesh is never replaced"""

    bl_idname = "latenthuman.refine_pose"
    bl_label = "Refine Pose"
    bl_options = {"REGISTER", "UNDO"}
    busy_label = "refining"

    frame_start: IntProperty(name="Start", default=-1, description="-1: the current frame only")  # type: ignore[valid-type]
    frame_end: IntProperty(name="End", default=-1)  # type: ignore[valid-type]

    def prepare(self, context):
        from ..core.model.mesh_projection import mesh_neighbours
        from ..core.model.template import pose_template

        arm = bodies.require_active_body(context)
        mesh_obj = bodies.body_mesh(arm)
        if mesh_obj is None:
            raise UserInputError(f"{arm.name} has no body mesh to refine; make it again with Swap Shape or Add Body")
        bundle = get_bundle(context)
        codes = bodies.codes_of(arm)
        scene = context.scene
        frames = [scene.frame_current] if self.frame_start < 0 else list(range(self.frame_start, self.frame_end + 1))
        if not frames:
            raise UserInputError(f"empty frame range {self.frame_start}..{self.frame_end}")
        rest, faces = bodies.rest_geometry(mesh_obj.data)
        weights = bodies.read_weights(mesh_obj)
        # the poses and the rig's own bone matrices are read here, on the main thread (the worker
        # only computes): the keys are made for what the Armature modifier does, exactly
        current = scene.frame_current
        poses = []
        try:
            for f in frames:
                scene.frame_set(f)
                poses.append((f, *bodies.read_theta(arm), bodies.bone_transforms(arm)))
        finally:
            scene.frame_set(current)
        self._arm, self._mesh, self._single = arm, mesh_obj, self.frame_start < 0

        def work(progress):
            neighbours = mesh_neighbours(faces, len(rest))
            results = []
            for i, (f, theta, root, transforms) in enumerate(poses):
                results.append((f, pose_template(bundle.sdf, codes.shape_code, codes.joints, theta, root, rest, weights,
                                                 faces, transforms, neighbours)))
                notify(progress, i + 1, len(poses), f"frame {f}")
            return results

        return work

    def finish(self, context, results):
        arm, mesh_obj = self._arm, self._mesh
        keyed = not self._single or bool(arm.animation_data and arm.animation_data.action)
        names = bodies.add_pose_keys(mesh_obj, [(f, r.corrective) for f, r in results], keyed)
        worst = max(r.fit.sdf_abs_p99_m for _, r in results)
        median = float(np.median([r.fit.sdf_abs_median_m for _, r in results]))
        self.report({"INFO"}, f"Refined {len(results)} frame(s) of {arm.name} as shape key(s) "
                              f"{names[0]}{'' if len(names) == 1 else ' .. ' + names[-1]} "
                              f"({'each on its own frame' if keyed else 'on'}; same {len(mesh_obj.data.vertices)} "
                              f"vertices): |SDF| median {1000 * median:.2f} mm, 99 % {1000 * worst:.1f} mm")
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
    semantic: BoolProperty(name="Height and Weight", default=False,  # type: ignore[valid-type]
                           description="Also keys that make the body 10 cm taller and 10 kg heavier (morph targets "
                                       "an animator or a game engine can drive; the skeleton does not follow)")
    components: BoolProperty(name="Shape 1..8", default=False,  # type: ignore[valid-type]
                             description="Also a key per shape component: the body one standard deviation further "
                                         "along each of the eight leading principal directions (the skeleton does "
                                         "not follow)")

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
        if not sources and not self.semantic and not self.components:
            raise UserInputError("select the bodies whose shapes to add (and make the one to receive them active), "
                                 "give a code file, or tick Height and Weight or Shape 1..8")
        begin_progress(context)
        keys = []
        for i, (_, codes) in enumerate(sources):  # everything computed before the mesh is touched
            keys.append(canonical_mesh(bundle, codes, 0, "TEMPLATE").vertices)
            progress(context, (i + 1) / (len(sources) + 2))
        if self.semantic:
            for name, verts in semantic_keys(context, arm, mesh_obj):
                sources.append((name, None))
                keys.append(verts)
        if self.components:
            for name, verts in component_keys(context, arm, mesh_obj):
                sources.append((name, None))
                keys.append(verts)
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


def semantic_keys(context, arm, mesh_obj) -> list[tuple[str, np.ndarray]]:
    """("Height +10 cm", vertices), ("Weight +10 kg", vertices): the body's rest vertices moved by what the
    semantic map changes between the body's own values and those values 10 cm taller / 10 kg heavier."""
    from ..blender.shape_controls import describe, phenotype_map
    from ..core.model.phenotypes import ShapeRequest

    pmap = phenotype_map(context)
    bundle = get_bundle(context)
    now = describe(arm, pmap)
    rest, _ = bodies.rest_geometry(mesh_obj.data)
    values = {k: now[k] for k in ("gender", "muscle", "proportions")}

    def template_vertices(height_m: float, mass_kg: float) -> np.ndarray:
        ans = pmap.solve(ShapeRequest(values=values, height_m=height_m, mass_kg=mass_kg, age_years=now["age_years"]))
        return canonical_mesh(bundle, BodyCodes(ans.code, ans.joints), 0, "TEMPLATE").vertices

    base = template_vertices(now["height_m"], now["mass_kg"])
    return [(name, rest + template_vertices(now["height_m"] + dh, now["mass_kg"] + dm) - base)
            for name, dh, dm in (("Height +10 cm", 0.10, 0.0), ("Weight +10 kg", 0.0, 10.0))]


def component_keys(context, arm, mesh_obj) -> list[tuple[str, np.ndarray]]:
    """("Shape k +1", vertices) for the eight leading shape components: the body's rest vertices moved by what the
    body template changes between the body's shape and that shape one standard deviation further along k."""
    from ..core.model.shape_components import COMPONENTS, component_values, with_components
    from ..core.model.template import shipped_template, template_body

    bundle = get_bundle(context)
    template = shipped_template()
    codes = bodies.codes_of(arm)
    rest, _ = bodies.rest_geometry(mesh_obj.data)
    base = template_body(bundle, codes.shape_code, codes.joints, template).vertices
    now = component_values(bundle, codes.shape_code, template)
    out = []
    for k in range(COMPONENTS):
        moved = with_components(bundle, codes.shape_code, codes.joints, {k: now[k] + 1.0}, template)
        verts = template_body(bundle, moved.code, moved.joints, template, previous=(base, codes.shape_code,
                                                                                    codes.joints)).vertices
        out.append((f"Shape {k + 1} +1", rest + verts - base))
        progress(context, (k + 1) / COMPONENTS)
    return out


class LATENTHUMAN_OT_set_shape(bpy.types.Operator):
    """Shape the active body by height, weight, age, gender, muscle and proportions (learnt from the model's
    training people); its pose, animation, UVs, materials and groups stay. Change the values in the
    operator's panel (F9) and the body follows"""

    bl_idname = "latenthuman.set_shape"
    bl_label = "Set Shape"
    bl_options = {"REGISTER", "UNDO"}

    height_cm: FloatProperty(name="Height (cm)", default=170.0, min=100.0, max=230.0, step=50, precision=1)  # type: ignore[valid-type]
    weight_kg: FloatProperty(name="Weight (kg)", default=70.0, min=30.0, max=200.0, step=50, precision=1)  # type: ignore[valid-type]
    age_years: FloatProperty(name="Age (years)", default=35.0, min=18.0, max=90.0, step=100, precision=0)  # type: ignore[valid-type]
    gender: FloatProperty(name="Gender (0 female, 1 male)", default=0.5, min=0.0, max=1.0, subtype="FACTOR")  # type: ignore[valid-type]
    muscle: FloatProperty(name="Muscle", default=0.5, min=0.0, max=1.0, subtype="FACTOR")  # type: ignore[valid-type]
    proportions: FloatProperty(name="Proportions", default=0.5, min=0.0, max=1.0, subtype="FACTOR")  # type: ignore[valid-type]

    def invoke(self, context, event):
        """Start from what the active body is (its measured height and weight, its estimated values)."""
        from ..blender.shape_controls import describe, phenotype_map

        try:
            arm = bodies.require_active_body(context, "to shape")
            now = describe(arm, phenotype_map(context))
        except (UserInputError, OSError, ValueError) as exc:
            self.report({"ERROR"}, str(exc).splitlines()[0])
            return {"CANCELLED"}
        self.height_cm, self.weight_kg = 100 * now["height_m"], now["mass_kg"]
        self.age_years, self.gender = now["age_years"], now["gender"]
        self.muscle, self.proportions = now["muscle"], now["proportions"]
        return self.execute(context)

    @guarded
    def execute(self, context):
        from ..blender.shape_controls import phenotype_map
        from ..core.model.phenotypes import ShapeRequest

        arm = bodies.require_active_body(context, "to shape")
        bundle = get_bundle(context)
        ans = phenotype_map(context).solve(ShapeRequest(
            values={"gender": self.gender, "muscle": self.muscle, "proportions": self.proportions},
            height_m=self.height_cm / 100, mass_kg=self.weight_kg, age_years=self.age_years))
        codes = BodyCodes(ans.code, ans.joints, source="phenotype:" + ",".join(
            f"{k}={v:.3f}" for k, v in ans.phenotype.items()), checkpoint=checkpoint_file_id(bundle)).validate()
        reshape(context, arm, codes)
        text = f"Shaped {arm.name}: {100 * ans.predicted_height_m:.0f} cm, {ans.predicted_mass_kg:.0f} kg"
        if ans.clamped:
            self.report({"WARNING"}, text + "; " + "; ".join(ans.clamped) + " (kept to the training range)")
        else:
            self.report({"INFO"}, text)
        return {"FINISHED"}


def _component(k: int):
    return FloatProperty(name=f"Shape {k}", default=0.0, min=-3.0, max=3.0, soft_min=-3.0, soft_max=3.0, step=10,
                         description=f"The body along the training people's principal direction {k} of shape "
                                     "(standard deviations)")


class LATENTHUMAN_OT_shape_components(bpy.types.Operator):
    """Shape the active body along the leading principal directions of the training people's shapes (Shape 1 is
    the direction they differ along most); its pose, animation, UVs, materials and groups stay. Change the values
    in the operator's panel (F9) and the body follows"""

    bl_idname = "latenthuman.shape_components"
    bl_label = "Shape Components"
    bl_options = {"REGISTER", "UNDO"}

    shape_1: _component(1)  # type: ignore[valid-type]
    shape_2: _component(2)  # type: ignore[valid-type]
    shape_3: _component(3)  # type: ignore[valid-type]
    shape_4: _component(4)  # type: ignore[valid-type]
    shape_5: _component(5)  # type: ignore[valid-type]
    shape_6: _component(6)  # type: ignore[valid-type]
    shape_7: _component(7)  # type: ignore[valid-type]
    shape_8: _component(8)  # type: ignore[valid-type]

    def invoke(self, context, event):
        """Start from where the active body is along each direction."""
        from ..core.model.shape_components import component_values
        from ..core.model.template import shipped_template

        try:
            arm = bodies.require_active_body(context, "to shape")
            values = component_values(get_bundle(context), bodies.codes_of(arm).shape_code, shipped_template())
        except (UserInputError, OSError, ValueError) as exc:
            self.report({"ERROR"}, str(exc).splitlines()[0])
            return {"CANCELLED"}
        for k, value in enumerate(values):
            setattr(self, f"shape_{k + 1}", float(np.clip(value, -3.0, 3.0)))
        return self.execute(context)

    @guarded
    def execute(self, context):
        from ..core.model.shape_components import COMPONENTS, with_components
        from ..core.model.template import shipped_template

        arm = bodies.require_active_body(context, "to shape")
        bundle = get_bundle(context)
        old = bodies.codes_of(arm)
        values = [getattr(self, f"shape_{k + 1}") for k in range(COMPONENTS)]
        moved = with_components(bundle, old.shape_code, old.joints, values, shipped_template())
        codes = BodyCodes(moved.code, moved.joints, source="components:" + ",".join(f"{v:+.2f}" for v in moved.values),
                          checkpoint=checkpoint_file_id(bundle)).validate()
        reshape(context, arm, codes)
        text = f"Shaped {arm.name} along the shape components: " + ", ".join(f"{v:+.1f}" for v in moved.values)
        warnings = list(moved.clamped)
        if not moved.joints_follow:
            warnings.append("the skeleton kept its joints (the body template was made for another model)")
        self.report({"WARNING"} if warnings else {"INFO"}, text + ("; " + "; ".join(warnings) if warnings else ""))
        return {"FINISHED"}


CLASSES = (LATENTHUMAN_OT_add_body, LATENTHUMAN_OT_swap_shape, LATENTHUMAN_OT_set_shape, LATENTHUMAN_OT_shape_components,
           LATENTHUMAN_OT_refine_pose, LATENTHUMAN_OT_export_codes, LATENTHUMAN_OT_import_codes,
           LATENTHUMAN_OT_add_shape_keys)
