"""The piecewise SDF network, its losses, training (resume, distributed) and checkpoints."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest
import torch
from latenthuman.core.errors import UserInputError
from latenthuman.core.model.checkpoint import FORMAT, load_checkpoint, save_checkpoint
from latenthuman.core.model.network import LatentHumanSDF, ModelConfig
from latenthuman.core.model.posed_sdf import BodyEvaluator
from latenthuman.core.training.trainer import TrainConfig, Trainer

pytest.importorskip("anny")


@pytest.fixture(scope="module")
def body_joints():
    from latenthuman.core.training.anny import AnnyRig

    return AnnyRig().canonical({}).joints.float()


def _random_model(seed: int = 0) -> LatentHumanSDF:
    torch.manual_seed(seed)
    m = LatentHumanSDF(ModelConfig())
    with torch.no_grad():  # move away from the pure-sphere init so parts differ
        for v in m.mlps.v:
            v.add_(0.05 * torch.randn_like(v))
    m.eval()
    return m


def test_geometric_init_starts_each_part_as_a_sphere(body_joints):
    from latenthuman.core.model.capsules import bone_segments

    torch.manual_seed(0)
    m = LatentHumanSDF(ModelConfig())
    ev = BodyEvaluator(m, torch.zeros(64), body_joints, torch.zeros(24, 3))
    start, end = bone_segments(body_joints[None])
    centre = (0.5 * (start + end))[0]  # (24, 3)
    g = torch.Generator().manual_seed(2)
    u = torch.nn.functional.normalize(torch.randn(24, 20, 3, generator=g), dim=-1)
    d = 0.1 + 0.2 * torch.rand(24, 20, 1, generator=g)
    x = (centre[:, None] + d * u).reshape(-1, 3)
    parts = torch.arange(24).repeat_interleave(20)[:, None]
    s, _, grad = ev.part_values(x, need_grad=True, parts=parts)
    expected = d.reshape(-1) - m.cfg.init_radius_m
    err = (s[:, 0] - expected).detach()
    # s_b ~ |x - c_b| - r on average (64-wide layers make the init noisier than IGR's 512)
    assert float(err.abs().mean()) < 0.06
    corr = np.corrcoef(s[:, 0].detach().numpy(), expected.numpy())[0, 1]
    assert corr > 0.6
    assert float((grad[:, 0].norm(dim=-1) - 1).abs().mean().detach()) < 0.3


def test_part_culling_matches_every_part_near_the_surface(shipped):
    """On the trained model the K nearest capsules hold every part that matters near the body."""
    from latenthuman.core.model.poses import sample_procedural
    from latenthuman.core.training.anny import AnnyRig

    body = AnnyRig().canonical({"age": 0.8, "weight": 0.7})
    theta = sample_procedural(1, np.random.default_rng(5))[0]
    verts, _ = body.pose(theta)
    code = shipped.mean_code
    ev_k = BodyEvaluator(shipped.sdf, code, body.joints, theta)
    ev_all = BodyEvaluator(shipped.sdf, code, body.joints, theta, candidates=24)
    g = torch.Generator().manual_seed(1)
    x = (verts[0, ::7].float() + 0.01 * torch.randn(len(verts[0, ::7]), 3, generator=g))
    s_k, s_all = ev_k.sdf(x), ev_all.sdf(x)
    near = s_all.abs() < 0.02
    assert near.sum() > 500
    err = (s_k - s_all)[near].abs()
    # dropping parts can only raise the SoftMin. Where many torso parts overlap, SoftMin over
    # more parts is lower by up to log(n)/lambda; the network is trained on the K nearest parts,
    # so those define its surface. Measured on the shipped model: mean 0.1 mm, 99th percentile 2.5 mm.
    assert (s_k >= s_all - 1e-6).all()
    assert float(err.mean()) < 2e-4, float(err.mean())
    assert float(err.quantile(0.99)) < 4e-3, float(err.quantile(0.99))
    assert ev_k.evaluations * 5 < ev_all.evaluations


def test_bad_codes_raise_clear_errors(body_joints):
    m = _random_model()
    with pytest.raises(UserInputError, match="NaN"):
        BodyEvaluator(m, torch.full((64,), float("nan")), body_joints, torch.zeros(24, 3))
    with pytest.raises(UserInputError, match="64 values"):
        BodyEvaluator(m, torch.zeros(32), body_joints, torch.zeros(24, 3))


def _cfg(data, **kw) -> TrainConfig:
    base = dict(data=str(data), steps=8, bodies_per_step=2, surface_per_body=64, near_per_body=32, box_per_body=16,
                log_every=1, checkpoint_minutes=1000, seed=3, threads=1, lr=5e-4)
    base.update(kw)
    return TrainConfig.from_dict(base)


def test_training_reduces_the_losses_and_writes_outputs(tiny_dataset, tmp_path):
    cfg = _cfg(tiny_dataset, steps=40, surface_per_body=256, near_per_body=128, box_per_body=64)
    tr = Trainer(cfg, tmp_path / "run")
    first = [tr.train_step() for _ in range(5)]
    tr.run()
    import csv

    rows = list(csv.DictReader(open(tmp_path / "run" / "log.csv")))
    last = rows[-5:]
    for term in ("manifold", "sdf", "normal"):
        before = np.mean([f[term] for f in first])
        after = np.mean([float(r[term]) for r in last])
        assert after < 0.8 * before, f"{term} did not go down: {before:.4f} -> {after:.4f}"
    for name in ("latenthuman.safetensors", "loss.png", "train_state.pt"):
        assert (tmp_path / "run" / name).stat().st_size > 0


def test_resume_is_exact(tiny_dataset, tmp_path):
    straight = Trainer(_cfg(tiny_dataset), tmp_path / "a")
    straight.run()
    half = Trainer(_cfg(tiny_dataset, steps=4), tmp_path / "b")
    half.run()
    resumed = Trainer(_cfg(tiny_dataset), tmp_path / "b")  # same folder: resumes at step 4
    assert resumed.step == 4
    resumed.run()
    for (n, p), (_, q) in zip(straight.model.state_dict().items(), resumed.model.state_dict().items(), strict=True):
        assert torch.equal(p, q), f"{n} differs after resume"
    assert torch.equal(straight.codes, resumed.codes)
    with pytest.raises(UserInputError, match="another config"):
        Trainer(_cfg(tiny_dataset, lr=1e-3), tmp_path / "b")


def test_two_cpu_processes_keep_identical_weights(tiny_dataset, tmp_path, repo_root):
    cfg = tmp_path / "cfg.json"
    cfg.write_text(json.dumps({**json.loads(json.dumps(_cfg(tiny_dataset).__dict__, default=lambda o: o.__dict__)),
                               "steps": 3}))
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    r = subprocess.run([sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "--master_port", "29517",
                        str(repo_root / "tests" / "distributed_check.py"), str(cfg), str(tmp_path / "ddp")],
                       capture_output=True, text=True, timeout=600, env=env)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-3000:]
    w0 = torch.load(tmp_path / "ddp" / "rank0.pt", weights_only=True)
    w1 = torch.load(tmp_path / "ddp" / "rank1.pt", weights_only=True)
    assert w0.keys() == w1.keys()
    for k in w0:
        assert torch.equal(w0[k], w1[k]), k
    # and the ranks really saw different bodies (otherwise the test would prove nothing)
    assert (tmp_path / "ddp" / "rank0_batch.txt").read_text() != (tmp_path / "ddp" / "rank1_batch.txt").read_text()


def test_checkpoint_errors_name_the_file(tmp_path):
    good = tmp_path / "m.safetensors"
    save_checkpoint(good, {"x": torch.zeros(3)}, {"model": {}})
    t, h = load_checkpoint(good)
    assert torch.equal(t["x"], torch.zeros(3))
    truncated = tmp_path / "t.safetensors"
    truncated.write_bytes(good.read_bytes()[:40])
    with pytest.raises(UserInputError, match="t.safetensors"):
        load_checkpoint(truncated)
    junk = tmp_path / "junk.safetensors"
    junk.write_text("hello")
    with pytest.raises(UserInputError, match="not a LatentHuman checkpoint"):
        load_checkpoint(junk)
    from safetensors.torch import save_file

    other = tmp_path / "other.safetensors"
    save_file({"x": torch.zeros(1)}, str(other), metadata={"format": "latenthuman-model/0"})
    with pytest.raises(UserInputError, match=f"reads '{FORMAT}'"):
        load_checkpoint(other)
    with pytest.raises(UserInputError, match="does not exist"):
        load_checkpoint(tmp_path / "missing.safetensors")


def test_grouped_part_mlps_match_the_per_part_loop():
    """forward_grouped (one bmm per layer over blocks of one (body, part) group) gives every row
    the value and input gradient of its own part's MLP, for uneven groups, several bodies and
    groups with no rows."""
    from latenthuman.core.model.network import grouped_layout

    m = _random_model(3)
    mlps = m.mlps
    g = torch.Generator().manual_seed(0)
    for n, bodies in ((7, 1), (2400, 1), (5000, 3)):
        enc = torch.randn(n, 39, generator=g, requires_grad=True)
        # uneven: part 0 holds half the rows, some groups none
        groups = torch.where(torch.rand(n, generator=g) < 0.5, torch.zeros(n, dtype=torch.long),
                             torch.randint(0, 24 * bodies, (n,), generator=g))
        cond = torch.randn(24 * bodies, 64, generator=g)
        out = mlps.forward_grouped(enc, groups, cond, 39)
        ws = mlps.weights()
        ref = torch.zeros(n)
        for grp in groups.unique().tolist():  # the reference: each group's own MLP on its own rows
            rows = (groups == grp).nonzero()[:, 0]
            part = grp % 24
            h = enc[rows] @ ws[0][part, :39] + cond[grp]
            for li in range(1, len(ws)):
                h = torch.nn.functional.softplus(h, beta=mlps.beta) @ ws[li][part] + mlps.b[li][part]
            ref = ref.index_put((rows,), h[:, 0])
        assert torch.allclose(out, ref, atol=1e-5), float((out - ref).abs().max())
        with torch.no_grad():  # the no-grad path: rows sorted by group, beta folded into the weights
            fast = mlps.forward_grouped(enc, groups, cond, 39)
        assert torch.allclose(fast, ref, atol=1e-5), float((fast - ref).abs().max())
        (go,) = torch.autograd.grad(out.sum(), enc)
        (gr,) = torch.autograd.grad(ref.sum(), enc)
        assert torch.allclose(go, gr, atol=1e-4)
        dest, block_group, block = grouped_layout(groups, 24 * bodies)
        assert len(dest.unique()) == n  # every row its own slot
        assert (block_group[dest // block] == groups).all()  # in a block of its group


def test_weight_normalisation_cache_follows_parameter_changes():
    m = _random_model(4)
    with torch.no_grad():
        before = [w.clone() for w in m.mlps.weights()]
        assert m.mlps.weights()[0] is m.mlps.weights()[0]  # frozen use: computed once
        m.mlps.g[0].mul_(2.0)  # an in-place change bumps the version: recomputed
        after = m.mlps.weights()
    assert torch.allclose(after[0], 2 * before[0]) and torch.allclose(after[1], before[1])
    # while training (parameters require gradients) the weights stay in the graph
    w = m.mlps.weights()[1]
    assert w.requires_grad and w.grad_fn is not None


def test_bone_segments_of_leaves_extend_the_parent_bone():
    from latenthuman.core.model.capsules import bone_segments
    from latenthuman.core.model.skeleton import BONE_TAIL_CHILD, PARENTS

    j = torch.randn(2, 24, 3, generator=torch.Generator().manual_seed(1))
    start, end = bone_segments(j)
    assert torch.equal(start, j)
    for b, c in enumerate(BONE_TAIL_CHILD):
        want = j[:, c] if c >= 0 else j[:, b] + 0.6 * (j[:, b] - j[:, PARENTS[b]])
        assert torch.allclose(end[:, b], want)


def test_part_sdf_without_autograd_matches_the_autograd_path(body_joints):
    """part_sdf's no-grad path (pairs sorted by (body, part), each group's points transformed with
    one product) gives the autograd path's values, for two bodies, skipped (-1) slots and a part
    that no point uses."""
    m = _random_model(5)
    g = torch.Generator().manual_seed(1)
    joints = torch.as_tensor(body_joints, dtype=torch.float32)[None].expand(2, -1, -1)
    theta = 0.3 * torch.randn(2, 24, 3, generator=g)
    skel, feat = m.pose(theta, joints)
    codes = torch.randn(2, 64, generator=g)
    pts = 0.5 * torch.randn(3000, 3, generator=g)
    bidx = (torch.rand(3000, generator=g) < 0.4).long()
    parts = torch.randint(0, 23, (3000, 4), generator=g)  # part 23 unused
    parts[::7, 2:] = -1
    ref, _ = m.part_sdf(pts, bidx, parts, codes, joints, skel.bone_transforms, feat)  # parameters need grad
    with torch.no_grad():
        fast, _ = m.part_sdf(pts, bidx, parts, codes, joints, skel.bone_transforms, feat)
        full, _ = m.part_sdf(pts, bidx, parts[:, :2], codes, joints, skel.bone_transforms, feat)
    assert torch.isinf(fast[::7, 2:]).all() and torch.isfinite(fast[:, :2]).all()
    ok = torch.isfinite(ref)
    assert torch.equal(ok, torch.isfinite(fast))
    assert torch.allclose(fast[ok], ref[ok].detach(), atol=1e-5), float((fast[ok] - ref[ok]).abs().max())
    assert torch.allclose(full, ref[:, :2].detach(), atol=1e-5)


def test_softplus_in_place_matches_torch():
    """softplus1_ (max(log(1 + exp(min(u, 20))), u), in place) against torch's softplus over the whole
    float range, including where exp overflows."""
    from latenthuman.core.model.network import softplus1_

    u = torch.cat([torch.linspace(-120, 120, 200_001), torch.tensor([-1e30, 1e30, 0.0])])
    ref = torch.nn.functional.softplus(u)
    got = softplus1_(u.clone())
    assert torch.isfinite(got).all()
    assert torch.allclose(got, ref, rtol=1e-6, atol=1e-7), float((got - ref).abs().max())


def test_frozen_network_gradients_match_the_autograd_path(body_joints, monkeypatch):
    """With the weights fixed (fitting, tracking) the part MLPs run as one autograd node
    (_FrozenBlocks: beta folded in, the activation's derivative kept from its forward pass): the same
    SDF values and the same gradients in the points, the shape codes and the pose as the layer-by-layer
    autograd path (taken when a second derivative is needed), for two bodies and skipped (-1) slots."""
    from latenthuman.core.model import network

    m = _random_model(5)
    for p in m.parameters():
        p.requires_grad_(False)
    used = []
    apply = network._FrozenBlocks.apply
    monkeypatch.setattr(network._FrozenBlocks, "apply", lambda *a: used.append(1) or apply(*a))
    g = torch.Generator().manual_seed(2)
    joints = torch.as_tensor(body_joints, dtype=torch.float32)[None].expand(2, -1, -1)
    theta0, codes0 = 0.3 * torch.randn(2, 24, 3, generator=g), torch.randn(2, 64, generator=g)
    pts0 = 0.5 * torch.randn(2000, 3, generator=g)
    bidx = (torch.rand(2000, generator=g) < 0.4).long()
    parts = torch.randint(0, 24, (2000, 4), generator=g)
    parts[::5, 3:] = -1
    weights = torch.randn(2000, 4, generator=g)

    def run(twice):
        theta, codes, pts = (t.clone().requires_grad_(True) for t in (theta0, codes0, pts0))
        skel, feat = m.pose(theta, joints)
        s, _ = m.part_sdf(pts, bidx, parts, codes, joints, skel.bone_transforms, feat, need_grad=twice)
        ok = torch.isfinite(s)
        loss = (torch.where(ok, s, 0.0).sin() * weights).sum()
        return (s.detach(), *torch.autograd.grad(loss, [pts, codes, theta]))

    ref = run(True)
    assert not used
    fast = run(False)
    assert used
    assert torch.equal(torch.isfinite(ref[0]), torch.isfinite(fast[0]))
    ok = torch.isfinite(ref[0])
    assert torch.allclose(fast[0][ok], ref[0][ok], atol=1e-5)
    for name, a, b in zip(("points", "codes", "theta"), ref[1:], fast[1:], strict=True):
        assert a.abs().max() > 0, name
        assert torch.allclose(a, b, rtol=1e-4, atol=1e-4 * float(a.abs().max())), (name, float((a - b).abs().max()))
