"""The built extension validates with Blender's own tool, installs into headless bpy, registers
its operators, panels, properties and handlers, and unregisters all of them when disabled."""

import pathlib

import pytest
from scenario_utils import run_scenario

pytestmark = pytest.mark.blender

HERE = pathlib.Path(__file__).parent


def test_zip_excludes_tests_and_caches(extension_zip):
    import zipfile

    names = zipfile.ZipFile(extension_zip).namelist()
    assert "blender_manifest.toml" in names and "__init__.py" in names
    assert not [n for n in names if n.startswith(("tests/", ".venv/", ".git/", "dist/", "runs/", "out/"))]
    assert not [n for n in names if "__pycache__" in n or n.endswith(".pyc")]


def test_install_enable_disable_leaves_nothing(extension_zip):
    r, _ = run_scenario(HERE / "install_check.py", extension_zip, timeout=300)
    assert r["install_result"] == ["FINISHED"]
    assert r["enabled"], "the extension did not enable on install"
    during = r["during"]
    assert "check_dependencies" in during["operators"]
    assert {"LATENTHUMAN_PT_main", "LATENTHUMAN_PT_body", "LATENTHUMAN_PT_fit",
            "LATENTHUMAN_PT_pose_motion"} <= set(during["panels"])
    assert during["scene_property"] and during["object_property"]
    assert any(h.endswith("on_load_post") for h in during["handlers"])
    assert r["operator_result"] == ["FINISHED"]
    assert r["disabled"]
    # nothing left registered once disabled, and nothing was there before
    assert r["after"] == r["before"]
    assert r["after"]["operators"] == [] and r["after"]["panels"] == [] and r["after"]["handlers"] == []


def test_in_a_stock_blender_the_addon_loads_and_says_what_is_missing(extension_zip):
    """A zip from ``make extension`` in a Blender without torch, scipy, scikit-image or trimesh."""
    r, output = run_scenario(HERE / "no_torch_check.py", extension_zip, "torch,scipy,skimage,trimesh", timeout=300)
    assert r["install"] == ["FINISHED"] and r["enabled"]
    assert "LATENTHUMAN_PT_main" in r["panels"]
    # only the dependency check is registered; model operators refuse by not existing
    assert r["operators"] == ["check_dependencies", "install_dependencies"], r["operators"]
    assert r["imported"] == [], r["imported"]
    # the dependency check reports (a warning in the status bar; printed in background mode)
    missing = next(line for line in output.splitlines() if "Missing: " in line)
    for requirement in ("torch (torch==2.13.0)", "scipy (scipy>=1.11)", "skimage (scikit-image>=0.22)",
                        "trimesh (trimesh>=4.0)"):
        assert requirement in missing, missing
    # Install Dependencies: refused without online access or a wheels folder ...
    assert "online access" in r["offline"], r["offline"]
    # ... and from a folder of wheels it installs into the extension's own user folder
    assert r["installed"] == ["FINISHED"]
    assert r["probe_path"].startswith(r["user_dir"]) and "site-packages" in r["probe_path"], r["probe_path"]
