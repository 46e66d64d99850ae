"""Fit to Scan on the real bust (../shared/data/scans, Scan by Geoffrey Marchal, CC BY 4.0) as an
artist does it (tools/fit_real_scan.py: Blender's FBX importer, the operator, a picture): the head
lies on the sculpture's head, the report does not flag the fit, and both directions of the
distance stay near docs/fit-a-scan.md's figures (5.9 mm scan to body, 9.2 mm body to scan). A bust is
the one partial scan in the tests: the alignment keeps the network there (the grid alignment,
measured on this bust, gave 11.2 / 18.3 mm and a poor fit)."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

BUST = Path(__file__).resolve().parents[3] / "shared" / "data" / "scans" / "statue_bust_man_wreath.fbx"


@pytest.mark.slow
def test_the_real_bust_is_fitted_head_to_head(repo_root, tmp_path):
    if not BUST.exists():
        pytest.skip("the real bust is in ../shared/data/scans")
    proc = subprocess.run([sys.executable, str(repo_root / "tools" / "fit_real_scan.py"), str(BUST), str(tmp_path),
                           "--statue-scale", "1.6"], capture_output=True, text=True, timeout=1200, cwd=repo_root)
    assert proc.returncode == 0, proc.stderr[-3000:]
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["result"] == ["FINISHED"] and not report["poor"], report
    assert report["d_s2m_median_m"] < 0.008, report
    assert report["d_m2s_median_m"] < 0.012, report
