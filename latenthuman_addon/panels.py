"""The N-panel tab "LatentHuman" with sub-panels Body, Fit, and Pose & Motion."""

from __future__ import annotations

import bpy

from ..core.dependencies import missing


def _has(operator: str) -> bool:
    """Whether a model operator is registered (they are not when torch is missing)."""
    return hasattr(bpy.types, f"LATENTHUMAN_OT_{operator}")


def _active_body(context: bpy.types.Context):
    obj = context.active_object
    if obj is not None and obj.type == "ARMATURE" and obj.latenthuman.is_body:
        return obj
    return None


class LATENTHUMAN_PT_main(bpy.types.Panel):
    bl_label = "LatentHuman"
    bl_idname = "LATENTHUMAN_PT_main"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "LatentHuman"

    def draw(self, context: bpy.types.Context) -> None:
        layout = self.layout
        lacking = missing()
        if lacking:
            box = layout.box()
            box.alert = True
            box.label(text="Missing: " + ", ".join(lacking), icon="ERROR")
            row = box.row()
            row.operator("latenthuman.install_dependencies", icon="IMPORT")
            row.operator("latenthuman.check_dependencies", text="", icon="FILE_REFRESH")
        body = _active_body(context)
        layout.label(text=f"Active body: {body.name}" if body else "No body selected", icon="ARMATURE_DATA")


class _SubPanel:
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "LatentHuman"
    bl_parent_id = "LATENTHUMAN_PT_main"


class LATENTHUMAN_PT_body(_SubPanel, bpy.types.Panel):
    bl_label = "Body"
    bl_idname = "LATENTHUMAN_PT_body"

    def draw(self, context: bpy.types.Context) -> None:
        settings = context.scene.latenthuman
        col = self.layout.column()
        col.prop(settings, "shape_source")
        col.prop(settings, "body_mesh")
        if settings.body_mesh == "MARCHING_CUBES":
            col.prop(settings, "resolution")
        if _has("add_body"):
            op = col.operator("latenthuman.add_body", icon="OUTLINER_OB_ARMATURE")
            op.source = settings.shape_source
            op.resolution = settings.resolution
            op.body_mesh = settings.body_mesh
            row = col.row(align=True)
            op = row.operator("latenthuman.swap_shape", icon="UV_SYNC_SELECT")
            op.resolution, op.body_mesh = settings.resolution, settings.body_mesh
            row.operator("latenthuman.add_shape_keys", icon="SHAPEKEY_DATA")
            row = col.row(align=True)
            row.operator("latenthuman.set_shape", text="Set Shape (height, weight, age ...)", icon="MOD_SIMPLEDEFORM")
            row.operator("latenthuman.shape_components", text="Shape 1..8", icon="MOD_LATTICE")
            row = col.row(align=True)
            op = row.operator("latenthuman.import_codes", icon="IMPORT")
            op.resolution, op.body_mesh = settings.resolution, settings.body_mesh
            row.operator("latenthuman.export_codes", icon="EXPORT")
        body = _active_body(context)
        if body is not None:
            col.label(text=f"Shape: {body.latenthuman.source or 'unknown'}")
            _draw_estimate(col, context, body)
            if "latenthuman_fit_d_s2m_median_m" in body:
                text = f"Fit: scan to body {1000 * body['latenthuman_fit_d_s2m_median_m']:.1f} mm"
                if "latenthuman_fit_d_m2s_median_m" in body:
                    text += f", body to scan {1000 * body['latenthuman_fit_d_m2s_median_m']:.1f} mm"
                col.label(text=text, icon="ERROR" if body.get("latenthuman_fit_poor") else "CHECKMARK")


def _draw_estimate(col, context, body) -> None:
    """The body in semantic terms: height and weight measured on its rest mesh, age and gender estimated."""
    if not _has("set_shape"):
        return
    try:
        from ..blender.shape_controls import describe, phenotype_map

        d = describe(body, phenotype_map(context))
    except Exception:  # no map for this model, or a body without codes: nothing to show
        return
    if "height_m" in d:
        col.label(text=f"About {100 * d['height_m']:.0f} cm, {d['mass_kg']:.0f} kg, {d['age_years']:.0f} years, "
                       f"gender {d['gender']:.2f}", icon="INFO")


class LATENTHUMAN_PT_fit(_SubPanel, bpy.types.Panel):
    bl_label = "Fit"
    bl_idname = "LATENTHUMAN_PT_fit"

    def draw(self, context: bpy.types.Context) -> None:
        col = self.layout.column()
        col.label(text="Select the scan (mesh or point cloud)")
        col.prop(context.scene.latenthuman, "heat_map")
        if _has("fit_scan"):
            op = col.operator("latenthuman.fit_scan", icon="MOD_SHRINKWRAP")
            op.heat_map = context.scene.latenthuman.heat_map
            op.body_mesh = context.scene.latenthuman.body_mesh


class LATENTHUMAN_PT_pose_motion(_SubPanel, bpy.types.Panel):
    bl_label = "Pose & Motion"
    bl_idname = "LATENTHUMAN_PT_pose_motion"

    def draw(self, context: bpy.types.Context) -> None:
        body = _active_body(context)
        col = self.layout.column()
        col.label(text="Bone rotations are SMPL pose parameters")
        if body is None:
            col.label(text="Select a LatentHuman body", icon="INFO")
            return
        if _has("refine_pose"):
            col.operator("latenthuman.refine_pose", icon="MESH_DATA")
            row = col.row(align=True)
            row.operator("latenthuman.import_smpl_motion", text="Import .npz", icon="IMPORT")
            row.operator("latenthuman.export_smpl_motion", text="Export .npz", icon="EXPORT")


class LATENTHUMAN_PT_track_retarget(_SubPanel, bpy.types.Panel):
    bl_label = "Track & Retarget"
    bl_idname = "LATENTHUMAN_PT_track_retarget"

    def draw(self, context: bpy.types.Context) -> None:
        col = self.layout.column()
        if not _has("retarget"):
            col.label(text="Needs the dependencies above", icon="INFO")
            return
        if _active_body(context) is not None:
            op = col.operator("latenthuman.track_sequence", text="Track Folder of Clouds", icon="TRACKING")
            op.frames_from = "FOLDER"
            op = col.operator("latenthuman.track_sequence", text="Track Selected Objects", icon="TRACKING")
            op.frames_from = "OBJECTS"
            op = col.operator("latenthuman.track_sequence", text="Track Mocap Markers", icon="TRACKING")
            op.frames_from = "MARKERS"
        col.separator()
        col.label(text="Active: target rig; selected: source(s)")
        col.operator("latenthuman.retarget", icon="ACTION_TWEAK")
        col.operator("latenthuman.retarget_folder", text="Retarget Clips Folder...", icon="FILE_FOLDER")


class LATENTHUMAN_PT_bone_map(_SubPanel, bpy.types.Panel):
    bl_label = "Bone Map"
    bl_idname = "LATENTHUMAN_PT_bone_map"
    bl_parent_id = "LATENTHUMAN_PT_track_retarget"
    bl_options = {"DEFAULT_CLOSED"}

    @classmethod
    def poll(cls, context):
        obj = context.active_object
        return obj is not None and obj.type == "ARMATURE" and _has("auto_map_bones")

    def draw(self, context: bpy.types.Context) -> None:
        obj = context.active_object
        col = self.layout.column(align=True)
        row = col.row(align=True)
        row.operator("latenthuman.auto_map_bones", icon="AUTO")
        row.operator("latenthuman.load_bone_map", text="", icon="IMPORT")
        row.operator("latenthuman.save_bone_map", text="", icon="EXPORT")
        if not len(obj.latenthuman.bone_map):
            col.label(text="Automatic (press Auto Map to edit)", icon="INFO")
        for item in obj.latenthuman.bone_map:
            col.prop_search(item, "bone", obj.data, "bones", text=item.joint)


CLASSES: tuple[type, ...] = (
    LATENTHUMAN_PT_main,
    LATENTHUMAN_PT_body,
    LATENTHUMAN_PT_fit,
    LATENTHUMAN_PT_pose_motion,
    LATENTHUMAN_PT_track_retarget,
    LATENTHUMAN_PT_bone_map,
)
