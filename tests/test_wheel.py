"""The package as users get it: the wheel ships the data, the app has a name that cannot clash.

The slow test builds the wheel (offline: ``--no-build-isolation`` with this machine's setuptools,
which the ``test`` extra provides), installs it into a fresh venv away from the checkout and runs
``symfactor demo`` and ``symfactor render`` from it. The fast tests check that ``app/`` imports
itself only relatively, so ``python -m app`` from a checkout and the installed ``symfactor_app``
each load one copy of it.
"""

from __future__ import annotations

import ast
import json
import os
import shutil
import subprocess
import sys
import venv
import zipfile
from importlib import metadata
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
APP = ROOT / "app"
CORE = ROOT / "symfactor_core"
DATA = ROOT / "resources" / "data"

#: Left out of the copy the wheel is built from (local state, not part of the source).
_NOT_SOURCE = shutil.ignore_patterns(
    ".git", "build", "dist", "*.egg-info", "__pycache__", "*.pyc", ".pytest_cache", ".hypothesis",
    ".ruff_cache", ".venv", "out", "symfactor-demo", "_failed_images",
)


def _clean_env(**extra: str) -> dict[str, str]:
    """The environment without anything that could put the checkout on the path or a display."""
    env = {k: v for k, v in os.environ.items()
           if k not in ("PYTHONPATH", "PYTHONHOME", "PYTHONSTARTUP", "DISPLAY", "WAYLAND_DISPLAY",
                        "SYMFACTOR_DATA_DIR", "VIRTUAL_ENV")}
    env.update(PYTHONNOUSERSITE="1", QT_QPA_PLATFORM="offscreen", PIP_DISABLE_PIP_VERSION_CHECK="1",
               PIP_NO_INDEX="1", PIP_ROOT_USER_ACTION="ignore", **extra)
    return env


def _run(cmd: list[str], cwd: Path, timeout: float = 300, **env: str) -> subprocess.CompletedProcess:
    r = subprocess.run([str(c) for c in cmd], cwd=cwd, env=_clean_env(**env), capture_output=True,
                       text=True, timeout=timeout)
    assert r.returncode == 0, f"{' '.join(map(str, cmd))} failed ({r.returncode}):\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}"
    return r


# --------------------------------------------------------------------------------------------
# app/ imports itself relatively (fast)


def _absolute_app_imports(py: Path) -> list[str]:
    hits = []
    for node in ast.walk(ast.parse(py.read_text(encoding="utf-8"), str(py))):
        names = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module]
        for n in names:
            if n.split(".")[0] in ("app", "symfactor_app"):
                hits.append(f"{py.relative_to(ROOT)}:{node.lineno}: {n}")
    return hits


def test_app_imports_itself_only_relatively():
    hits = [h for py in sorted(APP.rglob("*.py")) for h in _absolute_app_imports(py)]
    assert not hits, "absolute imports of the app inside app/ (use relative ones):\n" + "\n".join(hits)


def test_python_m_app_runs_from_a_checkout_with_one_copy_of_the_app():
    r = _run([sys.executable, "-m", "app", "--help"], cwd=ROOT)
    assert "--demo" in r.stdout
    code = ("import sys, app, app.state, app.scene, app.demo, app.loading, app.commands, app.landmarking, "
            "app.render; print(sorted(m for m in sys.modules if m.split('.')[0] == 'symfactor_app'))")
    r = _run([sys.executable, "-c", code], cwd=ROOT)
    assert r.stdout.strip() == "[]", f"python -m app also loaded symfactor_app: {r.stdout}"


def test_installed_app_is_symfactor_app_and_no_generic_app(tmp_path):
    code = ("import importlib.util, symfactor_app.commands; print(symfactor_app.__file__); "
            "print(importlib.util.find_spec('app'))")
    r = _run([sys.executable, "-c", code], cwd=tmp_path)
    file, app_spec = r.stdout.strip().splitlines()[-2:]
    assert Path(file).resolve() == (APP / "__init__.py").resolve()
    assert app_spec == "None", f"a top-level 'app' is importable outside the checkout: {app_spec}"
    r = _run([sys.executable, "-m", "symfactor_app", "--help"], cwd=tmp_path)
    assert "--demo" in r.stdout


# --------------------------------------------------------------------------------------------
# the wheel (slow)


def _build_wheel(tmp: Path) -> Path:
    try:
        st = tuple(int(x) for x in metadata.version("setuptools").split(".")[:2])
    except metadata.PackageNotFoundError:
        st = (0, 0)
    assert st >= (70, 1), ("building the wheel offline needs setuptools>=70.1 in this environment "
                           "(pip install -e '.[test]')")
    # build from a copy: no stale build/ of the checkout can end up in the wheel, nothing is written
    # into the checkout while other runs use it
    src = tmp / "src"
    shutil.copytree(ROOT, src, ignore=_NOT_SOURCE)
    out = tmp / "wheels"
    _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", out, src],
         cwd=tmp)
    wheels = sorted(out.glob("symfactor-*.whl"))
    assert len(wheels) == 1, wheels
    return wheels[0]


def _expected_members() -> set[str]:
    """Every module of both packages and every shipped asset, as paths inside the wheel."""
    names = {f"symfactor_core/{p.relative_to(CORE).as_posix()}" for p in CORE.rglob("*.py")}
    names |= {f"symfactor_app/{p.relative_to(APP).as_posix()}" for p in APP.rglob("*.py")}
    names |= {f"symfactor_core/_resources/data/{p.relative_to(DATA).as_posix()}" for p in DATA.rglob("*")
              if p.is_file()}
    return names


@pytest.mark.slow
def test_wheel_installed_in_a_fresh_venv_runs_demo_and_render(tmp_path):
    wheel = _build_wheel(tmp_path)
    with zipfile.ZipFile(wheel) as z:
        members = set(z.namelist())
    missing = _expected_members() - members
    assert not missing, f"files missing from the wheel: {sorted(missing)}"
    for name in ("ict_head.npz", "makehuman_head.npz", "meshmonk_faces.npz", "README.md",
                 "licenses/ICT-FaceKit-LICENSE", "licenses/MeshMonk-LICENSE", "licenses/MakeHuman-LICENSE.md"):
        assert f"symfactor_core/_resources/data/{name}" in members, name
    assert not [m for m in members if m.split("/")[0] in ("app", "resources", "tests")], \
        "the wheel installs a generic top-level package"

    # numpy, VTK, Qt etc. come from this machine's site-packages; symfactor from the wheel only.
    # This machine's editable install stays visible there, so reinstall over it into the venv
    # (its import hook comes after the venv's site-packages; the checks below make sure).
    env_dir = tmp_path / "venv"
    venv.EnvBuilder(system_site_packages=True, with_pip=False, symlinks=True).create(env_dir)
    bindir = env_dir / ("Scripts" if os.name == "nt" else "bin")
    py = bindir / "python"
    _run([py, "-m", "pip", "install", "-q", "--no-deps", "--force-reinstall", wheel], cwd=tmp_path)
    assert (bindir / "symfactor").is_file(), "the wheel did not install the symfactor script"

    work = tmp_path / "work"  # not the checkout: nothing of it is on the path
    work.mkdir()
    code = ("import importlib.util, json, symfactor_core, symfactor_app, symfactor_core.datasets as d; "
            "print(json.dumps([symfactor_core.__file__, symfactor_app.__file__, str(d.data_dir()), "
            "importlib.util.find_spec('app') is None]))")
    core_file, app_file, data_dir, no_app = json.loads(_run([py, "-c", code], cwd=work).stdout.splitlines()[-1])
    for f in (core_file, app_file, data_dir):
        assert Path(f).resolve().is_relative_to(env_dir.resolve()), f"{f} is not the venv's copy"
        assert not Path(f).resolve().is_relative_to(ROOT), f"{f} comes from the checkout"
    assert no_app, "a top-level 'app' is importable in the venv"
    r = subprocess.run([str(py), "-c", "import app"], cwd=work, env=_clean_env(), capture_output=True, text=True)
    assert r.returncode != 0 and "No module named 'app'" in r.stderr, r.stderr

    demo = work / "demo"
    r = _run([bindir / "symfactor", "demo", "--subjects", "20", "-q", "-o", demo], cwd=work)
    assert (demo / "model.npz").is_file() and (demo / "summary.md").is_file(), r.stdout
    assert "no display" in r.stdout, r.stdout
    pngs = sorted(demo.glob("*.png"))
    assert pngs and all(p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for p in pngs), pngs

    shot = work / "x.png"
    _run([bindir / "symfactor", "render", demo / "model.npz", "--view", "mode", "-o", shot], cwd=work)
    assert shot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
