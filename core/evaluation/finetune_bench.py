"""The fine-tuning benchmark (``latenthuman bench finetune``): does fine-tuning on a person's scans
make later fits of that person closer to their *true* body, for people and capture kinds the
settings were not chosen on?

Paper section 3.3 fine-tunes on raw scans; what it promises is a better model of the person, so
the measure is the two-sided distance from the fitted body to the noiseless body the scans were
made from (never to the scans: a fine-tune that learns a scanner's noise and holes fits its scans
better and the person worse). The people (:data:`PEOPLE`) are split into two fixed halves: the
fine-tune's settings (core.training.finetune_config) are chosen on ``tune`` and the figures the
documentation gives are measured on ``report``. Each half holds test-split Anny identities and
people drawn with another dataset seed (outside every split the model names), adults of both
sexes, and every capture kind (:data:`CAPTURES`): open photogrammetry meshes with patches missing
and 3 mm vertex noise, depth-view clouds and dense whole-body clouds, each scan in its own pose
and heading.

Per person: :data:`SCANS` scans; the first :data:`IMPORTED` go through ``data import-scans`` as a
user's would (which keeps one of them aside to judge the fine-tune), the fine-tune runs on
that dataset, and the other scans are fitted by the base model (as anyone) and by the fine-tuned
one (as the known person, ``fit --person``). Scans, datasets, base fits and fine-tuned models are
cached under the work folder (a fine-tuned model per settings), so choosing settings re-runs only
what they change.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ..io.files import write_json
from ..training.finetune_config import FinetuneConfig

FRESH_SEED = 36  #: the dataset seed of the benchmark's fresh people (the shipped model's data: seed 0)
SCANS = 7  #: scans made of each person
IMPORTED = 5  #: of which imported and fine-tuned on (the import keeps one of these aside)


@dataclass(frozen=True)
class Capture:
    """How a person is scanned."""

    label: str
    noise_m: float
    mesh: bool = False  #: an open mesh (PLY with faces) rather than a point cloud
    missing: float = 0.0  #: a mesh's share of triangles missing (in patches)
    views: int = 0  #: depth views around the body (0: the whole surface)
    holes: int = 0
    points: int = 6000
    poses: tuple[str, ...] = ("apose",)  #: scan i is in poses[i % len(poses)] (held_out_body's kinds)


CAPTURES: dict[str, Capture] = {
    # a photogrammetry booth: the person in the rest pose or an A-pose, open meshes, patches missing
    "mesh": Capture("open mesh, 15 % missing, 3 mm", noise_m=0.003, mesh=True, missing=0.15, poses=("rest", "apose")),
    # a depth camera or three: one side each, holes where nothing reflected
    "depth": Capture("3 depth views, 2 holes, 1.5 mm", noise_m=0.0015, views=3, holes=2, points=6000,
                     poses=("apose", "any")),
    # a body scanner: the whole surface, dense, little noise, one hole
    "dense": Capture("dense whole body, 40k points, 0.5 mm", noise_m=0.0005, holes=1, points=40_000,
                     poses=("apose", "any")),
}


@dataclass(frozen=True)
class Person:
    label: str
    seed: int  #: 0: a test-split identity of the shipped model's data; FRESH_SEED: a fresh person
    index: int
    capture: str
    half: str  #: "tune" (settings are chosen on these) or "report"


PEOPLE: tuple[Person, ...] = (
    Person("test-29", 0, 29, "depth", "tune"),
    Person("test-89", 0, 89, "mesh", "tune"),
    Person("fresh-0", FRESH_SEED, 0, "dense", "tune"),
    Person("fresh-1", FRESH_SEED, 1, "mesh", "tune"),
    Person("test-49", 0, 49, "mesh", "report"),
    Person("test-119", 0, 119, "depth", "report"),
    Person("fresh-2", FRESH_SEED, 2, "dense", "report"),
    Person("fresh-3", FRESH_SEED, 3, "mesh", "report"),
)


def people(half: str = "report", labels: list[str] | None = None) -> list[Person]:
    """The people of ``half`` ("tune", "report" or "all"), or those named by ``labels``."""
    from ..errors import UserInputError

    if labels:
        known = {p.label: p for p in PEOPLE}
        bad = [x for x in labels if x not in known]
        if bad:
            raise UserInputError(f"unknown people {', '.join(bad)}; the benchmark's are {', '.join(known)}")
        return [known[x] for x in labels]
    if half not in ("tune", "report", "all"):
        raise UserInputError(f"unknown half {half!r}; use tune, report or all")
    return [p for p in PEOPLE if half in ("all", p.half)]


@dataclass
class Truth:
    """One scan of a person and the body it was made from."""

    path: Path
    vertices: np.ndarray  #: the posed body (metres, the scan's frame)
    faces: np.ndarray


def make_scans(rig, person: Person, folder: Path) -> list[Truth]:
    """The person's :data:`SCANS` scans written under ``folder/person/`` (PLY meshes in metres,
    or NPY clouds in millimetres, as people's files come) and the true bodies; files already there
    are kept (every scan is a pure function of the person and its index)."""
    import trimesh

    from ..training.synthetic_scans import ScanConfig, held_out_body, open_mesh_scan, simulate_scan

    cap = CAPTURES[person.capture]
    out = folder / "person"
    out.mkdir(parents=True, exist_ok=True)
    truths = []
    for i in range(SCANS):
        rng = np.random.default_rng([person.seed, person.index, i, 36])
        h = held_out_body(rig, person.index, n=i, pose=cap.poses[i % len(cap.poses)], seed=person.seed, rng=rng)
        path = out / f"scan_{i:02d}.{'ply' if cap.mesh else 'npy'}"
        if not path.exists():
            tmp = path.with_name("tmp_" + path.name)
            if cap.mesh:
                v, f = open_mesh_scan(h.vertices, h.body.faces, cap.missing, cap.noise_m, h.rng)
                trimesh.Trimesh(v, f, process=False).export(tmp)
            else:
                pts, _ = simulate_scan(h.vertices, h.body.faces, ScanConfig(
                    views=cap.views, noise_m=cap.noise_m, holes=cap.holes, points=cap.points), h.rng)
                np.save(tmp, (pts * 1000).astype(np.float32))
            tmp.rename(path)
        truths.append(Truth(path, h.vertices, np.asarray(h.body.faces)))
    return truths


def body_error(vertices: np.ndarray, faces: np.ndarray, truth: Truth, seed: int) -> dict[str, float]:
    """Two-sided distance (mm) between a fitted body mesh and the true body: the mean distance of
    the truth's surface (20k area-uniform samples) to the body, of the body's vertices to the
    truth, and their mean."""
    from ..geometry import point_to_mesh_distance, sample_mesh_surface

    samples = sample_mesh_surface(truth.vertices, truth.faces, 20_000, np.random.default_rng(seed))
    a = point_to_mesh_distance(samples, vertices, faces)
    b = point_to_mesh_distance(vertices, truth.vertices, truth.faces)
    return {"truth_to_body_mm": 1000 * float(a.mean()), "body_to_truth_mm": 1000 * float(b.mean()),
            "two_sided_mm": 1000 * float(0.5 * (a.mean() + b.mean()))}


def fit_error(bundle, truth: Truth, person_id: int | None, mesh_resolution: int, seed: int) -> dict:
    """Fit the scan file as a user would (``fit SCAN [--person ID]``) and measure it against the truth."""
    from ..fitting.config import FitConfig
    from ..fitting.fit import fit
    from ..io.scans import read_scan

    scan = read_scan(truth.path)
    r = fit(bundle, scan.points, scan.normals, FitConfig(person=person_id, mesh_resolution=mesh_resolution),
            faces=scan.faces, viewpoint=scan.viewpoint)
    v = np.asarray(r.mesh.vertices, np.float64)  # metres, the scan's frame
    out = body_error(v, np.asarray(r.mesh.faces), truth, seed)
    out["plausible"] = bool(r.report.get("plausible", True))
    if person_id is not None:
        out["person_shift"] = r.report.get("person_shift_relative")
    return {**out, "_mesh": (v, np.asarray(r.mesh.faces))}


def fit_code_fingerprint() -> str:
    """A digest of the fit's own code (core/fitting/*.py): cached base fits are refitted when the fit changes
    (a mended pose search changes what the base model gets, and with it every fine-tune's figure)."""
    folder = Path(__file__).resolve().parent.parent / "fitting"
    h = hashlib.sha1()
    for f in sorted(folder.glob("*.py")):
        h.update(f.name.encode() + f.read_bytes())
    return h.hexdigest()[:10]


def settings_key(base_path: str | None, cfg: FinetuneConfig, aside: list[str] | None = None) -> str:
    """A short name for a fine-tune's settings and the scans kept aside to judge it (what its cached
    model is filed under)."""
    d = {k: v for k, v in asdict(cfg).items() if k not in ("threads", "checkpoint_minutes")}
    blob = json.dumps({"base": str(base_path or "shipped"), **d, **({"aside": aside} if aside else {})}, sort_keys=True)
    return hashlib.sha1(blob.encode()).hexdigest()[:10]


def run_person(person: Person, work: Path, base_path: str | None, base, cfg: FinetuneConfig, rig,
               mesh_resolution: int = 256, surface_points: int = 16_000, log=print) -> dict:
    """One person of the benchmark (cached under ``work/LABEL``): scans, import, base fits,
    fine-tune with ``cfg``, fine-tuned fits; returns their row."""
    from ..model.bundle import ModelBundle
    from ..training.finetune import finetune
    from ..training.import_scans import ImportConfig, import_scans
    from ..training.sdf_samples import SamplingConfig

    folder = work / person.label
    truths = make_scans(rig, person, folder / "scans")
    imported, held = truths[:IMPORTED], truths[IMPORTED:]
    staging = folder / "imported"
    (staging / "person").mkdir(parents=True, exist_ok=True)
    for t in imported:  # the import sees only its scans (links: nothing copied)
        link = staging / "person" / t.path.name
        if not link.exists():
            link.symlink_to(t.path.resolve())
    dataset = folder / f"dataset_{surface_points}"
    manifest = import_scans(staging, dataset, base, ImportConfig(sampling=SamplingConfig(surface_points=surface_points)),
                            log=lambda m: log(f"  {person.label}: {m}"))
    base_key = hashlib.sha1(f"{base_path or 'shipped'}:{mesh_resolution}:{fit_code_fingerprint()}".encode()).hexdigest()[:10]
    base_file = folder / f"base_fits_{base_key}.json"
    base_rows = json.loads(base_file.read_text()) if base_file.exists() else None
    meshes: dict[str, list] = {"base": [], "finetuned": []}
    if base_rows is None:
        base_rows = []
        for i, t in enumerate(held):
            r = fit_error(base, t, None, mesh_resolution, seed=i)
            v, f = r.pop("_mesh")
            np.savez_compressed(folder / f"base_mesh_{base_key}_{i}.npz", vertices=v, faces=f)
            base_rows.append(r)
        write_json(base_file, base_rows)
    for i in range(len(held)):
        with np.load(folder / f"base_mesh_{base_key}_{i}.npz") as z:
            meshes["base"].append((z["vertices"], z["faces"]))
    aside = sorted(a["source"] for a in manifest["aside"])  # the scans that judge it: another split, another run
    run = folder / "runs" / f"{settings_key(base_path, cfg, aside)}_{surface_points}"
    run.mkdir(parents=True, exist_ok=True)
    model = run / "finetuned.safetensors"
    result_file = run / "finetune.json"
    if not (model.exists() and result_file.exists()):
        res = finetune(base_path, str(dataset), model, cfg)
        write_json(result_file, {k: v for k, v in res.items() if k != "last"})
    res = json.loads(result_file.read_text())
    tuned = ModelBundle.load(model)
    person_id = res["people"]["person"]
    tuned_rows = []
    for i, t in enumerate(held):
        r = fit_error(tuned, t, person_id, mesh_resolution, seed=i)
        meshes["finetuned"].append(r.pop("_mesh"))
        tuned_rows.append(r)
    b = float(np.mean([r["two_sided_mm"] for r in base_rows]))
    f = float(np.mean([r["two_sided_mm"] for r in tuned_rows]))
    row = {"person": person.label, "capture": person.capture, "half": person.half, "base_mm": b, "finetuned_mm": f,
           "change": f / b - 1, "scans": [{"base": x, "finetuned": y} for x, y in zip(base_rows, tuned_rows, strict=True)],
           "finetune": {k: res.get(k) for k in ("step", "seconds", "validation", "kept")}, "settings": run.name}
    row["_meshes"] = meshes
    row["_held"] = held
    return row


def summary(rows: list[dict]) -> dict:
    """Mean and worst person, and the same per capture kind."""
    def of(rs):
        return {"people": len(rs), "base_mm": float(np.mean([r["base_mm"] for r in rs])),
                "finetuned_mm": float(np.mean([r["finetuned_mm"] for r in rs])),
                "mean_change": float(np.mean([r["change"] for r in rs])),
                "worst_change": float(max(r["change"] for r in rs)),
                "worst_person": max(rs, key=lambda r: r["change"])["person"]}

    out = of(rows)
    out["captures"] = {c: of([r for r in rows if r["capture"] == c]) for c in CAPTURES
                       if any(r["capture"] == c for r in rows)}
    return out


def run_bench(selected: list[Person], work: str | Path, base_path: str | None, cfg: FinetuneConfig,
              mesh_resolution: int = 256, json_out: str | None = None, surface_points: int = 16_000,
              log=print) -> tuple[list[dict], dict]:
    """Every selected person (:func:`run_person`), then :func:`summary`."""
    from ..model.bundle import ModelBundle
    from ..training.anny import AnnyRig

    work = Path(work)
    base = ModelBundle.load(base_path)
    rig = AnnyRig()
    rows = []
    for p in selected:
        row = run_person(p, work, base_path, base, cfg, rig, mesh_resolution, surface_points, log)
        rows.append(row)
        log(f"{p.label} ({CAPTURES[p.capture].label}; {p.half}): base {row['base_mm']:.2f} mm, fine-tuned "
            f"{row['finetuned_mm']:.2f} mm ({100 * row['change']:+.1f} %)"
            + (f"; {row['finetune']['kept']}" if row["finetune"].get("kept") else ""))
    out = summary(rows)
    if json_out:
        write_json(json_out, {"rows": [{k: v for k, v in r.items() if not k.startswith("_")} for r in rows],
                              "summary": out, "settings": asdict(cfg), "surface_points": surface_points})
    return rows, out
