"""Track Sequence with *Body from the Markers* on the installed extension, headless
(tests/blender/markers_body_check.py): the armature takes the shape and skeleton fitted to the markers."""

from pathlib import Path

import pytest

pytestmark = [pytest.mark.blender, pytest.mark.slow]


@pytest.fixture(scope="module")
def scenario(extension_zip, tmp_path_factory):
    from scenario_utils import run_scenario

    return run_scenario(Path(__file__).parent / "markers_body_check.py", extension_zip,
                        tmp_path_factory.mktemp("markers_body"), timeout=1200)[0]


def test_the_body_takes_the_markers_shape_and_skeleton(scenario):
    assert scenario["track"] == ["FINISHED"]
    assert scenario["source"].startswith("markers:")
    # the skeleton moved toward the person's (a short capture: 10 frames of 45 markers)
    assert scenario["fitted_rest_mm"] < 0.7 * scenario["mean_rest_mm"], scenario
    # the same mesh (a template body keeps its vertices), its rest bones moved, the motion keyed on it
    assert scenario["vertices"] == scenario["before"]["vertices"]
    assert scenario["bone_head"] != scenario["before"]["bone_head"]
    assert scenario["action"] == "marked" and scenario["keys"] == 10
    seen = [r for r in scenario["residual_mm"] if r >= 0]
    assert seen and max(seen) < 15.0, scenario["residual_mm"]


def test_too_few_markers_for_a_body_change_nothing(scenario):
    assert scenario["few"].startswith("ERROR: ") and "markers" in scenario["few"], scenario["few"]
    assert scenario["few_unchanged"]
