"""Add-on preferences: checkpoint path, CPU threads, and the dependency status."""

from __future__ import annotations

import bpy
from bpy.props import IntProperty, StringProperty

from ..blender.extension import ADDON_PACKAGE
from ..core.dependencies import dependency_report


class LatentHumanPreferences(bpy.types.AddonPreferences):
    bl_idname = ADDON_PACKAGE

    checkpoint_path: StringProperty(  # type: ignore[valid-type]
        name="Checkpoint",
        description="Model checkpoint (.safetensors); empty uses the one shipped with the extension",
        subtype="FILE_PATH",
    )
    cpu_threads: IntProperty(  # type: ignore[valid-type]
        name="CPU Threads",
        description="CPU threads for fitting, tracking and extraction (0 = automatic: the cores other programs "
                    "leave free, one kept for Blender itself)",
        default=0,
        min=0,
        max=256,
    )

    wheels_dir: StringProperty(  # type: ignore[valid-type]
        name="Wheels Folder",
        description="Install dependencies from this folder of wheels instead of the internet (studios, offline)",
        subtype="DIR_PATH",
    )

    def draw(self, context: bpy.types.Context) -> None:
        layout = self.layout
        layout.prop(self, "checkpoint_path")
        layout.prop(self, "cpu_threads")
        box = layout.box()
        box.label(text="Python dependencies")
        for name, info in dependency_report().items():
            row = box.row()
            if info["version"]:
                row.label(text=f"{name} {info['version']}", icon="CHECKMARK")
            else:
                row.label(text=f"{name}: missing - {info['requirement']}", icon="ERROR")
        row = box.row()
        row.operator("latenthuman.check_dependencies", icon="FILE_REFRESH")
        row.operator("latenthuman.install_dependencies", icon="IMPORT")
        box.prop(self, "wheels_dir")
        if not bpy.app.online_access and not self.wheels_dir:
            box.label(text="Online access is off (Preferences > System > Network): give a wheels folder", icon="INFO")


CLASSES: tuple[type, ...] = (LatentHumanPreferences,)
