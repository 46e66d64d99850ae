"""Code files: written by ``latenthuman codes``, read back without unpickling, bad files refused."""

import subprocess
import sys

import numpy as np
import pytest
from latenthuman.core.errors import UserInputError
from latenthuman.core.io.codes import BodyCodes, load_codes, save_codes


def _run(*args):
    return subprocess.run([sys.executable, "-m", "latenthuman", "codes", *args], capture_output=True, text=True,
                          timeout=300)


def test_codes_command_writes_identity_random_and_mean(tmp_path, shipped, capsys):
    from latenthuman.cli import main

    ident = int(shipped.train_identities[3])
    files = {}
    # in this process (the command's own code; its exit status and the real entry point: the subprocess below)
    for name, args in (("id", ["--identity", str(ident)]), ("r1", ["--random", "1"]), ("r2", ["--random", "2"]),
                       ("mean", ["--mean"])):
        out = tmp_path / f"{name}.npz"
        assert main(["codes", *args, "--out", str(out)]) == 0, capsys.readouterr().err
        files[name] = load_codes(out)
    np.testing.assert_allclose(files["id"].shape_code, shipped.identity_code(ident).numpy())
    np.testing.assert_allclose(files["mean"].shape_code, shipped.mean_code.numpy(), atol=1e-6)
    assert not np.allclose(files["r1"].shape_code, files["r2"].shape_code)
    assert files["r1"].source == "random:1" and len(files["r1"].checkpoint) == 12
    # random skeletons are plausible: about a body's height between head and ankles
    height = files["r1"].joints[15, 2] - files["r1"].joints[7:9, 2].mean()
    assert 1.0 < height < 2.0
    r = _run("--identity", "9", "--out", str(tmp_path / "x.npz"))  # identity 9 is a test identity
    assert r.returncode == 1 and "not a training identity" in r.stderr
    assert not (tmp_path / "x.npz").exists()


def test_bad_code_files_are_refused(tmp_path):
    with pytest.raises(UserInputError, match="shape"):
        save_codes(tmp_path / "a.npz", BodyCodes(np.zeros(10), np.zeros((24, 3))))
    np.savez(tmp_path / "other.npz", x=np.zeros(3))
    with pytest.raises(UserInputError, match="not a LatentHuman code file"):
        load_codes(tmp_path / "other.npz")
    bad = tmp_path / "nan.npz"
    save_codes(bad, BodyCodes(np.zeros(64), np.zeros((24, 3))))
    z = dict(np.load(bad))
    z["shape_code"][0] = np.nan
    np.savez(bad, **z)
    with pytest.raises(UserInputError, match="NaN"):
        load_codes(bad)
    (tmp_path / "junk.npz").write_bytes(b"junk")
    with pytest.raises(UserInputError, match="not a readable"):
        load_codes(tmp_path / "junk.npz")
