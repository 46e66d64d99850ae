"""Shape (identity) sampling over Anny's phenotypes, and the fixed identity splits.

An identity k of a dataset seed S is fully determined by (S, k): its phenotype and local
changes are drawn from generators seeded with both, so identity sets never depend on how many
identities a build asks for. Split rule (mirrors the paper's AMASS/MoVi protocol, every 10th
subject held out): identity k is a *test* identity when k % 10 == 9, otherwise *train*.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

TEST_EVERY = 10


def is_test_identity(k: int) -> bool:
    return k % TEST_EVERY == TEST_EVERY - 1


def train_identities(n: int) -> list[int]:
    """The first n training identity indices."""
    out, k = [], 0
    while len(out) < n:
        if not is_test_identity(k):
            out.append(k)
        k += 1
    return out


def test_identities(n: int) -> list[int]:
    return [TEST_EVERY * i + TEST_EVERY - 1 for i in range(n)]


@dataclass
class Identity:
    index: int
    phenotype: dict[str, float]
    local_changes: dict[str, float] = field(default_factory=dict)
    age_years: float = float("nan")


def sample_identity(
    index: int,
    seed: int,
    local_change_labels: list[str],
    children: bool = False,
    local_change_count: float = 4.0,
) -> Identity:
    """Identity ``index`` of dataset ``seed``.

    Phenotypes come from Anny's own ``SimpleShapeDistribution`` (height, weight, muscle and
    proportions conditioned on a morphological age, calibrated on WHO growth data): adults are
    aged 18-80; with ``children`` the range starts at 5 (Anny covers children; SMPL does not).
    A Poisson number of Anny's local changes (belly, breast, limb girth ...) is added in +-0.5.
    """
    import anny
    from anny.shape_distribution import SimpleShapeDistribution

    global _DIST_CACHE
    key = children
    if key not in _DIST_CACHE:
        model = _anny_stub()
        age = torch.distributions.Uniform(
            torch.tensor(5.0 if children else 18.0, dtype=torch.float64), torch.tensor(80.0, dtype=torch.float64)
        )
        _DIST_CACHE[key] = SimpleShapeDistribution(model, morphological_age_distribution=age)
    dist = _DIST_CACHE[key]
    del anny
    with torch.random.fork_rng():
        torch.manual_seed(np.random.SeedSequence([seed, index, 1]).generate_state(1)[0])
        morphological_age, sample = dist.sample(1)
    phenotype = {k: float(np.clip(float(v.reshape(-1)[0]), 0.0, 1.0)) for k, v in sample.items() if k in _PHEN}
    rng = np.random.default_rng([seed, index, 2])
    local: dict[str, float] = {}
    if local_change_labels and local_change_count > 0:
        n = min(int(rng.poisson(local_change_count)), len(local_change_labels))
        for i in rng.choice(len(local_change_labels), size=n, replace=False):
            local[local_change_labels[int(i)]] = float(rng.uniform(-0.5, 0.5))
    return Identity(index=index, phenotype=phenotype, local_changes=local, age_years=float(morphological_age[0]))


_PHEN = ("gender", "age", "muscle", "weight", "height", "proportions")
_DIST_CACHE: dict[bool, object] = {}


class _anny_stub:  # what SimpleShapeDistribution reads from a model: dtype, device, labels
    dtype = torch.float64
    device = torch.device("cpu")
    phenotype_labels = list(_PHEN)
