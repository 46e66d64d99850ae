"""Helpers of the headless scenario scripts (run as subprocesses; this folder is on their path)
and of the tests that run them."""

import pathlib
import subprocess
import sys


def snapshot(bpy) -> dict:
    """The names of the data-blocks an operator could leave behind."""
    return {c: sorted(b.name for b in getattr(bpy.data, c)) for c in ("objects", "meshes", "armatures", "actions",
                                                                          "collections")}


def refused(op, **kw) -> str:
    """Run an operator that must fail: its report becomes a RuntimeError in background mode."""
    try:
        result = op(**kw)
    except RuntimeError as exc:
        message = str(exc).strip()
        return "ERROR: " + (message[len("Error: "):] if message.startswith("Error: ") else message)
    return "RETURNED " + ",".join(sorted(result))


def run_scenario(script: pathlib.Path, *args, timeout: int) -> tuple[dict, str]:
    """Run a scenario script (``script ARGS...``) in its own bpy process: (its RESULT line as a
    dict, everything it printed)."""
    import json

    r = subprocess.run([sys.executable, str(script), *map(str, args)], capture_output=True, text=True, timeout=timeout)
    line = [ln for ln in r.stdout.splitlines() if ln.startswith("RESULT ")]
    assert r.returncode == 0 and line, r.stdout[-3000:] + r.stderr[-3000:]
    return json.loads(line[0][len("RESULT "):]), r.stdout + r.stderr
