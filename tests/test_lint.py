import shutil
import subprocess
import sys
from pathlib import Path


def test_ruff_is_clean(repo_root):
    ruff = shutil.which("ruff", path=str(Path(sys.executable).parent))
    assert ruff, "ruff is not installed in the environment (make setup installs it)"
    proc = subprocess.run([ruff, "check", "--no-cache", str(repo_root)], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout[-3000:]
