"""The fine-tune's settings (:mod:`.finetune`), without torch: the command line's defaults are these
(``latenthuman finetune``, ``bench finetune``: cli/finetune.py) and its parser is built without
importing torch."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class FinetuneConfig:
    steps: int = 600  #: bench finetune (identity 29, 1 mm): 27 % lower fit error at 300 steps, 28 % at 600
    network_lr: float = 5e-5  #: the part MLPs' learning rate (0: only the codes move; bench finetune measures 5e-5)
    lr_codes: float = 2e-3
    bodies_per_step: int = 4
    surface_per_body: int = 400
    near_per_body: int = 300
    box_per_body: int = 100
    #: the first steps train the codes alone (the base network as it knows these people): a candidate
    #: the held-out scans may prefer to any changed network (core.training.held_out)
    codes_steps: int = 100
    #: the held-out scans (data import-scans --keep-aside) score the model every this many steps; the
    #: best state is written, and the run stops after ``patience`` scores without a better one
    check_every: int = 50
    patience: int = 4
    seed: int = 0
    threads: int = 0
    checkpoint_minutes: float = 2.0
    #: the dual manifold's weight (losses.LossWeights): below the blend's manifold weight on raw data, see there
    dual_manifold: float = 0.3
    #: the normal and eikonal terms' weights (losses.LossWeights; the paper's 1.0 and 0.1). A raw scan's
    #: normals are estimated from a few thousand noisy points: at full weight the adapted part MLPs
    #: followed their roughness (small bumps, a larger error on a 256^3 mesh than on a 128^3 one); a
    #: tenth of it with a five times stronger eikonal term keeps the surface smooth (bench finetune)
    normal_weight: float = 0.1
    eikonal_weight: float = 0.5
    #: raw samples' off-surface points farther than this from every point of their scan take the base
    #: model's SDF as their target: where the scans saw nothing (soles, under the arms) the base stays
    #: (0: off)
    keep_base_m: float = 0.02
    #: raw samples' near points within this of their scan take Hoppe et al.'s (1992) signed distance
    #: to the scan's tangent planes as their target (averaged over the nearest scan points: IMLS);
    #: the points farther along a plane than this from every scan point keep no target (0: off)
    #: bench finetune (identity 29, 1 mm; the model card): 28 % lower fit error without, 29.9 % with 8 mm
    #: and 8 neighbours (a thin ear smoothed away), held-out scans 6 / 8 / 5 1.65 / 1.72 / 1.43 -> 1.59 /
    #: 1.49 / 1.39 mm with 5 mm and 4
    tangent_sdf_m: float = 0.005
