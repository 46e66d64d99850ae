"""Run by test_extension.py: the extension in a stock Blender, whose Python cannot import the
packages named in argv[2] (comma-separated; torch, scipy, scikit-image and trimesh by default).
The add-on must still enable, its panels must register and the dependency check must say
what is missing; the model operators are not registered. Prints one RESULT line."""

import json
import os
import sys
import tempfile

HIDDEN = tuple((sys.argv[2] if len(sys.argv) > 2 else "torch,scipy,skimage,trimesh").split(","))
for _name in HIDDEN:
    sys.modules[_name] = None  # type: ignore[assignment]  (importing it now raises ImportError)
import importlib.util  # noqa: E402

_real_find_spec = importlib.util.find_spec


def _find_spec(name, *args, **kwargs):  # what core.dependencies asks: the hidden ones are "not installed"
    if name.split(".")[0] in HIDDEN:
        return None
    return _real_find_spec(name, *args, **kwargs)


importlib.util.find_spec = _find_spec


def main() -> None:
    os.environ["BLENDER_USER_RESOURCES"] = tempfile.mkdtemp(prefix="lh_blender_user_")
    import bpy

    result = bpy.ops.extensions.package_install_files(filepath=os.path.abspath(sys.argv[1]), repo="user_default",
                                                      enable_on_install=True)
    enabled = "bl_ext.user_default.latenthuman" in bpy.context.preferences.addons
    ops = sorted(o for o in dir(bpy.ops.latenthuman) if not o.startswith("_"))
    panels = sorted(n for n in dir(bpy.types) if n.startswith("LATENTHUMAN_PT_"))
    try:
        bpy.ops.latenthuman.check_dependencies()
        report = "no warning"
    except RuntimeError as exc:
        report = str(exc)
    # "Install Dependencies": refused offline without a wheels folder; from a folder of wheels it
    # installs into the extension's own user folder and the package becomes importable
    try:
        bpy.ops.latenthuman.install_dependencies()
        offline = "ran"
    except RuntimeError as exc:
        offline = str(exc)
    wheels = tempfile.mkdtemp(prefix="lh_wheels_")
    _probe_wheel(wheels)
    installed = sorted(bpy.ops.latenthuman.install_dependencies(requirements="lhprobe==1.0", wheels_dir=wheels))
    import lhprobe

    print("RESULT " + json.dumps({"install": sorted(result), "enabled": enabled, "operators": ops, "panels": panels,
                                  "imported": sorted(n for n in HIDDEN if sys.modules.get(n) is not None),
                                  "report": report, "offline": offline, "installed": installed,
                                  "probe_path": lhprobe.__file__, "user_dir": os.environ["BLENDER_USER_RESOURCES"]}))


def _probe_wheel(folder: str) -> None:
    """A minimal pure-Python wheel, made by hand (no network, no build tools)."""
    import base64
    import hashlib
    import zipfile

    files = {"lhprobe/__init__.py": "VALUE = 42\n",
             "lhprobe-1.0.dist-info/METADATA": "Metadata-Version: 2.1\nName: lhprobe\nVersion: 1.0\n",
             "lhprobe-1.0.dist-info/WHEEL": "Wheel-Version: 1.0\nGenerator: hand\nRoot-Is-Purelib: true\nTag: py3-none-any\n"}
    record = []
    for name, text in files.items():
        digest = base64.urlsafe_b64encode(hashlib.sha256(text.encode()).digest()).rstrip(b"=").decode()
        record.append(f"{name},sha256={digest},{len(text.encode())}")
    record.append("lhprobe-1.0.dist-info/RECORD,,")
    with zipfile.ZipFile(os.path.join(folder, "lhprobe-1.0-py3-none-any.whl"), "w") as z:
        for name, text in files.items():
            z.writestr(name, text)
        z.writestr("lhprobe-1.0.dist-info/RECORD", "\n".join(record) + "\n")


if __name__ == "__main__":
    main()
