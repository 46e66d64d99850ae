"""Fit to Scan on a real scan as an artist does it, headless: import the file with Blender's own
importer (FBX, OBJ, PLY, glTF), select the scan, press Fit to Scan (defaults), then render the
scan with its heat-map, the fitted body with its own, and the two overlaid.

    .venv/bin/python tools/fit_real_scan.py SCAN.fbx OUT_DIR [--statue-scale 1.6]

Writes OUT_DIR/fit_real_scan.png, OUT_DIR/report.json (the operator's report and the fit's
figures) and OUT_DIR/fit_real_scan.blend.
"""

import json
import sys
import time
from pathlib import Path


def main() -> int:
    import bpy
    from latenthuman import register
    from latenthuman.cli.demo import _camera

    scan_path, out = Path(sys.argv[1]).resolve(), Path(sys.argv[2]).resolve()
    statue_scale = float(sys.argv[sys.argv.index("--statue-scale") + 1]) if "--statue-scale" in sys.argv else 1.0
    out.mkdir(parents=True, exist_ok=True)
    bpy.ops.wm.read_homefile(use_empty=True)
    register()
    importer = {".fbx": lambda p: bpy.ops.import_scene.fbx(filepath=p),
                ".obj": lambda p: bpy.ops.wm.obj_import(filepath=p),
                ".ply": lambda p: bpy.ops.wm.ply_import(filepath=p),
                ".glb": lambda p: bpy.ops.import_scene.gltf(filepath=p),
                ".gltf": lambda p: bpy.ops.import_scene.gltf(filepath=p)}[scan_path.suffix.lower()]
    importer(str(scan_path))
    scene = bpy.context.scene
    scan = max((o for o in scene.objects if o.type == "MESH"), key=lambda o: len(o.data.vertices))
    for o in bpy.context.selected_objects:
        o.select_set(False)
    scan.select_set(True)
    bpy.context.view_layer.objects.active = scan
    t0 = time.perf_counter()
    messages = []
    try:
        result = bpy.ops.latenthuman.fit_scan(statue_scale=statue_scale)
    except RuntimeError as exc:  # a refusal reports an error: that is the artist's message
        result, messages = {"CANCELLED"}, [str(exc)]
    seconds = time.perf_counter() - t0
    body = bpy.context.view_layer.objects.active if "FINISHED" in result else None
    report = {"result": sorted(result), "seconds": round(seconds, 1), "messages": messages, "statue_scale": statue_scale,
              "scan": scan.name, "scan_vertices": len(scan.data.vertices),
              "scan_dimensions_world": [round(x, 5) for x in scan.dimensions]}
    if body is not None:
        report.update({k.replace("latenthuman_fit_", ""): (float(v) if not isinstance(v, bool) else v)
                       for k, v in body.items() if k.startswith("latenthuman_fit_")})
        # pictures: the scan (coloured by its distance to the body), both overlaid (the scan as wire),
        # and the body (coloured by its distance to the scan)
        mesh = next(c for c in body.children if c.type == "MESH")
        size = max(scan.dimensions)  # world units (dimensions include the object's scale)
        overlay = scan.copy()  # centre: the body with the scan as wire over it
        scene.collection.objects.link(overlay)
        overlay.display_type = "WIRE"
        dg = bpy.context.evaluated_depsgraph_get()
        posed = bpy.data.objects.new("body_posed", bpy.data.meshes.new_from_object(mesh.evaluated_get(dg)))
        posed.matrix_world = mesh.matrix_world
        scene.collection.objects.link(posed)
        scan.location.x -= 1.1 * size  # left: the scan coloured by its distance to the body
        posed.location.x += 1.1 * size  # right: the body coloured by its distance to the scan
        scene.display.shading.color_type = "VERTEX"
        bpy.context.view_layer.update()
        scene.render.engine = "BLENDER_WORKBENCH"
        scene.display.shading.light = "STUDIO"
        scene.render.resolution_x, scene.render.resolution_y = 1200, 520
        _camera(scene, [scan, posed, overlay], aspect=1200 / 520)
        scene.render.filepath = str(out / "fit_real_scan.png")
        bpy.ops.render.render(write_still=True)
        bpy.ops.wm.save_as_mainfile(filepath=str(out / "fit_real_scan.blend"))
    (out / "report.json").write_text(json.dumps(report, indent=1))
    print(json.dumps(report))
    return 0


if __name__ == "__main__":
    sys.exit(main())
