"""Shape interpolation for batch rendering (bpy-free): the path through code files, the pose,
render jobs and slices of them.

The paper (section 3.1) gives every body a shape code z_s and a skeleton; the shape space is
continuous, so a path between code files is a family of bodies. ``linear`` interpolates z_s and
the canonical joints directly; ``prior`` interpolates z_s and the skeleton through VJointer's
latent space (section 3.3) and decodes the joints there, which keeps every step a skeleton the
prior considers plausible.

A job (``--job FILE.json``) lists interpolations::

    {"defaults": {"steps": 5, "pose": "A", "engine": "workbench", "resolution": 512},
     "interpolations": [{"name": "short_to_tall", "codes": ["a.npz", "b.npz"]}, ...]}

Its units of work are the (interpolation, step) pairs in order; ``--range a:b`` is the
half-open slice [a, b) of them, so a farm splits a job by ranges and the slices together write
exactly the files one run writes.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch

from ..errors import UserInputError
from ..io.codes import BodyCodes, load_codes
from .skeleton import NUM_JOINTS

ENGINES = {"workbench": "BLENDER_WORKBENCH", "cycles": "CYCLES", "eevee": "BLENDER_EEVEE"}
PATHS = ("linear", "prior")
BODY_MESHES = ("template", "marching-cubes")
#: Workbench's anti-aliasing (Blender's ``scene.display.render_aa``): "fxaa" renders the scene once and
#: smooths its edges; a number renders it that many times, jittered, and averages. Every sample redraws
#: Workbench's shadow volumes: with software OpenGL (a render farm's CPU node, the 2-core EPYC build
#: machine) `latenthuman bench render --resolution 320` measured 0.25 s a picture with fxaa and 1.6 s with 8
ANTIALIASING = ("fxaa", "5", "8", "11", "16", "32")


@dataclass
class Interpolation:
    """One interpolation: what to render and how (every field has a default but ``codes``)."""

    codes: list[str]
    name: str = "interpolation"
    steps: int = 5
    through: str = "linear"
    pose: str = "A"
    engine: str = "workbench"
    width: int = 512
    height: int = 512
    samples: int = 16  #: Cycles / EEVEE samples
    antialiasing: str = "fxaa"  #: Workbench (:data:`ANTIALIASING`)
    mesh_resolution: int = 128  #: the marching-cubes grid (body_mesh "marching-cubes")
    #: "template": the body template (one topology and UV map for every step, posed onto the SDF);
    #: "marching-cubes": a new surface per step (core.model.extract)
    body_mesh: str = "template"
    meshes: list[str] = field(default_factory=list)  #: "ply" and/or "glb"
    mp4: bool = False
    fps: int = 12

    def check(self) -> Interpolation:
        if len(self.codes) < 2:
            raise UserInputError(f"{self.name}: give at least two code files to interpolate between")
        if self.steps < 2:
            raise UserInputError(f"{self.name}: --steps must be at least 2 (got {self.steps})")
        if self.engine not in ENGINES:
            raise UserInputError(f"{self.name}: unknown engine {self.engine!r}; use one of {', '.join(ENGINES)}")
        if self.through not in PATHS:
            raise UserInputError(f"{self.name}: unknown path {self.through!r}; use linear or prior")
        if not (16 <= self.width <= 8192 and 16 <= self.height <= 8192):
            raise UserInputError(f"{self.name}: resolution {self.width}x{self.height} outside 16..8192")
        if self.body_mesh not in BODY_MESHES:
            raise UserInputError(f"{self.name}: unknown body mesh {self.body_mesh!r}; use {' or '.join(BODY_MESHES)}")
        if not 16 <= self.mesh_resolution <= 1024:
            raise UserInputError(f"{self.name}: mesh resolution must be 16..1024")
        if self.samples < 1:
            raise UserInputError(f"{self.name}: samples must be at least 1")
        if str(self.antialiasing).lower() not in ANTIALIASING:
            raise UserInputError(f"{self.name}: unknown anti-aliasing {self.antialiasing!r}; use "
                                 f"{', '.join(ANTIALIASING)}")
        self.antialiasing = str(self.antialiasing).lower()
        bad = [m for m in self.meshes if m not in ("ply", "glb")]
        if bad:
            raise UserInputError(f"{self.name}: unknown mesh formats {bad}; use ply or glb")
        if not self.name or "/" in self.name or self.name.startswith("."):
            raise UserInputError(f"interpolation name {self.name!r} cannot be a folder name")
        return self

    def to_dict(self) -> dict:
        return asdict(self)


def load_job(path: str | Path) -> list[Interpolation]:
    """A job file -> its interpolations (code paths resolved against the job file's folder)."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise UserInputError(f"{path}: not a readable JSON job file ({exc})") from None
    if not isinstance(data, dict) or not isinstance(data.get("interpolations"), list) or not data["interpolations"]:
        raise UserInputError(f"{path}: a job needs a non-empty 'interpolations' list")
    defaults = data.get("defaults", {})
    known = set(Interpolation.__dataclass_fields__)
    out, names = [], set()
    for i, item in enumerate(data["interpolations"]):
        spec = {**defaults, **item}
        if "resolution" in spec:
            spec.setdefault("width", spec["resolution"])
            spec.setdefault("height", spec.pop("resolution"))
        unknown = set(spec) - known
        if unknown:
            raise UserInputError(f"{path}: interpolation {i} has unknown keys {sorted(unknown)}")
        spec.setdefault("name", f"interpolation_{i:03d}")
        spec["codes"] = [str((path.parent / c).resolve()) if not Path(c).is_absolute() else c for c in spec.get("codes", [])]
        interp = Interpolation(**spec).check()
        if interp.name in names:
            raise UserInputError(f"{path}: two interpolations are named {interp.name!r}")
        names.add(interp.name)
        out.append(interp)
    return out


def parse_range(text: str | None, total: int) -> tuple[int, int]:
    """``a:b`` (half-open, either side may be empty) -> (a, b) clipped to the job's units."""
    if text is None:
        return 0, total
    try:
        a_s, b_s = text.split(":")
        a = int(a_s) if a_s.strip() else 0
        b = int(b_s) if b_s.strip() else total
    except ValueError:
        raise UserInputError(f"--range {text!r}: expected a:b, e.g. 0:10") from None
    if not 0 <= a < b <= total:
        raise UserInputError(f"--range {text}: must satisfy 0 <= a < b <= {total} (the job has {total} steps)")
    return a, b


def load_path_codes(paths: list[str], checkpoint: str, shape_dim: int, allow_other: bool = False) -> list[BodyCodes]:
    codes = [load_codes(p, shape_dim) for p in paths]
    for p, c in zip(paths, codes, strict=True):
        if c.checkpoint and c.checkpoint != checkpoint and not allow_other:
            raise UserInputError(f"{Path(p).name} was made with model {c.checkpoint}, not this one ({checkpoint}); "
                                 "made for another model, its codes mean nothing to this one (--allow-other-checkpoint to force)")
    return codes


def step_parameters(n_codes: int, steps: int) -> np.ndarray:
    """Evenly spaced positions along the polyline through the code files (0 .. n_codes - 1)."""
    return np.linspace(0.0, n_codes - 1, steps)


def interpolate(codes: list[BodyCodes], t: float, through: str = "linear", joint_prior=None
                ) -> tuple[np.ndarray, np.ndarray]:
    """(shape code, canonical joints) at position ``t`` of the path through ``codes``."""
    k = min(int(np.floor(t)), len(codes) - 2)
    w = float(t - k)
    a, b = codes[k], codes[k + 1]
    z = (1 - w) * a.shape_code + w * b.shape_code
    if through == "linear":
        return z.astype(np.float32), ((1 - w) * a.joints + w * b.joints).astype(np.float32)
    if joint_prior is None:
        raise UserInputError("interpolating through the priors needs a model with priors")
    with torch.no_grad():
        lat = [torch.from_numpy(c.joint_latent) if c.joint_latent is not None
               else joint_prior.encode(torch.from_numpy(c.joints)[None])[0][0] for c in (a, b)]
        joints = joint_prior.decode(((1 - w) * lat[0] + w * lat[1])[None])[0]
    return z.astype(np.float32), joints.numpy().reshape(NUM_JOINTS, 3).astype(np.float32)


def resolve_pose(spec: str) -> np.ndarray:
    """``T``, ``A``, a theta file (.npy (24, 3), or a code file with ``theta``), or
    ``MOTION.npz[:FRAME]`` (an AMASS-style motion; frame 0 by default) -> theta (24, 3),
    project frame, root orientation removed (the body faces the camera)."""
    from .poses import casual_apose

    if spec.upper() == "T":
        return np.zeros((NUM_JOINTS, 3), np.float32)
    if spec.upper() == "A":
        return casual_apose().numpy().reshape(NUM_JOINTS, 3).astype(np.float32)
    file, _, frame = spec.partition(":") if not Path(spec).exists() else (spec, "", "")
    p = Path(file)
    if not p.is_file():
        raise UserInputError(f"--pose {spec!r}: not T, A or an existing theta/motion file")
    if p.suffix == ".npy":
        try:
            theta = np.load(p, allow_pickle=False).astype(np.float32)
        except Exception as exc:
            raise UserInputError(f"{p.name}: not a readable .npy file ({exc})") from None
        if theta.shape != (NUM_JOINTS, 3) or not np.isfinite(theta).all():
            raise UserInputError(f"{p.name}: theta has shape {theta.shape}; expected finite (24, 3)")
    elif p.suffix == ".npz":
        with np.load(p, allow_pickle=False) as z:
            is_codes = "format" in z.files
        if is_codes:
            c = load_codes(p)
            if c.theta is None:
                raise UserInputError(f"{p.name}: the code file holds no theta")
            theta = c.theta
        else:
            from ..io.amass import read_amass
            from ..io.frames import smpl_pose_to_project

            poses, _, _ = read_amass(str(p))
            f = int(frame) if frame else 0
            if not 0 <= f < len(poses):
                raise UserInputError(f"{p.name}: frame {f} outside 0..{len(poses) - 1}")
            theta = smpl_pose_to_project(torch.from_numpy(poses[f : f + 1]), world="amass")[0].numpy().astype(np.float32)
    else:
        raise UserInputError(f"--pose {spec!r}: use T, A, a .npy theta, a code file or an AMASS .npz")
    theta = theta.copy()
    theta[0] = 0.0  # the body faces the camera whatever its recorded heading
    return theta
