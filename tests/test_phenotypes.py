"""The semantic shape map (core.model.phenotypes): a body asked for by height, weight, age ... and the
values read back from a body's code; checked against held-out Anny people's own meshes."""

import subprocess
import sys

import numpy as np
import pytest
import torch
from latenthuman.core.errors import UserInputError
from latenthuman.core.model.bundle import ModelBundle
from latenthuman.core.model.phenotypes import PhenotypeMap, ShapeRequest, measure_body, parse_request


@pytest.fixture(scope="module")
def shipped():
    bundle = ModelBundle.load(None)
    pmap = PhenotypeMap.load()
    pmap.check_model(bundle)  # learnt on the shipped model's training people
    return bundle, pmap


def test_requests_read_units_and_refuse_what_they_cannot_read():
    r = parse_request(["height=182cm", "weight=176lb", "age=35", "gender=0.9"])
    assert r.height_m == pytest.approx(1.82) and r.mass_kg == pytest.approx(79.83, abs=0.01)
    assert r.age_years == 35 and r.values == {"gender": 0.9}
    assert parse_request(["height=1.7m", "bmi=24"]).mass_kg == pytest.approx(24 * 1.7**2)
    assert parse_request(["age=0.8"]).values == {"age": 0.8}  # Anny's own value without a unit
    for bad, match in ((["height=tall"], "cannot read"), (["height=6ft"], "cm, m or mm"), (["bmi=24"], "needs a height"),
                       (["muscle=3"], "between 0 and 1"), (["hair=0.5"], "unknown phenotype"), (["height"], "NAME=VALUE")):
        with pytest.raises(UserInputError, match=match):
            parse_request(bad)


def test_height_and_weight_are_met_and_out_of_range_values_say_so(shipped):
    bundle, pmap = shipped
    short, tall = (pmap.solve(ShapeRequest(height_m=h)) for h in (1.60, 1.80))
    assert abs(short.predicted_height_m - 1.60) < 0.005 and abs(tall.predicted_height_m - 1.80) < 0.005
    assert not short.clamped and not tall.clamped
    assert tall.phenotype["height"] > short.phenotype["height"]
    giant = pmap.solve(ShapeRequest(height_m=2.5))
    assert giant.clamped and "250 cm" in giant.clamped[0] and giant.predicted_height_m < 2.0
    assert pmap.solve(ShapeRequest(values={"muscle": 1.0})).clamped  # beyond the training people's muscle
    # the body made really has the height asked for (measured on the extracted surface)
    from latenthuman.core.training.phenotype_map import canonical_body

    mesh = canonical_body(bundle, tall.code, tall.joints, resolution=128)
    height, mass = measure_body(mesh.vertices, mesh.faces)
    assert abs(height - 1.80) < 0.02 and abs(mass - tall.predicted_mass_kg) < 3.0


def test_a_held_out_persons_values_give_their_body_and_their_body_gives_their_values(shipped):
    """A person outside the training people (Anny test identity 119, with their own local changes): their
    Anny values make a body within 8 mm (two-sided median) of their own mesh; their height and weight asked
    in cm and kg come back within 2 cm / 3 kg; the values read back from the model's code of that body."""
    pytest.importorskip("anny")
    from latenthuman.core.geometry import point_to_mesh_distance
    from latenthuman.core.training.anny import AnnyRig
    from latenthuman.core.training.identities import sample_identity
    from latenthuman.core.training.phenotype_map import canonical_body

    bundle, pmap = shipped
    rig = AnnyRig()
    ident = sample_identity(119, 0, rig.local_change_labels)
    own = rig.canonical(ident.phenotype, ident.local_changes)
    verts, faces = own.vertices.numpy(), own.faces
    ans = pmap.solve(ShapeRequest(values=dict(ident.phenotype)))
    body = canonical_body(bundle, ans.code, ans.joints, resolution=128)
    both = np.concatenate([point_to_mesh_distance(verts, body.vertices, body.faces),
                           point_to_mesh_distance(body.vertices, verts, faces)])
    assert np.median(both) < 0.008, np.median(both)
    height, mass = measure_body(verts, faces)
    others = {k: v for k, v in ident.phenotype.items() if k not in ("height", "weight")}
    asked = pmap.solve(ShapeRequest(values=others, height_m=height, mass_kg=mass))
    made = canonical_body(bundle, asked.code, asked.joints, 128)
    got = measure_body(made.vertices, made.faces)
    assert abs(got[0] - height) < 0.02 and abs(got[1] - mass) < 3.0, (got, height, mass)
    est = pmap.estimate(torch.from_numpy(ans.code))
    for k in ("gender", "weight", "height"):
        assert abs(est[k] - ident.phenotype[k]) < 0.1, (k, est[k], ident.phenotype[k])


def test_codes_writes_a_body_asked_for_in_units(tmp_path, capsys):
    from latenthuman.cli import main

    out = tmp_path / "tall.npz"
    assert main(["codes", "--phenotype", "height=178cm", "weight=75kg", "--out", str(out)]) == 0
    assert "178.0 cm" in capsys.readouterr().out and out.exists()
    # the entry point as users run it: a bad value is one line and exit status 1, nothing written
    bad = subprocess.run([sys.executable, "-m", "latenthuman", "codes", "--phenotype", "height=tall", "--out",
                          str(tmp_path / "x.npz")], capture_output=True, text=True)
    assert bad.returncode == 1 and "cannot read 'tall'" in bad.stderr and not (tmp_path / "x.npz").exists()
    # then along Shape 2 (the sliders' direction); a bad component refused, nothing written
    moved = tmp_path / "taller.npz"
    assert main(["codes", "--phenotype", "height=178cm", "--shape", "2=-1.5", "--out", str(moved)]) == 0
    printed = capsys.readouterr().out
    assert printed.split("components:")[1].split(",")[1] == "-1.50", printed  # Shape 2 set, in std
    with np.load(out) as a, np.load(moved) as b:  # a new code and a skeleton that followed it
        assert np.abs(b["shape_code"] - a["shape_code"]).max() > 0.01 and np.abs(b["joints"] - a["joints"]).max() > 0.005
    assert main(["codes", "--mean", "--shape", "9=1", "--out", str(tmp_path / "y.npz")]) == 1
    assert "shape component 9" in capsys.readouterr().err and not (tmp_path / "y.npz").exists()
