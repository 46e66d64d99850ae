"""Install a built extension zip into the bpy module and report what got registered.

Run as a separate process (``python install_check.py ZIP``): BLENDER_USER_RESOURCES must be set
before bpy is imported, and each check wants a pristine Blender. Prints one JSON line.
"""

import json
import os
import sys
import tempfile


def registered_state(bpy) -> dict:
    ops = set(dir(bpy.ops.latenthuman))
    return {
        "operators": sorted(o for o in ops if not o.startswith("_")),
        "panels": sorted(n for n in dir(bpy.types) if n.startswith("LATENTHUMAN_PT_")),
        "operator_types": sorted(n for n in dir(bpy.types) if n.startswith("LATENTHUMAN_OT_")),
        "property_groups": sorted(n for n in dir(bpy.types) if n.startswith("LatentHuman")),
        "scene_property": hasattr(bpy.types.Scene, "latenthuman"),
        "object_property": hasattr(bpy.types.Object, "latenthuman"),
        "handlers": sorted(
            f"{name}:{fn.__module__}.{fn.__name__}"
            for name in ("load_post", "load_pre", "save_pre", "frame_change_post", "depsgraph_update_post")
            for fn in getattr(bpy.app.handlers, name)
            if "latenthuman" in getattr(fn, "__module__", "")
        ),
    }


def main() -> None:
    zip_path = os.path.abspath(sys.argv[1])
    resources = tempfile.mkdtemp(prefix="lh_blender_user_")
    os.environ["BLENDER_USER_RESOURCES"] = resources
    import bpy

    before = registered_state(bpy)
    result = bpy.ops.extensions.package_install_files(
        filepath=zip_path, repo="user_default", enable_on_install=True
    )
    module = "bl_ext.user_default.latenthuman"
    enabled = module in bpy.context.preferences.addons
    during = registered_state(bpy)
    # the add-on's own operator runs
    op_result = sorted(bpy.ops.latenthuman.check_dependencies()) if enabled else []
    installed_files = sorted(
        os.path.relpath(os.path.join(d, f), resources) for d, _, fs in os.walk(resources) for f in fs
        if "latenthuman" in d and f.endswith(".py")
    )
    bpy.ops.preferences.addon_disable(module=module)
    after = registered_state(bpy)
    print(
        "RESULT "
        + json.dumps(
            {
                "install_result": sorted(result),
                "enabled": enabled,
                "disabled": module not in bpy.context.preferences.addons,
                "before": before,
                "during": during,
                "after": after,
                "operator_result": op_result,
                "installed_files": installed_files,
            }
        )
    )


if __name__ == "__main__":
    main()
