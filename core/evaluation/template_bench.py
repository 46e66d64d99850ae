"""``bench template``: the fixed-topology body (core.model.template) on training identities and sampled shapes:
its surface against the SDF, triangle quality, Chamfer to marching cubes, seconds per shape, and the same vertices
posed (docs/design.md, "Production bodies")."""

from __future__ import annotations

import numpy as np
import torch


def run(checkpoint: str | None, limit: int, log=print) -> dict:
    """The figures of the fixed-topology body (core.model.template) on training identities and shapes sampled from the
    shape space (docs/design.md, "Production bodies")."""
    from ..geometry import point_to_mesh_distance
    from ..model.bundle import ModelBundle
    from ..model.extract import ExtractConfig, extract
    from ..model.template import fit_template, folded_faces, shipped_template, triangle_quality

    bundle = ModelBundle.load(checkpoint)
    template = shipped_template()
    bodies = [(f"training identity {int(bundle.train_identities[i])}", bundle.train_codes[i], bundle.train_joints[i])
              for i in range(min(limit, len(bundle.train_codes)))]
    bodies += [(f"sampled shape {seed}", *bundle.sample_shape(seed)) for seed in range(limit)]
    own = triangle_quality(template.vertices, template.faces)
    log(f"template (Anny's mean training body): {len(template.vertices)} vertices, min angle median "
          f"{own['min_angle_deg_median']:.1f} deg, 1 % below {own['min_angle_deg_p01']:.1f} deg")
    rows = []
    zero = np.zeros((24, 3), np.float32)
    for name, code, joints in bodies:
        code, joints = code.float(), joints.float()
        res = fit_template(bundle.sdf, code, joints, template, template.coefficients(bundle, code))
        q = triangle_quality(res.vertices, template.faces)
        mc = extract(bundle.sdf, code, joints, zero, cfg=ExtractConfig(resolution=256))
        a = point_to_mesh_distance(res.vertices, mc.vertices, mc.faces)
        b = point_to_mesh_distance(mc.vertices, res.vertices, template.faces)
        row = {"body": name, "seconds": res.seconds, "sdf_abs_median_mm": 1000 * res.sdf_abs_median_m,
               "sdf_abs_p99_mm": 1000 * res.sdf_abs_p99_m, "chamfer_mm": 1000 * float(0.5 * (a.mean() + b.mean())),
               "folded": folded_faces(res.start, res.vertices, template.faces), **q}
        rows.append(row)
        log(f"{name}: |SDF| median {row['sdf_abs_median_mm']:.3f} mm, 99 % {row['sdf_abs_p99_mm']:.2f} mm; Chamfer to "
              f"marching cubes 256^3 {row['chamfer_mm']:.2f} mm; min angle median {q['min_angle_deg_median']:.1f} deg, "
              f"1 % below {q['min_angle_deg_p01']:.1f}, smallest {q['min_angle_deg_min']:.2f}; {row['folded']} folded, "
              f"{q['degenerate']} degenerate; {res.seconds:.2f} s")
    # the same vertices at a pose (Refine Pose, posed renders): skinning, then onto the posed SDF
    from ..model.posed_sdf import BodyEvaluator
    from ..model.poses import casual_apose, key_poses
    from ..model.template import pose_template, template_body

    posed_rows = []
    for name, code, joints in bodies[:: max(limit, 1)]:  # one body of each kind
        code, joints = code.float(), joints.float()
        body = template_body(bundle, code, joints, template)
        for pose_name, theta in (("A-pose", casual_apose().numpy()), ("seated", key_poses()[0].numpy()),
                                 ("crouch", key_poses()[2].numpy())):
            res = pose_template(bundle.sdf, code, joints, theta, None, body.vertices, body.weights, template.faces,
                                neighbours=template.neighbours)
            ev = BodyEvaluator(bundle.sdf, code, joints, theta)
            s = ev.sdf(torch.from_numpy(res.vertices).float()).numpy()
            skinned = ev.sdf(torch.from_numpy(res.skinned).float()).abs()
            row = {"body": name, "pose": pose_name, "seconds": res.fit.seconds,
                   "skinned_p99_mm": 1000 * float(np.quantile(skinned.numpy(), 0.99)),
                   "sdf_abs_median_mm": 1000 * res.fit.sdf_abs_median_m, "sdf_abs_p99_mm": 1000 * res.fit.sdf_abs_p99_m,
                   "outside_2mm_pct": 100 * float((s > 0.002).mean()),
                   "folded": folded_faces(res.skinned, res.vertices, template.faces)}
            posed_rows.append(row)
            log(f"{name}, {pose_name}: skinning alone 99 % {row['skinned_p99_mm']:.1f} mm off the posed SDF; refined "
                  f"|SDF| median {row['sdf_abs_median_mm']:.3f} mm, 99 % {row['sdf_abs_p99_mm']:.2f} mm, "
                  f"{row['outside_2mm_pct']:.2f} % more than 2 mm outside; {row['folded']} folded; "
                  f"{res.fit.seconds:.2f} s")
    out = {"template": own, "bodies": rows, "posed": posed_rows,
           "worst": {k: max(r[k] for r in rows) for k in ("seconds", "sdf_abs_median_mm", "sdf_abs_p99_mm", "chamfer_mm",
                                                        "folded", "degenerate")}}
    log("worst: " + ", ".join(f"{k} {v:.3g}" for k, v in out["worst"].items()))
    return out


