"""Headless: Fit to Scan with a fine-tuned model set in the add-on's preferences (run by
test_finetuned.py as ``finetuned_check.py ZIP MODEL``). Prints one JSON line starting with RESULT."""

import json
import sys

import numpy as np
from scenario_utils import install_extension


def main() -> None:
    zip_path, model = sys.argv[1], sys.argv[2]
    bpy, module = install_extension(zip_path)
    prefs = bpy.context.preferences.addons["bl_ext.user_default.latenthuman"].preferences
    prefs.checkpoint_path = model
    bpy.ops.wm.read_homefile(use_empty=True)
    from latenthuman.core.training.anny import AnnyRig
    from latenthuman.core.training.synthetic_scans import ScanConfig, held_out_body, simulate_scan

    h = held_out_body(AnnyRig(), 1, rng=np.random.default_rng(2))
    pts, _ = simulate_scan(h.vertices, h.body.faces, ScanConfig(points=4000), h.rng)
    me = bpy.data.meshes.new("scan")
    me.from_pydata(pts.tolist(), [], [])
    scan = bpy.data.objects.new("scan", me)
    bpy.context.scene.collection.objects.link(scan)
    bpy.context.view_layer.objects.active = scan
    out = {"fit": sorted(bpy.ops.latenthuman.fit_scan())}
    body = bpy.context.view_layer.objects.active
    out["checkpoint_id"] = body.latenthuman.checkpoint_id
    out["d_s2m_m"] = float(body["latenthuman_fit_d_s2m_m"])
    out["identities"] = len(module("blender.model_cache").get_bundle(bpy.context).train_codes)
    print("RESULT " + json.dumps(out))


if __name__ == "__main__":
    main()
