"""``latenthuman.check_dependencies`` and ``latenthuman.install_dependencies``: which Python
packages the add-on can import, and installing the pinned ones into the extension's own user
folder (no terminal needed; online only when Blender allows it, or from a folder of wheels)."""

from __future__ import annotations

import importlib
import subprocess
import sys

import bpy
from bpy.props import StringProperty

from ..core.dependencies import dependency_report, install_command, missing
from ..core.errors import UserInputError
from ..core.progress import Cancelled, notify
from .common import WorkerOperator, guarded


class LATENTHUMAN_OT_check_dependencies(bpy.types.Operator):
    """Check which Python packages LatentHuman needs are importable in Blender's Python"""

    bl_idname = "latenthuman.check_dependencies"
    bl_label = "Check Dependencies"
    bl_options = {"REGISTER"}

    @guarded
    def execute(self, context: bpy.types.Context) -> set[str]:
        importlib.invalidate_caches()
        report = dependency_report()
        lacking = [f"{n} ({i['requirement']})" for n, i in report.items() if not i["version"]]
        if lacking:
            self.report({"WARNING"}, "Missing: " + ", ".join(lacking) + " - use Install Dependencies in the preferences")
        else:
            found = ", ".join(f"{n} {i['version']}" for n, i in report.items())
            self.report({"INFO"}, f"All dependencies found: {found}")
        return {"FINISHED"}


class LATENTHUMAN_OT_install_dependencies(WorkerOperator, bpy.types.Operator):
    """Install the Python packages LatentHuman needs (torch CPU, scipy, scikit-image, trimesh, roma, safetensors)
    into the extension's own folder"""

    bl_idname = "latenthuman.install_dependencies"
    bl_label = "Install Dependencies"
    bl_options = {"REGISTER"}
    busy_label = "installing dependencies"

    requirements: StringProperty(  # type: ignore[valid-type]
        name="Requirements", description="Space-separated requirements (default: the pinned set)", options={"HIDDEN"})
    wheels_dir: StringProperty(  # type: ignore[valid-type]
        name="Wheels Folder", description="Install from this folder of wheels, without network", subtype="DIR_PATH")

    def prepare(self, context):
        from ..blender.extension import get_preferences, user_folder

        prefs = get_preferences(context)
        wheels = bpy.path.abspath(self.wheels_dir or (prefs.wheels_dir if prefs else ""))
        if not wheels and not bpy.app.online_access:
            raise UserInputError("Blender does not allow online access: enable it in Preferences > System > Network, "
                                 "or give a folder of wheels")
        target = user_folder(create=True)
        if target is None:
            raise UserInputError("installing needs LatentHuman installed as an extension")
        reqs = self.requirements.split() if self.requirements else None
        cmd = install_command(sys.executable, target, reqs, wheels_dir=wheels or None)
        self._target = target
        n = max(1, len(reqs) if reqs else len(missing()))

        def work(progress):
            notify(progress, 2, 100, "starting pip")
            proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
            seen, tail = 0, []
            for line in proc.stdout:
                tail = (tail + [line.rstrip()])[-20:]
                if line.startswith(("Collecting", "Processing", "Downloading")):
                    seen += 1
                if progress(int(1000 * min(0.95, 0.05 + 0.9 * seen / (3 * n))), 1000, line.strip()[:60]):
                    proc.kill()
                    raise Cancelled("installing cancelled")
            if proc.wait() != 0:
                last = next((t for t in reversed(tail) if "ERROR" in t), tail[-1] if tail else "no output")
                raise UserInputError(f"pip failed: {last.strip()}")
            return target

        return work

    def finish(self, context, target):
        from ..blender.extension import dependencies_installed

        added, lacking = dependencies_installed()
        if lacking:
            self.report({"WARNING"}, f"Installed into {target}, but still missing: {', '.join(lacking)}")
        else:
            self.report({"INFO"}, f"Dependencies installed into {target}; {added} tools enabled")
        return {"FINISHED"}


CLASSES: tuple[type, ...] = (LATENTHUMAN_OT_check_dependencies, LATENTHUMAN_OT_install_dependencies)
