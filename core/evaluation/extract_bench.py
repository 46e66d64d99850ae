"""``bench extract``: mesh extraction (paper section 3.4) at 128^3 and 256^3 for (a) multiresolution with every
part (``mise_all``: Occupancy Networks' MISE refinement rule, every part at every point), (b) ours (the grown
narrow band and part culling), and (c) dense with every part; ``grow_all`` (our narrow band, every part) splits
the factor between the band and the culling. One extraction a fresh process, so that its peak memory is its own."""

from __future__ import annotations

import time

import numpy as np

MODES = {
    "ours": {},
    "mise_all": {"candidates": 24, "narrow_band": "mise"},
    "grow_all": {"candidates": 24},
    "dense_all": {"candidates": 24, "dense": True},
}


def bench_body():
    """A held-out identity (the first test identity) in a fixed procedural pose."""
    from ..model.poses import sample_procedural
    from ..training.anny import AnnyRig
    from ..training.identities import sample_identity, test_identities

    rig = AnnyRig()
    ident = sample_identity(test_identities(1)[0], 0, rig.local_change_labels)
    body = rig.canonical(ident.phenotype, ident.local_changes)
    return body.joints.float(), sample_procedural(1, np.random.default_rng(2024))[0].float()


def peak_rss_kb() -> float | None:
    """The process' peak resident memory in KiB (POSIX ``getrusage``; None on Windows, where the
    module does not exist: the benchmark then reports no memory figure)."""
    try:
        import resource
    except ImportError:
        return None
    return float(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)


def extract_one(checkpoint: str | None, resolution: int, mode: str) -> dict:
    """One extraction of the bench body at ``resolution`` in ``mode`` (MODES) after a warm-up: seconds, evaluations,
    peak memory (this process' own: run it in a fresh one), vertices, per-stage seconds and threads."""
    import torch

    from ..model.bundle import ModelBundle
    from ..model.extract import ExtractConfig, extract

    bundle = ModelBundle.load(checkpoint)
    joints, theta = bench_body()
    cfg = ExtractConfig(resolution=resolution, **MODES[mode])
    extract(bundle.sdf, bundle.mean_code, joints, theta, cfg=ExtractConfig(resolution=32))  # warm-up
    base_kb = peak_rss_kb()
    t0 = time.perf_counter()
    mesh = extract(bundle.sdf, bundle.mean_code, joints, theta, cfg=cfg)
    seconds = time.perf_counter() - t0
    peak_kb = peak_rss_kb()
    memory = {} if peak_kb is None else {"peak_mb": round(peak_kb / 1024, 1),
                                         "extraction_peak_increase_mb": round((peak_kb - base_kb) / 1024, 1)}
    return {"seconds": round(seconds, 3), "evaluations": mesh.stats["evaluations"], **memory,
            "vertices": mesh.stats["vertices"], "stages": mesh.stats["stage_seconds"], "threads": torch.get_num_threads()}


