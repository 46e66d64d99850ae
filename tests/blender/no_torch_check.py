"""Run by test_extension.py: the extension in a Blender whose Python cannot import torch.
The add-on must still enable, its panels must register and the dependency check must say
what is missing; the model operators are not registered. Prints one RESULT line."""

import json
import os
import sys
import tempfile

sys.modules["torch"] = None  # type: ignore[assignment]  (import torch now raises ImportError)
import importlib.util  # noqa: E402

_real_find_spec = importlib.util.find_spec


def _find_spec(name, *args, **kwargs):  # what core.dependencies asks: torch is "not installed"
    if name == "torch" or name.startswith("torch."):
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
    print("RESULT " + json.dumps({"install": sorted(result), "enabled": enabled, "operators": ops, "panels": panels,
                                  "torch_imported": "torch" in sys.modules and sys.modules["torch"] is not None,
                                  "report": report}))


if __name__ == "__main__":
    main()
