"""Helpers shared by the reliability tests (issue 9): time and memory bounds, raw npz access,
and small input folders."""

from __future__ import annotations

import contextlib
import io
import signal
import time
import tracemalloc
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np

from symfactor_core.datasets import load_dataset
from symfactor_core.io import write_mesh
from symfactor_core.synthetic import generate_ict_population, generate_makehuman_population, make_raw_scan

#: What one read of a fuzzed file may take.
SECONDS = 5.0


@contextlib.contextmanager
def within(seconds: float) -> Iterator[None]:
    """Fail (instead of hanging) if the block takes longer than ``seconds`` (SIGALRM)."""
    def boom(signum, frame):
        raise TimeoutError(f"took more than {seconds} s")

    old = signal.signal(signal.SIGALRM, boom)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def bounded(fn: Callable[[Path], object], path: Path, error: type[Exception], seconds: float = SECONDS):
    """``fn(path)`` under the fuzz property's bounds; the result, or the ``error`` it raised.

    Any exception other than ``error`` fails the test, and so does an ``error`` whose message
    is not one line starting with the path, a read longer than ``seconds`` or a traced memory
    peak above 64 x the file's size + 16 MB.
    """
    size = path.stat().st_size
    tracemalloc.start()
    t0 = time.perf_counter()
    try:
        out = fn(path)
    except error as exc:
        out = exc
    finally:
        elapsed = time.perf_counter() - t0
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
    assert elapsed < seconds, f"{path.name}: {elapsed:.1f} s"
    assert peak < 64 * size + (16 << 20), f"{path.name}: peak {peak / 2**20:.1f} MiB for {size} bytes"
    if isinstance(out, error):
        msg = str(out)
        assert msg.startswith(f"{path}: "), msg
        assert "\n" not in msg, msg
    return out


def npz_arrays(path: Path) -> dict[str, np.ndarray]:
    """Every array of an npz file (no pickles)."""
    with np.load(path, allow_pickle=False) as d:
        return {k: d[k] for k in d.files}


def npy_bytes(a: np.ndarray) -> bytes:
    """``a`` as the bytes of an .npy file (object arrays pickled, to build hostile files)."""
    buf = io.BytesIO()
    np.save(buf, a, allow_pickle=True)
    return buf.getvalue()


def write_heads(folder: Path, n: int, seed: int) -> Path:
    """``n`` generated ict_head heads as ``folder/h<k>.ply``; returns ``folder``."""
    pop = generate_ict_population(n, seed=seed)
    for k in range(n):
        write_mesh(folder / f"h{k}.ply", pop.vertices[k], pop.faces)
    return folder


def write_raw_scans(folder: Path, n: int, seed: int) -> list[Path]:
    """``n`` small raw scans (about 5000 vertices, no holes, unposed) of makehuman_head
    subjects as ``folder/s<k>.ply``; returns their paths."""
    head = load_dataset("makehuman_head")
    pop = generate_makehuman_population(n, seed=seed)
    out = []
    for k in range(n):
        s = make_raw_scan(pop.vertices[k], head.faces, seed=k, max_edge_mm=15.0, n_holes=0, pose=False)
        out.append(write_mesh(folder / f"s{k}.ply", s.vertices, s.faces))
    return out
