"""Evaluating the SDF of one body (fixed codes and pose) at many points, with part culling.

Shared by mesh extraction, evaluation metrics and fitting previews: the skeleton, the pose
features and the posed bone capsules are computed once per body, then points are evaluated in
chunks on their K nearest parts (``candidates=24`` evaluates every part). Counts point-part
evaluations so benchmarks can report them.
"""

from __future__ import annotations

import torch

from ..errors import UserInputError
from .capsules import bone_segments, candidate_parts
from .network import LatentHumanSDF


class BodyEvaluator:
    def __init__(
        self,
        model: LatentHumanSDF,
        shape_code: torch.Tensor,
        joints: torch.Tensor,
        theta: torch.Tensor,
        root: torch.Tensor | None = None,
        candidates: int | None = None,
    ) -> None:
        cfg = model.cfg
        shape_code = torch.as_tensor(shape_code, dtype=torch.float32).reshape(-1)
        joints = torch.as_tensor(joints, dtype=torch.float32).reshape(-1, 3)
        theta = torch.as_tensor(theta, dtype=torch.float32).reshape(-1, 3)
        if shape_code.shape != (cfg.shape_dim,):
            raise UserInputError(f"shape code must have {cfg.shape_dim} values, got {tuple(shape_code.shape)}")
        if joints.shape != (cfg.num_parts, 3) or theta.shape != (cfg.num_parts, 3):
            raise UserInputError(f"joints and theta must be ({cfg.num_parts}, 3)")
        for name, t in (("shape code", shape_code), ("joints", joints), ("theta", theta)):
            if not torch.isfinite(t).all():
                raise UserInputError(f"the {name} contains NaN or infinite values")
        if root is not None:
            root = torch.as_tensor(root, dtype=torch.float32).reshape(1, 3)
            if not torch.isfinite(root).all():
                raise UserInputError("the root translation contains NaN or infinite values")
        self.model = model
        self.k = min(candidates or cfg.candidates, cfg.num_parts)
        self.code = shape_code[None]
        self.joints = joints[None]
        with torch.no_grad():
            self.skel, self.feat = model.pose(theta[None], self.joints, root)
            start, end = bone_segments(self.joints)
            rot, tr = self.skel.bone_transforms[0, :, :3, :3], self.skel.bone_transforms[0, :, :3, 3]
            self.seg_start = (rot @ start[0, :, :, None]).squeeze(-1) + tr
            self.seg_end = (rot @ end[0, :, :, None]).squeeze(-1) + tr
        self.evaluations = 0

    def bounds(self, padding_m: float = 0.08) -> tuple[torch.Tensor, torch.Tensor]:
        """Axis-aligned box containing every posed capsule, grown by ``padding_m``."""
        pts = torch.cat([self.seg_start, self.seg_end])
        r = float(self.model.part_radius.max()) + padding_m
        return pts.min(0).values - r, pts.max(0).values + r

    def parts_for(self, points: torch.Tensor) -> torch.Tensor:
        n = points.shape[0]
        if self.k == self.model.cfg.num_parts:
            return torch.arange(self.k).expand(n, self.k)
        return candidate_parts(points, self.seg_start, self.seg_end, self.model.part_radius, self.k)

    def part_values(self, points: torch.Tensor, need_grad: bool = False, parts: torch.Tensor | None = None,
                    create_graph: bool = True):
        """(N, 3) -> (part SDFs (N, K), part indices (N, K), gradients or None). ``parts`` (N, K)
        overrides the capsule choice (-1 = skip; its value is +inf); ``create_graph`` False when
        only the gradients' values are needed."""
        if parts is None:
            parts = self.parts_for(points)
        bidx = torch.zeros(points.shape[0], dtype=torch.long)
        s, g = self.model.part_sdf(points, bidx, parts, self.code, self.joints, self.skel.bone_transforms,
                                   self.feat, need_grad=need_grad, create_graph=create_graph)
        self.evaluations += int((parts >= 0).sum())
        return s, parts, g

    @torch.no_grad()
    def sdf(self, points: torch.Tensor, chunk: int = 32768) -> torch.Tensor:
        """(N, 3) posed points -> (N,) body SDF (metres)."""
        points = torch.as_tensor(points, dtype=torch.float32)
        out = torch.empty(points.shape[0])
        for i in range(0, points.shape[0], chunk):
            s, _, _ = self.part_values(points[i : i + chunk])
            out[i : i + chunk] = self.model.blend(s)[0]
        return out

    def sdf_and_gradient(self, points: torch.Tensor, chunk: int = 16384) -> tuple[torch.Tensor, torch.Tensor]:
        """(N, 3) posed points -> ((N,) body SDF, (N, 3) its gradient: the SoftMin blend of the parts'
        analytic gradients)."""
        points = torch.as_tensor(points, dtype=torch.float32)
        s_out, g_out = torch.empty(len(points)), torch.empty(len(points), 3)
        for i in range(0, len(points), chunk):
            s, _, g = self.part_values(points[i : i + chunk], need_grad=True, create_graph=False)
            with torch.no_grad():
                value, w = self.model.blend(s.detach())
                s_out[i : i + chunk] = value
                g_out[i : i + chunk] = (w.unsqueeze(-1) * torch.nan_to_num(g.detach(), posinf=0.0, neginf=0.0)).sum(1)
        return s_out, g_out

    @torch.no_grad()
    def part_weights(self, points: torch.Tensor, chunk: int = 32768) -> torch.Tensor:
        """(N, 3) -> (N, 24) SoftMin weights of the parts (rows sum to 1)."""
        return self.sdf_and_part_weights(points, chunk)[1]

    @torch.no_grad()
    def sdf_and_part_weights(self, points: torch.Tensor, chunk: int = 32768) -> tuple[torch.Tensor, torch.Tensor]:
        """(N, 3) -> ((N,) body SDF, (N, 24) SoftMin part weights) from one evaluation of the parts."""
        points = torch.as_tensor(points, dtype=torch.float32)
        values = torch.empty(points.shape[0])
        out = torch.zeros(points.shape[0], self.model.cfg.num_parts)
        for i in range(0, points.shape[0], chunk):
            s, parts, _ = self.part_values(points[i : i + chunk])
            values[i : i + chunk], w = self.model.blend(s)
            out[i : i + chunk].scatter_add_(1, parts, w)
        return values, out

    def surface_points(self, count: int = 3000, seed: int = 0, steps: int = 3) -> torch.Tensor:
        """(<= count, 3) points on the body's zero level set, spread over it: random points of the
        capsules' box within 3 cm of the surface, moved onto it by ``steps`` Newton steps along the
        SDF's gradient (x - s g / |g|^2)."""
        lo, hi = self.bounds(0.02)
        gen = torch.Generator().manual_seed(seed)
        x = lo + (hi - lo) * torch.rand(20 * count, 3, generator=gen)
        x = x[self.sdf(x).abs() < 0.03][:count]
        for _ in range(steps):
            s, g = self.sdf_and_gradient(x)
            x = x - s[:, None] * g / g.square().sum(1, keepdim=True).clamp_min(1e-6)
        return x
