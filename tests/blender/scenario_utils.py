"""Helpers of the headless scenario scripts (run as subprocesses; this folder is on their path)
and of the tests that run them."""

import pathlib
import subprocess
import sys

EXTENSION = "bl_ext.user_default.latenthuman"


def install_extension(zip_path: str):
    """Install and enable the extension zip in a fresh user folder of this bpy process: (bpy, a
    function importing one of the extension's modules by its name inside the package, e.g.
    ``"blender.bodies"``)."""
    import importlib
    import os
    import tempfile

    os.environ["BLENDER_USER_RESOURCES"] = tempfile.mkdtemp(prefix="lh_blender_user_")
    import bpy

    bpy.ops.extensions.package_install_files(filepath=os.path.abspath(zip_path), repo="user_default",
                                             enable_on_install=True)
    return bpy, lambda name: importlib.import_module(f"{EXTENSION}.{name}")


def snapshot(bpy) -> dict:
    """The names of the data-blocks an operator could leave behind."""
    return {c: sorted(b.name for b in getattr(bpy.data, c)) for c in ("objects", "meshes", "armatures", "actions",
                                                                          "collections")}


def refused(op, **kw) -> str:
    """Run an operator that must fail: its report becomes a RuntimeError in background mode."""
    try:
        result = op(**kw)
    except RuntimeError as exc:
        message = str(exc).strip()
        return "ERROR: " + (message[len("Error: "):] if message.startswith("Error: ") else message)
    return "RETURNED " + ",".join(sorted(result))


def run_scenario(script: pathlib.Path, *args, timeout: int) -> tuple[dict, str]:
    """Run a scenario script (``script ARGS...``) in its own bpy process: (its RESULT line as a
    dict, everything it printed)."""
    import json

    r = subprocess.run([sys.executable, str(script), *map(str, args)], capture_output=True, text=True, timeout=timeout)
    line = [ln for ln in r.stdout.splitlines() if ln.startswith("RESULT ")]
    assert r.returncode == 0 and line, r.stdout[-3000:] + r.stderr[-3000:]
    return json.loads(line[0][len("RESULT "):]), r.stdout + r.stderr
