"""Start-up of process-pool workers: ``symfactor correspond --jobs N`` and the exact per-mesh
Laplacian symmetrisation (``Symmetriser.symmetrise_many(n_jobs=...)``).

Its own module, importing only the standard library and threadpoolctl, because a pool worker
unpickles (imports) its initializer before it runs it: the worker must arm "die with the
parent" before it imports the fitting code (the correspondence package, scipy, the readers),
which takes 1-3 s on a loaded machine; a parent killed in that window would otherwise leave
the worker running until its imports finish (tests/test_faults.py kills runs at random moments).

Never imports Qt, VTK or pyvista.
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import AbstractContextManager, contextmanager
from typing import Any

from threadpoolctl import threadpool_limits

__all__ = ["worker_start", "die_with_parent", "one_blas_thread", "children_ignore_ctrl_c", "signal_handler"]


def worker_start(parent_pid: int) -> None:
    """Pool worker start: die with the parent, and use one BLAS thread."""
    die_with_parent(parent_pid)
    one_blas_thread()


def die_with_parent(parent_pid: int) -> None:
    """Make this worker end when the process that started it ends, even by SIGKILL.

    Linux: ``prctl(PR_SET_PDEATHSIG, SIGKILL)``; then, in case the parent died before that
    call, a check that the parent is still the one that started the worker. Elsewhere a
    daemon thread checks the parent every second.
    """
    armed = False
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            armed = libc.prctl(1, int(signal.SIGKILL), 0, 0, 0) == 0  # 1 = PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            armed = False
    if os.getppid() != parent_pid:
        os._exit(1)
    if not armed:
        def watch() -> None:
            while True:
                time.sleep(1.0)
                if os.getppid() != parent_pid:
                    os._exit(1)

        threading.Thread(target=watch, name="symfactor-parent-watch", daemon=True).start()


def one_blas_thread() -> None:
    """Pool worker start: one BLAS thread each, so that N workers do not fight over N cores
    (measured: 4 scans with a shape model, --jobs 2 on 2 cores, 14-21 s with the default BLAS
    threads against 10 s with one; --jobs 1 takes 19 s)."""
    threadpool_limits(limits=1, user_api="blas")  # applies now, for the worker's life


@contextmanager
def signal_handler(signum: int, handler: Any) -> Iterator[None]:
    """``handler`` for signal ``signum`` inside the block, the one before restored after; in a
    thread other than the main one (where handlers cannot be set) the block changes nothing."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signum, handler)
    try:
        yield
    finally:
        signal.signal(signum, old)


def children_ignore_ctrl_c() -> AbstractContextManager[None]:
    """Start pool workers inside this block: they are born ignoring SIGINT.

    A Ctrl-C at a terminal goes to the whole process group; workers that were still starting
    (importing, before any handler of theirs) printed a KeyboardInterrupt traceback each. An
    ignored SIGINT is inherited across ``exec``, so a spawned worker keeps ignoring it; the parent
    handles the Ctrl-C and the workers end with it (:func:`die_with_parent`). The parent ignores
    SIGINT only while inside the block (the submits that spawn the workers), and only in the main
    thread (elsewhere the block does nothing).
    """
    return signal_handler(signal.SIGINT, signal.SIG_IGN)
