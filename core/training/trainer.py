"""Training the LatentHuman SDF network with auto-decoded shape codes (paper sections 3.3-3.4).

``latenthuman train --config FILE --out DIR`` drives :func:`train`. Checkpoints (every few
minutes, ``DIR/train_state.pt``, loadable with ``torch.load(weights_only=True)``) hold the model,
the codes, Adam's moments, the step and the sampling generator, so a resumed run takes exactly
the steps the uninterrupted run would have taken. Under ``torchrun`` every process draws its own
bodies; gradients are averaged with an explicit all-reduce (gloo on CPU, nccl on GPU) after each
backward pass, and rank 0 writes the logs and checkpoints.
"""

from __future__ import annotations

import csv
import json
import math
import os
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist

from ..errors import UserInputError
from ..geometry import point_segment_distance
from ..io.files import atomic_path
from ..model.capsules import bone_segments
from ..model.checkpoint import save_checkpoint
from ..model.network import LatentHumanSDF, ModelConfig
from ..model.skeleton import NUM_JOINTS
from ..progress import Progress, notify, terms_text
from ..threads import Threads, running_on, usable_cores
from .dataset import load_all
from .losses import LossWeights, training_losses
from .raw_data import is_raw

STATE_FILE = "train_state.pt"
LOSS_NAMES = ("total", "manifold", "dual_manifold", "normal", "eikonal", "non_manifold", "one_sided",
              "shape_code", "sdf", "part_bound")


@dataclass
class TrainConfig:
    data: str | list = "data_cache/train"  #: a dataset folder, or several (comma-separated or a list): raw and watertight mix
    steps: int = 4000
    bodies_per_step: int = 8
    surface_per_body: int = 400
    near_per_body: int = 300
    box_per_body: int = 100
    lr: float = 1e-4  #: paper: 1e-4, halved on a schedule
    lr_codes: float = 1e-3  #: DeepSDF trains codes ~2-10x faster than the network
    lr_halve_every: int = 1500
    pe_anneal_steps: int = 1500  #: coarse-to-fine: all bands open after this many steps
    checkpoint_minutes: float = 3.0
    log_every: int = 10
    seed: int = 0
    threads: int = 0
    code_init_std: float = 0.01
    max_minutes: float = 0.0  #: stop (with a checkpoint) after this long; 0 = no limit
    far_parts: int = 0  #: random extra parts per point held above the body SDF (see part_bound_loss)
    init_from: str = ""  #: start from another run's train_state.pt (network and codes; fine-tuning)
    net_frozen_steps: int = 0  #: the network's learning rate is 0 for this many steps (fine-tuning: codes first)
    model: ModelConfig = field(default_factory=ModelConfig)
    losses: LossWeights = field(default_factory=LossWeights)

    @staticmethod
    def from_dict(d: dict) -> TrainConfig:
        d = dict(d)
        model = ModelConfig(**d.pop("model", {}))
        losses = LossWeights(**d.pop("losses", {}))
        unknown = set(d) - set(TrainConfig.__dataclass_fields__)
        if unknown:
            raise UserInputError(f"unknown training config keys: {sorted(unknown)}")
        return TrainConfig(model=model, losses=losses, **d)

    @staticmethod
    def load(path: str | Path) -> TrainConfig:
        try:
            return TrainConfig.from_dict(json.loads(Path(path).read_text()))
        except json.JSONDecodeError as exc:
            raise UserInputError(f"{path} is not valid JSON: {exc}") from exc
        except TypeError as exc:
            raise UserInputError(f"{path}: {exc}") from exc


class Batch:
    """The supervision of a batch of bodies as flat tensors (see :func:`training_losses`)."""

    def __init__(self, **kw: torch.Tensor) -> None:
        self.__dict__.update(kw)


class TrainingData:
    """A dataset held in memory as float32 tensors, with a sampler of training batches."""

    def __init__(self, path: str | Path | list) -> None:
        paths = dataset_paths(path)
        parts = [load_all(p) for p in paths]
        shapes = {k: {a[k].shape[1:] for a in parts} for k in parts[0]}
        mixed = [k for k, v in shapes.items() if len(v) > 1]
        if mixed or any(set(a) != set(parts[0]) for a in parts):
            raise UserInputError(f"the datasets {', '.join(paths)} cannot be mixed: they were built with other point "
                                 f"counts ({', '.join(mixed) or 'arrays'} differ); build them with the same "
                                 "--surface-points and --box-points")
        arrays = {k: np.concatenate([a[k] for a in parts]) for k in parts[0]}
        raw = is_raw(arrays)
        self.raw = raw  #: (S,) the samples that carry no signed distances
        #: what the data can supervise (the checkpoint records it): raw samples have no signed distances,
        #: so the SDF regression and the part bound's hinge see only the watertight ones (paper section 3.3)
        self.supervision = {"datasets": paths, "raw_samples": int(raw.sum()), "watertight_samples": int((~raw).sum()),
                            "kind": "raw" if raw.all() else "watertight" if not raw.any() else "mixed"}
        self.n = len(arrays["identity"])
        self.t = {k: torch.from_numpy(np.ascontiguousarray(v)) for k, v in arrays.items()}
        ids = np.unique(arrays["identity"])
        self.identities = ids
        self.code_index = torch.from_numpy(np.searchsorted(ids, arrays["identity"])).long()
        for k in ("surf_parts", "near_parts", "box_parts"):
            self.t[k] = self.t[k].long()

    def part_radii(self) -> torch.Tensor:
        """(24,) per-part capsule radius: median over samples of the 75th-percentile distance of a
        part's surface points to its canonical bone segment (used for part culling)."""
        from ..model.kinematics import forward_kinematics, invert_rigid

        rad = torch.zeros(NUM_JOINTS)
        take = torch.arange(0, self.n, max(1, self.n // 64))
        theta, joints = self.t["theta"][take].double(), self.t["joints"][take].double()
        skel = forward_kinematics(theta, joints)
        inv = invert_rigid(skel.bone_transforms)
        start, end = bone_segments(joints)
        per = [[] for _ in range(NUM_JOINTS)]
        for i, s in enumerate(take.tolist()):
            pts = self.t["surf_points"][s].double()
            lab = self.t["surf_parts"][s, :, 0]
            for b in range(NUM_JOINTS):
                p = pts[lab == b]
                if len(p) < 5:
                    continue
                local = p @ inv[i, b, :3, :3].T + inv[i, b, :3, 3]
                a, e = start[i, b], end[i, b]
                d = point_segment_distance(local, a, e)
                per[b].append(torch.quantile(d, 0.75))
        for b in range(NUM_JOINTS):
            rad[b] = torch.stack(per[b]).median() if per[b] else 0.05
        return rad

    def sample(self, cfg: TrainConfig, gen: torch.Generator) -> tuple[torch.Tensor, Batch]:
        idx = torch.randint(self.n, (cfg.bodies_per_step,), generator=gen)
        t = self.t
        m = t["surf_points"].shape[1]
        q = t["box_points"].shape[1]
        sel_s = torch.randint(m, (len(idx), cfg.surface_per_body), generator=gen)
        sel_n = torch.randint(m, (len(idx), cfg.near_per_body), generator=gen)
        sel_b = torch.randint(q, (len(idx), cfg.box_per_body), generator=gen)

        def take(name: str, sel: torch.Tensor) -> torch.Tensor:
            src = t[name][idx]
            return torch.stack([src[i, sel[i]] for i in range(len(idx))]).flatten(0, 1)

        ns, nn_, nb = sel_s.numel(), sel_n.numel(), sel_b.numel()
        points = torch.cat([take("surf_points", sel_s), take("near_points", sel_n), take("box_points", sel_b)])
        body = torch.cat([torch.arange(len(idx)).repeat_interleave(s.shape[1]) for s in (sel_s, sel_n, sel_b)])
        kind = torch.cat([torch.zeros(ns), torch.ones(nn_), torch.full((nb,), 2.0)]).long()
        forced = torch.full((len(points), 2), -1, dtype=torch.long)
        forced[:ns] = take("surf_parts", sel_s)
        forced[ns : ns + nn_, 0] = take("near_parts", sel_n)
        forced[ns + nn_ :, 0] = take("box_parts", sel_b)
        normals = torch.zeros(len(points), 3)
        normals[:ns] = take("surf_normals", sel_s)
        top_w = torch.zeros(len(points), 2)
        top_w[:ns] = take("surf_weights", sel_s)
        sdf = torch.full((len(points),), float("nan"))
        sdf[ns : ns + nn_] = take("near_sdf", sel_n)
        sdf[ns + nn_ :] = take("box_sdf", sel_b)
        batch = Batch(points=points, body=body, kind=kind, forced=forced, normals=normals, top_weights=top_w,
                      sdf=sdf, theta=t["theta"][idx], joints=t["joints"][idx], codes_index=self.code_index[idx])
        return idx, batch


def part_bound_loss(s: torch.Tensor, s_far: torch.Tensor, far: torch.Tensor, batch: Batch, cfg: TrainConfig) -> torch.Tensor:
    """No part may be more inside than the body: s_b(x) >= s(x) for every part b, because the
    body SDF is the minimum over parts. Where the exact SDF is known (near and box points) every
    evaluated part, near or far, is held above it (a hinge); at surface points a far part that is
    not one of the point's two skinning parts is held above delta (the one-sided loss of Eq. 9).
    Our addition for watertight training data; the weight is ``losses.part_bound``."""
    u = 1.0 / cfg.model.coord_scale_m
    known = torch.isfinite(batch.sdf)
    both = torch.cat([s, s_far], dim=1)
    hinge = torch.relu(batch.sdf[known, None] - both[known]) * u
    surf = batch.kind == 0
    not_label = (far[surf] != batch.forced[surf, 0:1]) & (far[surf] != batch.forced[surf, 1:2])
    d = cfg.losses.os_delta_m
    os_far = torch.nn.functional.softplus((-s_far[surf] + d) / (2 * d), beta=cfg.losses.os_beta)[not_label]
    zero = s.new_zeros(())
    return (hinge.mean() if known.any() else zero) + (os_far.mean() if not_label.any() else zero)


def choose_parts(model: LatentHumanSDF, batch: Batch, skel_bones: torch.Tensor, k: int) -> torch.Tensor:
    """(N, k) parts per point: the forced labels first, then the nearest capsules."""
    start, end = bone_segments(batch.joints)
    rot, tr = skel_bones[..., :3, :3], skel_bones[..., :3, 3]
    ps = (rot @ start[..., None]).squeeze(-1) + tr  # (B, 24, 3) posed segments
    pe = (rot @ end[..., None]).squeeze(-1) + tr
    d = point_segment_distance(batch.points[:, None, :], ps[batch.body], pe[batch.body]) - model.part_radius[None]
    for c in range(batch.forced.shape[1]):
        f = batch.forced[:, c]
        ok = f >= 0
        d[ok, f[ok]] = -1e3 + c  # forced parts first, in order
    return d.topk(k, dim=1, largest=False).indices


class Trainer:
    def __init__(self, cfg: TrainConfig, out_dir: str | Path, rank: int = 0, world: int = 1,
                 data: TrainingData | None = None, base=None, init_codes: torch.Tensor | None = None) -> None:
        """``base``: a :class:`~latenthuman.core.model.bundle.ModelBundle` to start from (fine-tuning:
        its network and part radii; ``init_codes`` (I, 64) the dataset identities' first codes)."""
        self.cfg, self.out, self.rank, self.world = cfg, Path(out_dir), rank, world
        self.out.mkdir(parents=True, exist_ok=True)
        torch.manual_seed(cfg.seed)
        self.data = data or TrainingData(cfg.data)
        self.model = LatentHumanSDF(cfg.model)
        if base is None:
            self.model.part_radius.copy_(self.data.part_radii())
        else:  # the base network, trainable again (a loaded bundle is frozen)
            self.model.load_state_dict(base.sdf.state_dict())
        self.codes = torch.nn.Parameter(torch.randn(len(self.data.identities), cfg.model.shape_dim) * cfg.code_init_std)
        if init_codes is not None:
            self.codes.data.copy_(torch.as_tensor(init_codes, dtype=torch.float32))
        self.opt = torch.optim.Adam([
            {"params": list(self.model.parameters()), "lr": cfg.lr, "name": "net"},
            {"params": [self.codes], "lr": cfg.lr_codes, "name": "codes"},
        ])
        self.gen = torch.Generator().manual_seed(cfg.seed * 1000 + rank)
        self.step = 0
        self.elapsed = 0.0
        if world > 1:
            for p in self._params():
                dist.broadcast(p.data, src=0)
        if cfg.init_from and not (self.out / STATE_FILE).exists():
            st = torch.load(cfg.init_from, weights_only=True)
            self.model.load_state_dict(st["model"])
            if st["codes"].shape != self.codes.shape:
                raise UserInputError(f"{cfg.init_from} has codes for {st['codes'].shape[0]} identities, "
                                     f"this dataset {self.codes.shape[0]}")
            self.codes.data.copy_(st["codes"])
        self._maybe_resume()

    def _params(self) -> list[torch.Tensor]:
        return [*self.model.parameters(), self.codes]

    # -- state --------------------------------------------------------------------------------
    def state(self) -> dict:
        return {
            "model": self.model.state_dict(), "codes": self.codes.detach().clone(),
            "optimizer": self.opt.state_dict(), "step": self.step, "elapsed": self.elapsed,
            "generator": self.gen.get_state(), "torch_rng": torch.get_rng_state(),
            "config": json.dumps(asdict(self.cfg)), "world": self.world,
        }

    def save_state(self) -> None:
        if self.rank != 0:
            return
        with atomic_path(self.out / STATE_FILE) as tmp:
            torch.save(self.state(), tmp)
        self.export(self.out / "latenthuman.safetensors")

    def _maybe_resume(self) -> None:
        path = self.out / STATE_FILE
        if not path.exists():
            return
        st = torch.load(path, weights_only=True)
        if _trajectory_config(json.loads(st["config"])) != _trajectory_config(asdict(self.cfg)):
            raise UserInputError(f"{path} was made with another config; use a new --out folder or the same config")
        self.model.load_state_dict(st["model"])
        self.codes.data.copy_(st["codes"])
        self.opt.load_state_dict(st["optimizer"])
        self.step, self.elapsed = int(st["step"]), float(st["elapsed"])
        if self.rank == 0:
            self.gen.set_state(st["generator"])
        else:  # other ranks: a generator derived from rank and step, deterministic too
            self.gen.manual_seed(self.cfg.seed * 1000 + self.rank + 7919 * self.step)
        torch.set_rng_state(st["torch_rng"])

    # -- one step -----------------------------------------------------------------------------
    def lr_factor(self) -> float:
        return 0.5 ** (self.step // max(1, self.cfg.lr_halve_every))

    def train_step(self) -> dict[str, float]:
        cfg = self.cfg
        f = self.lr_factor()
        frozen = self.step < cfg.net_frozen_steps
        rates = {"net": 0.0 if frozen else cfg.lr, "codes": cfg.lr_codes}
        for g in self.opt.param_groups:
            g["lr"] = rates[g["name"]] * f
        self.model.set_pe_progress(self.step / max(1, cfg.pe_anneal_steps))
        _, batch = self.data.sample(cfg, self.gen)
        skel, feat = self.model.pose(batch.theta, batch.joints)
        parts = choose_parts(self.model, batch, skel.bone_transforms, cfg.model.candidates)
        codes = self.codes[batch.codes_index]
        s, grad = self.model.part_sdf(batch.points, batch.body, parts, codes, batch.joints, skel.bone_transforms,
                                      feat, need_grad=True)
        terms = training_losses(s, grad, parts, batch.kind, batch.normals, batch.top_weights, batch.sdf, codes,
                                cfg.losses, cfg.model.softmin_lambda, cfg.model.coord_scale_m)
        if cfg.far_parts and cfg.losses.part_bound:
            # parts outside the K nearest: without this they are never supervised away from their
            # region, and evaluating every part (the reference for culling) would see arbitrary values
            far = torch.randint(cfg.model.num_parts, (len(batch.points), cfg.far_parts), generator=self.gen)
            s_far, _ = self.model.part_sdf(batch.points, batch.body, far, codes, batch.joints, skel.bone_transforms,
                                           feat, need_grad=False)
            bound = part_bound_loss(s, s_far, far, batch, cfg)
            terms["part_bound"] = bound
            terms["total"] = terms["total"] + cfg.losses.part_bound * bound
        self.opt.zero_grad(set_to_none=False)
        terms["total"].backward()
        if self.world > 1:
            for p in self._params():
                if p.grad is not None:
                    dist.all_reduce(p.grad, op=dist.ReduceOp.SUM)
                    p.grad /= self.world
        self.opt.step()
        self.step += 1
        return {k: float(v.detach()) for k, v in terms.items()}

    # -- the loop -----------------------------------------------------------------------------
    def run(self, progress: Progress | None = None, after_step: Callable[[Trainer], bool] | None = None) -> dict:
        """Train to ``cfg.steps`` (or ``max_minutes``) on ``cfg.threads`` threads; 0: the count
        core.threads chooses for the load (re-chosen as it changes), a world's ranks sharing the cores.
        ``after_step(trainer)`` is called after every step (and once at the start); True stops the run
        there (fine-tuning's held-out stopping rule)."""
        world_share = max(1, usable_cores() // self.world) if self.world > 1 else 0
        with running_on(self.cfg.threads or world_share) as th:
            return self._run(progress, th, after_step)

    def _run(self, progress: Progress | None, th: Threads, after_step=None) -> dict:
        cfg = self.cfg
        log_path = self.out / "log.csv"
        new_log = not log_path.exists() or self.step == 0
        log = open(log_path, "w" if new_log else "a", newline="") if self.rank == 0 else None
        writer = csv.writer(log) if log else None
        if writer and new_log:
            writer.writerow(["step", "seconds", "lr", *LOSS_NAMES])
        last_ckpt = time.perf_counter()
        t_start = time.perf_counter() - self.elapsed
        terms: dict[str, float] = {}
        stopped = bool(after_step and after_step(self))
        try:
            while self.step < cfg.steps and not stopped:
                t0 = time.perf_counter()
                terms = self.train_step()
                self.elapsed = time.perf_counter() - t_start
                if not all(math.isfinite(v) for v in terms.values()):
                    raise FloatingPointError(f"non-finite loss at step {self.step}: {terms}")
                if writer and (self.step % cfg.log_every == 0 or self.step == cfg.steps):
                    writer.writerow([self.step, f"{self.elapsed:.2f}", f"{cfg.lr * self.lr_factor():.3g}",
                                     *(f"{terms.get(k, 0.0):.6g}" for k in LOSS_NAMES)])
                    log.flush()
                notify(progress, self.step, cfg.steps,
                       terms_text({**terms, "step_s": time.perf_counter() - t0},
                                  ("total", "manifold", "normal", "sdf", "step_s")))
                out_of_time = cfg.max_minutes and self.elapsed > 60 * cfg.max_minutes
                if time.perf_counter() - last_ckpt > 60 * cfg.checkpoint_minutes or out_of_time:
                    self.save_state()
                    last_ckpt = time.perf_counter()
                if out_of_time:
                    break
                stopped = bool(after_step and after_step(self))
                th.recheck()
        finally:
            if log:
                log.close()
        self.save_state()
        if self.rank == 0:
            self.export(self.out / "latenthuman.safetensors")
            plot_log(log_path, self.out / "loss.png")
        return {"step": self.step, "seconds": self.elapsed, "last": terms, "stopped_early": stopped}

    def export(self, path: str | Path) -> None:
        """The shippable model file: network, training codes, config (no optimizer)."""
        tensors = {f"sdf.{k}": v for k, v in self.model.state_dict().items()}
        tensors["codes.train"] = self.codes.detach()
        tensors["codes.identities"] = torch.from_numpy(self.data.identities.astype(np.int64))
        header = {"model": asdict(self.cfg.model), "train": {**asdict(self.cfg), "model": None},
                  "steps": self.step, "train_seconds": self.elapsed, "world_size": self.world,
                  "supervision": {**self.data.supervision, "losses": losses_used(self.cfg, self.data.supervision)}}
        save_checkpoint(path, tensors, header)


def dataset_paths(data: str | Path | list) -> list[str]:
    """A config's ``data``: one folder, a comma-separated list, or a JSON list (mixed raw and watertight)."""
    items = data if isinstance(data, list) else str(data).split(",")
    paths = [str(p).strip() for p in items if str(p).strip()]
    if not paths:
        raise UserInputError("no training dataset given")
    return paths


def losses_used(cfg: TrainConfig, supervision: dict) -> list[str]:
    """The loss terms that act in a run: weighted above zero and possible with its data (raw data
    has no signed distance: no SDF regression, and the part bound keeps only its one-sided half)."""
    w = cfg.losses.to_dict()
    names = [n for n in LOSS_NAMES[1:] if w.get(n, 0) > 0 and (n != "part_bound" or cfg.far_parts)]
    if not supervision["watertight_samples"]:
        names = [n + " (one-sided half)" if n == "part_bound" else n for n in names if n != "sdf"]
    return names


#: settings that do not change which steps are taken: a run may resume with other values
_RUN_ONLY = ("steps", "max_minutes", "checkpoint_minutes", "log_every", "threads", "data")


def _trajectory_config(d: dict) -> dict:
    return {k: v for k, v in d.items() if k not in _RUN_ONLY}


def plot_log(log_path: Path, out: Path) -> None:
    from ..plots import loss_curves

    rows = list(csv.DictReader(open(log_path)))
    if not rows:
        return
    steps = np.array([float(r["step"]) for r in rows])
    cols = {k: np.array([float(r[k]) for r in rows]) for k in LOSS_NAMES}
    loss_curves(cols, steps, out)


def init_distributed() -> tuple[int, int]:
    """(rank, world size); initialises torch.distributed under torchrun."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return 0, 1
    backend = "nccl" if torch.cuda.is_available() else "gloo"
    dist.init_process_group(backend=backend)
    return dist.get_rank(), dist.get_world_size()
