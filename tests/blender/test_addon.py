"""The add-on's operators on the installed extension, headless (one Blender session,
tests/blender/addon_check.py); each assertion is a behaviour an artist relies on."""


import numpy as np
import pytest

pytestmark = pytest.mark.blender


@pytest.fixture(scope="module")
def scenario(extension_zip, tmp_path_factory):
    pytest.importorskip("anny")
    from pathlib import Path

    from scenario_utils import run_scenario

    return run_scenario(Path(__file__).parent / "addon_check.py", extension_zip, tmp_path_factory.mktemp("addon"),
                        timeout=1500)[0]


def test_add_body_builds_a_rigged_body(scenario):
    from latenthuman.core.model.skeleton import JOINT_NAMES

    assert scenario["add_mean"] == ["FINISHED"]
    assert sorted(scenario["bones"]) == sorted(JOINT_NAMES)
    assert scenario["vertex_groups"] == 24 and scenario["armature_modifier"] == ["ARMATURE"]
    assert scenario["codes_stored"] == 64


def test_theta_round_trips_in_every_rotation_mode_and_matches_fk(scenario):
    for mode, err in scenario["theta_roundtrip"].items():
        assert err < 1e-5, (mode, err)
    assert scenario["fk_match_m"] < 1e-5


def test_swap_changes_both_meshes_and_keeps_both_poses(scenario):
    assert scenario["swap"] == ["FINISHED"] and scenario["swap_codes_exchanged"]
    assert scenario["swap_mesh_changed"] and scenario["swap_b_mesh_like_old_a"]
    assert scenario["swap_pose_kept"] < 1e-5


def test_template_bodies_keep_one_topology_and_what_the_artist_added(scenario):
    t = scenario["template"]
    assert t["vertices"] == [13348, 13348] and t["same_uvs"] and t["shapes_differ_m"] > 0.005, t
    assert t["swap"] == ["FINISHED"] and t["after_vertices"] == [13348, 13348], t
    assert t["p_took_q_shape_m"] < 1e-4, t  # P now has Q's shape, on the same vertices
    assert t["default_material"] == ["LatentHuman Skin"], t  # a neutral skin until the artist textures it
    assert t["uvs_kept"] and t["material_kept"] == ["LatentHuman Skin", "Skin"], t
    assert t["group_kept"] and t["part_groups"] == 24, t
    assert t["shape_keys"] == ["Basis", "Smile"] and abs(t["shape_key_offset_m"] - 0.01 * 3**0.5) < 1e-5, t
    assert t["add_keys"] == ["FINISHED"] and t["keys_after"] == ["Basis", "Smile", "Q"] and t["key_is_q_m"] < 1e-4, t
    assert t["keys_refused"].startswith("ERROR") and "template" in t["keys_refused"] and t["m_has_no_keys"], t
    # glTF and FBX exports (Blender's own exporters) re-import as an armature with a skinned, UV-mapped mesh
    from latenthuman.core.model.skeleton import JOINT_NAMES

    for fmt in ("gltf", "fbx"):
        assert t[f"{fmt}_export"] == ["FINISHED"] and t[f"{fmt}_import"] == ["FINISHED"], (fmt, t)
        assert t[f"{fmt}_armatures"] == 1 and t[f"{fmt}_meshes"] == 1 and t[f"{fmt}_skinned"] and t[f"{fmt}_uv"], (fmt, t)
        assert t[f"{fmt}_groups"] == 24 and t[f"{fmt}_bones"] == sorted(JOINT_NAMES), (fmt, t)
        assert {"Smile", "Q"} <= set(t[f"{fmt}_keys"]) and t[f"{fmt}_vertices"] >= 13348, (fmt, t)  # glTF: split at seams


def test_refine_pose_moves_the_same_vertices_onto_the_posed_sdf(scenario):
    r = scenario["template"]["refine"]
    assert r["op"] == ["FINISHED"] and r["same_vertices"], r
    assert r["keys"][1:] == ["Pose 0001", "Pose 0002", "Pose 0003"], r
    # each key is on its own frame only
    assert r["values_2"] == {"Pose 0001": 0.0, "Pose 0002": 1.0, "Pose 0003": 0.0}, r
    assert r["values_3"] == {"Pose 0001": 0.0, "Pose 0002": 0.0, "Pose 0003": 1.0}, r
    # on the mesh Blender deforms: on the posed SDF, where skinning alone was off (a deeply bent knee)
    for frame in ("frame_2", "frame_3"):
        f = r[frame]
        assert f["median_mm"] <= 0.5 and f["p99_mm"] <= 2.0, (frame, f)
    assert r["frame_3"]["skinned_p99_mm"] > 2 * r["frame_3"]["p99_mm"], r


def test_amass_npz_import_export_round_trip(scenario):
    assert scenario["import_motion"] == ["FINISHED"] and scenario["export_motion"] == ["FINISHED"]
    assert scenario["frame_range"] == [1, 12]
    assert scenario["motion_roundtrip_rad"] < 1e-5 and scenario["motion_trans_err_m"] < 1e-5
    assert scenario["motion_fps"] == 60.0
    assert scenario["export_codes"] == ["FINISHED"]


def test_fit_to_a_scaled_rotated_scan_of_an_unseen_identity(scenario):
    assert scenario["fit"] == ["FINISHED"], scenario
    assert scenario["fit_d_s2m_m"] < 0.01, scenario["fit_d_s2m_m"]
    # independently: the fitted body's evaluated (posed, skinned) mesh lies on the scan in world space
    assert scenario["fit_world_nn_m"] < 0.02, scenario["fit_world_nn_m"]
    assert scenario["heat_map"]


def test_workers_run_on_the_threads_the_preference_and_the_rule_give(scenario):
    assert scenario["fit_threads"] == 1, scenario["fit_threads"]  # CPU Threads = 1 during the fit
    th = scenario["threads"]
    cores = th["cores"]
    assert th["1_ui"]["seen"] == th["1_ui"]["chosen"] == 1 and "(set)" in th["1_ui"]["how"], th
    # automatic in the UI: one core left to Blender, the rest minus what other programs keep busy
    auto_ui = th["0_ui"]
    assert auto_ui["request"] == [0, 1] and auto_ui["seen"] == auto_ui["chosen"], th
    assert 1 <= auto_ui["chosen"] <= max(1, cores - 1) and "left to the application" in auto_ui["how"], th
    # automatic headless (batch work): every free core
    auto_bg = th["0_background"]
    assert auto_bg["request"] == [0, 0] and auto_bg["seen"] == auto_bg["chosen"], th
    assert 1 <= auto_bg["chosen"] <= cores and "left to" not in auto_bg["how"], th
    assert th["main_thread_unchanged"], th


def test_set_shape_moves_the_template_body_and_its_skeleton_and_undoes(scenario):
    """Height and weight asked on a posed, animated template body: the same mesh (vertices, UVs, groups,
    materials, shape keys) moves, the rest skeleton follows, the animation plays on, undo restores."""
    sh = scenario["shape"]
    before = sh["before"]
    keep = ("vertices", "faces", "uvs", "groups", "materials", "keys", "action")
    for name in ("tall", "short"):
        assert sh[f"{name}_result"] == ["FINISHED"], sh
        assert {k: sh[name][k] for k in keep} == {k: before[k] for k in keep}, (name, sh[name], before)
        assert sh[f"{name}_animates"], name
    tall_h, tall_m = sh["tall"]["measured"]
    short_h, short_m = sh["short"]["measured"]
    assert abs(tall_h - 1.80) < 0.02 and abs(tall_m - 85) < 5, sh["tall"]["measured"]
    assert abs(short_h - 1.60) < 0.02 and abs(short_m - 55) < 5, sh["short"]["measured"]
    assert sh["tall"]["head_z"] > sh["short"]["head_z"] + 0.1  # the rest skeleton follows the shape
    # Shape 2 moved 1.5 std down (taller, as the training people differ along it), the other sliders kept
    assert sh["components_result"] == ["FINISHED"], sh
    assert {k: sh["components"][k] for k in keep} == {k: before[k] for k in keep}, sh["components"]
    moved = np.array(sh["components_moved"])
    assert abs(moved[1] + 1.5) < 1e-3 and np.abs(np.delete(moved, 1)).max() < 1e-3, moved
    assert sh["components"]["measured"][0] > short_h + 0.04, (sh["components"]["measured"], short_h)
    assert sh["components"]["head_z"] > sh["short"]["head_z"] + 0.04  # the rest skeleton follows
    assert sh["undo_components"]["code"] == sh["short"]["code"], sh
    # a drag in the redo panel: the second value starts from the first value's mesh (warm), not the body's own
    d = sh["drag"]
    assert [x["warm"] for x in d] == [False, True], d
    assert abs(d[0]["measured"][0] - 1.72) < 0.02 and abs(d[1]["measured"][0] - 1.73) < 0.02, d
    assert sh["after_drag"]["code"] == before["code"], sh["after_drag"]  # each value undone
    assert sh["undo_one"]["code"] == sh["tall"]["code"] and sh["undo_two"]["code"] == before["code"], sh
    assert abs(sh["estimate"]["height_m"] - before["measured"][0]) < 1e-6  # the panel's height: the rest mesh's
    # Add Shape Keys, Height and Weight: keys 10 cm taller and 10 kg heavier than the body
    assert sh["semantic_keys"] == ["FINISHED"], sh
    m = sh["semantic_measured"]
    base_h, base_m = m["Basis"]
    assert abs(m["Height +10 cm"][0] - base_h - 0.10) < 0.02 and abs(m["Weight +10 kg"][1] - base_m - 10) < 3, m
    assert abs(m["Weight +10 kg"][0] - base_h) < 0.02, m
    # Shape 1..8: a key per component, one standard deviation along it (Shape 2 the height direction: shorter)
    assert [k for k in m if k.startswith("Shape ")] == [f"Shape {k} +1" for k in range(1, 9)], list(m)
    assert m["Shape 2 +1"][0] < base_h - 0.03 and abs(m["Shape 1 +1"][1] - base_m) > 5, m


def test_bad_input_reports_and_changes_nothing(scenario):
    bad = scenario["bad"]
    for key in ("fit_nothing_selected", "motion_wrong_shape", "codes_corrupt", "swap_wrong_type", "fit_empty_scan",
                "fit_huge_scan"):
        assert bad[key].startswith("ERROR: "), (key, bad[key])
        assert "Traceback" not in bad[key], (key, bad[key][:300])
    assert "5,000,001 vertices" in bad["fit_huge_scan"] and "decimate" in bad["fit_huge_scan"]
    assert bad["unchanged"] and bad["unchanged_empty"] and bad["unchanged_huge"]


def test_an_unexpected_failure_is_one_line_and_changes_nothing(scenario):
    for op, got in scenario["injected"].items():
        assert got["report"].startswith("ERROR: ") and "failed unexpectedly (IndexError" in got["report"], (op, got)
        assert "Traceback" not in got["report"] and "\n" not in got["report"].strip(), (op, got)
        assert got["unchanged"], op


def test_scene_changing_operators_are_undoable_and_refine_works(scenario):
    for name, flags in scenario["undo_flags"].items():
        assert "UNDO" in flags and "REGISTER" in flags, name
    # undo and redo through Blender's stack restore bodies, codes and meshes
    assert scenario["undo"] == {"swap_changed": True, "swap_undone": True, "second_add_undone": True,
                                "first_add_undone": True, "redo_restores": True}
    assert scenario["refine"] == ["FINISHED"]
