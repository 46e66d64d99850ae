"""``latenthuman retarget`` headless: a folder of CMU-style BVH clips onto a character saved in a
.blend, one action per clip and NLA strips, the result written as a new .blend; bad input gives
exit code 1 and no file."""

import json
import subprocess
import sys
import textwrap

import pytest

pytestmark = pytest.mark.blender


def _bpy(script: str, *args) -> str:
    r = subprocess.run([sys.executable, "-c", textwrap.dedent(script), *map(str, args)], capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    return r.stdout


def test_clips_folder_onto_a_blend_character(tmp_path):
    from latenthuman.core.retarget import gait

    clips = tmp_path / "clips"
    clips.mkdir()
    for k, turn in enumerate((0.0, 60.0)):
        th, root, joints = gait.walk(45, turn_deg=turn)
        gait.write_bvh(clips / f"walk_{k}.bvh", th, root, joints)
    target = tmp_path / "cartoon.blend"
    _bpy("""
        import sys, bpy
        from latenthuman.core.retarget.synthetic_rigs import cartoon_rig
        from latenthuman.blender.armature_io import build_armature
        bpy.ops.wm.read_homefile(use_empty=True)
        build_armature(bpy.context, cartoon_rig(), "Cartoon")
        bpy.ops.wm.save_as_mainfile(filepath=sys.argv[1])
    """, target)
    out = tmp_path / "out" / "retargeted.blend"
    r = subprocess.run([sys.executable, "-m", "latenthuman", "retarget", "--sources", str(clips), "--target", str(target),
                        "--out", str(out), "--nla"], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    assert "2 actions on Cartoon" in r.stdout
    seen = json.loads(_bpy("""
        import sys, json, bpy
        bpy.ops.wm.open_mainfile(filepath=sys.argv[1])
        arm = bpy.data.objects["Cartoon"]
        print(json.dumps({"actions": sorted(a.name for a in bpy.data.actions),
                          "tracks": [t.name for t in arm.animation_data.nla_tracks]}))
    """, out).strip().splitlines()[-1])
    assert seen["actions"] == ["walk_0->Cartoon", "walk_1->Cartoon"]
    assert seen["tracks"] == ["walk_0->Cartoon", "walk_1->Cartoon"]
    # a target without an armature: one line, exit code 1, nothing written
    empty = tmp_path / "empty.blend"
    _bpy("""
        import sys, bpy
        bpy.ops.wm.read_homefile(use_empty=True)
        bpy.ops.wm.save_as_mainfile(filepath=sys.argv[1])
    """, empty)
    bad = tmp_path / "bad.blend"
    r = subprocess.run([sys.executable, "-m", "latenthuman", "retarget", "--sources", str(clips), "--target", str(empty),
                        "--out", str(bad)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 1 and "holds no armature" in r.stderr and not bad.exists(), r.stderr[-1000:]
    assert "Traceback" not in r.stderr
