"""The layers of docs/design.md ("Layers", "Platforms"), checked on the source: the import graph
has no circle and no upward arrow, core never imports bpy, and nothing POSIX-only is imported
when a module loads."""

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("core", "blender", "operators", "latenthuman_addon", "cli")


ROOT_PACKAGE = "__root__"  #: the repository root's __init__.py (the package latenthuman itself)


def _modules() -> dict[str, Path]:
    out = {ROOT_PACKAGE: ROOT / "__init__.py"}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            parts = path.relative_to(ROOT).with_suffix("").parts
            name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
            out[name] = path
    return out


def _imports(name: str, path: Path) -> list[tuple[str, bool]]:
    """(imported module of ours, at module level) for every import statement of a module."""
    tree = ast.parse(path.read_text())
    if name == ROOT_PACKAGE:
        name = ""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    top_level = {id(n) for n in tree.body} | {id(n) for node in tree.body if isinstance(node, ast.If)
                                              for n in node.body}
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".") if package else []
                base = base[: len(base) - node.level + 1] if node.level > 1 else base
                target = ".".join([*base, *([node.module] if node.module else [])])
            elif node.module and node.module.startswith("latenthuman."):
                target = node.module.removeprefix("latenthuman.")
            else:
                continue
            if target:
                targets = [target] + [f"{target}.{a.name}" for a in node.names]
            else:  # ``from .. import x`` at the top: a subpackage x, or a name of the root package itself
                targets = [a.name if (ROOT / a.name).is_dir() else "" for a in node.names]
        elif isinstance(node, ast.Import):
            targets = [a.name.removeprefix("latenthuman.") for a in node.names if a.name.startswith("latenthuman.")]
        else:
            continue
        found += [(t or ROOT_PACKAGE, id(node) in top_level) for t in targets]
    return found


MODULES = _modules()
GRAPH = {name: [(t, top) for t, top in _imports(name, path) if t in MODULES and t != name]
         for name, path in MODULES.items()}


def _layer(module: str) -> int:
    """Higher layers may import lower ones only (docs/design.md "Layers"); the root package registers."""
    return {"core": 0, "blender": 1, "operators": 2, "cli": 2, "latenthuman_addon": 3,
            ROOT_PACKAGE: 4}[module.split(".")[0]]


#: core's floors (docs/design.md "Layers"); two packages on one floor do not import each other
CORE_FLOORS = {"io": 1, "model": 2, "fitting": 3, "retarget": 3, "training": 4, "evaluation": 5}


def _core_floor(module: str) -> int:
    """core.X.y -> X's floor; core's single modules (core.geometry, core.errors ...) are floor 0."""
    return CORE_FLOORS.get(module.split(".")[1], 0)


def test_core_floors_point_down():
    """io and model at the bottom, fitting/retarget/training above, evaluation on top: no arrow back up,
    none between fitting and retarget."""
    bad = []
    for name, targets in GRAPH.items():
        if name.split(".")[0] != "core" or name == "core":
            continue
        for target, _ in targets:
            if target.split(".")[0] != "core" or target == "core":
                continue
            a, b = _core_floor(name), _core_floor(target)
            same = name.split(".")[1] == target.split(".")[1]
            if not same and (b > a or (a == b and a > 0)):
                bad.append(f"{name} -> {target}")
    assert not bad, "\n".join(bad)


def test_no_import_points_up_or_sideways():
    """Module-level and function-level imports alike, the root package included."""
    bad = []
    for name, targets in GRAPH.items():
        for target, _ in targets:
            pkg, tpkg = name.split(".")[0], target.split(".")[0]
            if _layer(target) > _layer(name):
                bad.append(f"{name} -> {target}")
            if pkg == "operators" and tpkg == "operators" and target not in ("operators", "operators.common") \
                    and name != "operators":
                bad.append(f"{name} -> {target} (an operator importing another operator)")
            if pkg == "cli" and tpkg in ("operators", "latenthuman_addon"):
                bad.append(f"{name} -> {target} (the CLI reaches Blender through blender/, registering nothing)")
            if pkg == "blender" and tpkg in ("operators", "latenthuman_addon", ROOT_PACKAGE):
                bad.append(f"{name} -> {target} (blender/ owns its schema and registers nothing of the add-on)")
    assert not bad, "\n".join(bad)


def test_the_cli_and_the_blender_library_drive_no_operator():
    """``bpy.ops.latenthuman.*`` (the UI layer) is called by neither the CLI (the demo and the Blender benchmarks
    included) nor blender/: both call the functions the operators call."""
    users = sorted(p.relative_to(ROOT).as_posix() for pkg in ("cli", "blender", "core") for p in (ROOT / pkg).rglob("*.py")
                   if "bpy.ops.latenthuman." in p.read_text())
    assert not users, users


def test_no_import_circle():
    """Imports form no cycle, function-level ones included (a module-level cycle breaks as soon as one module
    is imported first; a function-level one is a dependency running both ways)."""
    edges = {name: {t for t, _ in targets} for name, targets in GRAPH.items()}
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(edges.get(node, ())):
            # a package's __init__ imported for one of its submodules is not an edge back
            if nxt == node.rpartition(".")[0] and nxt in edges:
                continue
            if state.get(nxt) == 1:
                cycle = stack[stack.index(nxt):] + [nxt]
                pytest.fail("import circle: " + " -> ".join(cycle))
            if nxt not in state:
                visit(nxt)
        stack.pop()
        state[node] = 2

    for name in sorted(edges):
        if name not in state:
            visit(name)


def _run(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT.parent, timeout=300)


def test_every_core_module_imports_without_bpy():
    core = sorted(n for n in MODULES if n.split(".")[0] == "core")
    code = f"""
import sys, importlib
class Block:
    def find_spec(self, name, path=None, target=None):
        if name == "bpy" or name.startswith("bpy.") or name == "mathutils":
            raise ImportError("bpy is hidden: core must not need it")
sys.meta_path.insert(0, Block())
for m in {core!r}:
    importlib.import_module("latenthuman." + m)
print("ok", len({core!r}))
"""
    r = _run(code)
    assert r.returncode == 0 and r.stdout.startswith("ok"), r.stderr[-2000:]


def test_every_module_imports_with_posix_only_modules_hidden():
    """As on Windows: resource, fcntl and termios do not exist; no module of ours may import them
    when it loads (Blender's own modules may), and ``latenthuman --help`` works."""
    code = f"""
import sys, importlib
HIDDEN = {{"resource", "fcntl", "termios"}}
class Block:
    def find_spec(self, name, path=None, target=None):
        if name not in HIDDEN:
            return None
        f = sys._getframe(1)
        while f is not None and f.f_globals.get("__name__", "").startswith(("importlib", "_frozen_importlib")):
            f = f.f_back
        if f is not None and f.f_globals.get("__name__", "").startswith("latenthuman"):
            raise ImportError(name + " is POSIX-only (hidden, as on Windows)")
        return None
for m in HIDDEN:
    sys.modules.pop(m, None)
sys.meta_path.insert(0, Block())
for m in {sorted(m for m in MODULES if m != ROOT_PACKAGE)!r}:
    importlib.import_module("latenthuman." + m)
from latenthuman.cli import main
try:
    main(["--help"])
except SystemExit as exc:
    assert exc.code == 0, exc.code
print("ok")
"""
    r = _run(code)
    assert r.returncode == 0 and r.stdout.rstrip().endswith("ok"), (r.stdout[-1000:], r.stderr[-3000:])
