"""``latenthuman train-priors``: the pose VAE and VJointer, with held-out errors;
``latenthuman ship``: merge a trained SDF checkpoint and the priors into one model file."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from . import CommandError


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train-priors", help="train the pose prior (VPoser-style) and VJointer")
    p.add_argument("--out", required=True, help="folder for priors.safetensors and priors.json")
    p.add_argument("--mocap-dir", help="BVH/FBX clips for the pose corpus (without: procedural poses only)")
    p.add_argument("--procedural", type=int, default=20000, help="procedural poses added to the corpus")
    p.add_argument("--identities", type=int, default=3600, help="training shapes for VJointer")
    p.add_argument("--steps", type=int, default=4000)
    p.add_argument("--kl-weight", type=float, default=0.005, help="pose VAE KL weight (VPoser: 0.005)")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=run_priors)
    s = sub.add_parser("ship", help="merge an SDF checkpoint and the priors into one model file")
    s.add_argument("--sdf", required=True, help="latenthuman.safetensors from 'latenthuman train'")
    s.add_argument("--priors", required=True, help="priors.safetensors from 'latenthuman train-priors'")
    s.add_argument("--out", required=True)
    s.set_defaults(func=run_ship)


def run_priors(args: argparse.Namespace) -> int:
    import numpy as np
    import torch

    from ..core.io.files import write_json
    from ..core.model.checkpoint import save_checkpoint
    from ..core.model.poses import sample_procedural
    from ..core.model.priors import (
        PriorConfig,
        joint_reconstruction_error_m,
        pose_reconstruction_error_deg,
        prior_tensors,
        train_pose_vae,
        train_vjointer,
    )
    from ..core.training.anny import AnnyRig
    from ..core.training.identities import sample_identity, test_identities, train_identities
    from .progress import bar

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rig = AnnyRig()
    rng = np.random.default_rng(args.seed)
    report: dict = {}
    # -- pose corpus: mocap (held-out: every 10th second) + procedural --------------------------
    mocap_train = mocap_test = np.zeros((0, 24, 3), np.float32)
    if args.mocap_dir:
        from ..blender.armature_io import mocap_corpus

        mocap, clips = mocap_corpus(args.mocap_dir, rig.canonical({}).joints.numpy())
        block = (np.arange(len(mocap)) // 30) % 10 == 9  # whole seconds held out, not single frames
        mocap_train, mocap_test = mocap[~block], mocap[block]
        report["mocap_clips"] = clips
    proc = sample_procedural(args.procedural, rng).numpy().astype(np.float32)
    proc_test = sample_procedural(2000, np.random.default_rng(args.seed + 1)).numpy().astype(np.float32)
    # mocap repeated so that it weighs as much as the procedural poses
    reps = max(1, len(proc) // max(1, len(mocap_train))) if len(mocap_train) else 0
    corpus = torch.from_numpy(np.concatenate([proc, *([mocap_train] * reps)]))
    t0 = time.perf_counter()
    with bar(args.steps, "pose prior", unit="step") as pbar:
        def prog(step, total, loss):
            pbar.n = step
            pbar.set_postfix_str(loss, refresh=False)
            pbar.refresh()

        pose_cfg = PriorConfig(steps=args.steps, seed=args.seed, kl_weight=args.kl_weight)
        pose_vae = train_pose_vae(corpus, pose_cfg, prog)
    report["pose"] = {
        "train_poses": {"procedural": len(proc), "mocap": len(mocap_train)},
        "heldout_error_deg": {
            "procedural": pose_reconstruction_error_deg(pose_vae, torch.from_numpy(proc_test)),
            **({"mocap": pose_reconstruction_error_deg(pose_vae, torch.from_numpy(mocap_test))}
               if len(mocap_test) else {}),
        },
        "seconds": time.perf_counter() - t0,
    }
    # -- VJointer on Anny shapes (train identities), held out on the test identities ------------
    def joints_of(ids: list[int]) -> torch.Tensor:
        out_j = []
        for i in range(0, len(ids), 128):
            idents = [sample_identity(k, args.seed, rig.local_change_labels) for k in ids[i : i + 128]]
            out_j.append(rig.canonical_joints([x.phenotype for x in idents], [x.local_changes for x in idents]))
        return torch.cat(out_j).float()

    t0 = time.perf_counter()
    j_train = joints_of(train_identities(args.identities))
    j_test = joints_of(test_identities(max(50, args.identities // 9)))
    with bar(args.steps, "VJointer", unit="step") as pbar:
        def prog2(step, total, loss):
            pbar.n = step
            pbar.set_postfix_str(loss, refresh=False)
            pbar.refresh()

        vj_cfg = PriorConfig(hidden=256, kl_weight=1e-3, steps=args.steps, seed=args.seed)
        vj = train_vjointer(j_train, vj_cfg, prog2)
    report["joints"] = {"train_shapes": len(j_train), "test_shapes": len(j_test),
                        "heldout_error_m": joint_reconstruction_error_m(vj, j_test),
                        "train_error_m": joint_reconstruction_error_m(vj, j_train),
                        "seconds": time.perf_counter() - t0}
    header = {"priors": {"pose_config": pose_cfg.to_dict(), "joints_config": vj_cfg.to_dict(), "report": report}}
    save_checkpoint(out / "priors.safetensors", prior_tensors(pose_vae, vj), header)
    write_json(out / "priors.json", report)
    print(json.dumps({"pose_heldout_error_deg": report["pose"]["heldout_error_deg"],
                      "joints_heldout_error_m": report["joints"]["heldout_error_m"]}))
    return 0


def run_ship(args: argparse.Namespace) -> int:
    import torch

    from ..core.model.checkpoint import load_checkpoint, save_checkpoint
    from ..core.model.priors import load_priors
    from ..core.training.anny import AnnyRig
    from ..core.training.identities import sample_identity

    sdf_t, sdf_h = load_checkpoint(args.sdf)
    pr_t, pr_h = load_checkpoint(args.priors)
    if "priors" not in pr_h:
        raise CommandError(f"{args.priors} holds no priors")
    _, vj = load_priors(pr_t, pr_h)
    # the training identities' skeletons: their canonical joints and VJointer latents
    rig = AnnyRig()
    seed = sdf_h["train"].get("seed", 0)
    ids = sdf_t["codes.identities"].tolist()
    joints = []
    for i in range(0, len(ids), 128):
        idents = [sample_identity(k, seed, rig.local_change_labels) for k in ids[i : i + 128]]
        joints.append(rig.canonical_joints([x.phenotype for x in idents], [x.local_changes for x in idents]))
    joints_t = torch.cat(joints).float()
    with torch.no_grad():
        latent = vj.encode(joints_t)[0]
    tensors = {**sdf_t, **pr_t, "codes.joints": joints_t, "codes.joint_latents": latent}
    header = {**sdf_h, **pr_h}
    save_checkpoint(args.out, tensors, header)
    size = Path(args.out).stat().st_size / 2**20
    print(f"wrote {args.out} ({size:.1f} MiB): SDF network, {len(ids)} identities, pose prior, VJointer")
    return 0
