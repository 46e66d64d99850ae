"""``latenthuman render-interpolation`` end to end (bpy module): Workbench and Cycles pictures
in order, the contact sheet, the manifest, farm slices equal to one run, jobs, bad input."""

import json
import subprocess
import sys

import numpy as np
import pytest

pytestmark = pytest.mark.blender


def cli(*args, timeout=600):
    return subprocess.run([sys.executable, "-m", "latenthuman", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout)


@pytest.fixture(scope="module")
def codes(tmp_path_factory):
    d = tmp_path_factory.mktemp("codes")
    paths = []
    for k in (0, 5):  # two training identities of the shipped model
        p = d / f"id{k}.npz"
        r = cli("codes", "--identity", k, "--out", p)
        assert r.returncode == 0, r.stderr
        paths.append(p)
    return paths


def render(codes, out, *extra):
    r = cli("render-interpolation", "--codes", *codes, "--steps", 3, "--resolution", 64, "--mesh-resolution", 64,
            "--out", out, *extra)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    return out


def pixels(path):
    import matplotlib.image as mpimg

    return mpimg.imread(path)[..., :3].astype(np.float64)


@pytest.fixture(scope="module")
def workbench(codes, tmp_path_factory):
    return render(codes, tmp_path_factory.mktemp("wb") / "out")


@pytest.mark.parametrize("engine", ["workbench", "cycles"])
def test_steps_are_pictures_in_order(codes, workbench, tmp_path, engine):
    out = workbench if engine == "workbench" else render(codes, tmp_path / "out", "--engine", "cycles", "--samples", 4)
    imgs = [pixels(out / f"step_{i:03d}.png") for i in range(3)]
    assert all(im.shape == (64, 64, 3) for im in imgs)
    d01, d02 = np.abs(imgs[0] - imgs[1]).mean(), np.abs(imgs[0] - imgs[2]).mean()
    assert d02 > d01 > 0, (d01, d02)
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["parameters"]["engine"] == engine


def test_contact_sheet_and_manifest(workbench, codes):
    import matplotlib.image as mpimg

    sheet = mpimg.imread(workbench / "contact_sheet.png")
    assert sheet.shape[:2] == (64 + 24, 3 * 64)
    m = json.loads((workbench / "manifest.json").read_text())
    assert m["complete"] and m["format"] == "latenthuman-render/1"
    assert [s["index"] for s in m["steps"]] == [0, 1, 2] and [s["t"] for s in m["steps"]] == [0.0, 0.5, 1.0]
    assert all(s["extract_seconds"] > 0 and s["render_seconds"] > 0 for s in m["steps"])
    assert [i["path"] for i in m["inputs"]] == [str(c) for c in codes] and all(len(i["sha256"]) == 64 for i in m["inputs"])
    assert {"latenthuman", "blender", "torch", "numpy", "python"} <= set(m["software"])
    assert m["outputs"]["contact_sheet_size"] == [192, 88]


def test_every_step_is_the_same_template_mesh_and_exports_with_its_uvs(workbench, codes, tmp_path):
    import trimesh

    steps = json.loads((workbench / "manifest.json").read_text())["steps"]
    assert [s["vertices"] for s in steps] == [13348] * 3  # the body template (the default Body Mesh)
    r = cli("render-interpolation", "--codes", *codes, "--steps", 2, "--resolution", 32, "--meshes", "glb", "ply",
            "--out", tmp_path / "t")
    assert r.returncode == 0, r.stderr[-2000:]
    ply = trimesh.load(tmp_path / "t/step_001.ply", process=False)
    glb = trimesh.load(tmp_path / "t/step_001.glb", force="mesh", process=False)
    for mesh in (ply, glb):  # the template's triangles and texture coordinates (vertices split at the UV seams)
        assert len(mesh.faces) == 26692 and len(mesh.vertices) > 13348, mesh
        assert mesh.visual.uv is not None and len(mesh.visual.uv) == len(mesh.vertices), mesh
    assert abs(glb.area - ply.area) < 1e-3 * ply.area  # the same surface
    r = cli("render-interpolation", "--codes", *codes, "--steps", 2, "--resolution", 32, "--body-mesh",
            "marching-cubes", "--mesh-resolution", 48, "--out", tmp_path / "mc")
    assert r.returncode == 0, r.stderr[-2000:]
    counts = [s["vertices"] for s in json.loads((tmp_path / "mc/manifest.json").read_text())["steps"]]
    assert counts[0] != counts[1] and 13348 not in counts  # a new surface per step


def test_farm_slices_equal_one_run(workbench, codes, tmp_path):
    out = tmp_path / "sliced"
    render(codes, out, "--range", "2:3")
    assert not (out / "manifest.json").exists()  # unfinished folders do not look complete
    render(codes, out, "--range", "0:2")
    for i in range(3):
        np.testing.assert_array_equal(pixels(out / f"step_{i:03d}.png"), pixels(workbench / f"step_{i:03d}.png"))
    a, b = (json.loads((d / "manifest.json").read_text()) for d in (out, workbench))
    for m in (a, b):
        for s in m["steps"]:
            s.pop("extract_seconds"), s.pop("render_seconds")
    assert a == b


def test_job_file_with_a_range_across_interpolations(codes, tmp_path):
    job = tmp_path / "job.json"
    job.write_text(json.dumps({"defaults": {"steps": 2, "resolution": 32, "mesh_resolution": 48},
                               "interpolations": [{"name": "one", "codes": [str(c) for c in codes]},
                                                  {"name": "two", "codes": [str(c) for c in reversed(codes)],
                                                   "pose": "T", "through": "prior"}]}))
    r = cli("render-interpolation", "--job", job, "--out", tmp_path / "farm", "--range", "1:3")
    assert r.returncode == 0, r.stderr[-2000:]
    assert (tmp_path / "farm/one/step_001.png").exists() and not (tmp_path / "farm/one/step_000.png").exists()
    assert (tmp_path / "farm/two/step_000.png").exists() and not (tmp_path / "farm/two/manifest.json").exists()


def test_bad_input_exits_1_with_one_line(codes, tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    wrong = tmp_path / "wrong.npz"
    np.savez(wrong, format=np.array("latenthuman-codes/1"), shape_code=np.zeros(64, np.float32),
             joints=np.zeros((24, 3), np.float32), checkpoint=np.array("0123456789ab"))
    cases = {
        "missing": (["--codes", codes[0], tmp_path / "nope.npz"], "does not exist"),
        "one step": (["--codes", *codes, "--steps", 1], "at least 2"),
        "engine": (["--codes", *codes, "--engine", "povray"], "unknown engine"),
        "body mesh": (["--codes", *codes, "--body-mesh", "voxels"], "unknown body mesh"),
        "antialiasing": (["--codes", *codes, "--antialiasing", "9"], "unknown anti-aliasing"),
        "unwritable": (["--codes", *codes, "--out", blocker / "sub"], "cannot write"),
        "other model": (["--codes", codes[0], wrong], "another model"),
    }
    from latenthuman.cli import main

    for name, (args, message) in cases.items():
        out = [] if "--out" in args else ["--out", tmp_path / name.replace(" ", "_")]
        argv = ["render-interpolation", *(str(a) for a in (*args, *out))]
        if name == "missing":  # the entry point as users run it (exit status, one line)
            r = cli(*argv)
            status, err = r.returncode, r.stderr
        else:  # the same command in this process (its checks are what is tested; no interpreter start-up)
            status, err = main(argv), capsys.readouterr().err
        assert status == 1, (name, err[-500:])
        lines = err.strip().splitlines()
        assert len(lines) == 1 and message in lines[0], (name, err)
        assert not list(tmp_path.glob("**/manifest.json"))


@pytest.mark.parametrize("antialiasing", ["fxaa", "8"])
def test_the_stage_sees_its_whole_ground(antialiasing):
    """Workbench's shadow volumes clipped by the camera's far plane darkened the body wherever the sky was behind
    it: the far plane must lie beyond every corner of the ground. The anti-aliasing asked for is the render's."""
    import bpy  # noqa: F401  (Blender's own modules, mathutils among them, come with it)
    from latenthuman.blender.render_stage import Stage
    from mathutils import Vector

    lo, hi = np.array([-0.6, -0.4, -1.2]), np.array([0.7, 0.3, 0.9])
    stage = Stage("workbench", 64, 48, 1, lo, hi, antialiasing)
    cam = stage.scene.camera
    g = Stage.GROUND
    far = max((cam.location - Vector((x, y, lo[2]))).length for x in (-g, g) for y in (-g, g))
    assert cam.data.clip_end > far, (cam.data.clip_end, far)
    assert stage.scene.display.render_aa == antialiasing.upper()
