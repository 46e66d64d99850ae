"""Training/evaluation datasets: sharded, compressed, deterministic, resumable.

Layout of a dataset folder::

    manifest.json         format, build parameters, shard list (a shard is listed once complete)
    shard_00000.npz ...   ``samples_per_shard`` posed bodies each (numpy .npz, compressed)

Arrays of a shard (S samples, M surface points, Q box points): ``identity`` (S,) int,
``theta`` (S, 24, 3) float32 (project frame), ``joints`` (S, 24, 3) canonical joints,
``phenotype`` (S, 6) in :data:`~latenthuman.core.training.anny.PHENOTYPES` order, ``pose_source``
(S,) 0 = procedural, 1 = mocap, and the supervision of :func:`~latenthuman.core.training.sdf_samples.sample_body`
(``surf_*`` (S, M, ...), ``near_*`` (S, M, ...), ``box_*`` (S, Q, ...); raw datasets, flagged
``"supervision": "raw"`` in the manifest, have NaN signed distances: core.training.raw_data). Bodies are in their
canonical root placement (pelvis rotation zero, no translation), as LEAP and NASA train.

Every sample is a pure function of (seed, identity, pose index), so a build is deterministic
whatever the order or the shard it lands in; an interrupted build resumes at the first shard not
listed in the manifest; a shard is written to a temporary name and renamed when complete.
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch

from ..errors import UserInputError
from ..io.files import ensure_writable_dir, write_json, write_npz
from ..model.poses import sample_procedural
from ..progress import Progress, notify
from .anny import PHENOTYPES, AnnyRig
from .identities import sample_identity, test_identities, train_identities
from .raw_data import RawScanConfig, simulated_raw_sample
from .sdf_samples import SamplingConfig, sample_body

FORMAT = "latenthuman-dataset/1"


@dataclass
class BuildConfig:
    identities: int = 2
    poses_per_identity: int = 2
    seed: int = 0
    split: str = "train"  #: "train" (seen identities) or "test" (unseen identities)
    samples_per_shard: int = 64
    children: bool = False
    local_changes: bool = True
    mocap_fraction: float = 0.5  #: share of poses from the mocap corpus when one is given
    pose_offset: int = 0  #: first pose index (held-out motions of seen identities use an offset)
    sampling: SamplingConfig = field(default_factory=SamplingConfig)
    #: simulated raw scans instead of watertight meshes (core.training.raw_data): no signed distances
    raw: RawScanConfig | None = None

    def identity_indices(self) -> list[int]:
        if self.split == "train":
            return train_identities(self.identities)
        if self.split == "test":
            return test_identities(self.identities)
        raise UserInputError(f"unknown split {self.split!r}; use 'train' or 'test'")


def _sample_keys(cfg: BuildConfig) -> list[tuple[int, int]]:
    return [(k, p) for k in cfg.identity_indices()
            for p in range(cfg.pose_offset, cfg.pose_offset + cfg.poses_per_identity)]


def _pose_for(cfg: BuildConfig, identity: int, pose_index: int, mocap: np.ndarray | None) -> tuple[torch.Tensor, int]:
    rng = np.random.default_rng([cfg.seed, identity, pose_index, 3])
    if mocap is not None and len(mocap) and rng.random() < cfg.mocap_fraction:
        theta = torch.from_numpy(mocap[rng.integers(len(mocap))].astype(np.float64)).clone()
        theta[0] = 0.0
        return theta, 1
    return sample_procedural(1, rng)[0], 0


def build(
    out_dir: str | Path,
    cfg: BuildConfig,
    mocap_poses: np.ndarray | None = None,
    progress: Progress | None = None,
) -> dict:
    """Build (or resume) a dataset. Returns the manifest. ``mocap_poses``: (P, 24, 3) theta."""
    out = ensure_writable_dir(out_dir)
    manifest_path = out / "manifest.json"
    params = {"build": asdict(cfg), "mocap_poses": 0 if mocap_poses is None else int(len(mocap_poses))}
    manifest = {"format": FORMAT, "params": params, "shards": [], "samples": 0,
                "supervision": "watertight" if cfg.raw is None else "raw"}
    if manifest_path.exists():
        old = json.loads(manifest_path.read_text())
        if old.get("format") != FORMAT or old.get("params") != params:
            raise UserInputError(
                f"{out} holds a dataset built with other parameters; use an empty --out folder to build anew"
            )
        manifest = old
    keys = _sample_keys(cfg)
    shards = [keys[i : i + cfg.samples_per_shard] for i in range(0, len(keys), cfg.samples_per_shard)]
    done = {s["file"] for s in manifest["shards"]}
    rig = AnnyRig(local_changes=cfg.local_changes)
    bodies: dict[int, object] = {}
    t0, made = time.perf_counter(), 0
    finished = sum(s["samples"] for s in manifest["shards"])
    for si, shard_keys in enumerate(shards):
        name = f"shard_{si:05d}.npz"
        if name in done:
            continue
        records = []
        for identity, pose_index in shard_keys:
            if identity not in bodies:
                ident = sample_identity(identity, cfg.seed, rig.local_change_labels if cfg.local_changes else [],
                                        children=cfg.children)
                bodies = {identity: (ident, rig.canonical(ident.phenotype, ident.local_changes))}
            ident, body = bodies[identity]
            theta, source = _pose_for(cfg, identity, pose_index, mocap_poses)
            verts, _ = body.pose(theta)
            rng = np.random.default_rng([cfg.seed, identity, pose_index, 4])
            if cfg.raw is None:
                sup = sample_body(verts[0].numpy(), body.faces, body.weights.numpy(), cfg.sampling, rng)
            else:
                sup = simulated_raw_sample(verts[0].numpy(), body.faces, body.weights.numpy(), cfg.raw, cfg.sampling, rng)
            sup.update(
                identity=np.int32(identity), pose_index=np.int32(pose_index), pose_source=np.uint8(source),
                theta=theta.numpy().astype(np.float32), joints=body.joints.numpy().astype(np.float32),
                phenotype=np.array([ident.phenotype.get(k, 0.5) for k in PHENOTYPES], dtype=np.float32),
            )
            records.append(sup)
            made += 1
            notify(progress, finished + made, len(keys), "posed bodies")
        arrays = {k: np.stack([r[k] for r in records]) for k in records[0]}
        write_npz(out / name, compressed=True, **arrays)
        manifest["shards"].append({"file": name, "samples": len(records)})
        manifest["shards"].sort(key=lambda s: s["file"])
        manifest["samples"] = sum(s["samples"] for s in manifest["shards"])
        manifest["complete"] = len(manifest["shards"]) == len(shards)
        write_json(manifest_path, manifest)
    manifest["complete"] = len(manifest["shards"]) == len(shards)
    write_json(manifest_path, manifest)
    elapsed = time.perf_counter() - t0
    manifest["_stats"] = {"made": made, "seconds": elapsed, "samples_per_s": made / elapsed if elapsed else 0.0}
    return manifest


def open_dataset(path: str | Path) -> dict:
    """Read and check a dataset's manifest."""
    path = Path(path)
    mf = path / "manifest.json"
    if not mf.exists():
        raise UserInputError(f"{path} is not a dataset folder (no manifest.json); build one with 'latenthuman data build'")
    manifest = json.loads(mf.read_text())
    if manifest.get("format") != FORMAT:
        raise UserInputError(f"{mf}: format {manifest.get('format')!r}, expected {FORMAT!r}; rebuild the dataset")
    manifest["root"] = str(path)
    return manifest


def iter_shards(manifest: dict) -> Iterator[dict[str, np.ndarray]]:
    for s in manifest["shards"]:
        with np.load(Path(manifest["root"]) / s["file"], allow_pickle=False) as z:
            yield {k: z[k] for k in z.files}


def load_all(path: str | Path) -> dict[str, np.ndarray]:
    """Every sample of a dataset concatenated along the first axis."""
    shards = list(iter_shards(open_dataset(path)))
    if not shards:
        raise UserInputError(f"{path} holds no complete shard yet")
    return {k: np.concatenate([s[k] for s in shards]) for k in shards[0]}
