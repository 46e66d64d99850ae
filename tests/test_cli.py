import json
import subprocess
import sys

import pytest
from latenthuman import __version__
from latenthuman.cli import main
from latenthuman.core.version import MANIFEST


def test_help_lists_subcommands_and_exits_0(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert "info" in out and "COMMAND" in out


def test_version(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    assert capsys.readouterr().out.strip() == f"latenthuman {__version__}"


def test_bad_arguments_exit_2():
    proc = subprocess.run([sys.executable, "-m", "latenthuman", "no-such-command"], capture_output=True, text=True)
    assert proc.returncode == 2
    assert "invalid choice" in proc.stderr


def test_info_json_reports_dependencies(capsys):
    assert main(["info", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["latenthuman"] == __version__
    assert report["dependencies"]["torch"]["version"].startswith("2.13.0")


def test_console_script_and_module_entry(tmp_path):
    exe = __import__("shutil").which("latenthuman", path=str(__import__("pathlib").Path(sys.executable).parent))
    assert exe, "the latenthuman console script is not installed in the environment"
    proc = subprocess.run([exe, "--version"], capture_output=True, text=True, cwd=tmp_path)
    assert proc.returncode == 0 and __version__ in proc.stdout


def test_an_unexpected_failure_is_one_line_exit_3_and_writes_nothing(tmp_path, monkeypatch, capsys):
    import numpy as np
    from latenthuman.core.fitting import fit as fit_module

    scan = tmp_path / "scan.npy"
    np.save(scan, np.random.default_rng(0).normal(size=(500, 3)))

    def broken(*args, **kwargs):
        raise IndexError("index -9223372036854775808 is out of bounds (injected)")

    monkeypatch.setattr(fit_module, "fit", broken)
    monkeypatch.delenv("LATENTHUMAN_DEBUG", raising=False)
    out = tmp_path / "codes.npz"
    assert main(["fit", str(scan), "--out", str(out)]) == 3
    stderr = capsys.readouterr().err
    assert "Traceback" not in stderr, stderr
    lines = [ln for ln in stderr.splitlines() if ln.startswith("latenthuman fit:")]  # beside the progress bar
    assert len(lines) == 1, stderr
    err = lines[0]
    assert "unexpected error (IndexError" in err and "latenthuman-logs" in err
    log = err.rsplit(" in ", 1)[1]
    assert "Traceback" in open(log).read() and "broken" in open(log).read()
    assert not out.exists() and sorted(p.name for p in tmp_path.iterdir()) == ["scan.npy"]


def test_fit_refuses_outputs_it_could_not_write_before_fitting(tmp_path, monkeypatch, capsys):
    """``fit --out body.ply`` wrote the codes (an npz) under a mesh's name; an unknown --mesh format failed after
    the codes were written. Both are refused before the fit runs, and nothing is written."""
    import numpy as np
    from latenthuman.core.fitting import fit as fit_module

    scan = tmp_path / "scan.npy"
    np.save(scan, np.random.default_rng(0).normal(size=(500, 3)))
    monkeypatch.setattr(fit_module, "fit", lambda *a, **k: (_ for _ in ()).throw(AssertionError("fitted")))
    assert main(["fit", str(scan), "--out", str(tmp_path / "body.ply")]) == 1
    assert "ends in .npz" in capsys.readouterr().err
    assert main(["fit", str(scan), "--out", str(tmp_path / "codes.npz"), "--mesh", str(tmp_path / "body.fbx")]) == 1
    assert "--mesh" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scan.npy"]


def test_fit_takes_a_scan_or_markers_not_both(tmp_path, capsys):
    """``fit`` fits a scan or, with ``--markers``, a marker capture: both or neither is refused before anything is read
    or written."""
    import numpy as np

    scan = tmp_path / "scan.npy"
    np.save(scan, np.random.default_rng(0).normal(size=(500, 3)))
    assert main(["fit", str(scan), "--markers", str(scan), "--out", str(tmp_path / "codes.npz")]) == 1
    assert "one of them" in capsys.readouterr().err
    assert main(["fit", "--out", str(tmp_path / "codes.npz")]) == 1
    assert "one of them" in capsys.readouterr().err
    assert main(["fit", "--markers", str(scan), "--units", "cm", "--out", str(tmp_path / "codes.npz")]) == 1
    assert "--marker-units" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scan.npy"]


def test_progress_in_a_log_is_a_line_every_few_seconds(monkeypatch):
    """Not a terminal (a log file, CI): plain lines at most every interval, and the last state at
    the end - not thousands of carriage-return frames."""
    import io

    from latenthuman.cli import progress as progress_mod

    clock = iter(float(t) for t in range(10_000))
    monkeypatch.setattr(progress_mod.time, "monotonic", lambda: next(clock))
    out = io.StringIO()
    with progress_mod.LineProgress(1000, "fitting", "step", interval=100.0, file=out) as bar:
        for _ in range(1000):
            bar.update()
            bar.set_postfix_str("stage=pose")
    lines = out.getvalue().splitlines()
    assert "\r" not in out.getvalue()
    assert 5 <= len(lines) <= 25, lines  # about one per 100 clock ticks over ~2000 ticks, not 1000
    assert lines[-1].startswith("fitting: 1000/1000 step (100 %)") and "stage=pose" in lines[-1]
    monkeypatch.setattr(progress_mod.sys.stderr, "isatty", lambda: False)
    assert isinstance(progress_mod.bar(3, "x"), progress_mod.LineProgress)  # what the commands get in a log


def test_finetune_options_default_to_the_config_and_build_the_parser_without_torch():
    """`finetune` and `bench finetune` take their defaults from FinetuneConfig (one place; the
    command line's centimetres and millimetres converted), given options reach the config, and
    building the parser imports no torch (`--help` stays instant)."""
    code = (
        "import sys; from latenthuman.cli import build_parser; p = build_parser(); "
        "assert 'torch' not in sys.modules, 'torch imported'; "
        "from latenthuman.cli.finetune import finetune_config; "
        "from latenthuman.core.training.finetune_config import FinetuneConfig; "
        "a = p.parse_args(['finetune', '--data', 'd', '--out', 'o']); "
        "b = p.parse_args(['bench', 'finetune']); "
        "assert finetune_config(a, threads=a.threads) == FinetuneConfig(), finetune_config(a); "
        "assert finetune_config(b) == FinetuneConfig(), finetune_config(b); "
        "c = finetune_config(p.parse_args(['finetune', '--data', 'd', '--out', 'o', '--tangent-mm', '8', "
        "'--keep-base-cm', '3'])); "
        "assert abs(c.tangent_sdf_m - 0.008) < 1e-12 and abs(c.keep_base_m - 0.03) < 1e-12, c; print('ok')"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert proc.returncode == 0 and proc.stdout.strip() == "ok", proc.stderr[-2000:]


def test_one_version_everywhere(repo_root):
    """The manifest's version is the product's (core/version.py); pyproject.toml says the same."""
    import tomllib

    assert MANIFEST == repo_root / "blender_manifest.toml"
    assert tomllib.loads((repo_root / "pyproject.toml").read_text())["project"]["version"] == __version__


def test_the_pins_are_one_list(repo_root):
    """What Install Dependencies installs (core/dependencies.py) is what pyproject.toml pins."""
    import tomllib

    from latenthuman.core.dependencies import REQUIRED

    pins = {d.split("=")[0].split(">")[0].split("<")[0]: d
            for d in tomllib.loads((repo_root / "pyproject.toml").read_text())["project"]["dependencies"]}
    for name, (dist, requirement, _) in REQUIRED.items():
        assert pins.get(dist) == requirement, (name, pins.get(dist), requirement)
