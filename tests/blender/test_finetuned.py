"""A fine-tuned model (latenthuman finetune) set in Preferences > Checkpoint is the one Fit to Scan uses."""

import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.blender


@pytest.mark.slow
def test_fit_to_scan_uses_a_fine_tuned_checkpoint(extension_zip, shipped, tmp_path):
    pytest.importorskip("anny")
    from latenthuman.core.io.codes import checkpoint_id
    from scenario_utils import run_scenario

    def cli(*args):
        r = subprocess.run([sys.executable, "-m", "latenthuman", *map(str, args)], capture_output=True, text=True,
                           timeout=900)
        assert r.returncode == 0, r.stderr[-2000:]

    # a raw dataset (simulated raw scans of a training identity) and a short fine-tune on it
    cli("data", "build", "--out", tmp_path / "raw", "--identities", 1, "--poses-per-identity", 2, "--raw",
        "--surface-points", 1000, "--box-points", 240)
    model = tmp_path / "studio.safetensors"
    cli("finetune", "--data", tmp_path / "raw", "--out", model, "--steps", 3, "--threads", 1)
    r, _ = run_scenario(Path(__file__).parent / "finetuned_check.py", extension_zip, model, timeout=900)
    assert r["fit"] == ["FINISHED"] and r["checkpoint_id"] == checkpoint_id(model), r
    assert r["identities"] == len(shipped.train_codes)  # a base identity fine-tuned: replaced, not added
    assert r["d_s2m_m"] < 0.01, r
