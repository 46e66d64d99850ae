"""Semantic shape controls: Anny's phenotypes (gender, age, muscle, weight, height, proportions) and
the body's height in metres and weight in kilograms, mapped to and from our shape code.

The paper's shape code z_s (section 3.1) has no names: its training identities were Anny bodies
made from phenotype values, so the map from phenotype p to (z_s, canonical joints) is learnt from
what the model already has: a ridge regression on quadratic features of p over the 120 training
identities (their learnt codes and skeletons), and back from z_s to p for a fitted body. Height and
weight are measured on our own bodies (the model's canonical T-pose surface, theta = 0: vertical
extent; volume x :data:`BODY_DENSITY`), regressed on p so that a target in centimetres and kilograms
is reached by solving for Anny's height and weight values (:meth:`PhenotypeMap.solve`). Values outside
what the training people covered are clamped, and the result says which.

Built by ``latenthuman train-phenotypes`` (core.training.phenotype_map, which needs Anny); shipped as
``weights/phenotypes.npz``; read here without Anny.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import UserInputError

PHENOTYPES: tuple[str, ...] = ("gender", "age", "muscle", "weight", "height", "proportions")
#: kg / m^3: the whole body's mean density with the lungs' air (~985-1010 in the literature)
BODY_DENSITY = 1000.0
#: the shipped map (``latenthuman train-phenotypes``)
PHENOTYPES_PATH = Path(__file__).resolve().parents[2] / "weights" / "phenotypes.npz"


def features(p: np.ndarray) -> np.ndarray:
    """(N, 6) phenotypes -> (N, 28) features: 1, p, and every product p_i p_j (i <= j)."""
    p = np.atleast_2d(np.asarray(p, dtype=np.float64))
    n = p.shape[1]
    quad = [p[:, i] * p[:, j] for i in range(n) for j in range(i, n)]
    return np.column_stack([np.ones(len(p)), p, *quad])


@dataclass
class ShapeRequest:
    """A body asked for in semantic terms: Anny values in [0, 1] and, optionally, height in metres and
    weight in kilograms (which then set Anny's height and weight values)."""

    values: dict[str, float] = field(default_factory=dict)
    height_m: float | None = None
    mass_kg: float | None = None
    age_years: float | None = None


@dataclass
class ShapeAnswer:
    code: np.ndarray  #: (64,) surface code
    joints: np.ndarray  #: (24, 3) canonical joints
    phenotype: dict[str, float]  #: the Anny values used (after solving and clamping)
    predicted_height_m: float
    predicted_mass_kg: float
    clamped: list[str] = field(default_factory=list)  #: what was outside the training range, and how


@dataclass
class PhenotypeMap:
    w_shape: np.ndarray  #: (28, 64 + 72) features -> code, joints
    w_measure: np.ndarray  #: (28, 2) features -> height (m), mass (kg) of our body
    w_inverse: np.ndarray  #: (65, 6) [1, code] -> phenotypes
    lo: np.ndarray  #: (6,) the training people's range
    hi: np.ndarray
    mean: np.ndarray  #: (6,) their mean (the default of what is not asked for)
    age_table: np.ndarray  #: (M, 2) Anny's age value and the years it stands for, sorted
    model_id: str  #: core.model.template.codes_fingerprint of the model it was learnt on
    report: dict = field(default_factory=dict)  #: held-out figures of the build

    # -- semantic -> code ---------------------------------------------------------------------
    def predict(self, p: dict[str, float]) -> tuple[np.ndarray, np.ndarray, float, float]:
        x = features(np.array([[p[k] for k in PHENOTYPES]]))
        shape = (x @ self.w_shape)[0]
        height, mass = (x @ self.w_measure)[0]
        return shape[:64].astype(np.float32), shape[64:].reshape(24, 3).astype(np.float32), float(height), float(mass)

    def solve(self, request: ShapeRequest) -> ShapeAnswer:
        """The code and skeleton of a requested body; a requested height / weight is met by Anny's
        height / weight values (Newton on the measurement regression, within the training range)."""
        unknown = set(request.values) - set(PHENOTYPES)
        if unknown:
            raise UserInputError(f"unknown phenotype {sorted(unknown)[0]!r}; use {', '.join(PHENOTYPES)}, "
                                 "height=...cm, weight=...kg, age=...y, bmi=...")
        p = {k: float(v) for k, v in zip(PHENOTYPES, self.mean, strict=True)}
        p.update(request.values)
        clamped = []
        if request.age_years is not None:
            years = self.age_table[:, 1]
            if not years[0] <= request.age_years <= years[-1]:
                clamped.append(f"age {request.age_years:g} y outside the training people's {years[0]:.0f}-{years[-1]:.0f} y")
            p["age"] = float(np.interp(request.age_years, years, self.age_table[:, 0]))
        targets = [(i, t) for i, t in ((0, request.height_m), (1, request.mass_kg)) if t is not None]
        free = [PHENOTYPES.index(("height", "weight")[i]) for i, _ in targets]
        for i, k in enumerate(PHENOTYPES):
            if i not in free and not self.lo[i] - 1e-9 <= p[k] <= self.hi[i] + 1e-9:
                clamped.append(f"{k} {p[k]:.2f} outside the training people's {self.lo[i]:.2f}-{self.hi[i]:.2f}")
                p[k] = float(np.clip(p[k], self.lo[i], self.hi[i]))
        if targets:
            p, off = self._meet(p, targets, free)
            for (i, t), miss in zip(targets, off, strict=True):
                if i == 0 and abs(miss) > 0.005:
                    clamped.append(f"height {100 * t:.0f} cm outside what the training people covered with these "
                                   f"values (reached {100 * (t + miss):.0f} cm)")
                if i == 1 and abs(miss) > 0.5:
                    clamped.append(f"weight {t:.0f} kg outside what the training people covered with these "
                                   f"values (reached {t + miss:.0f} kg)")
        code, joints, height, mass = self.predict(p)
        return ShapeAnswer(code, joints, p, height, mass, clamped)

    def _meet(self, p: dict[str, float], targets: list[tuple[int, float]], free: list[int]):
        """Newton steps on Anny's height / weight values so the measurement regression meets the targets."""
        x = np.array([p[k] for k in PHENOTYPES])
        rows = [i for i, _ in targets]
        goal = np.array([t for _, t in targets])

        def measure(v):
            return (features(v) @ self.w_measure)[0][rows]

        for _ in range(20):
            r = measure(x) - goal
            jac = np.empty((len(rows), len(free)))
            for c, i in enumerate(free):
                d = x.copy()
                d[i] += 1e-4
                jac[:, c] = (measure(d) - measure(x)) / 1e-4
            step = np.linalg.lstsq(jac, -r, rcond=None)[0]
            x[free] = np.clip(x[free] + step, self.lo[free], self.hi[free])
            if np.abs(step).max() < 1e-6:
                break
        out = {k: float(v) for k, v in zip(PHENOTYPES, x, strict=True)}
        return out, measure(x) - goal

    # -- code -> semantic -----------------------------------------------------------------------
    def estimate(self, code) -> dict[str, float]:
        """Anny's values of a body from its code (e.g. a fitted scan's), clipped to [0, 1]; ``age_years``
        from the age value."""
        c = np.asarray(code, dtype=np.float64).reshape(-1)
        p = np.clip(np.concatenate([[1.0], c]) @ self.w_inverse, 0.0, 1.0)
        out = {k: float(v) for k, v in zip(PHENOTYPES, p, strict=True)}
        out["age_years"] = float(np.interp(out["age"], self.age_table[:, 0], self.age_table[:, 1]))
        return out

    # -- file ---------------------------------------------------------------------------------
    def save(self, path: str | Path) -> None:
        import json

        from ..io.files import atomic_path

        with atomic_path(path) as tmp, open(tmp, "wb") as f:
            np.savez(f, w_shape=self.w_shape, w_measure=self.w_measure, w_inverse=self.w_inverse, lo=self.lo,
                     hi=self.hi, mean=self.mean, age_table=self.age_table, model_id=np.array(self.model_id),
                     report=np.array(json.dumps(self.report)))

    @staticmethod
    def load(path: str | Path | None = None) -> PhenotypeMap:
        import json

        path = Path(path) if path else PHENOTYPES_PATH
        if not path.exists():
            raise UserInputError(f"no phenotype map at {path}; make one with 'latenthuman train-phenotypes'")
        with np.load(path) as z:
            return PhenotypeMap(z["w_shape"], z["w_measure"], z["w_inverse"], z["lo"], z["hi"], z["mean"],
                                z["age_table"], str(z["model_id"]), json.loads(str(z["report"])))

    def check_model(self, bundle) -> None:
        """An error when the map was learnt on another model's codes (a fine-tuned or retrained one)."""
        from .template import codes_fingerprint

        if codes_fingerprint(bundle) != self.model_id:
            raise UserInputError("the phenotype map was learnt on another model's training people; make one for "
                                 "this model with 'latenthuman train-phenotypes --checkpoint ...'")


_UNIT = re.compile(r"^\s*([0-9]*\.?[0-9]+)\s*([a-z%]*)\s*$")


def parse_request(items: list[str]) -> ShapeRequest:
    """``height=182cm weight=80kg age=35 gender=0.9 muscle=0.6 bmi=24`` -> :class:`ShapeRequest`.
    Height takes cm, m or mm (or Anny's 0-1 value without a unit), weight kg or lb (or 0-1), age years
    (or 0-1 with no unit below 1); bmi needs a height and sets the weight."""
    req = ShapeRequest()
    bmi = None
    for item in items:
        if "=" not in item:
            raise UserInputError(f"--phenotype takes NAME=VALUE items (e.g. height=182cm), not {item!r}")
        name, raw = (s.strip().lower() for s in item.split("=", 1))
        m = _UNIT.match(raw)
        if not m:
            raise UserInputError(f"cannot read {raw!r} as a value for {name} (e.g. height=182cm, weight=80kg)")
        value, unit = float(m.group(1)), m.group(2)
        if name == "height" and unit:
            scale = {"cm": 0.01, "m": 1.0, "mm": 0.001}.get(unit)
            if scale is None:
                raise UserInputError(f"height in cm, m or mm, not {unit!r}")
            req.height_m = value * scale
        elif name == "weight" and unit:
            scale = {"kg": 1.0, "lb": 0.45359237, "lbs": 0.45359237}.get(unit)
            if scale is None:
                raise UserInputError(f"weight in kg or lb, not {unit!r}")
            req.mass_kg = value * scale
        elif name == "age" and (unit in ("y", "yr", "years") or (not unit and value > 1)):
            req.age_years = value
        elif name == "bmi":
            bmi = value
        elif name in PHENOTYPES:
            if unit or not 0.0 <= value <= 1.0:
                raise UserInputError(f"{name} is an Anny value between 0 and 1 (got {raw!r})")
            req.values[name] = value
        else:
            raise UserInputError(f"unknown phenotype {name!r}; use {', '.join(PHENOTYPES)} or bmi")
    if bmi is not None:
        if req.height_m is None:
            raise UserInputError("bmi needs a height in cm or m (e.g. height=175cm bmi=24)")
        if req.mass_kg is not None:
            raise UserInputError("give either weight or bmi, not both")
        req.mass_kg = bmi * req.height_m**2
    return req


def measure_body(vertices: np.ndarray, faces: np.ndarray) -> tuple[float, float]:
    """(height m, weight kg) of a closed canonical (T-pose, Z-up) body mesh: vertical extent, volume x density."""
    from ..geometry import signed_volume

    v = np.asarray(vertices, dtype=np.float64)
    return float(v[:, 2].max() - v[:, 2].min()), float(abs(signed_volume(v, np.asarray(faces))) * BODY_DENSITY)
