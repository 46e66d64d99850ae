"""Headless scenario (run by test_markers_body_blender.py): Track Sequence on a marker file with *Body from the
Markers*: markers taped 8-12 mm off the skin of a training identity's template body, carried by its skinning through
a motion, tracked onto the mean body, which takes the markers' shape and skeleton; bad input changes nothing.
Prints one JSON line starting with RESULT."""

import json
import os
import sys

import numpy as np
from scenario_utils import install_extension, refused, snapshot


def vertex_normals(v: np.ndarray, faces: np.ndarray) -> np.ndarray:
    fn = np.cross(v[faces[:, 1]] - v[faces[:, 0]], v[faces[:, 2]] - v[faces[:, 0]])
    n = np.zeros_like(v)
    for k in range(3):
        np.add.at(n, faces[:, k], fn)
    return n / np.linalg.norm(n, axis=1, keepdims=True).clip(1e-12)


def main() -> None:
    zip_path, work = os.path.abspath(sys.argv[1]), sys.argv[2]
    bpy, module = install_extension(zip_path)
    bodies = module("blender.bodies")
    model_cache = module("blender.model_cache")
    template = module("core.model.template")
    kinematics = module("core.model.kinematics")
    poses = module("core.model.poses")
    marker_bench = module("core.evaluation.marker_bench")
    import torch

    bundle = model_cache.get_bundle(bpy.context)
    person = 3  # a training identity: its own shape and skeleton are the truth
    code, joints = bundle.train_codes[person].float(), bundle.train_joints[person].float()
    tb = template.template_body(bundle, code, joints)
    T, count = 10, 45
    theta = poses.smooth_motion(T, 7)
    root = np.tile([0.0, 0.0, 1.0], (T, 1))
    fk = kinematics.forward_kinematics(torch.from_numpy(theta).float(), joints[None].expand(T, -1, -1),
                                       torch.from_numpy(root).float())
    rng = np.random.default_rng(5)
    places = marker_bench.marker_places(tb.vertices.astype(np.float64), count, rng)
    offset = rng.uniform(0.008, 0.012, count)
    markers = []
    for t in range(T):
        a = template.blend_transforms(tb.weights, fk.bone_transforms[t].numpy())
        v = np.einsum("vij,vj->vi", a[:, :3, :3], tb.vertices.astype(np.float64)) + a[:, :3, 3]
        markers.append(v[places] + offset[:, None] * vertex_normals(v, tb.faces)[places])
    markers = np.stack(markers)
    markers[rng.random(markers.shape[:2]) < 0.02] = np.nan
    np.savez(os.path.join(work, "markers.npz"), marker_data=markers, mocap_framerate=np.float64(30))
    few = markers[:3, :8]
    np.savez(os.path.join(work, "few.npz"), marker_data=few, mocap_framerate=np.float64(30))

    bpy.ops.latenthuman.add_body(source="MEAN", name="Marked", resolution=32)
    arm = bpy.data.objects["Marked"]
    mesh = bodies.body_mesh(arm)
    before = {"vertices": len(mesh.data.vertices), "joints": bodies.codes_of(arm).joints.tolist(),
              "bone_head": list(arm.data.bones["left_knee"].head_local)}
    out = {"before": before}
    # bad input first: too few markers for a body; nothing changes
    snap = snapshot(bpy)
    out["few"] = refused(bpy.ops.latenthuman.track_sequence, frames_from="MARKERS",
                         marker_file=os.path.join(work, "few.npz"), fit_body=True)
    out["few_unchanged"] = snapshot(bpy) == snap and bodies.codes_of(arm).joints.tolist() == before["joints"] \
        and (arm.animation_data is None or arm.animation_data.action is None)
    out["track"] = sorted(bpy.ops.latenthuman.track_sequence(frames_from="MARKERS",
                                                             marker_file=os.path.join(work, "markers.npz"),
                                                             fit_body=True, action_name="marked"))
    fitted = bodies.codes_of(arm)
    truth = joints.numpy()
    mean = bundle.mean_joints.numpy()

    def rest_error(j):
        return float(np.linalg.norm((j - j[0]) - (truth - truth[0]), axis=1).mean())

    out.update(mean_rest_mm=1000 * rest_error(mean), fitted_rest_mm=1000 * rest_error(np.asarray(fitted.joints)),
               source=fitted.source, vertices=len(bodies.body_mesh(arm).data.vertices),
               bone_head=list(arm.data.bones["left_knee"].head_local),
               action=arm.animation_data.action.name if arm.animation_data and arm.animation_data.action else None,
               keys=len(arm.animation_data.action["latenthuman_residual_mm"]) if arm.animation_data else 0,
               residual_mm=list(arm.animation_data.action["latenthuman_residual_mm"]) if arm.animation_data else [])
    print("RESULT " + json.dumps(out), flush=True)
    os._exit(0)


if __name__ == "__main__":
    main()
