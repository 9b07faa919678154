"""The viewer's start (``symfactor_app.qt.launch``) without a window."""

from __future__ import annotations

from threadpoolctl import ThreadpoolController, threadpool_info

from symfactor_app.qt.launch import one_blas_thread_for_life


def test_the_viewer_runs_blas_on_one_thread():
    """The viewer limits BLAS to one thread for its life (a busy second core made a model
    file's (200 x 200) orthonormality check 90x slower on two threads)."""
    controller = ThreadpoolController()
    blas = [i for i in threadpool_info() if i["user_api"] == "blas"]
    assert blas, "no BLAS library found by threadpoolctl"
    try:
        with controller.limit(limits=2, user_api="blas"):
            one_blas_thread_for_life()
            assert all(i["num_threads"] == 1 for i in threadpool_info() if i["user_api"] == "blas")
    finally:
        controller.limit(limits=blas[0]["num_threads"], user_api="blas")


def test_the_viewer_starts_without_the_morph_modules():
    """The NICP and SciPy (about 0.3 s and 0.25-0.5 s of imports) load on the first morph or
    symmetrisation, not at the viewer's start: the window, the launcher and a model file's read
    import no scipy module; every public name of the package still resolves."""
    import subprocess
    import sys

    code = ("import sys, symfactor_app.qt.main_window, symfactor_app.qt.launch, symfactor_app.commands\n"
            "import symfactor_core.modelfile, symfactor_core.methods\n"
            "heavy = [m for m in ('symfactor_core.correspondence.nicp', 'symfactor_core.correspondence.shape_prior',"
            " 'symfactor_core.symmetrise') if m in sys.modules]\n"
            "heavy += [m for m in sys.modules if m == 'scipy' or m.startswith(('scipy.', 'sksparse'))]\n"
            "assert not heavy, heavy\n"
            "import symfactor_core.correspondence as c\n"
            "assert callable(c.morph_template) and c.ShapePrior.__name__ == 'ShapePrior'\n"
            "assert sorted(c.__all__) == sorted(c._WHERE)\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr


def test_a_model_file_is_read_while_the_window_is_built(tmp_path):
    """``prefetch_models`` reads the command line's model files on a thread; the loading action
    takes the result from it (the same model), and a bad file's error comes through the same
    message as without prefetching."""
    from symfactor_app import actions
    from symfactor_app.demo import demo_model
    from symfactor_app.qt.launch import prefetch_models
    from symfactor_app.state import ViewerState
    from symfactor_core.modelfile import save_model

    path = tmp_path / "demo_model.npz"
    save_model(path, demo_model().source)
    bad = tmp_path / "broken.npz"
    bad.write_bytes(b"not a zip")
    mesh = tmp_path / "scan.ply"
    futures = prefetch_models([str(path), str(bad), str(mesh)])
    assert sorted(p.name for p in futures) == ["broken.npz", "demo_model.npz"]
    early = futures[path].result(timeout=60)
    st = ViewerState()
    action = actions.load_files(st, [path, bad], prefetched=futures)
    loaded, errors, failed = action.run()
    assert loaded[0][1] is early and failed == ["broken.npz"]
    _, plain_errors, _ = actions.load_files(ViewerState(), [bad]).run()
    assert errors == plain_errors
    assert prefetch_models([str(mesh)]) == {} and prefetch_models([]) == {}


def test_a_stale_display_counts_as_none(monkeypatch):
    """DISPLAY set to a display no X server answers made Qt abort the process (SIGABRT) in
    ``symfactor demo`` and ``view``; now it counts as no display (the demo writes PNGs, the
    viewer says why it cannot open)."""
    import os

    from symfactor_app.commands import has_display, x_display_answers

    live = os.environ.get("DISPLAY")
    if live:  # pytest-xvfb's display answers
        assert x_display_answers(live)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setenv("DISPLAY", ":987")
    assert not x_display_answers(":987") and not has_display()
    monkeypatch.delenv("DISPLAY")
    assert not has_display()


def test_pyvista_is_imported_without_the_matplotlib_it_does_not_use_yet():
    """The viewer's start imports pyvista with stand-ins for ``matplotlib.pyplot``, matplotlib's
    Agg backend, pyvista's mypy plugin and pooch (0.25-0.3 s, 0.26 s, 60-90 ms and 80-150 ms of
    imports): after it and the viewer's window module none of them is loaded, nor matplotlib's
    figure and axes, nor pooch's tqdm; the stand-ins are gone from ``sys.modules``, so a later
    import gets the real module; pyvista's own uses (a matplotlib chart, its pyplot binding,
    its reader's ``pooch.retrieve``) hand over to the real modules."""
    import subprocess
    import sys

    code = ("import sys\n"
            "from symfactor_app.qt.launch import DEFERRED_AT_START, import_pyvista\n"
            "import_pyvista()\n"
            "import symfactor_app.qt.main_window\n"
            "heavy = ['matplotlib.figure', 'matplotlib.axes', 'matplotlib.backend_bases', *DEFERRED_AT_START]\n"
            "assert not [m for m in heavy if m in sys.modules], [m for m in heavy if m in sys.modules]\n"
            "assert not [m for m in sys.modules if m == 'mypy' or m.startswith('mypy.')]\n"
            "assert 'tqdm' not in sys.modules\n"
            "from pyvista.core.utilities import reader_registry\n"
            "assert type(reader_registry.pooch).__name__ == '_Deferred'\n"
            "import pooch\n"
            "assert reader_registry.pooch.retrieve is pooch.retrieve and type(pooch).__name__ == 'module'\n"
            "from pyvista.typing.mypy_plugin import promote_type\n"   # the real module now
            "assert type(sys.modules['pyvista.typing.mypy_plugin']).__name__ == 'module'\n"
            "import pyvista as pv\n"
            "from pyvista.plotting import charts\n"
            "assert type(charts.plt).__name__ == '_Deferred'\n"
            "chart = pv.ChartMPL()\n"                                 # plt.subplots + FigureCanvasAgg
            "from matplotlib.backends.backend_agg import FigureCanvasAgg\n"
            "assert isinstance(chart._canvas, FigureCanvasAgg)\n"
            "import matplotlib.pyplot as plt\n"
            "assert type(plt).__name__ == 'module' and charts.plt.subplots is plt.subplots\n"
            "from matplotlib.backends.backend_qtagg import FigureCanvasQTAgg\n"   # the score plot's canvas
            "assert issubclass(FigureCanvasQTAgg, FigureCanvasAgg)\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                       env={**__import__("os").environ, "MPLBACKEND": "Agg", "QT_API": "pyside6"})
    assert r.returncode == 0, r.stderr


def test_the_start_pauses_the_garbage_collector_until_resumed():
    """``pause_gc`` stops the cyclic collector for the start (0.15 s of collections over the
    modules being imported) and ``resume()`` restores it, once, and only if it was on, after
    moving the objects alive then out of its way (``gc.freeze``)."""
    import gc

    from symfactor_app.qt.launch import pause_gc

    assert gc.isenabled()
    resume = pause_gc()
    try:
        assert not gc.isenabled()
        inner = pause_gc()          # paused already: its resume must not switch the collector on
        inner()
        assert not gc.isenabled() and gc.get_freeze_count() == 0
        resume()
        assert gc.isenabled() and gc.get_freeze_count() > 0
        resume()
        assert gc.isenabled()
    finally:
        gc.unfreeze()               # this test process's objects back to the collector
        gc.enable()

