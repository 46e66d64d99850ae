"""``latenthuman.check_dependencies``: report which Python packages the add-on can import."""

from __future__ import annotations

import importlib

import bpy

from ..core.dependencies import dependency_report


class LATENTHUMAN_OT_check_dependencies(bpy.types.Operator):
    """Check which Python packages LatentHuman needs are importable in Blender's Python"""

    bl_idname = "latenthuman.check_dependencies"
    bl_label = "Check Dependencies"
    bl_options = {"REGISTER"}

    def execute(self, context: bpy.types.Context) -> set[str]:
        importlib.invalidate_caches()
        report = dependency_report()
        lacking = [f"{n} ({i['requirement']})" for n, i in report.items() if not i["version"]]
        if lacking:
            self.report({"WARNING"}, "Missing: " + ", ".join(lacking))
        else:
            found = ", ".join(f"{n} {i['version']}" for n, i in report.items())
            self.report({"INFO"}, f"All dependencies found: {found}")
        return {"FINISHED"}


CLASSES: tuple[type, ...] = (LATENTHUMAN_OT_check_dependencies,)
