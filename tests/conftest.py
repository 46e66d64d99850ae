import pathlib
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session")
def repo_root() -> pathlib.Path:
    return ROOT


@pytest.fixture(scope="session")
def python() -> str:
    return sys.executable


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory) -> pathlib.Path:
    """A 2 identities x 2 poses dataset built by the real pipeline (needs anny)."""
    pytest.importorskip("anny")
    out = tmp_path_factory.mktemp("data") / "tiny"
    cmd = [sys.executable, "-m", "latenthuman", "data", "build", "--out", str(out), "--identities", "2",
           "--poses-per-identity", "2", "--surface-points", "1000", "--box-points", "240", "--samples-per-shard", "4"]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    return out


@pytest.fixture(scope="session")
def shipped():
    """The checkpoint shipped in weights/ (it is part of the repository)."""
    from latenthuman.core.model.bundle import ModelBundle
    from latenthuman.core.model.checkpoint import DEFAULT_CHECKPOINT

    assert DEFAULT_CHECKPOINT.exists(), f"{DEFAULT_CHECKPOINT} is missing: the shipped model is part of the repo"
    return ModelBundle.load()
