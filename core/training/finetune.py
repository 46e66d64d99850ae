"""``latenthuman finetune``: a model adapted to new people from their (raw) scans.

The paper's auto-decoder (section 3.3) learns one shape code per identity with the network; here
the base model's network is the start (the shipped one by default), each identity of the data
gets a code (from its scans' fits when the data was imported: the manifest's mean fitted code;
else the base's own code for a base identity, else the mean code) and the codes, and the part
MLPs with a small learning rate (0 keeps the network: codes only), are trained on the data's
losses (raw data: the paper's terms, :mod:`.raw_data`, and two signed-distance targets the scans
give without a watertight mesh: near them the distance to their tangent planes, far from them the
base model's own SDF). The result is a complete model file
(the base's priors, its training identities with their codes, joints and VJointer latents, and
the new identities appended), so every command and the add-on load it as they load the shipped
one. The import's held-out scans (``aside``) judge the run (:mod:`.held_out`): codes alone first,
then the network; the best state they score is written, the run stops when they stop improving, and
the base network is kept unless a changed one beats it. Resumable: the run's state lives beside the
output (``OUT.state/``).
"""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch

from ..errors import UserInputError
from ..model.checkpoint import save_checkpoint
from ..model.network import ModelConfig
from ..progress import Progress
from .dataset import open_dataset
from .finetune_config import FinetuneConfig
from .held_out import HeldOutJudge, aside_samples
from .losses import LossWeights
from .trainer import TrainConfig, Trainer, TrainingData, dataset_paths, losses_used


def dataset_people(paths: list[str]) -> list[tuple[str, dict]]:
    """(label, manifest entry: id, scans, mean fitted code and joints) of the datasets' imported people."""
    return [(label, e) for p in paths for label, e in open_dataset(p).get("identities", {}).items()]


def initial_codes(bundle, data: TrainingData, people: list[tuple[str, dict]]) -> tuple[np.ndarray, np.ndarray]:
    """((I, 64) first codes, (I, 24, 3) joints) of the data's identities (``people``: :func:`dataset_people`)."""
    fitted = {int(entry["id"]): entry for _, entry in people}
    base_ids = bundle.train_identities.tolist()
    codes, joints = [], []
    for k in data.identities.tolist():
        mine = data.code_index == len(codes)
        joints.append(data.t["joints"][mine].double().mean(0).numpy())
        if k in fitted:
            codes.append(np.asarray(fitted[k]["code"], np.float64))
        elif k in base_ids:
            codes.append(bundle.train_codes[base_ids.index(k)].double().numpy())
        else:
            codes.append(bundle.mean_code.double().numpy())
    return np.stack(codes), np.stack(joints)


def finetune(base_path: str | None, data: str | list, out: str | Path, cfg: FinetuneConfig | None = None,
             progress: Progress | None = None) -> dict:
    """Fine-tune ``base_path`` (None: the shipped model) on ``data``; write the model file ``out``."""
    from ..model.bundle import ModelBundle

    cfg = cfg or FinetuneConfig()
    if cfg.steps < 1 or cfg.network_lr < 0 or cfg.lr_codes <= 0:
        raise UserInputError("--steps must be at least 1, --network-lr at least 0 and --lr-codes above 0")
    out = Path(out)
    if out.suffix != ".safetensors":
        raise UserInputError(f"{out}: the fine-tuned model is a .safetensors file")
    bundle = ModelBundle.load(base_path)
    paths = dataset_paths(data)
    td = TrainingData(paths)
    people = dataset_people(paths)
    codes, joints = initial_codes(bundle, td, people)
    anchored = anchor_to_base(bundle, td, codes, cfg.keep_base_m) if cfg.keep_base_m > 0 else 0
    tangent = tangent_targets(td, cfg.tangent_sdf_m) if cfg.tangent_sdf_m > 0 else 0
    tc = TrainConfig(data=paths, steps=cfg.steps, bodies_per_step=cfg.bodies_per_step,
                     surface_per_body=cfg.surface_per_body, near_per_body=cfg.near_per_body,
                     box_per_body=cfg.box_per_body, lr=cfg.network_lr, lr_codes=cfg.lr_codes, lr_halve_every=10**9,
                     pe_anneal_steps=1, checkpoint_minutes=cfg.checkpoint_minutes, seed=cfg.seed, threads=cfg.threads,
                     net_frozen_steps=cfg.codes_steps if cfg.network_lr > 0 else 0,
                     model=ModelConfig(**bundle.header["model"]),
                     losses=LossWeights(dual_manifold=cfg.dual_manifold, normal=cfg.normal_weight,
                                        eikonal=cfg.eikonal_weight))
    state_dir = Path(str(out) + ".state")
    trainer = Trainer(tc, state_dir, data=td, base=bundle, init_codes=torch.from_numpy(codes))
    aside = aside_samples(paths)
    judge = HeldOutJudge(aside, td.identities, cfg.check_every, tc.net_frozen_steps, cfg.patience, state_dir,
                         network_trains=cfg.network_lr > 0 and cfg.steps > tc.net_frozen_steps) if aside else None
    result = trainer.run(progress, after_step=judge)
    kept = None
    if judge is not None and judge.items:
        chosen, kept = judge.choose()  # the best state the held-out scans saw, maybe the base network
        trainer.model.load_state_dict(chosen["model"])
        trainer.codes.data.copy_(chosen["codes"])
    tensors, header = merged_model(bundle, trainer, joints, base_path, cfg)
    validation = judge.report() if judge is not None and judge.items else None
    header["finetune"]["validation"] = validation
    header["finetune"]["kept_base_network"] = kept
    if anchored:
        header["finetune"]["anchored_points"] = anchored
        header["finetune"]["supervision"]["losses"].append("sdf (the base model's, where the scans saw nothing)")
    if tangent:
        header["finetune"]["tangent_points"] = tangent
        header["finetune"]["supervision"]["losses"].append("sdf (to the scans' tangent planes, near them)")
    out.parent.mkdir(parents=True, exist_ok=True)
    save_checkpoint(out, tensors, header)
    return {**result, "identities": len(td.identities), "supervision": header["finetune"]["supervision"],
            "validation": validation, "kept": kept,
            "anchored_points": anchored, "tangent_points": tangent,
            "people": {label: int(e["id"]) for label, e in people}}


def anchor_to_base(bundle, data: TrainingData, codes: np.ndarray, keep_base_m: float) -> int:
    """Give the raw samples' near and box points farther than ``keep_base_m`` from every point of
    their scan the base model's SDF (its blend, at the sample's pose, with the identity's first
    code) as a regression target, in place; returns how many. A raw scan says nothing there, and a
    network fine-tuned on it alone drifts where no camera looked (measured: the soles and the
    shoulders of a person seen by three depth views)."""
    from scipy.spatial import cKDTree

    from ..model.posed_sdf import BodyEvaluator

    t = data.t
    count = 0
    for i in np.flatnonzero(data.raw):
        tree = cKDTree(t["surf_points"][i].numpy())
        ev = BodyEvaluator(bundle.sdf, torch.from_numpy(codes[int(data.code_index[i])]).float(), t["joints"][i],
                           t["theta"][i])
        for pts_key, sdf_key in (("near_points", "near_sdf"), ("box_points", "box_sdf")):
            pts = t[pts_key][i]
            far = torch.from_numpy(tree.query(pts.numpy())[0] > keep_base_m)
            if far.any():
                t[sdf_key][i, far] = ev.sdf(pts[far])
                count += int(far.sum())
    return count


def tangent_targets(data: TrainingData, within_m: float, k: int = 4) -> int:
    """Give the raw samples' near points that lie within ``within_m`` of their scan's surface a
    signed distance target, in place: the mean over their ``k`` nearest scan points p_i of
    (x - p_i) . n_i, the distance to those points' tangent planes (Hoppe et al. 1992; averaged as
    implicit moving least squares do, which smooths the scan's noise). A point whose nearest scan
    point is farther than ``within_m`` (beyond a hole's edge, off the side) keeps none. Returns how many."""
    from scipy.spatial import cKDTree

    t = data.t
    count = 0
    for i in np.flatnonzero(data.raw):
        pts, nrm = t["surf_points"][i].double().numpy(), t["surf_normals"][i].double().numpy()
        tree = cKDTree(pts)
        x = t["near_points"][i].double().numpy()
        dist, idx = tree.query(x, k=k)
        plane = np.einsum("nkc,nkc->nk", x[:, None, :] - pts[idx], nrm[idx]).mean(1)
        ok = (dist[:, 0] <= within_m) & np.isnan(t["near_sdf"][i].numpy())
        t["near_sdf"][i, ok] = torch.from_numpy(plane[ok]).float()
        count += int(ok.sum())
    return count


def merged_model(bundle, trainer: Trainer, joints: np.ndarray, base_path, cfg: FinetuneConfig) -> tuple[dict, dict]:
    """The base model's tensors with the fine-tuned network, its identities' codes replaced where the
    data had them and the data's new identities appended (codes, joints, VJointer latents)."""
    tensors = dict(bundle.tensors)
    for k, v in trainer.model.state_dict().items():
        tensors[f"sdf.{k}"] = v.detach().clone()
    ids = bundle.train_identities.clone()
    train = bundle.train_codes.clone()
    base_joints = bundle.train_joints.clone() if bundle.train_joints is not None else None
    new_codes, new_ids, new_joints = [], [], []
    for i, k in enumerate(trainer.data.identities.tolist()):
        hit = (ids == k).nonzero()
        if len(hit):
            train[int(hit[0, 0])] = trainer.codes.detach()[i]
        else:
            new_codes.append(trainer.codes.detach()[i])
            new_ids.append(k)
            new_joints.append(torch.from_numpy(joints[i]).float())
    if new_codes:
        train = torch.cat([train, torch.stack(new_codes)])
        ids = torch.cat([ids, torch.tensor(new_ids, dtype=ids.dtype)])
        if base_joints is not None:
            base_joints = torch.cat([base_joints, torch.stack(new_joints)])
    tensors["codes.train"], tensors["codes.identities"] = train, ids
    if base_joints is not None:
        tensors["codes.joints"] = base_joints
        if bundle.joint_prior is not None:
            with torch.no_grad():
                tensors["codes.joint_latents"] = bundle.joint_prior.encode(base_joints)[0]
    header = json.loads(json.dumps(bundle.header))
    header["finetune"] = {"base": str(base_path or "shipped"), "config": asdict(cfg), "steps": trainer.step,
                          "seconds": trainer.elapsed, "new_identities": new_ids,
                          "supervision": {**trainer.data.supervision,
                                          "losses": losses_used(trainer.cfg, trainer.data.supervision)}}
    return tensors, header
