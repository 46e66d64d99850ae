"""The piecewise SDF network of LatentHuman (paper section 3.2, Eqs. 1-3).

One small MLP per body part b (24 parts, one per SMPL joint). A posed query point x is taken
into part b's canonical frame, x_b = B_b^-1 x (Eq. 2's input), centred on the part's canonical
bone midpoint and scaled, positionally encoded with coarse-to-fine annealing (Nerfies), and
concatenated with the pose feature z_p^b = Pi_b(concat_j B_j^-1 t_0) (Eq. 1; t_0 = the posed
root) and the shape code z_s. Each part MLP outputs a part SDF s_b (Eq. 2); the body SDF is
SoftMin_b(lambda s_b) with lambda = 50 (Eq. 3).

Parts are evaluated only where they can matter (:func:`candidate_parts`): the K parts whose
capsules (bone segment + a per-part radius) are nearest to the point. Under SoftMin with
lambda = 50 a part 0.1 m above the minimum weighs e^-5, so dropping far parts changes the blend
by at most (1/lambda) log(1 + 24 e^(-lambda * gap)); tests measure the error against evaluating
every part.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import torch
from torch import nn

from .capsules import bone_segments, candidate_parts
from .kinematics import forward_kinematics, invert_rigid
from .skeleton import NUM_JOINTS


@dataclass
class ModelConfig:
    num_parts: int = NUM_JOINTS
    hidden: int = 64  #: width of each part MLP (paper: 64)
    layers: int = 4  #: hidden layers per part (paper: 4)
    shape_dim: int = 64  #: z_s (paper: 64)
    pose_feature_dim: int = 32  #: z_p^b (paper: 32)
    pe_frequencies: int = 6  #: positional-encoding bands
    coord_scale_m: float = 0.25  #: canonical coordinates are divided by this before the MLP
    softmin_lambda: float = 50.0  #: paper: 50
    softplus_beta: float = 100.0  #: IGR's Softplus
    candidates: int = 4  #: K parts evaluated per point
    init_radius_m: float = 0.06  #: geometric init: each part starts as a sphere of this radius

    def to_dict(self) -> dict:
        return asdict(self)


def _part_frames(bone_transforms: torch.Tensor, joints: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(B, 24, 4, 4) bone transforms, (B, 24, 3) canonical joints -> every (body, part) group's frame
    (group = body * 24 + part) as (rotation^T (G, 3, 3), shift (G, 3)): a posed point x (a row) is at
    x @ rotation^T + shift in its part's canonical frame, centred on the part's bone."""
    inv = invert_rigid(bone_transforms).reshape(-1, 4, 4)
    start, end = bone_segments(joints)
    return inv[:, :3, :3].transpose(1, 2), inv[:, :3, 3] - 0.5 * (start + end).reshape(-1, 3)


class PartMLPs(nn.Module):
    """24 weight-normalised MLPs evaluated as one batched module (weights (P, in, out))."""

    def __init__(self, cfg: ModelConfig, in_dim: int, coord_dims: int, pe_dims: int) -> None:
        super().__init__()
        P, H = cfg.num_parts, cfg.hidden
        dims = [in_dim] + [H] * cfg.layers + [1]
        self.beta = cfg.softplus_beta
        self.v = nn.ParameterList()
        self.g = nn.ParameterList()
        self.b = nn.ParameterList()
        for li, (d_in, d_out) in enumerate(zip(dims[:-1], dims[1:], strict=True)):
            w = torch.empty(P, d_in, d_out)
            bias = torch.zeros(P, d_out)
            if li == len(dims) - 2:  # last layer: SDF ~ |x| - r (Atzmon & Lipman's geometric init)
                nn.init.normal_(w, mean=math.sqrt(math.pi) / math.sqrt(d_in), std=1e-4)
                bias.fill_(-cfg.init_radius_m / cfg.coord_scale_m)
            else:
                nn.init.normal_(w, 0.0, math.sqrt(2.0) / math.sqrt(d_out))
                if li == 0:  # IDR rule: only the raw coordinates drive the initial network
                    w[:, coord_dims:, :] = 0.0
            self.v.append(nn.Parameter(w))
            self.g.append(nn.Parameter(w.norm(dim=1)))  # weight norm: W = g * V / ||V||
            self.b.append(nn.Parameter(bias))
        del pe_dims
        self._cache: tuple | None = None  #: (parameter versions, normalised weights), see weights()

    def weights(self) -> list[torch.Tensor]:
        """Every layer's weight-normalised W (P, in, out). Fitting, tracking and extraction keep the
        network fixed: then the normalisation is computed once and kept until a parameter changes
        (their version counters; measured: recomputing it was a tenth of a tracking step). While
        training (parameters that require gradients) it is recomputed on every call."""
        params = [*self.v, *self.g]
        frozen = not any(p.requires_grad for p in params) or not torch.is_grad_enabled()
        key = tuple((id(p), p._version) for p in params)
        if frozen and self._cache is not None and self._cache[0] == key:
            return self._cache[1]
        ws = [v * (g / v.norm(dim=-2).clamp_min(1e-12)).unsqueeze(-2) for v, g in zip(self.v, self.g, strict=True)]
        self._cache = (key, [w.detach() for w in ws]) if frozen else None
        return ws

    def conditioning(self, cond_features: torch.Tensor, coord_dims: int) -> torch.Tensor:
        """First-layer contribution of the per-(body, part) constant inputs (pose feature and
        shape code), computed once per body instead of once per point: (B, P, C) -> (B, P, H)."""
        w = self.weights()[0][:, coord_dims:, :]  # (P, C, H)
        return torch.einsum("bpc,pch->bph", cond_features, w) + self.b[0]

    def forward_grouped(self, enc: torch.Tensor, groups: torch.Tensor, cond: torch.Tensor,
                        coord_dims: int) -> torch.Tensor:
        """Every row on its own group's MLP in one batched product per layer (a grouped GEMM).

        enc (n, E) encoded coordinates; groups (n,) = body * P + part; cond (G, H) the first-layer
        conditioning of every group (:meth:`conditioning`, flattened) -> (n,). Rows are laid out in
        blocks of one group each (:func:`grouped_layout`), so a layer is one ``bmm`` of (blocks,
        rows, in) by the blocks' gathered weights (blocks, in, out) instead of a Python loop over
        the 24 parts (measured: the loop and its per-part weight normalisation were most of a
        tracking step's time). Padding rows are computed and dropped."""
        ws = self.weights()
        if not torch.is_grad_enabled() or not (enc.requires_grad or cond.requires_grad or ws[0].requires_grad):
            return self._forward_sorted(enc, groups, cond, coord_dims, ws)
        dest, block_group, block = grouped_layout(groups, cond.shape[0])
        x = enc.new_zeros(len(block_group) * block, enc.shape[1]).index_copy(0, dest, enc)
        return self.forward_blocks(x.view(len(block_group), block, -1), block_group, cond, coord_dims, ws)[dest]

    def forward_blocks(self, x: torch.Tensor, block_group: torch.Tensor, cond: torch.Tensor,
                       coord_dims: int, ws: list[torch.Tensor] | None = None, twice: bool = True) -> torch.Tensor:
        """x (blocks, rows, E) already laid out in blocks of one group each (:func:`grouped_layout`),
        block_group (blocks,) -> (blocks * rows,): one ``baddbmm`` per layer, differentiable.
        With the weights fixed (fitting, tracking) and no second derivative needed (``twice`` False),
        :class:`_FrozenBlocks` gives the same values and gradients with the activation's derivative
        kept from the forward pass."""
        ws = self.weights() if ws is None else ws
        block_part = block_group % ws[0].shape[0]
        if not twice and not any(w.requires_grad for w in ws) and not any(b.requires_grad for b in self.b):
            w0, c0, layers = self._folded(ws, cond, coord_dims)
            layers = [(w0[block_part], None)] + [(w[block_part], b[block_part][:, None, :]) for w, b in layers]
            return _FrozenBlocks.apply(x, c0[block_group][:, None, :], layers).reshape(-1)
        h = torch.baddbmm(cond[block_group][:, None, :], x, ws[0][:, :coord_dims][block_part])
        for li in range(1, len(ws)):
            h = nn.functional.softplus(h, beta=self.beta)
            h = torch.baddbmm(self.b[li][block_part][:, None, :], h, ws[li][block_part])
        return h.reshape(-1)

    def _forward_sorted(self, enc: torch.Tensor, groups: torch.Tensor, cond: torch.Tensor, coord_dims: int,
                        ws: list[torch.Tensor]) -> torch.Tensor:
        """:meth:`forward_grouped` without autograd (extraction, metrics, previews): rows sorted by group,
        then :meth:`forward_spans`."""
        order, spans = group_spans(groups, cond.shape[0])
        out = self.forward_spans(enc.index_select(0, order), spans, cond, coord_dims, ws)
        return torch.empty_like(out).index_put_((order,), out)

    def _folded(self, ws: list[torch.Tensor], cond: torch.Tensor, coord_dims: int):
        """Softplus's beta folded into the layers (:meth:`forward_spans`): (first weights x beta (P, E, H),
        conditioning x beta, [(weights, bias) of every later layer]: hidden biases x beta, the last
        weights / beta)."""
        beta, last = self.beta, len(ws) - 1
        layers = [(ws[li], self.b[li] * beta) for li in range(1, last)] + [(ws[last] / beta, self.b[last])]
        return ws[0][:, :coord_dims] * beta, cond * beta, layers

    def forward_spans(self, x: torch.Tensor, spans: list[tuple[int, int, int]], cond: torch.Tensor, coord_dims: int,
                      ws: list[torch.Tensor]) -> torch.Tensor:
        """Rows sorted by group, ``spans`` (group, first row, end row), without autograd: each group's
        contiguous rows through every layer (one matrix product per layer) before the next group's,
        while its activations (a few thousand rows x 64) stay in the cache. No padding rows (the
        blocks' padding was up to a third of the work) and no copies into blocks.

        The softplus's beta is folded into the weights: with u = beta z the hidden layers carry
        a = softplus_1(u) = beta softplus_beta(z), so the first layer's weights and conditioning are
        scaled by beta, the hidden biases by beta, the last weights by 1 / beta, and the activation is
        :func:`softplus1_` (five vectorised passes; torch's softplus kernel, whose log1p is not
        vectorised on this build, took 13.8 ns an element against 9.1 for the unfolded form)."""
        P = ws[0].shape[0]
        w0, c0, layers = self._folded(ws, cond, coord_dims)
        out = x.new_empty(len(x))
        for g, a, b in spans:
            p = g % P
            h = torch.addmm(c0[g], x[a:b], w0[p])
            for w, bias in layers:
                h = torch.addmm(bias[p], softplus1_(h), w[p])
            out[a:b] = h[:, 0]
        return out


class _FrozenBlocks(torch.autograd.Function):
    """The part MLPs on blocks of rows (:meth:`PartMLPs.forward_blocks`) with fixed weights, as one
    autograd node: softplus's beta folded into the weights as in :meth:`PartMLPs.forward_spans`
    (u = beta z, the activation softplus_1(u) by :func:`softplus1_`), and its derivative
    sigmoid(u) = e / (1 + e) kept from the same exp, so the backward pass is one product and one
    multiplication a layer. Gradients for the rows and the conditioning (the pose feature and shape
    code's first-layer term) only; first derivatives only (a normal or eikonal term, which needs the
    gradient's own gradient, takes the autograd path). Measured on this build: softplus forward and
    backward 5.3 ns an element, this activation with its derivative 2.8."""

    @staticmethod
    def forward(ctx, x, cond, layers):
        (w0, _), rest = layers[0], layers[1:]
        h = torch.baddbmm(cond, x, w0)
        slopes = []
        for w, bias in rest:
            e = h.clamp(-80.0, 20.0).exp_()
            d = e + 1.0
            slopes.append(e.div_(d))
            a = torch.maximum(d.log_(), h, out=h)  # softplus_1(h), in h's storage
            h = torch.baddbmm(bias, a, w)
        ctx.save_for_backward(*slopes)
        ctx.weights = [w for w, _ in layers]
        ctx.needs = ctx.needs_input_grad[:2]
        return h

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad):
        slopes, ws = ctx.saved_tensors, ctx.weights
        g = grad
        for w, slope in zip(reversed(ws[1:]), reversed(slopes), strict=True):
            g = torch.bmm(g, w.transpose(1, 2)).mul_(slope)
        gx = torch.bmm(g, ws[0].transpose(1, 2)) if ctx.needs[0] else None
        gc = g.sum(1, keepdim=True) if ctx.needs[1] else None
        return gx, gc, None


def group_spans(groups: torch.Tensor, num_groups: int) -> tuple[torch.Tensor, list[tuple[int, int, int]]]:
    """(n,) group of every row -> (the order that sorts the rows by group, [(group, first, end)] of the
    sorted rows' non-empty groups)."""
    order = torch.argsort(groups)
    spans, start = [], 0
    for g, c in enumerate(torch.bincount(groups, minlength=num_groups).tolist()):
        if c:
            spans.append((g, start, start + c))
            start += c
    return order, spans


def softplus1_(u: torch.Tensor) -> torch.Tensor:
    """log(1 + exp(u)) in place, as max(log(1 + exp(clamp(u, -80, 20))), u): exact to float precision
    (log(1 + e^u) >= u, and above 20 the two differ by < 3e-9; below -80 log(1 + e^u) is 0 in float32),
    in five vectorised passes. The lower clamp keeps exp's results normal: most pre-activations times
    beta lie far below -87, where exp gives denormals, which cost this CPU ~6x an ordinary result
    (measured: 63 ms for 6.4 million elements against 10)."""
    t = u.clamp(-80.0, 20.0)
    t.exp_().add_(1.0).log_()
    return torch.maximum(t, u, out=u)


def grouped_layout(groups: torch.Tensor, num_groups: int, block: int | None = None
                   ) -> tuple[torch.Tensor, torch.Tensor, int]:
    """Blocks of rows of one group each, for :meth:`PartMLPs.forward_grouped`.

    groups (n,) in [0, num_groups) -> (dest (n,): every row's slot in the flattened blocks,
    block_group (NB,): each block's group, block: rows per block). The block size is the mean rows
    per group over 2 (at least 16): at most one partly filled block per group, so padding costs at
    most a third of the rows when groups are even and bounded when they are not (one group holding
    most rows gets many full blocks)."""
    n = len(groups)
    counts = torch.bincount(groups, minlength=num_groups)
    if block is None:
        used = max(int((counts > 0).sum()), 1)
        block = max(16, -(-n // (2 * used)))
    nblocks = (counts + block - 1) // block
    first_block = torch.cumsum(nblocks, 0) - nblocks
    first_row = torch.cumsum(counts, 0) - counts
    order = torch.argsort(groups, stable=True)
    g_sorted = groups[order]
    rank = torch.arange(n, device=groups.device) - first_row[g_sorted]
    dest = torch.empty_like(order)
    dest[order] = (first_block[g_sorted] + rank // block) * block + rank % block
    block_group = torch.repeat_interleave(torch.arange(num_groups, device=groups.device), nblocks)
    return dest, block_group, block


class LatentHumanSDF(nn.Module):
    """Body SDF conditioned on a shape code, canonical joints and a pose."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.pe_dims = 3 * 2 * cfg.pe_frequencies
        in_dim = 3 + self.pe_dims + cfg.pose_feature_dim + cfg.shape_dim
        self.mlps = PartMLPs(cfg, in_dim, coord_dims=3, pe_dims=self.pe_dims)
        # Pi_b: R^{24x3} -> R^32 per part (Eq. 1), small init so the pose feature starts weak
        self.pose_proj = nn.Parameter(torch.randn(cfg.num_parts, 3 * NUM_JOINTS, cfg.pose_feature_dim) * 1e-2)
        self.pose_bias = nn.Parameter(torch.zeros(cfg.num_parts, cfg.pose_feature_dim))
        self.register_buffer("part_radius", torch.full((cfg.num_parts,), 0.05))
        self.register_buffer("pe_alpha", torch.tensor(float(cfg.pe_frequencies)))

    # -- pieces -------------------------------------------------------------------------------
    def pose_features(self, bone_transforms: torch.Tensor, root: torch.Tensor) -> torch.Tensor:
        """(B, 24, 4, 4), (B, 3) -> (B, 24, 32): Eq. 1."""
        inv = invert_rigid(bone_transforms)
        t0 = (inv[..., :3, :3] @ root[:, None, :, None]).squeeze(-1) + inv[..., :3, 3]  # (B, 24, 3)
        flat = t0.reshape(t0.shape[0], -1)  # (B, 72)
        return torch.einsum("bi,pio->bpo", flat, self.pose_proj) + self.pose_bias

    def encode(self, local: torch.Tensor) -> torch.Tensor:
        """Scaled canonical coordinates (n, 3) -> [x, windowed sin/cos bands] (n, 3 + 6L)."""
        L = self.cfg.pe_frequencies
        freqs = (2.0 ** torch.arange(L, dtype=local.dtype, device=local.device)) * math.pi
        ang = local[:, :, None] * freqs  # (n, 3, L)
        enc = torch.cat([torch.sin(ang), torch.cos(ang)], dim=-1)
        if float(self.pe_alpha) < L:  # Nerfies' annealing while training; afterwards every window is 1
            j = torch.arange(L, dtype=local.dtype, device=local.device)
            window = (1 - torch.cos(math.pi * (self.pe_alpha - j).clamp(0, 1))) / 2
            enc = enc * window.repeat(2)
        return torch.cat([local, enc.reshape(local.shape[0], -1)], dim=1)

    def set_pe_progress(self, fraction: float) -> None:
        self.pe_alpha.fill_(self.cfg.pe_frequencies * min(max(fraction, 0.0), 1.0))

    # -- evaluation ---------------------------------------------------------------------------
    def part_sdf(
        self,
        points: torch.Tensor,
        batch_index: torch.Tensor,
        parts: torch.Tensor,
        shape_codes: torch.Tensor,
        joints: torch.Tensor,
        bone_transforms: torch.Tensor,
        pose_feat: torch.Tensor,
        need_grad: bool = False,
        create_graph: bool = True,
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Part SDFs of point-part pairs.

        points (N, 3) posed; batch_index (N,) which body; parts (N, K) which parts (-1: none,
        the value is then +inf); shape_codes (B, 64); joints (B, 24, 3) canonical;
        bone_transforms (B, 24, 4, 4); pose_feat (B, 24, 32). Returns s (N, K) in metres and,
        with ``need_grad``, the spatial gradients (N, K, 3) in the posed frame, differentiable
        (for the eikonal and normal losses; ``create_graph=False`` when only their values are
        needed, as by the Gauss-Newton tracker).
        """
        n, k = parts.shape
        valid = parts >= 0
        all_valid = bool(valid.all())
        if all_valid:
            row = torch.arange(n, device=parts.device).repeat_interleave(k)
            pi = parts.reshape(-1)
        else:
            row, col = valid.nonzero(as_tuple=True)
            pi = parts[row, col]
        bi = batch_index[row]
        if not need_grad and not torch.is_grad_enabled():
            flat = self._part_sdf_sorted(points, row, bi, pi, shape_codes, joints, bone_transforms, pose_feat)
            if all_valid:
                return flat.reshape(n, k), None
            return torch.full((n, k), float("inf"), dtype=points.dtype).index_put((row, col), flat), None
        # the rows laid out in blocks of one (body, part) group each (grouped_layout) before anything
        # else: every block's points go into its part's frame with one (rows, 3) x (3, 3) product of the
        # group's transform, instead of a 4 x 4 transform gathered per row (whose backward, an
        # accumulating scatter into 24 transforms, was ~5 % of a fitting step)
        x = points[:, None, :].expand(n, k, 3).reshape(-1, 3) if all_valid else points[row]
        if need_grad and not x.requires_grad:
            x = x.detach().requires_grad_(True)
        rot_t, shift = _part_frames(bone_transforms, joints)
        dest, block_group, block = grouped_layout(bi * self.cfg.num_parts + pi, len(shift))
        nb = len(block_group)
        xb = x.new_zeros(nb * block, 3).index_copy(0, dest, x).view(nb, block, 3)
        local = torch.baddbmm(shift[block_group][:, None, :], xb, rot_t[block_group])
        enc = self.encode(local.reshape(-1, 3) / self.cfg.coord_scale_m).view(nb, block, -1)
        cond = self._group_conditioning(shape_codes, pose_feat)
        flat = self.mlps.forward_blocks(enc, block_group, cond, enc.shape[-1],
                                        twice=need_grad and create_graph)[dest] * self.cfg.coord_scale_m
        grad_flat = torch.autograd.grad(flat.sum(), x, create_graph=create_graph)[0] if need_grad else None
        if not create_graph:
            flat = flat.detach()
        if all_valid:
            return flat.reshape(n, k), None if grad_flat is None else grad_flat.reshape(n, k, 3)
        sdf = torch.full((n, k), float("inf"), dtype=points.dtype, device=points.device)
        sdf = sdf.index_put((row, col), flat)
        grad = None
        if grad_flat is not None:
            grad = torch.zeros(n, k, 3, dtype=points.dtype, device=points.device).index_put((row, col), grad_flat)
        return sdf, grad

    def _group_conditioning(self, shape_codes: torch.Tensor, pose_feat: torch.Tensor) -> torch.Tensor:
        """(B * 24, H) the first-layer conditioning of every (body, part) group: its pose feature and
        shape code through the first layer (:meth:`PartMLPs.conditioning`), group = body * 24 + part."""
        P = self.cfg.num_parts
        cond = self.mlps.conditioning(torch.cat([pose_feat, shape_codes[:, None, :].expand(-1, P, -1)], dim=-1),
                                      3 + self.pe_dims)
        return cond.reshape(-1, cond.shape[-1])

    def _part_sdf_sorted(self, points: torch.Tensor, row: torch.Tensor, bi: torch.Tensor, pi: torch.Tensor,
                         shape_codes: torch.Tensor, joints: torch.Tensor, bone_transforms: torch.Tensor,
                         pose_feat: torch.Tensor) -> torch.Tensor:
        """:meth:`part_sdf`'s values (metres) of the pairs (points[row], part pi of body bi) without
        autograd: the pairs sorted by (body, part) group once; each group's points taken into the
        part's frame with one (n, 3) x (3, 3) product of the group's own transform (instead of a
        gathered 4 x 4 transform per pair multiplied one by one), all of them encoded at once, and
        each group run through its MLP in turn (:meth:`PartMLPs.forward_spans`)."""
        P, scale = self.cfg.num_parts, self.cfg.coord_scale_m
        rot_t, shift = _part_frames(bone_transforms, joints)
        groups = bi * P + pi
        order, spans = group_spans(groups, len(shift))
        ws = self.mlps.weights()
        cond = self._group_conditioning(shape_codes, pose_feat)
        xs = points.index_select(0, row.index_select(0, order))
        local = torch.empty_like(xs)
        for g, a, b in spans:
            torch.addmm(shift[g], xs[a:b], rot_t[g], out=local[a:b])
        # encoded all at once: the elementwise passes of one large tensor run on every thread
        out = self.mlps.forward_spans(self.encode(local.div_(scale)), spans, cond, 3 + self.pe_dims, ws)
        return torch.empty_like(out).index_put_((order,), out.mul_(scale))

    def blend(self, part_values: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """SoftMin over the last axis (Eq. 3): returns (s, weights)."""
        lam = self.cfg.softmin_lambda
        w = torch.softmax(-lam * part_values, dim=-1)
        s = -torch.logsumexp(-lam * part_values, dim=-1) / lam
        return s, w

    def pose(self, theta: torch.Tensor | None, joints: torch.Tensor, root: torch.Tensor | None = None,
             rotations: torch.Tensor | None = None):
        """Forward kinematics plus the pose features of Eq. 1 (``rotations`` (B, 24, 3, 3): local
        rotation matrices instead of theta)."""
        skel = forward_kinematics(theta, joints, root, rotations=rotations)
        feat = self.pose_features(skel.bone_transforms, skel.joints[:, 0])
        return skel, feat

    def sdf(
        self,
        points: torch.Tensor,
        shape_code: torch.Tensor,
        joints: torch.Tensor,
        theta: torch.Tensor,
        root: torch.Tensor | None = None,
        candidates: int | None = None,
        chunk: int = 65536,
    ) -> torch.Tensor:
        """Body SDF of one body at posed points (N, 3) -> (N,). ``candidates``: parts per point
        (default the config's K; 24 evaluates every part)."""
        if shape_code.ndim == 1:
            shape_code, joints, theta = shape_code[None], joints[None], theta[None]
            root = None if root is None else root[None]
        k = min(candidates or self.cfg.candidates, self.cfg.num_parts)
        skel, feat = self.pose(theta, joints, root)
        start, end = bone_segments(joints)
        rot, tr = skel.bone_transforms[0, :, :3, :3], skel.bone_transforms[0, :, :3, 3]
        ps = (rot @ start[0, :, :, None]).squeeze(-1) + tr
        pe = (rot @ end[0, :, :, None]).squeeze(-1) + tr
        out = []
        for i in range(0, points.shape[0], chunk):
            x = points[i : i + chunk]
            if k == self.cfg.num_parts:
                parts = torch.arange(k, device=x.device).expand(x.shape[0], k)
            else:
                parts = candidate_parts(x, ps, pe, self.part_radius, k)
            bidx = torch.zeros(x.shape[0], dtype=torch.long, device=x.device)
            s, _ = self.part_sdf(x, bidx, parts, shape_code, joints, skel.bone_transforms, feat)
            out.append(self.blend(s)[0])
        return torch.cat(out)
