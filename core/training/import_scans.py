"""``latenthuman data import-scans DIR --out DATASET``: a folder of raw scans as a raw dataset.

Each scan (PLY / OBJ / PCD / NPY: open, holed, noisy, in any units) is fitted with a model (the
shipped one by default; core.fitting.fit) for its pose, joints and a first shape code, then
moved into the dataset convention (the pelvis unrotated at the fitted skeleton's canonical pelvis,
as core.training.dataset keeps Anny's bodies) and turned into raw supervision
(:func:`.raw_data.raw_supervision`): the scan's points within a few centimetres of the fitted
body (a floor, a pedestal, stray points left out; clothes kept: they are what the scan shows),
their normals (the file's, else estimated and turned along the fitted body's SDF gradient) and
the fitted body's SoftMin part weights at them. No signed distances.

Identities: a sub-folder per person (``DIR/anna/*.ply``: every scan of it one identity) or a file
directly in ``DIR`` (its own identity). Identity numbers start at :data:`FIRST_IDENTITY`, away
from Anny's training identities, so that raw and Anny datasets mix. The manifest records each
identity's label, its scans, the mean of its fitted codes and joints (the fine-tune's start) and
every scan it skipped with the reason; a scan is one shard, written once it is done, so an
interrupted import resumes at the next scan.

Held-out scans: of a person with at least :data:`MIN_SCANS_FOR_ASIDE` scans, the last
(``keep_aside``) are imported the same way but listed under the manifest's ``aside``, not its
``shards``: training never sees them, and the fine-tune judges itself on them (its stopping rule
and whether it beats the base model at all: core.training.finetune).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from ..errors import LatentHumanError, UserInputError
from ..io.files import ensure_writable_dir, write_json, write_npz
from ..io.scans import SUFFIXES, read_scan
from ..progress import Progress, notify
from .dataset import FORMAT
from .raw_data import estimate_normals, raw_supervision
from .sdf_samples import SamplingConfig

FIRST_IDENTITY = 1_000_000  #: imported identities are numbered from here (Anny's are 0 ..)
#: a scan whose fitted body lies farther than FAILED_FIT_M from its points (median) and farther than
#: FAILED_FIT_TIGHT_M from its closest quarter failed to fit: learning it would teach the model a wrong
#: body (measured: open meshes fitted from their vertices alone, lying on their side, 27-35 mm median,
#: 8.7 mm the closest quarter; good fits 1.8-2.8 mm median). A scan in loose clothes stands off the body
#: by centimetres but its face and hands do not: its closest quarter stays close
FAILED_FIT_M = 0.008
FAILED_FIT_TIGHT_M = 0.005
MESH_SAMPLES = 20_000  #: points sampled (by area) from a mesh scan
#: surface (and near) points kept of each scan: four times data build's 4000, so that the fine-tune sees
#: most of a scan's points (bench finetune, tuning half: 20 % closer to the true body than the base
#: with 16000, 16.5 % with 4000); give data build's count to mix an import with Anny datasets
SURFACE_POINTS = 16_000
MIN_SCANS_FOR_ASIDE = 3  #: a person with fewer scans keeps none aside (each one is needed to learn them)


@dataclass
class ImportConfig:
    keep_within_m: float = 0.03  #: scan points farther from the fitted body are left out
    keep_aside: int = 1  #: scans per person held out of training to judge the fine-tune (0: none)
    seed: int = 0
    sampling: SamplingConfig = None  # type: ignore[assignment]

    def __post_init__(self) -> None:
        if self.sampling is None:
            self.sampling = SamplingConfig(surface_points=SURFACE_POINTS)


def scan_files(folder: str | Path) -> list[tuple[Path, str]]:
    """(file, identity label) of every scan: files in ``folder`` (each its own identity, labelled
    by its name) and in its sub-folders (labelled by the sub-folder), in name order."""
    folder = Path(folder)
    if not folder.is_dir():
        raise UserInputError(f"{folder} is not a folder of scans")
    out = []
    for p in sorted(folder.iterdir()):
        if p.is_file() and p.suffix.lower() in SUFFIXES:
            out.append((p, p.stem))
        elif p.is_dir():
            out += [(q, p.name) for q in sorted(p.iterdir()) if q.is_file() and q.suffix.lower() in SUFFIXES]
    if not out:
        raise UserInputError(f"{folder} holds no scans ({', '.join(SUFFIXES)}), directly or in a folder per person")
    return out


def canonical_placement(points: np.ndarray, normals: np.ndarray | None, theta: np.ndarray, root: np.ndarray,
                        joints: np.ndarray) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
    """Scan points of a fitted body moved into the dataset's root placement: the inverse of the
    root transform x = R0 (x_c - J0) + root (core.model.kinematics) applied, theta's root zeroed."""
    from ..rotations import axis_angle_to_matrix

    r0 = axis_angle_to_matrix(torch.from_numpy(np.asarray(theta[0], np.float64))[None])[0].numpy()
    pts = (np.asarray(points, np.float64) - root) @ r0 + joints[0]
    nrm = None if normals is None else np.asarray(normals, np.float64) @ r0
    theta_c = np.array(theta, np.float64)
    theta_c[0] = 0.0
    return pts, nrm, theta_c


def failed_fit(dist: np.ndarray) -> str | None:
    """Why a fit with these scan-to-body distances (m) failed (:data:`FAILED_FIT_M`), or None."""
    median, tight = float(np.median(dist)), float(np.quantile(dist, 0.25))
    if median > FAILED_FIT_M and tight > FAILED_FIT_TIGHT_M:  # clothes stand off a body; a failed fit is off everywhere
        return f"{1000 * median:.0f} mm from its points (median; its closest quarter {1000 * tight:.0f} mm)"
    return None


def scan_sample(bundle, path: Path, identity: int, index: int, cfg: ImportConfig, fit_cfg=None):
    """(shard arrays of one scan, its fit: code, joints and report)."""
    from ..fitting.config import FitConfig
    from ..fitting.fit import fit
    from ..fitting.scan_prep import surface_samples
    from ..model.posed_sdf import BodyEvaluator

    scan = read_scan(path)
    res = fit(bundle, scan.points, scan.normals, fit_cfg or FitConfig(), extract_mesh=False, faces=scan.faces,
              viewpoint=scan.viewpoint)
    if not res.report.get("plausible", True):
        raise UserInputError(f"the fit of {path.name} is implausible (shape at {res.report.get('shape_radius_relative')} "
                             f"x the training bodies' radius, bones asymmetric by {res.report.get('bone_asymmetry')}): "
                             "left out rather than learnt")
    points, normals = scan.points, scan.normals
    if scan.faces is not None:  # a mesh: its surface by area, with its faces' normals (as the fit samples it)
        points, normals, _ = surface_samples(scan.points, scan.faces, MESH_SAMPLES, cfg.seed + index)
    pts_m = np.asarray(points, np.float64) * res.scale_to_m
    ok = np.isfinite(pts_m).all(1)
    pts, nrm, theta = canonical_placement(pts_m[ok], None if normals is None else np.asarray(normals)[ok],
                                          res.theta, res.root, res.joints)
    ev = BodyEvaluator(bundle.sdf, res.shape_code, res.joints, theta.astype(np.float32))
    sdf, grad = ev.sdf_and_gradient(torch.from_numpy(pts).float())
    dist = sdf.abs().numpy()
    near = dist <= cfg.keep_within_m
    if near.sum() < 500:
        raise UserInputError(f"only {int(near.sum())} points of {path.name} lie within "
                             f"{100 * cfg.keep_within_m:.0f} cm of the fitted body: the fit failed on it")
    failed = failed_fit(dist)
    if failed:
        raise UserInputError(f"the fit of {path.name} lies {failed}: it failed, and is left out rather than learnt")
    pts, grad = pts[near], grad.numpy()[near]
    nrm = estimate_normals(pts, reference=grad) if nrm is None else nrm[near]
    weights = ev.part_weights(torch.from_numpy(pts).float()).numpy()
    rng = np.random.default_rng([cfg.seed, identity, index])
    sample = raw_supervision(pts, nrm, weights, cfg.sampling, rng)
    sample.update(identity=np.int32(identity), pose_index=np.int32(index), pose_source=np.uint8(2),
                  theta=theta.astype(np.float32), joints=np.asarray(res.joints, np.float32),
                  phenotype=np.full(6, np.nan, np.float32))
    res.report["scan_to_body_median_m"] = float(np.median(dist))  # every point, the left-out ones too
    return sample, res


def import_scans(folder: str | Path, out_dir: str | Path, bundle, cfg: ImportConfig | None = None, fit_cfg=None,
                 progress: Progress | None = None, log=print) -> dict:
    """Import (or resume importing) every scan of ``folder`` into the raw dataset ``out_dir``."""
    cfg = cfg or ImportConfig()
    files = scan_files(folder)
    out = ensure_writable_dir(out_dir)
    manifest_path = out / "manifest.json"
    labels = sorted({label for _, label in files})
    # what makes the samples (keep_aside only splits them: an older import of the folder resumes)
    made_by = {k: v for k, v in asdict(cfg).items() if k != "keep_aside"}
    params = {"import": {"folder": str(Path(folder).resolve()), **made_by},
              "model": bundle.header.get("train", {}).get("data", "") if bundle.header else ""}
    manifest = {"format": FORMAT, "supervision": "raw", "params": params, "shards": [], "samples": 0, "skipped": [],
                "aside": [], "identities": {}}
    if manifest_path.exists():
        old = json.loads(manifest_path.read_text())
        if old.get("format") != FORMAT or old.get("params") != params:
            raise UserInputError(f"{out} holds another dataset; use an empty --out folder")
        manifest = old
        manifest.setdefault("aside", [])
    done = {s["source"] for key in ("shards", "skipped", "aside") for s in manifest[key]}
    for i, (path, label) in enumerate(files):
        source = str(path.relative_to(folder))
        if source in done:
            notify(progress, i + 1, len(files), source)
            continue
        identity = FIRST_IDENTITY + labels.index(label)
        try:
            sample, res = scan_sample(bundle, path, identity, i, cfg, fit_cfg)
        except (LatentHumanError, OSError, ValueError) as exc:
            log(f"skipped {source}: {exc}")
            manifest["skipped"].append({"source": source, "reason": str(exc)})
        else:
            name = f"scan_{i:05d}.npz"
            write_npz(out / name, compressed=True, **{k: np.asarray(v)[None] for k, v in sample.items()})
            s2m = res.report["scan_to_body_median_m"]
            manifest["shards"].append({"file": name, "samples": 1, "source": source, "identity": identity,
                                       "fit_d_s2m_m": s2m, "code": [float(x) for x in res.shape_code],
                                       "joints": np.asarray(res.joints, float).round(6).tolist()})
            log(f"{source}: identity {label!r}, fitted at {1000 * s2m:.1f} mm")
        manifest["samples"] = len(manifest["shards"])
        manifest["identities"] = _identities(manifest, labels)
        write_json(manifest_path, manifest)
        notify(progress, i + 1, len(files), source)
    for shard in set_aside(manifest, cfg.keep_aside):
        log(f"{shard['source']}: kept aside (not trained on: the fine-tune is judged on it)")
    manifest["samples"] = len(manifest["shards"])
    manifest["identities"] = _identities(manifest, labels)
    manifest["complete"] = True
    write_json(manifest_path, manifest)
    if not manifest["shards"]:
        raise UserInputError(f"no scan of {folder} could be imported ({len(manifest['skipped'])} skipped)")
    return manifest


def set_aside(manifest: dict, keep_aside: int) -> list[dict]:
    """Move each person's last ``keep_aside`` imported scans from the manifest's ``shards`` to its
    ``aside`` (of people with at least :data:`MIN_SCANS_FOR_ASIDE` imported scans; a skipped file is
    never the one kept aside); returns the moved ones."""
    moved = []
    for identity in sorted({s["identity"] for s in manifest["shards"]}):
        mine = [s for s in manifest["shards"] if s["identity"] == identity]
        have = sum(s["identity"] == identity for s in manifest["aside"])
        need = keep_aside - have
        if need > 0 and len(mine) + have >= max(MIN_SCANS_FOR_ASIDE, keep_aside + 2):
            for s in mine[-need:]:
                manifest["shards"].remove(s)
                manifest["aside"].append(s)
                moved.append(s)
    return moved


def _identities(manifest: dict, labels: list[str]) -> dict:
    """label -> {id, scans, code (mean fitted code), joints (mean fitted joints)}."""
    out = {}
    for k, label in enumerate(labels):
        mine = [s for s in manifest["shards"] if s["identity"] == FIRST_IDENTITY + k]
        if mine:
            out[label] = {"id": FIRST_IDENTITY + k, "scans": len(mine),
                          "aside": sum(s["identity"] == FIRST_IDENTITY + k for s in manifest.get("aside", [])),
                          "code": np.mean([s["code"] for s in mine], axis=0).tolist(),
                          "joints": np.mean([s["joints"] for s in mine], axis=0).tolist()}
    return out
