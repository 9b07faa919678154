"""Fault injection: ``build``, ``symmetrise`` and ``correspond --jobs 2`` killed (SIGKILL) at
seeded random moments, again and again, on the outputs each killed run left.

After every kill: no partial file under a final name (each output that exists loads), and no
process of the killed run is left after a short grace period (for ``correspond`` sometimes only
the parent is killed: its workers must end with it). After the loop a plain re-run (no
``--overwrite``) completes and leaves no temporary file or run record behind.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from _reliability import write_heads, write_raw_scans

from symfactor_core.datasets import (
    load_dataset,
)
from symfactor_core.io import read_mesh
from symfactor_core.modelfile import load_model

pytestmark = [pytest.mark.slow,
              pytest.mark.skipif(not sys.platform.startswith("linux"), reason="needs /proc and SIGKILL")]

KILLS = 20
#: Most runs started for one command (some finish before their kill and are not counted).
MAX_RUNS = 60
GRACE_S = 5.0
#: Share of the runs started from an empty output folder (the others resume killed runs).
FRESH_SHARE = 0.5
ROOT = Path(__file__).resolve().parents[1]


# ---------------------------------------------------------------------- processes
def _ppids() -> dict[int, int]:
    """pid -> parent pid of every process (from /proc)."""
    out = {}
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            with open(f"/proc/{d}/stat", encoding="ascii", errors="replace") as fh:
                out[int(d)] = int(fh.read().rsplit(")", 1)[1].split()[1])
        except (OSError, IndexError, ValueError):
            continue
    return out


def _descendants(pid: int) -> set[int]:
    ppids = _ppids()
    found, todo = set(), [pid]
    while todo:
        p = todo.pop()
        kids = {c for c, pp in ppids.items() if pp == p and c not in found}
        found |= kids
        todo.extend(kids)
    return found


def _running(pid: int) -> bool:
    """The process exists and is not a zombie (a zombie has ended; only its entry is left)."""
    try:
        with open(f"/proc/{pid}/stat", encoding="ascii", errors="replace") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return False


def _start(argv: list[str], log: Path) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    with open(log, "ab") as err:
        return subprocess.Popen([sys.executable, "-m", "symfactor_core", *argv], cwd=ROOT, env=env,
                                stdout=subprocess.DEVNULL, stderr=err, start_new_session=True)


def _run(argv: list[str], log: Path) -> tuple[int, float]:
    t0 = time.perf_counter()
    proc = _start(argv, log)
    return proc.wait(timeout=600), time.perf_counter() - t0


def _written(out: Path) -> bool:
    """Something of the writing phase is in ``out`` (a run record, a temporary, an output); the
    output-folder probe that ``correspond`` writes and removes before any work does not count, or
    the kills aimed at the writing phase would land anywhere in the run."""
    return any(not p.name.startswith(".write-test.") for p in out.iterdir())

def _run_measured(argv: list[str], out: Path, log: Path) -> tuple[int, float, float]:
    """Run to the end; return the exit status, the duration and when the first file appeared in
    ``out`` (a temporary or an output: the writing phase starts)."""
    t0 = time.perf_counter()
    proc = _start(argv, log)
    first = None
    while proc.poll() is None:
        if first is None and _written(out):
            first = time.perf_counter() - t0
        time.sleep(0.005)
    duration = time.perf_counter() - t0
    return proc.returncode, duration, duration if first is None else first


def _complete(out: Path, expected: set[str]) -> bool:
    """Every output is in place and no run record is left: the run had finished its work."""
    return expected <= {p.name for p in out.iterdir()} and not list(out.glob(".*.sf-run.json"))


def _kill_loop(argv: list[str], out: Path, check: Callable[[Path], None], expected: set[str], seed: int,
               log: Path, parent_only_share: float = 0.0) -> dict[str, int]:
    """Start ``argv`` and SIGKILL it at a random moment, ``KILLS`` times; check after each.

    Some runs start from an empty folder (``FRESH_SHARE``), the others resume what the runs
    killed before them left. Half the fresh runs are killed at a random moment of the whole
    run, the other half at a random moment after their first file appears in ``out`` (within
    the writing phase measured on a first, complete run), so that kills land between and inside
    writes whatever the machine's speed; resumed runs over their first 70 %. A kill
    that came after the run had finished its work (every output there, no run record), or a
    run that ended before its kill, is followed by a fresh start.
    """
    rc, duration, first = _run_measured(argv, out, log)
    assert rc == 0, log.read_text()[-2000:]
    _clear(out)
    rng = np.random.default_rng(seed)
    counts = {"kills": 0, "parent_only": 0, "finished_first": 0, "complete_at_kill": 0,
              "children_seen": 0, "left_outputs": 0, "left_temporaries": 0, "left_run_record": 0}
    for _ in range(MAX_RUNS):
        if counts["kills"] >= KILLS:
            break
        fresh = bool(rng.random() < FRESH_SHARE)
        if fresh:
            _clear(out)
        aim_at_writing = fresh and rng.random() < 0.5
        if aim_at_writing:  # from the moment its first file appears, into its writing phase
            delay = float(rng.uniform(0.0, max(duration - first, 0.005)))
        elif fresh:
            delay = float(rng.uniform(0.02, 0.95)) * duration
        else:  # a resumed run has less to do
            delay = float(rng.uniform(0.02, 0.7)) * duration
        proc = _start(argv, log)
        if aim_at_writing:
            _wait_for_a_file(proc, out, timeout=10 * duration + 30)
        try:
            proc.wait(timeout=delay)
        except subprocess.TimeoutExpired:
            pass
        else:  # finished before its kill: start again from nothing
            counts["finished_first"] += 1
            _clear(out)
            continue
        parent_only = bool(rng.random() < parent_only_share)
        kids = _descendants(proc.pid)
        if parent_only:
            os.kill(proc.pid, signal.SIGKILL)
        else:
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=60)
        counts["kills"] += 1
        counts["parent_only"] += parent_only
        counts["children_seen"] += len(kids)
        _assert_no_orphans(kids)
        counts["left_outputs"] += any(not p.name.startswith(".") for p in out.iterdir())
        counts["left_temporaries"] += any(out.glob(".*.tmp"))
        counts["left_run_record"] += any(out.glob(".*.sf-run.json"))
        check(out)
        if _complete(out, expected):
            counts["complete_at_kill"] += 1
            _clear(out)
    assert counts["kills"] >= KILLS, counts
    hit = counts["left_outputs"] + counts["left_temporaries"] + counts["left_run_record"]
    assert hit > 0, f"no kill hit the writing phase: {counts}"
    return counts


def _wait_for_a_file(proc: subprocess.Popen, out: Path, timeout: float) -> None:
    """Return as soon as anything of the writing phase appears in ``out`` (:func:`_written`),
    or the process ends."""
    deadline = time.monotonic() + timeout
    while proc.poll() is None and time.monotonic() < deadline:
        if _written(out):
            return
        time.sleep(0.002)


def _assert_no_orphans(kids: set[int]) -> None:
    deadline = time.monotonic() + GRACE_S
    while time.monotonic() < deadline and any(_running(k) for k in kids):
        time.sleep(0.05)
    left = {k for k in kids if _running(k)}
    for k in left:  # do not leak them into the rest of the suite
        try:
            os.kill(k, signal.SIGKILL)
        except OSError:
            pass
    assert not left, f"processes of the killed run still running after {GRACE_S} s: {sorted(left)}"


def _finish(argv: list[str], out: Path, check: Callable[[Path], None], expected: set[str], log: Path) -> None:
    """A plain re-run completes, every output is there and complete, nothing hidden is left."""
    rc, _ = _run(argv, log)
    assert rc == 0, log.read_text()[-2000:]
    check(out)
    assert {p.name for p in out.iterdir() if not p.name.startswith(".")} == expected
    assert not list(out.glob(".*.tmp")), "temporary files left"
    assert not list(out.glob(".*")), "hidden files (run records) left"


def _clear(out: Path) -> None:
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir()


# ---------------------------------------------------------------------- inputs
@pytest.fixture(scope="module")
def heads(tmp_path_factory) -> Path:
    return write_heads(tmp_path_factory.mktemp("fault_heads"), 8, seed=4)


@pytest.fixture(scope="module")
def raw_scans(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("fault_raw")
    write_raw_scans(folder, 2, seed=8)
    return folder


# ---------------------------------------------------------------------- the three commands
def test_build_killed_at_random_moments(heads, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    names = {"m.npz", "m.gpa_pca.npz", "m.sgpa_pca.npz"}
    argv = ["build", str(heads), "-q", "--baselines", "-o", str(out / "m.npz")]

    def check(folder: Path) -> None:
        for p in folder.iterdir():
            if not p.name.startswith("."):
                assert p.name in names
                assert load_model(p).n_samples_ == 8

    log = tmp_path / "stderr.log"
    counts = _kill_loop(argv, out, check, names, seed=9001, log=log)
    _finish(argv, out, check, names, log)
    print(f"build: {counts}")


def test_symmetrise_killed_at_random_moments(heads, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    names = {f"h{k}_sym.ply" for k in range(8)} | {"symmetrise.json"}
    n = load_dataset("ict_head").n_vertices
    argv = ["symmetrise", str(heads), "-q", "-o", str(out)]

    def check(folder: Path) -> None:
        for p in folder.iterdir():
            if not p.name.startswith("."):
                assert p.name in names
                if p.suffix == ".json":  # written last, whole: every mesh of the run is in it
                    assert len(json.loads(p.read_text(encoding="utf-8"))["meshes"]) == 8
                else:
                    assert read_mesh(p).n_vertices == n

    log = tmp_path / "stderr.log"
    counts = _kill_loop(argv, out, check, names, seed=9002, log=log)
    _finish(argv, out, check, names, log)
    print(f"symmetrise: {counts}")


def test_correspond_jobs_2_killed_at_random_moments(raw_scans, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    names = {f"s{k}{suffix}" for k in range(2) for suffix in (".ply", "_residual.npy", ".json")}
    n = load_dataset("makehuman_head").n_vertices
    argv = ["correspond", str(raw_scans), "-q", "-o", str(out), "--jobs", "2", "--template", "makehuman_head",
            "--stiffness", "50", "--landmark-weights", "0"]

    def check(folder: Path) -> None:
        for p in folder.iterdir():
            if p.name.startswith("."):
                continue
            assert p.name in names
            if p.suffix == ".ply":
                assert read_mesh(p).n_vertices == n
            elif p.suffix == ".npy":
                assert np.load(p, allow_pickle=False).shape == (n,)
            else:
                assert "residual_mm" in json.loads(p.read_text(encoding="utf-8"))

    log = tmp_path / "stderr.log"
    counts = _kill_loop(argv, out, check, names, seed=9003, log=log, parent_only_share=0.5)
    assert counts["parent_only"] >= 5, counts
    _finish(argv, out, check, names, log)
    print(f"correspond: {counts}")
