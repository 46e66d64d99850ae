"""A body's shape in semantic terms inside Blender: the shipped phenotype map (core.model.phenotypes)
loaded once per model, and what a body's code and rest mesh say about it (height and weight measured on
its rest mesh, Anny's values and age estimated from its code)."""

from __future__ import annotations

import numpy as np

from ..core.model.phenotypes import PhenotypeMap, measure_body
from . import bodies
from .model_cache import get_bundle

_maps: dict[int, PhenotypeMap] = {}
_described: dict[tuple, dict] = {}


def phenotype_map(context=None) -> PhenotypeMap:
    """The shipped map, checked against the loaded model (an error for another model's training people)."""
    bundle = get_bundle(context)
    key = id(bundle)
    if key not in _maps:
        pmap = PhenotypeMap.load()
        pmap.check_model(bundle)
        _maps.clear()
        _maps[key] = pmap
    return _maps[key]


def describe(arm, pmap: PhenotypeMap) -> dict:
    """{height_m, mass_kg (rest mesh), gender, age, muscle, weight, height, proportions, age_years (code)}."""
    codes = bodies.codes_of(arm)
    mesh = bodies.body_mesh(arm)
    key = (arm.name_full, np.asarray(codes.shape_code, dtype=np.float32).tobytes(), len(mesh.data.vertices) if mesh else 0)
    if key not in _described:
        out = pmap.estimate(codes.shape_code)
        if mesh is not None:
            verts, faces = bodies.rest_geometry(mesh.data)
            out["height_m"], out["mass_kg"] = measure_body(verts, faces)
        if len(_described) > 64:
            _described.clear()
        _described[key] = out
    return _described[key]
