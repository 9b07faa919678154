"""symfactor_core must never import Qt, VTK or pyvista (at run time or in its source)."""

from __future__ import annotations

import ast
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CORE = ROOT / "symfactor_core"
FORBIDDEN = ("PySide6", "shiboken6", "pyvista", "pyvistaqt", "vtk", "vtkmodules", "PyQt5", "PyQt6")

# Imports every module of symfactor_core (commands.* and cli included) in a fresh interpreter
# and prints what it imported and which forbidden modules ended up in sys.modules.
_PROBE = r"""
import importlib, json, pkgutil, sys
forbidden = tuple(json.loads(sys.argv[1]))
import symfactor_core
names, failed = ["symfactor_core"], {}
def onerror(name):
    failed[name] = repr(sys.exc_info()[1])
for info in pkgutil.walk_packages(symfactor_core.__path__, "symfactor_core.", onerror=onerror):
    if info.name.rsplit(".", 1)[-1] == "__main__":
        continue  # importing it runs the program; the static check covers its source
    try:
        importlib.import_module(info.name)
        names.append(info.name)
    except BaseException as exc:  # SystemExit from a CLI module counts as a failure too
        failed[info.name] = repr(exc)
bad = sorted(m for m in sys.modules if m.split(".")[0] in forbidden or m.startswith(forbidden))
print(json.dumps({"imported": names, "failed": failed, "forbidden": bad}))
"""


def _probe(forbidden=FORBIDDEN) -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    env.pop("QT_API", None)
    out = subprocess.run(
        [sys.executable, "-c", _PROBE, json.dumps(list(forbidden))],
        cwd=ROOT, env=env, capture_output=True, text=True, timeout=120,
    )
    assert out.returncode == 0, f"the import probe crashed:\n{out.stderr[-3000:]}"
    return json.loads(out.stdout.strip().splitlines()[-1])


def _core_modules_on_disk() -> set[str]:
    names = set()
    for py in CORE.rglob("*.py"):
        rel = py.relative_to(ROOT).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        if parts[-1] != "__main__":
            names.add(".".join(parts))
    return names


@pytest.fixture(scope="module")
def probe() -> dict:
    return _probe()


def test_every_core_module_imports(probe):
    assert not probe["failed"], f"modules of symfactor_core that fail to import: {probe['failed']}"
    missing = _core_modules_on_disk() - set(probe["imported"])
    assert not missing, f"modules on disk that the probe did not import: {sorted(missing)}"
    assert "symfactor_core.io" in probe["imported"]


def test_importing_the_core_loads_no_gui_or_vtk(probe):
    assert probe["forbidden"] == [], (
        "importing symfactor_core pulled in GUI/VTK modules: " + ", ".join(probe["forbidden"][:20])
    )


def test_probe_detects_a_forbidden_module():
    # the probe must be able to fail: call a module it certainly imports forbidden
    res = _probe(forbidden=("symfactor_core",))
    assert "symfactor_core.topology" in res["forbidden"]


# ---------------------------------------------------------------------------- static check
def forbidden_imports(source: str, filename: str = "<string>") -> list[str]:
    """Every import of a forbidden top-level package in ``source``, at any nesting level.

    Covers ``import x``, ``from x import y``, and ``importlib.import_module("x")`` /
    ``__import__("x")`` with a literal name. Relative imports are the package's own.
    """
    found = []
    for node in ast.walk(ast.parse(source, filename=filename)):
        mods: list[str] = []
        if isinstance(node, ast.Import):
            mods = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            mods = [node.module]
        elif isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant):
            fn = node.func
            name = fn.attr if isinstance(fn, ast.Attribute) else getattr(fn, "id", "")
            if name in ("import_module", "__import__") and isinstance(node.args[0].value, str):
                mods = [node.args[0].value]
        for m in mods:
            if m.split(".")[0] in FORBIDDEN:
                found.append(f"{filename}:{node.lineno}: {m}")
    return found


def test_checker_finds_imports_at_any_level():
    src = (
        "import numpy\n"
        "from . import topology\n"
        "def f():\n"
        "    import pyvista as pv\n"
        "    class A:\n"
        "        def g(self):\n"
        "            from vtkmodules.vtkCommonCore import vtkPoints\n"
        "    try:\n"
        "        from PySide6 import QtWidgets\n"
        "    except ImportError:\n"
        "        import PyQt5.QtCore\n"
        "    importlib.import_module('shiboken6')\n"
        "    __import__('vtk')\n"
        "import pyvistaqt_not_really\n"
    )
    hits = sorted(h.split(": ")[1] for h in forbidden_imports(src))
    assert hits == sorted(
        ["pyvista", "vtkmodules.vtkCommonCore", "PySide6", "PyQt5.QtCore", "shiboken6", "vtk"]
    )


def test_no_core_source_file_imports_gui_or_vtk():
    files = sorted(CORE.rglob("*.py"))
    assert CORE / "io" / "_vtp.py" in files and CORE / "topology.py" in files  # subpackages too
    hits = []
    for py in files:
        hits += forbidden_imports(py.read_text(encoding="utf-8"), str(py.relative_to(ROOT)))
    assert not hits, "forbidden imports in symfactor_core:\n" + "\n".join(hits)


def test_import_linter_contracts_hold():
    """The contracts in pyproject.toml (core free of Qt/VTK/app, no import loops, the app's
    layers) hold; `.ci/run` also runs `lint-imports` before the tests."""
    from importlinter.cli import lint_imports

    assert lint_imports(config_filename=str(ROOT / "pyproject.toml")) == 0
