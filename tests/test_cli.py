import json
import subprocess
import sys

from latenthuman import __version__
from latenthuman.cli import main


def test_help_lists_subcommands_and_exits_0(capsys):
    try:
        main(["--help"])
    except SystemExit as exc:
        assert exc.code == 0
    out = capsys.readouterr().out
    assert "info" in out and "COMMAND" in out


def test_version(capsys):
    try:
        main(["--version"])
    except SystemExit as exc:
        assert exc.code == 0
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


def test_core_imports_without_bpy():
    code = "import latenthuman.core, latenthuman.core.kinematics, latenthuman.cli, sys; assert 'bpy' not in sys.modules"
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
