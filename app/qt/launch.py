"""The viewer's start: a window on screen before the heavy imports (issue 12 defect 10).

Importing the viewer (VTK, pyvista, the model code) takes 1.5-3.5 s on a loaded machine; only
PySide6 is imported here (about 0.3 s), a small start-up window is shown at once, and then
:func:`symfactor_app.qt.main_window.run_viewer` builds the main window, which replaces it as
soon as it is shown.
"""

from __future__ import annotations

import gc
import importlib
import os
import sys
import threading
import time
import types
from collections.abc import Callable, Sequence
from concurrent.futures import Future
from pathlib import Path

__all__ = ["launch", "one_blas_thread_for_life", "prefetch_models", "import_pyvista", "pause_gc"]


class _Deferred(types.ModuleType):
    """Stands in for a module until one of its attributes is used, then hands over to it.

    ``known`` attributes are served without importing the module. :func:`import_pyvista` puts
    these in ``sys.modules`` while it imports pyvista, and takes them out after, so only the
    names pyvista bound to them keep them; every later import gets the real module.
    """

    _lock = threading.Lock()

    def __init__(self, name: str, known: dict | None = None) -> None:
        super().__init__(name)
        self.__spec__ = None
        self.__dict__.update(known or {})

    def __getattr__(self, name: str):
        if name.startswith("__"):          # the import system's probes (__spec__, __path__) stay cheap
            raise AttributeError(name)
        with self._lock:
            if sys.modules.get(self.__name__) is self:
                del sys.modules[self.__name__]
            real = importlib.import_module(self.__name__)
            self.__dict__.update({k: v for k, v in vars(real).items() if not k.startswith("__")})
        return getattr(real, name)


def _promote_type(*types: type):
    """``pyvista.typing.mypy_plugin.promote_type``: returns the class unchanged at run time."""
    return lambda obj: obj


def _figure_canvas_agg(*args, **kwargs):
    """``FigureCanvasAgg(...)`` for pyvista's matplotlib charts: imports matplotlib's Agg backend on first use."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    return FigureCanvasAgg(*args, **kwargs)


#: What ``pyvista.plotting`` imports at import time and uses only inside functions, and what
#: its import costs at the viewer's start (2026-12-18, 2-core machine):
#: - ``matplotlib.pyplot`` (``plt.rcParams`` for a colour cycle, ``plt.subplots`` in a
#:   chart's default figure): matplotlib's figure and axes modules, whose Artist classes
#:   generate their docstrings, 0.25-0.3 s;
#: - ``matplotlib.backends.backend_agg`` (``FigureCanvasAgg(figure)`` in ``ChartMPL``, the one
#:   use): it imports ``backend_bases`` and with it matplotlib's widgets, text and lines, 0.26 s;
#: - ``pyvista.typing.mypy_plugin`` (``promote_type``, a decorator that does nothing at run
#:   time): it imports mypy's plugin API whenever mypy is installed (a developer's machine, our
#:   CI), 60-90 ms;
#: - ``pooch`` (``pooch.retrieve`` when a reader is given an http(s) address, the one use): its
#:   downloaders import ``tqdm.auto`` (and with it asyncio) and ``platformdirs``, 80-150 ms.
DEFERRED_AT_START = {
    "matplotlib.pyplot": None,
    "matplotlib.backends.backend_agg": {"FigureCanvasAgg": _figure_canvas_agg},
    "pyvista.typing.mypy_plugin": {"promote_type": _promote_type},
    "pooch": None,
}


def import_pyvista() -> None:
    """Import ``pyvista.plotting`` with :data:`DEFERRED_AT_START` stood in for.

    Each stand-in is put in ``sys.modules`` only if its module is not imported yet, and taken
    out again after pyvista's import: pyvista keeps the names it bound (each hands over to the
    real module on first use) and everything imported later gets the real modules.
    """
    if "pyvista.plotting" in sys.modules:
        return
    placed = {}
    for name, known in DEFERRED_AT_START.items():
        if name not in sys.modules:
            placed[name] = sys.modules[name] = _Deferred(name, known)
    try:
        import pyvista.plotting  # noqa: F401
    finally:
        for name, stub in placed.items():
            if sys.modules.get(name) is stub:
                del sys.modules[name]


def pause_gc() -> Callable[[], None]:
    """Stop Python's cyclic garbage collector until the returned ``resume()`` is called.

    The start creates about 230,000 long-lived objects (the modules of Qt, VTK, pyvista, numpy and
    matplotlib) and almost no garbage, yet the collector walks them again and again while they
    are made: 307 young, 27 middle and 2 full collections, 0.15 s of a start on this machine. The
    viewer resumes it once the first frame is drawn (or the window is shown with nothing to
    load). ``resume()`` first moves every object alive then into the collector's permanent
    generation (``gc.freeze``): otherwise the first young collection after the start walks all
    of them (76 ms), and the middle and full ones again (61 and 69 ms), right when the user
    starts dragging. The price is the start's own cyclic garbage, about 2,000 objects, which
    is then never freed. ``resume()`` may be called any number of times; it does this only if the
    collector was enabled before :func:`pause_gc`.
    """
    was_enabled = gc.isenabled()
    gc.disable()
    resumed = False

    def resume() -> None:
        nonlocal resumed
        if not resumed:
            resumed = True
            if was_enabled:
                gc.freeze()
                gc.enable()

    return resume


def one_blas_thread_for_life() -> None:
    """BLAS on one thread for the viewer's whole life.

    What the viewer computes is small (``mean + P b`` is a (3N x k) matrix-vector product, a
    model file's orthonormality check a (k x k) product): OpenBLAS threads gain little there and
    lose a lot when another process keeps a core busy, where one (3N x 200) product took 10 ms on
    two threads and 4.7 ms on one, and the (200 x 200) check of a model file 1.1 s against 0.012 s.
    """
    from threadpoolctl import threadpool_limits

    threadpool_limits(limits=1, user_api="blas")


def launch(files: Sequence[str] = (), demo: bool = False, exit_after_first_frame: bool = False,
           start_view: str | None = None) -> int:
    """Show the start-up window, then run the viewer (the arguments of ``run_viewer``)."""
    t0 = time.perf_counter()
    resume_gc = pause_gc()
    try:  # the collector runs again at the first frame (run_viewer), and whatever happens, here
        os.environ.setdefault("QT_API", "pyside6")
        from PySide6.QtCore import Qt
        from PySide6.QtWidgets import QApplication, QLabel

        app = QApplication.instance() or QApplication(sys.argv[:1])
        one_blas_thread_for_life()
        splash = QLabel("symfactor viewer\n\nstarting… (loading the 3D and model libraries)")
        splash.setAlignment(Qt.AlignCenter)
        splash.setWindowTitle("symfactor viewer")
        splash.resize(520, 220)
        splash.show()
        app.processEvents()
        if exit_after_first_frame:
            print(f"start-up window shown after {time.perf_counter() - t0:.3f} s (at {time.time():.3f})", flush=True)
        prefetched = prefetch_models(files)  # read while the main window is built (0.1-0.2 s of a start)
        import_pyvista()
        from .main_window import run_viewer

        return run_viewer(files, demo=demo, exit_after_first_frame=exit_after_first_frame, start_view=start_view,
                          splash=splash, prefetched=prefetched, resume_gc=resume_gc)
    finally:
        resume_gc()


def prefetch_models(files: Sequence[str]) -> dict[Path, Future]:
    """Start reading the model files (``.npz``) among ``files`` on a background thread.

    Reading a model file is mostly file I/O, checksums and BLAS, which run outside Python's
    lock, so it overlaps the imports and window set-up on the main thread. Returns each model
    file's future of :func:`symfactor_app.loading.load_view_model`; a failure is raised by the
    future and reported by the normal loading path.
    """
    if not files:
        return {}
    from ..loading import is_model_file, load_view_model

    futures: dict[Path, Future] = {Path(f): Future() for f in files if is_model_file(f)}
    if not futures:
        return {}

    def read() -> None:
        for p, fut in futures.items():
            try:
                fut.set_result(load_view_model(p))
            except BaseException as exc:  # handed to the loading job, which reports it
                fut.set_exception(exc)

    threading.Thread(target=read, name="symfactor-prefetch", daemon=True).start()
    return futures
