"""Learning the semantic shape map (core.model.phenotypes) from the model's training people, and
judging it on people it has not seen. Needs Anny (the training identities' phenotypes and the
held-out people's own meshes).

Held-out figures (:func:`evaluate`), each on Anny test identities (k % 10 == 9) with their own local
changes, which no slider sets:

- *phenotype*: the body made from the person's Anny values, two-sided median distance to the person's
  own Anny mesh (canonical T-pose);
- *units*: the body asked for by the person's measured height (cm) and weight (kg) with their other
  values, measured again (vertical extent, volume x density): how far it lands from what was asked;
- *estimate* (``fits`` > 0): a 4000-point scan of the person in the casual A-pose fitted as an unknown
  person, its code's estimated Anny values and its canonical body's measured height and weight against
  the person's own.

The ridge strength was chosen on the first six test identities (:data:`RIDGE`); reports use later ones.
"""

from __future__ import annotations

import numpy as np
import torch

from ..model.extract import ExtractConfig, extract
from ..model.phenotypes import PHENOTYPES, PhenotypeMap, ShapeRequest, features, measure_body
from ..progress import Progress, notify
from .anny import AnnyRig
from .identities import sample_identity, test_identities

#: chosen on test identities 9-59 (two-sided median 2.6-4.7 mm at 1e-3..1e-2; 1e-1 up to 6.7 mm and
#: heights 2-4 cm off)
RIDGE = 3e-3
#: the reports' held-out people: test identities after the six the ridge was chosen on
REPORT_FIRST = 6


def _ridge(x: np.ndarray, y: np.ndarray, lam: float) -> np.ndarray:
    """Least squares with an L2 penalty on every weight but the first (the intercept)."""
    a = x.T @ x + lam * len(x) * np.eye(x.shape[1])
    a[0, 0] -= lam * len(x)
    return np.linalg.solve(a, x.T @ y)


def canonical_body(bundle, code, joints, resolution: int = 192):
    """Our body of a code in the canonical T-pose (theta = 0), as a mesh."""
    return extract(bundle.sdf, torch.as_tensor(code).float(), torch.as_tensor(joints).float(),
                   torch.zeros(24, 3), cfg=ExtractConfig(resolution=resolution))


def build(bundle, seed: int = 0, ridge: float = RIDGE, progress: Progress | None = None) -> PhenotypeMap:
    """The map learnt on the model's training identities (dataset ``seed``): their Anny values, learnt
    codes and skeletons, and their bodies measured on our model's surface."""
    from ..model.template import codes_fingerprint

    rig = AnnyRig()
    ids = [int(k) for k in bundle.train_identities]
    p, years, measures = [], [], []
    for n, k in enumerate(ids):
        ident = sample_identity(k, seed, rig.local_change_labels)
        p.append([ident.phenotype[name] for name in PHENOTYPES])
        years.append(ident.age_years)
        mesh = canonical_body(bundle, bundle.train_codes[n], bundle.train_joints[n], resolution=128)
        measures.append(measure_body(mesh.vertices, mesh.faces))
        notify(progress, n + 1, len(ids), f"training person {n + 1}/{len(ids)}")
    p = np.array(p)
    x = features(p)
    codes = bundle.train_codes.double().numpy()
    shape = np.hstack([codes, bundle.train_joints.double().numpy().reshape(len(ids), -1)])
    order = np.argsort(p[:, 1])
    return PhenotypeMap(
        w_shape=_ridge(x, shape, ridge), w_measure=_ridge(x, np.array(measures), ridge),
        w_inverse=_ridge(np.column_stack([np.ones(len(codes)), codes]), p, ridge),
        lo=p.min(0), hi=p.max(0), mean=p.mean(0),
        age_table=np.column_stack([p[order, 1], np.array(years)[order]]), model_id=codes_fingerprint(bundle),
    )


def evaluate(bundle, pmap: PhenotypeMap, people: int = 12, fits: int = 0, seed: int = 0,
             progress: Progress | None = None) -> dict:
    """The held-out figures (module docstring) on ``people`` test identities after the first six."""
    from ..geometry import point_to_mesh_distance

    rig = AnnyRig()
    rows = []
    ids = test_identities(REPORT_FIRST + people)[REPORT_FIRST:]
    for n, k in enumerate(ids):
        ident = sample_identity(k, seed, rig.local_change_labels)
        own = rig.canonical(ident.phenotype, ident.local_changes)
        verts, faces = own.vertices.numpy(), own.faces
        height, mass = measure_body(verts, faces)
        row = {"identity": k, "height_m": height, "mass_kg": mass}
        ans = pmap.solve(ShapeRequest(values=dict(ident.phenotype)))
        body = canonical_body(bundle, ans.code, ans.joints)
        both = np.concatenate([point_to_mesh_distance(verts, body.vertices, body.faces),
                               point_to_mesh_distance(body.vertices, verts, faces)])
        row["phenotype_two_sided_median_m"] = float(np.median(both))
        others = {name: v for name, v in ident.phenotype.items() if name not in ("height", "weight")}
        ans = pmap.solve(ShapeRequest(values=others, height_m=height, mass_kg=mass))
        asked = canonical_body(bundle, ans.code, ans.joints)
        got_h, got_m = measure_body(asked.vertices, asked.faces)
        row.update(units_height_error_m=got_h - height, units_mass_error_kg=got_m - mass,
                   units_clamped=ans.clamped)
        if n < fits:
            row.update(_estimate_row(bundle, pmap, own, ident, height, mass, seed + n))
        rows.append(row)
        notify(progress, n + 1, len(ids), f"held-out person {n + 1}/{len(ids)}")
    return summarise(rows)


def _estimate_row(bundle, pmap, own, ident, height, mass, seed) -> dict:
    from ..fitting.config import FitConfig
    from ..fitting.fit import fit
    from ..geometry import sample_surface
    from ..model.poses import casual_apose

    rng = np.random.default_rng(seed)
    verts, _ = own.pose(casual_apose().double(), torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64))
    scan = sample_surface(verts[0].numpy(), own.faces, own.weights.numpy(), 4000, rng)
    res = fit(bundle, scan["points"] + rng.normal(scale=0.001, size=scan["points"].shape), None,
              FitConfig(seed=seed), extract_mesh=False)
    est = pmap.estimate(res.shape_code)
    fitted = canonical_body(bundle, res.shape_code, res.joints)
    got_h, got_m = measure_body(fitted.vertices, fitted.faces)
    return {"estimate_height_error_m": got_h - height, "estimate_mass_error_kg": got_m - mass,
            **{f"estimate_value_{k}_error": est[k] - ident.phenotype[k] for k in PHENOTYPES},
            "estimate_age_years_error": est["age_years"] - ident.age_years}


def summarise(rows: list[dict]) -> dict:
    """Median and worst |error| of each figure over the held-out people; the units figures over the people
    whose height and weight lie inside what the training people covered (the others are listed)."""
    inside = [r for r in rows if not r["units_clamped"]]

    def stat(key):
        pool = inside if key.startswith("units_") else rows
        v = np.array([r[key] for r in pool if key in r], dtype=np.float64)
        return None if not len(v) else {"median": float(np.median(np.abs(v))), "worst": float(np.abs(v).max())}

    keys = dict.fromkeys(k for r in rows for k in r if k.endswith(("_m", "_kg", "_error"))
                         and k not in ("height_m", "mass_kg"))
    return {"people": [r["identity"] for r in rows], "rows": rows,
            "units_outside_training": [r["identity"] for r in rows if r["units_clamped"]],
            **{k: stat(k) for k in keys}}
