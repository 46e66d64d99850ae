"""Fixtures of the headless Blender tests: the extension zip built by Blender's own tool, once a run."""

import pathlib
import subprocess
import sys

import pytest


def _blender_ext() -> pathlib.Path:
    import sysconfig

    bpy_dir = pathlib.Path(sysconfig.get_paths()["platlib"]) / "bpy"
    found = sorted(bpy_dir.glob("*/scripts/addons_core/bl_pkg/cli/blender_ext.py"))
    assert found, "Blender's extension tool is not in this bpy"
    return found[-1]


@pytest.fixture(scope="session")
def extension_zip(repo_root, tmp_path_factory) -> pathlib.Path:
    out = tmp_path_factory.mktemp("dist") / "latenthuman.zip"
    tool = _blender_ext()
    v = subprocess.run([sys.executable, tool, "validate", str(repo_root)], capture_output=True, text=True)
    assert v.returncode == 0, v.stdout + v.stderr
    b = subprocess.run(
        [sys.executable, tool, "build", "--source-dir", str(repo_root), "--output-filepath", str(out)],
        capture_output=True, text=True,
    )
    assert b.returncode == 0, b.stdout + b.stderr
    return out
