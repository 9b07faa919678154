"""The Qt viewer under Xvfb (pytest-qt + pytest-xvfb): widgets <-> state in both directions,
errors as dialogs that keep the loaded data, in-place slider updates, clean close.

Skips (does not fail) only when PySide6 / pyvistaqt are not installed or no X server can be
had (pytest-xvfb starts Xvfb itself when DISPLAY is unset and Xvfb is installed).
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("PySide6.QtWidgets", reason="PySide6 (or the X libraries Qt needs) is not installed")
pytest.importorskip("pyvistaqt", reason="pyvistaqt is not installed (pip install symfactor[app])")
if not os.environ.get("DISPLAY"):
    pytest.skip("no X server: install xvfb and pytest-xvfb to run the GUI tests", allow_module_level=True)

from PySide6.QtWidgets import QApplication, QMessageBox  # noqa: E402

from symfactor_app.landmarking import QUICK_MORPH  # noqa: E402
from symfactor_app.qt.main_window import MainWindow  # noqa: E402
from symfactor_app.qt.panels import SLIDER_STEPS  # noqa: E402
from symfactor_app.state import DEFAULT_FIXED_RANGE, RANGE_MODES  # noqa: E402
from symfactor_core.symmetrise import METHODS  # noqa: E402

pytestmark = pytest.mark.gui

BASELINES = Path(__file__).resolve().parent / "baselines"
FAILED = Path(__file__).resolve().parent / "_failed_images"


@pytest.fixture
def errors(monkeypatch):
    """Record error dialogs instead of blocking on them."""
    seen: list[str] = []
    monkeypatch.setattr(QMessageBox, "critical", staticmethod(lambda parent, title, text, *a, **k: seen.append(text)))
    return seen


@pytest.fixture(scope="module")
def _shared_window(qapp):
    """One window for the module (creating a GL window costs about a second); reset per test."""
    from PySide6.QtTest import QTest

    w = MainWindow()
    w.show()
    QTest.qWaitForWindowExposed(w)
    w.load_demo()
    yield w
    with pytest.MonkeyPatch.context() as mp:  # work left unsaved by the last test: quit anyway
        mp.setattr(QMessageBox, "question", staticmethod(lambda *a, **k: QMessageBox.Discard))
        w.close()


@pytest.fixture
def window(_shared_window, errors):
    from symfactor_app.demo import demo_model

    w = _shared_window
    w.wait_job()
    st = w.state
    if not st.subjects:  # a test closed the session
        w.load_demo()
    while len(st.subjects) > 1:
        st.remove_subject(len(st.subjects) - 1, record=False)
    st.model = demo_model()  # also zeroes the scores
    st.selected = 0
    st.view, st.method = "contour", "euclidean"
    st.fixed_range, st.range_mode = DEFAULT_FIXED_RANGE, "fixed"
    for name, value in (("show_plane", True), ("show_contour", True), ("show_pairs", False), ("overlay", False)):
        st.set_toggle(name, value)
    st.n_sliders, st.k_sd = 5, 3.0
    st.correspondence.reset()
    st.correspondence.settings = QUICK_MORPH
    st.clear_history()
    w.last_error = None
    yield w
    w.wait_job()


def wait_idle(qtbot, w, timeout=20000):
    qtbot.waitUntil(lambda: not w.busy, timeout=timeout)


def test_widgets_write_to_the_state(window):
    st, mp, cp = window.state, window.model_panel, window.compare_panel
    mp.sliders[("sym", 0)].setValue(SLIDER_STEPS // 2)
    assert st.score("sym", 0) == pytest.approx(0.5 * st.k_sd)
    mp.sliders[("asym", 1)].setValue(-SLIDER_STEPS)
    assert st.score("asym", 1) == pytest.approx(-st.k_sd)
    cp.method.setCurrentIndex(2)
    assert st.method == METHODS[2]
    cp.overlay.setChecked(True)
    assert st.overlay is True
    rb = window.range_bar
    rb.mode.setCurrentIndex(RANGE_MODES.index("auto"))
    assert st.range_mode == "auto" and st.color_range is None
    rb.hi.setValue(4.0)
    assert st.fixed_range == (0.0, 4.0) and st.color_range is None
    rb.mode.setCurrentIndex(RANGE_MODES.index("fixed"))
    assert st.color_range == (0.0, 4.0)
    window.tabs.setCurrentIndex(2)
    assert st.view == "mode"
    window.symmetry_panel.plane.setChecked(False)
    assert st.show_plane is False
    mp.k.setValue(2.0)
    assert st.k_sd == 2.0 and st.score("asym", 1) == -2.0
    mp.reset_button.click()
    assert all(np.all(v == 0) for v in st.scores.values())


def test_state_writes_to_the_widgets(window):
    st, mp, cp = window.state, window.model_panel, window.compare_panel
    st.set_score("asym", 1, -2.0)
    assert mp.sliders[("asym", 1)].value() == round(-2.0 / st.k_sd * SLIDER_STEPS)
    assert mp.value_labels[("asym", 1)].text() == "-2.00"
    assert "-2.00" in mp.score_label.text()
    st.method = "regularised"
    assert cp.method.currentIndex() == METHODS.index("regularised")
    st.view = "mode"
    assert window.tabs.currentIndex() == 2
    rb = window.range_bar
    st.color_range = (1.0, 5.0)
    assert rb.mode.currentIndex() == RANGE_MODES.index("fixed") and rb.lo.value() == 1.0 and rb.hi.value() == 5.0
    st.color_range = None
    assert rb.mode.currentIndex() == RANGE_MODES.index("auto") and rb.hi.value() == 5.0
    st.show_pairs = True
    assert window.symmetry_panel.pairs.isChecked()
    st.n_sliders = 3
    assert len(mp.sliders) == 6 and ("sym", 3) not in mp.sliders
    st.random_scores(1)
    assert mp.sliders[("sym", 2)].value() == round(st.score("sym", 2) / st.k_sd * SLIDER_STEPS)
    st.selected_mode = ("asym", 2)
    assert mp.mode_choice.currentData() == ("asym", 2)
    assert "along asym 2" in mp.positions.text()


def test_slider_drag_updates_the_mesh_in_place(window):
    st = window.state
    st.view = "mode"
    rebuilds = window.renderer.n_rebuilds
    poly, actor = window.renderer._items["model"]
    for v in (50, 120, -300):
        window.model_panel.sliders[("sym", 1)].setValue(v)
    assert window.renderer.n_rebuilds == rebuilds  # no actor was re-added
    assert window.renderer._items["model"] == (poly, actor)
    # drawn: the slider path (ViewModel.fast_shape, float32 bases), within 1e-5 mm of the
    # core model's inverse_transform (model_shape, used for export)
    np.testing.assert_allclose(poly.points, st.model.fast_shape(st.scores))
    np.testing.assert_allclose(poly.points, st.model_shape(), atol=1e-5)
    assert st.model.topology.is_symmetric(np.asarray(poly.points), atol=0.0)


def test_bad_file_shows_an_error_and_keeps_the_data(window, qtbot, errors, tmp_path):
    bad = tmp_path / "broken_scan.ply"
    bad.write_bytes(b"ply\nformat ascii 1.0\nelement vertex 3\nend_header\n1 2\n")
    missing = tmp_path / "missing.obj"
    n_subjects, model = len(window.state.subjects), window.state.model
    window.open_files([bad, missing])
    wait_idle(qtbot, window)
    qtbot.waitUntil(lambda: bool(errors))
    assert "broken_scan.ply" in errors[-1] and "missing.obj" in errors[-1]
    assert len(window.state.subjects) == n_subjects and window.state.model is model
    assert window.state.selected == 0


def test_open_a_mesh_file(window, qtbot, tmp_path, errors):
    from symfactor_app.demo import demo_subject
    from symfactor_app.loading import save_mesh

    s = demo_subject(seed=3)
    path = save_mesh(tmp_path / "scan3.ply", s.vertices, s.faces)
    window.open_files([path])
    wait_idle(qtbot, window)
    assert errors == []
    assert window.state.subject.name == "scan3" and window.state.subject.topology is not None
    np.testing.assert_allclose(window.state.subject.vertices, s.vertices, atol=1e-5)
    assert window.state.recent[0] == path


def test_drop_files_on_the_window(window, qtbot, tmp_path, errors):
    from PySide6.QtCore import QMimeData, QUrl

    from symfactor_app.demo import demo_subject
    from symfactor_app.loading import save_mesh

    paths = [save_mesh(tmp_path / f"drop{k}.obj", demo_subject(seed=k).vertices, demo_subject(seed=k).faces)
             for k in (4, 5)]

    class Drop:  # what dropEvent uses of a QDropEvent
        def __init__(self) -> None:
            self.mime = QMimeData()
            self.mime.setUrls([QUrl.fromLocalFile(str(p)) for p in paths])
            self.accepted = False

        def mimeData(self):  # noqa: N802
            return self.mime

        def acceptProposedAction(self):  # noqa: N802
            self.accepted = True

    ev = Drop()
    window.dropEvent(ev)
    wait_idle(qtbot, window)
    assert ev.accepted and errors == []
    assert [s.name for s in window.state.subjects[-2:]] == ["drop4", "drop5"]


def test_compare_view_runs_off_thread_and_shows_numbers(window, qtbot):
    window.state.view = "compare"
    wait_idle(qtbot, window)
    qtbot.waitUntil(lambda: window.state.analysis() is not None, timeout=20000)
    qtbot.waitUntil(lambda: "mean" in window.compare_panel.summary.text())
    a = window.state.analysis()
    assert f"{a.max_distance:.3f}" in window.compare_panel.summary.text()
    assert {"original", "symmetrised"} <= set(window.renderer._items)


def test_interactor_shows_the_same_pixels_as_the_offscreen_path(window, tmp_path):
    """The Qt view and `symfactor render` share SceneRenderer: same scene, same image."""
    from symfactor_app.render import _save_png, compare_image_files, render_scene

    st = window.state
    st.view = "mode"
    st.set_score("sym", 0, 3.0)
    window.redraw(reset_camera=True)
    shot = window.plotter.screenshot(None, return_img=True)
    h, w = shot.shape[:2]
    _save_png(tmp_path / "qt.png", shot)
    render_scene(window.current_scene(), (w, h), tmp_path / "offscreen.png")
    err = compare_image_files(tmp_path / "qt.png", tmp_path / "offscreen.png")
    print(f"Qt vs offscreen compare_images error: {err:.1f}")
    if err > 150:
        FAILED.mkdir(exist_ok=True)
        for n in ("qt.png", "offscreen.png"):
            shutil.copy(tmp_path / n, FAILED / f"qt_vs_render_{n}")
        pytest.fail(f"Qt interactor and offscreen render differ (error {err:.1f} > 150); "
                    f"see {FAILED}/qt_vs_render_*.png")


def test_export_asks_before_overwriting(window, monkeypatch, tmp_path):
    target = tmp_path / "out.ply"
    target.write_text("keep me")
    monkeypatch.setattr(QMessageBox, "question", staticmethod(lambda *a, **k: QMessageBox.No))
    assert window.export_mesh(target) is None
    assert target.read_text() == "keep me"
    monkeypatch.setattr(QMessageBox, "question", staticmethod(lambda *a, **k: QMessageBox.Yes))
    assert window.export_mesh(target) == target
    from symfactor_app.loading import load_subject

    np.testing.assert_allclose(load_subject(target).vertices, window.state.subject.vertices, atol=1e-5)
    shot = window.export_screenshot(tmp_path / "view.png", (320, 240))
    from PySide6.QtGui import QImage

    img = QImage(str(shot))
    assert (img.width(), img.height()) == (320, 240)


def test_evaluation_panel_shows_report_pngs(window, tmp_path):
    for n in ("compactness", "generalisation"):
        shutil.copy(BASELINES / "sym0_plus3.png", tmp_path / f"{n}.png")
    assert window.evaluation_panel.show_report(tmp_path) == 2
    assert window.evaluation_panel.show_report(tmp_path / "none") == 0


def test_cancel_long_work_keeps_loaded_data(window, qtbot):
    import time

    from symfactor_core.errors import Cancelled

    results = []

    def slow(progress, cancel):
        for i in range(200):
            if cancel():
                raise Cancelled("stopped")
            progress(i, 200, "working")
            time.sleep(0.01)
        return "finished"

    n = len(window.state.subjects)
    assert window.run_job("slow work", slow, results.append)
    qtbot.waitUntil(lambda: window.progress.isVisible())
    window.cancel_button.click()
    wait_idle(qtbot, window)
    assert results == [] and "cancelled" in window.status_label.text()
    assert len(window.state.subjects) == n


@pytest.mark.slow
def test_build_model_from_subjects_off_thread(window, qtbot, tmp_path, errors):
    from symfactor_app.demo import demo_subject

    for k in range(1, 5):
        window.state.add_subject(demo_subject(seed=k))
    window.build_model()
    assert window.busy
    wait_idle(qtbot, window, timeout=60000)
    assert errors == []
    vm = window.state.model
    assert vm.source is not None and window.state.view == "mode"
    assert vm.topology.is_symmetric(vm.mean, atol=1e-9)
    path = window.save_model(tmp_path / "built.npz")
    from symfactor_app.loading import load_view_model

    np.testing.assert_allclose(load_view_model(path).mean, vm.mean)


def test_closing_frees_every_interactor(qtbot, errors):
    w = MainWindow()
    qtbot.addWidget(w)
    w.show()
    qtbot.waitExposed(w)
    w.load_demo()
    st = w.state
    assert st.events.n_connections() > 0
    w.close()
    assert all(getattr(it, "_closed", False) for it in w.interactors)
    assert st.events.n_connections() == 0  # the window and panels let go of the state
    assert st.correspondence.events.n_connections() == 0  # and of the raw scan state


def _asked(monkeypatch, answer):
    """Record quit questions instead of blocking on them, answering ``answer``."""
    seen: list[str] = []

    def question(parent, title, text, *a, **k):
        seen.append(text)
        return answer

    monkeypatch.setattr(QMessageBox, "question", staticmethod(question))
    return seen


def test_model_panel_shows_total_variance_shares(window):
    from PySide6.QtWidgets import QLabel

    from symfactor_app.viewmodel import mode_label, variance_summary

    m = window.state.model
    summary = window.model_panel.variance_label.text()
    assert summary == variance_summary(m) and summary.startswith("symmetric part ")
    assert "asymmetric part" in summary and summary.endswith("% of the total variance")
    texts = {lb.text() for lb in window.model_panel.slider_box.findChildren(QLabel)}
    assert {mode_label(m, "sym", 0), mode_label(m, "asym", 0)} <= texts
    assert "% of total; cum." in mode_label(m, "asym", 0)


def test_quit_with_unsaved_work_asks_and_cancel_keeps_the_window(window, monkeypatch):
    seen = _asked(monkeypatch, QMessageBox.Cancel)
    assert window.confirm_quit() and seen == []  # the demo model only: nothing to lose, no question
    window.state.mark_model_built()  # as if File > Build model had made the shown model
    assert not window.close()  # Ctrl+Q / the close button: asked, cancelled
    assert len(seen) == 1 and "the model built in this session" in seen[0]
    assert window.isVisible() and not window._closing and window.state.model is not None


def test_quit_with_unsaved_work_discard_closes(qtbot, errors, monkeypatch):
    from symfactor_app.demo import demo_model

    w = MainWindow()
    qtbot.addWidget(w)
    w.show()
    qtbot.waitExposed(w)
    w.state.model = demo_model()
    w.state.mark_model_built()
    seen = _asked(monkeypatch, QMessageBox.Discard)
    w.action_quit.trigger()
    assert len(seen) == 1 and "not saved" in seen[0]
    assert not w.isVisible() and all(getattr(it, "_closed", False) for it in w.interactors)


# ---------------------------------------------------------------------------- raw scan panel
def test_the_3d_view_is_a_native_x_window_by_default(window):
    """VTK renders straight into the widget's X window (no QOpenGLWidget composition)."""
    from PySide6.QtGui import QGuiApplication

    if QGuiApplication.platformName() != "xcb":
        pytest.skip("the native 3D view needs X11")
    if os.environ.get("SYMFACTOR_VIEWER_WIDGET", "native") != "native":
        pytest.skip("SYMFACTOR_VIEWER_WIDGET chooses another widget")
    assert window.interactor_kind == "native"
    assert type(window.plotter.ren_win).__name__ == "vtkXOpenGLRenderWindow"  # not the offscreen EGL one
    assert type(window.plotter.iren.interactor).__name__ == "vtkGenericRenderWindowInteractor"


def test_mouse_drag_rotates_and_resize_follows(window, qtbot):
    """Qt mouse events reach VTK's trackball style; the render window follows the widget's size."""
    from PySide6.QtCore import QPoint, Qt
    from PySide6.QtTest import QTest

    window.state.view = "mode"
    window.redraw(reset_camera=True)
    view = window.plotter.interactor
    cam = window.plotter.renderers[0].GetActiveCamera()
    before = np.array(cam.GetPosition())
    c = view.rect().center()
    QTest.mousePress(view, Qt.LeftButton, Qt.NoModifier, c)
    for dx in range(10, 110, 10):
        QTest.mouseMove(view, c + QPoint(dx, 0))
    QTest.mouseRelease(view, Qt.LeftButton, Qt.NoModifier, c + QPoint(100, 0))
    assert np.linalg.norm(np.array(cam.GetPosition()) - before) > 1.0  # mm: the camera orbited
    size = window.size()
    try:
        window.resize(size.width() - 120, size.height() - 60)
        qtbot.waitUntil(lambda: tuple(window.plotter.window_size) == (view.width(), view.height()), timeout=5000)
        img = window.plotter.screenshot(None, return_img=True)
        assert img.shape[:2] == (view.height(), view.width())
    finally:
        window.resize(size)


def test_the_pyvistaqt_widget_is_the_fallback(qtbot, errors, monkeypatch):
    from symfactor_app.qt import interactor

    def unavailable() -> None:
        raise interactor.NativeUnavailable("no X11 here")

    monkeypatch.setattr(interactor, "_check_native_platform", unavailable)
    monkeypatch.setenv(interactor.ENV_VAR, "native")
    with pytest.warns(UserWarning, match="native 3D view unavailable"):
        w = MainWindow()
    qtbot.addWidget(w)
    assert w.interactor_kind == "pyvistaqt"
    w.close()
    monkeypatch.undo()
    monkeypatch.setenv(interactor.ENV_VAR, "pyvistaqt")
    w2 = MainWindow()
    qtbot.addWidget(w2)
    assert w2.interactor_kind == "pyvistaqt"
    w2.close()


@pytest.fixture(scope="module")
def raw_scan(tmp_path_factory):
    """A ~20k-vertex raw scan of an unseen generated head as a PLY file, with its true landmarks."""
    from symfactor_app.demo import template
    from symfactor_app.loading import save_mesh
    from symfactor_core.synthetic import generate_ict_population, make_raw_scan

    head = template()
    subject = generate_ict_population(1, seed=1003, asym_scale=3.0, pose=False).vertices[0]
    raw = make_raw_scan(subject, head.faces, seed=2, max_edge_mm=6.0, landmarks=head.landmarks)
    path = save_mesh(tmp_path_factory.mktemp("raw") / "raw_scan.ply", raw.vertices, raw.faces)
    return path, raw


def open_scan(window, qtbot, path):
    assert window.open_raw_scan(path)
    wait_idle(qtbot, window)
    assert window.state.correspondence.scan is not None


def test_raw_scan_panel_and_state_stay_in_sync(window, qtbot, raw_scan, errors):
    path, raw = raw_scan
    st, cs, cp = window.state, window.state.correspondence, window.correspondence_panel
    open_scan(window, qtbot, path)
    assert errors == [] and st.view == "correspondence" and window.tabs.currentWidget() is cp
    assert window._picking  # left-click picking is on in this view only
    assert cs.scan.n_vertices == raw.n_vertices and str(raw.n_vertices) in cp.scan_label.text()
    assert cp.names.count() == 68 and cp.names.currentRow() == 0
    # a pick (what the picking callback calls) places the selected name; the list follows
    window.on_scan_picked(raw.landmarks[0])
    np.testing.assert_array_equal(cs.point("lm00"), raw.landmarks[0])
    assert cp.names.currentRow() == 1 and f"{raw.landmarks[0][0]:+.1f}" in cp.names.item(0).text()
    assert {"scan", "landmarks@0"} <= set(window.renderer._items)
    # widget -> state
    cp.names.setCurrentRow(0)
    assert cs.selected_name == "lm00"  # at once; the frame when the event loop is idle
    window.flush_frames()
    assert window.renderer._items["selected@0"][0] is not None  # drawn amber
    rebuilds = window.renderer.n_rebuilds
    cp.names.setCurrentRow(30)
    assert cs.selected_name == "lm30"
    window.on_scan_picked(raw.landmarks[30])
    assert cs.point("lm30") is not None and cs.selected_name == "lm31"
    cp.delete_mode.setChecked(True)
    assert cs.mode == "delete"
    window.on_scan_picked(raw.landmarks[30] + 0.5)
    assert cs.point("lm30") is None and cp.names.currentRow() == 30
    assert cp.names.item(30).text().endswith("—")
    # state -> widget
    cs.mode = "place"
    assert cp.place_mode.isChecked() and not cp.delete_mode.isChecked()
    cs.selected_name = "lm05"
    assert cp.names.currentRow() == 5
    cs.place(raw.landmarks[5])
    assert f"{raw.landmarks[5][2]:+.1f}" in cp.names.item(5).text()
    assert window.renderer.n_rebuilds == rebuilds  # landmark edits update in place
    glyphs, _ = window.renderer._items["landmarks@0"]
    assert glyphs.n_points == 122 * 2  # lm00 and lm05 (lm30 was deleted), 122-point spheres
    cp.names.setCurrentRow(5)
    cp.delete_button.click()
    assert cs.point("lm05") is None and cs.n_placed == 1
    st.view = "mode"
    assert not window._picking


def test_landmark_files_from_the_window(window, qtbot, raw_scan, tmp_path, errors):
    path, raw = raw_scan
    cs = window.state.correspondence
    open_scan(window, qtbot, path)
    for n, p in zip(cs.names[:4], raw.landmarks[:4]):
        cs.place(p, n)
    out = window.save_landmarks(tmp_path / "raw_scan.fcsv")
    assert out is not None and out.exists()
    cs.clear_landmarks()
    assert window.load_landmarks(out) and cs.n_placed == 4
    np.testing.assert_allclose(cs.point("lm03"), raw.landmarks[3], atol=1e-9)
    bad = tmp_path / "bad.pp"
    bad.write_text("<PickedPoints><point x='1' y='oops' z='3' name='lm00'/></PickedPoints>")
    assert not window.load_landmarks(bad)
    assert "bad.pp" in errors[-1] and cs.n_placed == 4  # the landmarks are kept


def test_morph_off_thread_shows_the_residual_and_accept_adds_a_subject(window, qtbot, raw_scan, errors, tmp_path):
    path, raw = raw_scan
    st, cs, cp = window.state, window.state.correspondence, window.correspondence_panel
    open_scan(window, qtbot, path)
    from symfactor_core.landmarks import write_landmarks

    lm_file = write_landmarks(tmp_path / "true.csv", cs.names[3:], raw.landmarks[3:])
    assert window.load_landmarks(lm_file)
    for p in raw.landmarks[:3]:  # and three by clicking
        window.on_scan_picked(p)
    assert cs.n_placed == 68 and not cp.accept_button.isEnabled()
    cp.morph_button.click()
    assert window.busy and window.progress.isVisible()
    wait_idle(qtbot, window, timeout=60000)
    assert errors == [] and cs.result is not None
    assert "residual median" in cp.result_label.text() and cp.accept_button.isEnabled()
    poly, _ = window.renderer._items["morphed"]
    np.testing.assert_allclose(poly.point_data["scalars"], cs.result.residual)
    assert window.renderer.plotter.renderers[1].GetDraw()  # the second viewport shows it
    n = len(st.subjects)
    cp.accept_button.click()
    assert len(st.subjects) == n + 1
    assert not cp.accept_button.isEnabled() and "already in the dataset" in cp.accept_button.toolTip()
    assert window.accept_morph() == n and len(st.subjects) == n + 1  # a second accept adds nothing
    assert "not added again" in window.status_label.text()
    s = st.subjects[-1]
    assert s.n_vertices == 11248 and s.topology is cs.template.topology
    np.testing.assert_array_equal(s.vertices, cs.result.vertices)


def test_cancel_a_morph_keeps_the_scan(window, qtbot, raw_scan):
    from symfactor_app.landmarking import MorphSettings

    path, _ = raw_scan
    cs = window.state.correspondence
    open_scan(window, qtbot, path)
    cs.settings = MorphSettings()  # the full schedule: long enough to cancel
    assert window.morph_scan()
    qtbot.waitUntil(lambda: window.progress.maximum() == 1000, timeout=20000)  # progress arrived
    window.cancel_button.click()
    wait_idle(qtbot, window, timeout=30000)
    assert cs.result is None and cs.scan is not None
    assert "cancelled" in window.status_label.text()


def test_a_bad_raw_scan_shows_an_error(window, qtbot, tmp_path, errors):
    bad = tmp_path / "broken_scan.stl"
    bad.write_bytes(b"solid x\nfacet normal 0 0 1\nendsolid\n")
    window.open_raw_scan(bad)
    wait_idle(qtbot, window)
    qtbot.waitUntil(lambda: bool(errors))
    assert "broken_scan.stl" in errors[-1] and window.state.correspondence.scan is None


def _model_file_and_process_env(tmp_path, name, seed, ict_npz, ict_topology, ict_faces):
    """A small factored model file (6 heads, 3 + 2 modes) and the (repository root, environment)
    for a viewer in a child process (its own QSettings, this checkout first on the path)."""
    from symfactor_core.model import SymmetryFactoredModel
    from symfactor_core.modelfile import save_model

    rng = np.random.default_rng(seed)
    shapes = ict_npz["vertices"].astype(float) + np.tensordot(
        rng.standard_normal((6, 20)), ict_npz["identity_modes"][:20].astype(float), axes=1)
    path = tmp_path / name
    save_model(path, SymmetryFactoredModel(ict_topology, n_sym=3, n_asym=2).fit(shapes, faces=ict_faces))
    root = Path(__file__).resolve().parents[1]
    env = dict(os.environ, XDG_CONFIG_HOME=str(tmp_path / "config"),  # QSettings of the test
               PYTHONPATH=str(root) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return path, root, env


def test_demo_view_with_a_display_opens_the_viewer_on_the_model(tmp_path, ict_npz, ict_topology, ict_faces):
    """``symfactor demo`` with a display: a real process opens the viewer on the model file in
    the model explorer (closed again after its first frame for the test) and writes no PNGs."""
    import subprocess
    import sys

    path, root, env = _model_file_and_process_env(tmp_path, "demo_model.npz", 5, ict_npz, ict_topology, ict_faces)
    assert env.get("DISPLAY")
    code = ("import sys; from symfactor_app.commands import demo_view; "
            "sys.exit(demo_view(sys.argv[1], sys.argv[2], exit_after_first_frame=True))")
    r = subprocess.run([sys.executable, "-c", code, str(path), str(tmp_path / "views")], cwd=root, env=env,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "first frame after" in r.stdout and "view mode" in r.stdout and "model demo_model" in r.stdout
    assert not (tmp_path / "views").exists()  # with a display nothing is rendered to files


def test_the_viewer_starts_with_the_garbage_collector_paused_and_resumes_it(tmp_path, ict_npz, ict_topology,
                                                                            ict_faces):
    """``symfactor view MODEL`` through the launcher: Python's cyclic collector is off while the
    window is built (``launch.pause_gc``) and on again when the first frame with the model is
    drawn (the callbacks after it see it on)."""
    import subprocess
    import sys

    path, root, env = _model_file_and_process_env(tmp_path, "model.npz", 6, ict_npz, ict_topology, ict_faces)
    code = ("import gc, sys\n"
            "from symfactor_app.qt import launch, main_window as mw\n"
            "init = mw.MainWindow.__init__\n"
            "def patched(self, *a, **k):\n"
            "    init(self, *a, **k)\n"
            "    print('gc while building', gc.isenabled(), flush=True)\n"
            "    self.first_frame_callbacks.append(lambda: print('gc at first frame', gc.isenabled(), flush=True))\n"
            "mw.MainWindow.__init__ = patched\n"
            "status = launch.launch([sys.argv[1]], exit_after_first_frame=True)\n"
            "print('gc after', gc.isenabled(), flush=True)\n"
            "sys.exit(status)\n")
    r = subprocess.run([sys.executable, "-c", code, str(path)], cwd=root, env=env, capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    assert "gc while building False" in r.stdout and "first frame after" in r.stdout
    assert "gc at first frame True" in r.stdout and "gc after True" in r.stdout


def test_a_real_left_click_on_the_scan_places_a_landmark(window, qtbot, raw_scan, errors):
    """Through VTK: a left click at the screen position of a scan vertex picks the surface
    there (pyvista surface point picking) and places the selected landmark on it."""
    path, raw = raw_scan
    cs = window.state.correspondence
    open_scan(window, qtbot, path)
    window.redraw(reset_camera=True)
    ren = window.plotter.renderers[0]
    v = cs.scan.vertices
    target = v[np.argmax(v @ np.asarray(ren.GetActiveCamera().GetDirectionOfProjection()) * -1.0)]
    ren.SetWorldPoint(*target, 1.0)
    ren.WorldToDisplay()
    x, y, _ = ren.GetDisplayPoint()
    window.plotter.iren._mouse_left_button_click(int(round(x)), int(round(y)))
    qtbot.waitUntil(lambda: cs.point("lm00") is not None, timeout=5000)
    assert np.linalg.norm(cs.point("lm00") - target) < 2.0  # mm: one pixel is about 0.5 mm here
    assert errors == [] and cs.selected_name == "lm01"


# ---------------------------------------------------------------------------- issue 12
def live_pixels(window, qtbot) -> np.ndarray:
    """The live 3D view's pixels as the user sees them, (H, W, 3) uint8.

    A native view is read back from the X server (``QWidget.grab`` cannot see a window VTK
    draws into); a QOpenGLWidget through ``grab``. Events are processed first so what is
    read is what is on screen."""
    from PySide6.QtGui import QGuiApplication, QImage

    qtbot.wait(50)
    view = window.plotter.interactor
    pix = (QGuiApplication.primaryScreen().grabWindow(view.winId()) if window.interactor_kind == "native"
           else view.grab())
    img = pix.toImage().convertToFormat(QImage.Format_RGB32)
    a = np.frombuffer(img.constBits(), np.uint8).reshape(img.height(), img.bytesPerLine())
    return a[:, : 4 * img.width()].reshape(img.height(), img.width(), 4)[..., 2::-1].copy()


@pytest.mark.parametrize(("view", "size"), [("compare", (1600, 1200)), ("mode", (800, 600))])
def test_export_screenshot_leaves_the_live_view_as_it_was(window, qtbot, tmp_path, view, size):
    """Issue 12 defect 1: after an export the live view shows the same pixels, size and camera
    (before the fix the left head, its text and colour bar vanished after a 1600x1200 export
    of the compare view; an 800x600 export left the view stretched and cropped)."""
    st = window.state
    st.view = view
    if view == "compare":
        wait_idle(qtbot, window)
        qtbot.waitUntil(lambda: st.analysis() is not None, timeout=20000)
        wait_idle(qtbot, window)
    window.redraw(reset_camera=True)
    before = live_pixels(window, qtbot)
    cam = window.current_camera()
    win_size = tuple(window.plotter.window_size)
    assert (before != 255).any(axis=2).mean() > 0.05  # a head is drawn (not a blank view)
    assert window.export_screenshot(tmp_path / "view.png", size) == tmp_path / "view.png"
    window.redraw()  # the next live frame (a slider move, a state change)
    after = live_pixels(window, qtbot)
    assert tuple(window.plotter.window_size) == win_size and window.current_camera() == cam
    changed = np.abs(before.astype(int) - after).max(axis=2) > 8
    if changed.mean() > 0.001:
        FAILED.mkdir(exist_ok=True)
        from symfactor_app.render import _save_png

        _save_png(FAILED / f"export_{view}_before.png", before)
        _save_png(FAILED / f"export_{view}_after.png", after)
        pytest.fail(f"{100 * changed.mean():.1f} % of the live view's pixels changed after an export "
                    f"at {size}; see {FAILED}/export_{view}_*.png")
    from PySide6.QtGui import QImage

    img = QImage(str(tmp_path / "view.png"))
    assert (img.width(), img.height()) == size


def test_one_colour_range_control_for_every_view_and_on_every_colour_bar(window, qtbot):
    """Issue 12 defect 6: one range control, visible whichever view tab is open (it was in
    the Symmetrisation tab only yet changed the model explorer's maps); the colour bars say
    which range they use; the fixed range is what a window starts with."""
    st, rb = window.state, window.range_bar
    assert ViewerStateDefault().range_mode == "fixed"
    for i in range(window.tabs.count()):
        window.tabs.setCurrentIndex(i)
        qtbot.waitUntil(rb.isVisible, timeout=2000)
        assert rb.isVisible(), f"the colour range control is hidden in tab {window.tabs.tabText(i)}"
    assert not hasattr(window.compare_panel, "fixed")  # no second, tab-local control

    def bar_titles() -> list[str]:
        return window.renderer.colour_bar_titles()

    st.view = "compare"
    wait_idle(qtbot, window)
    qtbot.waitUntil(lambda: st.analysis() is not None, timeout=20000)
    for method in ("euclidean", "regularised"):  # methods compared on one fixed scale
        st.method = method
        wait_idle(qtbot, window)
        qtbot.waitUntil(lambda: st.analysis() is not None, timeout=30000)
        window.redraw()
        _, actor = window.renderer._items["original"]
        assert tuple(actor.mapper.scalar_range) == DEFAULT_FIXED_RANGE
        assert bar_titles() == ["distance (mm), fixed 0.0-10.0"]
    st.view = "mode"
    rb.hi.setValue(6.0)  # the bar's edit reaches the model explorer's map too
    _, actor = window.renderer._items["model"]
    assert tuple(actor.mapper.scalar_range) == (-6.0, 6.0)  # the signed map: symmetric about 0
    assert bar_titles() == ["+ out / - in from the mean (mm), fixed ±6.0"]
    rb.mode.setCurrentIndex(RANGE_MODES.index("auto"))
    assert bar_titles() == ["+ out / - in from the mean (mm), own range"]


def ViewerStateDefault():  # noqa: N802 (reads as the class it builds)
    from symfactor_app.state import ViewerState

    return ViewerState()


def test_landmark_list_keys_redraw_only_the_selection_and_the_hint_names_the_list_row(
        window, qtbot, raw_scan, errors):
    """Issue 12 defect 4: stepping through the landmark list with the arrow keys recomputes
    the selected sphere and the hint only (not the other landmarks, not the scan), a burst of
    queued key presses is drawn in a frame or two (it was one full frame per press, with
    actors re-added), and the 3D hint, the amber sphere and the list always name the same
    landmark, so a click after the burst places the landmark the list shows."""
    from PySide6.QtCore import QEvent, Qt
    from PySide6.QtGui import QKeyEvent
    from PySide6.QtTest import QTest
    from PySide6.QtWidgets import QApplication

    path, raw = raw_scan
    cs, names, r = window.state.correspondence, window.correspondence_panel.names, window.renderer
    open_scan(window, qtbot, path)
    for i in range(10):
        cs.place(raw.landmarks[i])
    names.setCurrentRow(0)
    window.flush_frames()
    names.setFocus()
    scan_poly = r._items["scan"][0]
    placed_glyphs = r._items["landmarks@0"][0]
    mtimes = (scan_poly.GetMTime(), placed_glyphs.GetMTime())
    rebuilds = r.n_rebuilds

    def agree() -> None:
        sel = cs.selected_name
        assert names.currentItem().text().split()[0] == sel
        assert f"click places {sel}" in r.text(0)
        glyphs, actor = r._items["selected@0"]
        if cs.point(sel) is not None:  # the amber sphere is around the selected landmark
            assert actor.GetVisibility()
            np.testing.assert_allclose(np.asarray(glyphs.points).mean(axis=0), cs.point(sel), atol=0.5)
        else:
            assert actor is None or not actor.GetVisibility()

    for _ in range(14):  # one step at a time, through placed and unplaced names
        QTest.keyClick(names, Qt.Key_Down)
        qtbot.waitUntil(lambda: not window._frame_timer.isActive(), timeout=2000)
        agree()
    frames = r.n_updates + r.n_rebuilds
    for _ in range(40):  # a held key: all presses queued before the first is handled
        QApplication.postEvent(names, QKeyEvent(QEvent.KeyPress, Qt.Key_Down, Qt.NoModifier))
        QApplication.postEvent(names, QKeyEvent(QEvent.KeyRelease, Qt.Key_Down, Qt.NoModifier))
    qtbot.waitUntil(lambda: names.currentRow() == 54 and not window._frame_timer.isActive(), timeout=20000)
    burst_frames = r.n_updates + r.n_rebuilds - frames
    assert burst_frames <= 3, f"{burst_frames} frames drawn for 40 queued key presses"
    agree()
    assert (scan_poly.GetMTime(), placed_glyphs.GetMTime()) == mtimes  # untouched
    assert r.n_rebuilds == rebuilds and r._items["landmarks@0"][0] is placed_glyphs
    shown = names.currentItem().text().split()[0]
    window.on_scan_picked(raw.vertices[0])  # a click right after the burst
    assert cs.point(shown) is not None and errors == []


def test_edit_menu_undoes_and_redoes_landmark_edits_with_the_keys(window, qtbot, raw_scan, errors):
    """Issue 12: deleting a landmark can be undone (Edit > Undo, Ctrl+Z) and redone
    (Ctrl+Shift+Z); the menu names the edit and is disabled when there is none."""
    from PySide6.QtCore import Qt
    from PySide6.QtTest import QTest

    path, raw = raw_scan
    cs, cp = window.state.correspondence, window.correspondence_panel
    open_scan(window, qtbot, path)
    assert not window.action_undo.isEnabled() and not window.action_redo.isEnabled()
    assert "&Edit" in [a.text() for a in window.menuBar().actions()]
    window.on_scan_picked(raw.landmarks[0])
    cp.names.setCurrentRow(0)
    cp.delete_button.click()
    assert cs.point("lm00") is None
    assert window.action_undo.isEnabled() and window.action_undo.text() == "Undo delete lm00 (landmarks)"
    window.activateWindow()  # shortcuts go to the active window
    QTest.qWaitForWindowActive(window)
    cp.names.setFocus()  # the keys work with the focus in the side panel
    QTest.keyClick(cp.names, Qt.Key_Z, Qt.ControlModifier)
    np.testing.assert_array_equal(cs.point("lm00"), raw.landmarks[0])
    assert window.action_redo.text() == "Redo delete lm00 (landmarks)"
    assert f"{raw.landmarks[0][0]:+.1f}" in cp.names.item(0).text()  # the list follows
    QTest.keyClick(cp.names, Qt.Key_Z, Qt.ControlModifier | Qt.ShiftModifier)
    assert cs.point("lm00") is None and not window.action_redo.isEnabled()
    window.action_undo.trigger()
    window.action_undo.trigger()  # the placement too
    assert cs.n_placed == 0 and not window.action_undo.isEnabled() and errors == []


@pytest.fixture
def settings_file(tmp_path):
    """A settings store in a temporary folder: never the user's."""
    from PySide6.QtCore import QSettings

    path = tmp_path / "settings" / "viewer.ini"

    def make() -> QSettings:
        return QSettings(str(path), QSettings.IniFormat)

    make.path = path
    return make


def test_settings_are_kept_between_launches(qtbot, errors, settings_file, tmp_path):
    """Issue 12: method, fixed colour range (and its mode), recent files and the window's
    layout (geometry and docks) are kept between launches (QSettings, here in a temporary file), and the widgets
    show them; a saved file that is gone is named in the status line."""
    scan = tmp_path / "scan.ply"
    scan.write_text("not read")
    gone = tmp_path / "gone.ply"
    gone.write_text("x")
    w = MainWindow(settings=settings_file())
    qtbot.addWidget(w)
    assert w.state.range_mode == "fixed"  # first launch: the defaults
    w.state.method = "regularised"
    w.state.color_range = (0.5, 6.0)
    w.state.add_recent(gone)
    w.state.add_recent(scan)
    w.close()
    assert settings_file.path.exists()
    gone.unlink()
    w2 = MainWindow(settings=settings_file())
    qtbot.addWidget(w2)
    st = w2.state
    assert (st.method, st.color_range, st.recent) == ("regularised", (0.5, 6.0), [scan.resolve()])
    assert w2.compare_panel.method.currentIndex() == METHODS.index("regularised")
    assert (w2.range_bar.lo.value(), w2.range_bar.hi.value()) == (0.5, 6.0)
    assert [a.text() for a in w2.recent_menu.actions()] == [str(scan.resolve())]
    assert "gone.ply" in w2.status_label.text() and "no longer found" in w2.status_label.text()
    w2.range_bar.mode.setCurrentIndex(RANGE_MODES.index("auto"))  # saved when changed
    from PySide6.QtCore import Qt
    from PySide6.QtWidgets import QDockWidget

    w2.show()
    qtbot.waitExposed(w2)
    view_dock = w2.findChild(QDockWidget, "view_dock")
    w2.addDockWidget(Qt.LeftDockWidgetArea, view_dock)  # the window layout is kept too
    w2.close()
    w3 = MainWindow(settings=settings_file())
    qtbot.addWidget(w3)
    assert w3.state.range_mode == "auto" and w3.state.fixed_range == (0.5, 6.0)
    assert w3.dockWidgetArea(w3.findChild(QDockWidget, "view_dock")) == Qt.LeftDockWidgetArea
    w3.close()


def test_minor_load_and_export_defects(window, qtbot, errors, monkeypatch, tmp_path):
    """Issue 12 defect 9: after a failed load the status line names the file (it said
    "loading 1 file(s): done"); "Open model…" refuses a .ply instead of adding a subject; the
    export dialogs' default names say what is exported (it was mesh.ply / view.png)."""
    from PySide6.QtWidgets import QFileDialog

    from symfactor_app.loading import save_mesh

    bad = tmp_path / "broken_scan.ply"
    bad.write_bytes(b"ply\nformat ascii 1.0\nelement vertex 3\nend_header\n1 2\n")
    window.open_files([bad])
    wait_idle(qtbot, window)
    status = window.status_label.text()
    assert "could not open broken_scan.ply" in status and not status.endswith("done"), status
    mesh = save_mesh(tmp_path / "a_head.ply", window.state.subject.vertices, window.state.subject.faces)
    n = len(window.state.subjects)
    monkeypatch.setattr(QFileDialog, "getOpenFileName", staticmethod(lambda *a, **k: (str(mesh), "")))
    window.open_model_dialog()
    wait_idle(qtbot, window)
    assert len(window.state.subjects) == n and "not a model file" in errors[-1]
    asked = []
    monkeypatch.setattr(QFileDialog, "getSaveFileName",
                        staticmethod(lambda parent, title, default, filters: (asked.append(default), ("", ""))[1]))
    window.state.view = "mode"
    window.state.set_score("sym", 0, 3.0)
    window.export_mesh()
    window.export_screenshot(size=(64, 48))
    assert asked[0].startswith("demo_model_") and asked[0].endswith("_sym_0_+3.0_SD.ply"), asked
    assert asked[1].endswith("sym_0_+3.0_SD.png") and "mesh.ply" not in asked and "view.png" not in asked


def test_slider_grid_has_no_gaps_after_a_rebuild_with_another_mode_count(window, qtbot):
    """Issue 12 defect 9: after the slider grid is rebuilt with another number of modes the
    rows are where a fresh grid puts them (a stretch left on an old last row stayed on the
    row that later held a group title, opening a gap above the asymmetric sliders)."""
    st, mp = window.state, window.model_panel
    st.view = "mode"
    qtbot.waitUntil(mp.isVisible, timeout=2000)

    def rows() -> list[int]:
        qtbot.wait(50)  # layout
        return [mp.sliders[k].geometry().top() for k in sorted(mp.sliders)]

    st.n_sliders = 5
    fresh = rows()
    st.n_sliders = 2  # its stretch row (6) is the asymmetric title's row with 5 modes
    rows()
    st.n_sliders = 5
    assert rows() == fresh


def test_compare_view_camera_does_not_jump_when_the_result_arrives(window, qtbot):
    """Issue 12 defect 9: the compare view's pending frame already has the result's layout
    and camera, so the view does not zoom or shift when the symmetrisation arrives."""
    from dataclasses import replace

    st = window.state
    s0 = st.subjects[0]
    st.add_subject(replace(s0, name="camera test", vertices=s0.vertices + 0.01))  # not symmetrised yet
    st.view = "compare"
    assert st.analysis() is None and window.renderer._n_viewports == 2
    pending = window.current_camera()
    qtbot.waitUntil(lambda: st.analysis() is not None, timeout=30000)
    wait_idle(qtbot, window)
    qtbot.wait(50)  # the redraw queued when the job ended
    assert "original" in window.renderer._items and window.renderer._items["original"][1].mapper.scalar_visibility
    result = window.current_camera()
    np.testing.assert_allclose(result.position, pending.position, atol=1e-6)
    np.testing.assert_allclose(result.focal_point, pending.focal_point, atol=1e-6)


def _fake_morph(cs, rng_seed=0):
    """A morph result without morphing: the template moved a little, a random residual (mm)."""
    from types import SimpleNamespace

    rng = np.random.default_rng(rng_seed)
    v = np.asarray(cs.template_vertices) + rng.normal(0, 0.2, cs.template_vertices.shape)
    return SimpleNamespace(vertices=v, residual=np.abs(rng.normal(0, 1.0, len(v))), report={})


def _overlapping(boxes, margin=0.0):
    """Pairs of text boxes (vp, text, (x0, x1, y0, y1), px) that intersect."""
    out = []
    for i, (_, ta, a, _) in enumerate(boxes):
        for _, tb, b, _ in boxes[i + 1:]:
            if a[0] < b[1] - margin and b[0] < a[1] - margin and a[2] < b[3] - margin and b[2] < a[3] - margin:
                out.append((ta, tb))
    return out


def test_text_in_the_3d_views_has_fixed_legible_sizes_and_never_overlaps(window, qtbot, raw_scan, errors):
    """Issue 12 defect 8: corner text shrank to 7-9 px (5 px for a random sample's 10-mode
    title), colour-bar titles overlapped their tick labels, the Raw scan corner texts ran into
    each other when the side panel widened. Every text of every view is at least 12 px at the
    default window, inside its viewport, and no two boxes intersect, also with a wide side panel."""
    st, r = window.state, window.renderer
    from vtkmodules.vtkRenderingAnnotation import vtkCornerAnnotation

    def check(what):
        window.redraw()
        window.plotter.render()
        assert not any(isinstance(a, vtkCornerAnnotation) for ren in window.plotter.renderers
                       for a in ren.GetViewProps()), f"{what}: corner text that scales with the viewport"
        boxes = r.text_boxes()
        assert boxes, what
        for vp, text, (x0, x1, y0, y1), px in boxes:
            assert px >= 12, f"{what}: {text!r} is {px} px"
            ren = window.plotter.renderers[vp]
            (ox, oy), (w, h) = ren.GetOrigin(), ren.GetSize()
            assert ox - 1 <= x0 and x1 <= ox + w + 1 and oy - 1 <= y0 and y1 <= oy + h + 1, \
                f"{what}: {text!r} leaves its viewport {vp}: {(x0, x1, y0, y1)} in {(ox, oy, w, h)}"
        assert _overlapping(boxes) == [], f"{what}: overlapping texts"
        return boxes

    st.view = "mode"
    st.random_scores(3)
    boxes = check("random sample")
    title = next(t for vp, t, *_ in boxes if "modes set" in t)
    assert "Model explorer panel" in title
    titles = [t for vp, t, *_ in boxes if t.startswith("+ out / - in")]
    assert titles == ["+ out / - in from the mean (mm), fixed ±10.0"]  # the bar's title, above its labels
    st.view = "compare"
    wait_idle(qtbot, window)
    qtbot.waitUntil(lambda: st.analysis() is not None, timeout=20000)
    check("compare")
    open_scan(window, qtbot, raw_scan[0])
    cs = st.correspondence
    cs.set_result(_fake_morph(cs))
    check("raw scan, morphed")
    from PySide6.QtCore import Qt
    from PySide6.QtWidgets import QDockWidget

    dock = window.findChild(QDockWidget, "view_dock")
    window.resizeDocks([dock], [700], Qt.Horizontal)  # the side panel widens, the 3D view narrows
    qtbot.waitUntil(lambda: window.plotter.renderers[0].GetSize()[0] < 240, timeout=5000)
    boxes = check("raw scan, wide side panel")
    assert min(b[2][0] for b in boxes if b[0] == 1) >= window.plotter.renderers[1].GetOrigin()[0] + 4  # a margin
    window.resizeDocks([dock], [430], Qt.Horizontal)


def test_edit_menu_undoes_accept_remove_and_build_in_order_with_landmark_edits(window, qtbot, raw_scan, errors):
    """Issue 12: undo / redo (Edit menu, Ctrl+Z / Ctrl+Shift+Z) also for accepting a morph,
    removing a subject and building a model, on one time line with the landmark edits."""
    from PySide6.QtCore import Qt

    st, cs = window.state, window.state.correspondence
    demo = st.model
    open_scan(window, qtbot, raw_scan[0])
    cs.set_result(_fake_morph(cs))
    n = len(st.subjects)
    window.correspondence_panel.accept_button.click()
    assert len(st.subjects) == n + 1 and window.action_undo.text().startswith("Undo accept ")
    cs.place(raw_scan[1].landmarks[0], cs.names[0])  # a landmark edit after the accept
    assert window.action_undo.text() == f"Undo place {cs.names[0]} (landmarks)"

    def key(k, mod=Qt.ControlModifier):
        qtbot.keyClick(window, k, mod)

    key(Qt.Key_Z)  # the landmark first: the most recent edit
    assert cs.n_placed == 0 and len(st.subjects) == n + 1
    key(Qt.Key_Z)  # then the accept
    assert len(st.subjects) == n and st.can_accept_morph and st.unsaved_work() == []
    assert window.correspondence_panel.accept_button.isEnabled()
    key(Qt.Key_Z, Qt.ControlModifier | Qt.ShiftModifier)  # redo the accept (undone last)
    assert len(st.subjects) == n + 1 and not st.can_accept_morph and len(st.unsaved_work()) == 1
    key(Qt.Key_Z, Qt.ControlModifier | Qt.ShiftModifier)  # and the landmark
    assert cs.n_placed == 1
    # remove a subject: undo puts it back at its place, selected as before
    st.selected = 0
    first = st.subjects[0]
    window.subject_panel.list.setCurrentRow(0)
    window.subject_panel.remove_button.click()
    assert st.subjects[0] is not first and window.action_undo.text() == f"Undo remove {first.name}"
    key(Qt.Key_Z)
    assert st.subjects[0] is first and st.selected == 0
    # build: undo brings the demo model back, redo the built one
    st.view = "contour"
    assert window.build_model()
    wait_idle(qtbot, window, timeout=60000)
    built = st.model
    assert built is not demo and window.action_undo.text() == f"Undo build {built.name}"
    key(Qt.Key_Z)
    assert st.model is demo and st.unsaved_work() == [f"the morph accepted as subject {n + 1} "
                                                      f"({st.subjects[n].name}), not exported"]
    key(Qt.Key_Z, Qt.ControlModifier | Qt.ShiftModifier)
    assert st.model is built and st.model_unsaved and st.view == "mode"
    assert errors == []


def test_a_session_round_trip_restores_the_same_state_and_pixels(window, qtbot, raw_scan, errors, tmp_path,
                                                                  monkeypatch):
    """Issue 12 sessions: File > Save session, Close session (asks when work is unsaved), Open
    session give back the same subjects, landmarks, morph, accepted dataset, sliders, view,
    camera, colour range and method, and the same pixels in the live view."""
    from symfactor_app.scene import Camera

    st, cs = window.state, window.state.correspondence
    open_scan(window, qtbot, raw_scan[0])
    for p in raw_scan[1].landmarks[:4]:
        window.on_scan_picked(p)
    cs.set_result(_fake_morph(cs))
    window.accept_morph()
    st.set_scores({"sym": {0: 2.0}, "asym": {1: -1.5}})
    st.method, st.fixed_range = "regularised", (0.0, 6.0)
    st.view = "mode"
    window.renderer.set_camera(Camera((250.0, 60.0, 700.0), (0.0, 10.0, 0.0), (0.0, 1.0, 0.0)))
    window.plotter.render()
    before_px = live_pixels(window, qtbot)
    before = (len(st.subjects), [s.name for s in st.subjects], st.scores["sym"].tolist(), st.scores["asym"].tolist(),
              st.method, st.color_range, st.view, sorted(cs.landmarks), window.current_camera())
    asked = []
    monkeypatch.setattr(QMessageBox, "question", staticmethod(
        lambda parent, title, text, *a, **k: asked.append(text) or QMessageBox.Cancel))
    assert not window.close_session() and asked and "morph accepted" in asked[0]  # cancelled: kept
    assert len(st.subjects) == before[0]
    out = window.save_session(tmp_path / "work.symfactor")
    assert out is not None and st.unsaved_work() == []
    asked.clear()
    assert window.close_session() and asked == [] and st.subjects == [] and st.model is None
    assert window.open_files([out]) and errors == []
    after = (len(st.subjects), [s.name for s in st.subjects], st.scores["sym"].tolist(), st.scores["asym"].tolist(),
             st.method, st.color_range, st.view, sorted(cs.landmarks), window.current_camera())
    assert after == before
    assert cs.result is not None and window.state.accepted_morph_index() is not None
    after_px = live_pixels(window, qtbot)
    from symfactor_app.render import _save_png, compare_image_files

    _save_png(tmp_path / "before.png", before_px)
    _save_png(tmp_path / "after.png", after_px)
    err = compare_image_files(tmp_path / "before.png", tmp_path / "after.png")
    if err != 0.0:
        FAILED.mkdir(exist_ok=True)
        for n in ("before", "after"):
            shutil.copy(tmp_path / f"{n}.png", FAILED / f"session_{n}.png")
        pytest.fail(f"the restored view differs (compare_images error {err}); see {FAILED}/session_*.png")
    st.set_score("sym", 0, 0.5)  # a change after opening: closing asks again
    monkeypatch.setattr(QMessageBox, "question", staticmethod(lambda *a, **k: QMessageBox.Discard))
    assert "changes since the session work.symfactor was saved" in st.unsaved_work()
    assert window.close_session()


def test_typed_slider_values_score_plot_follows_and_a_click_loads_the_subject(window, qtbot, errors, tmp_path):
    """Issue 12 researcher exports: a mode's value field takes a typed score (beyond ±k the
    range grows to it); the score plot shows the subjects on two modes with the sliders'
    position marked and moving; a click on a subject's point selects it and sets the sliders to
    its scores."""
    from PySide6.QtCore import QPoint, Qt

    from symfactor_app.demo import training_subject
    from symfactor_app.qt.score_plot import MARKER_INTERVAL_MS

    st, mp = window.state, window.model_panel
    st.add_subject(training_subject(0), select=False)
    st.add_subject(training_subject(1), select=False)
    window.tabs.setCurrentIndex(2)
    plot = mp.score_plot
    qtbot.waitUntil(plot.isVisible, timeout=2000)
    field = mp.value_labels[("sym", 1)]
    field.setFocus()
    field.selectAll()
    qtbot.keyClicks(field, "1.25")
    qtbot.keyClick(field, Qt.Key_Return)
    assert st.score("sym", 1) == 1.25 and mp.sliders[("sym", 1)].value() == round(1.25 / 3 * SLIDER_STEPS)
    field.selectAll()
    qtbot.keyClicks(field, "-4.5")
    qtbot.keyClick(field, Qt.Key_Return)
    assert st.score("sym", 1) == -4.5 and st.k_sd == 4.5 and mp.k.value() == 4.5
    plot.set_modes(("sym", 1), ("asym", 0))
    st.set_score("asym", 0, 0.75)
    qtbot.waitUntil(lambda: plot.marker_position() == (-4.5, 0.75), timeout=5 * MARKER_INTERVAL_MS + 2000)
    rows = dict(st.subject_scores())
    assert sorted(rows) == [0, 1, 2] and len(plot._indices) == 3
    from test_render import check_against_baseline  # the plot as drawn, at a fixed size

    old = plot.figure.get_size_inches().copy()
    plot.figure.set_size_inches(4.0, 3.0)  # 400 x 300 RGB, as every baseline (they are compared pairwise)
    plot.figure.savefig(tmp_path / "score_plot_rgba.png", dpi=100)
    plot.figure.set_size_inches(old)  # back to the widget's size
    from PIL import Image

    Image.open(tmp_path / "score_plot_rgba.png").convert("RGB").save(tmp_path / "score_plot.png")
    check_against_baseline(tmp_path / "score_plot.png", "score_plot")
    from PySide6.QtCore import qInstallMessageHandler

    warnings_seen: list[str] = []
    previous = qInstallMessageHandler(lambda mode, ctx, msg: warnings_seen.append(msg))
    try:  # a full draw inside a paint event: the marker drawn without repainting from inside it
        plot.canvas.update()
        plot.canvas.draw_idle()
        for _ in range(5):
            QApplication.processEvents()
    finally:
        qInstallMessageHandler(previous)
    assert not [m for m in warnings_seen if "epaint" in m], warnings_seen
    mx, my = plot.ax.transData.transform(plot.marker_position())
    rgba = np.asarray(plot.canvas.buffer_rgba())
    h = rgba.shape[0]
    patch = rgba[int(h - my) - 3:int(h - my) + 4, int(mx) - 3:int(mx) + 4, :3].astype(int)
    assert np.any((patch[..., 0] > 150) & (patch[..., 1] < 120)), "the red marker is not drawn after a full draw"
    plot.canvas.draw()
    x, y = plot.point_pixel(2)
    qtbot.mouseClick(plot.canvas, Qt.LeftButton, pos=QPoint(round(x), round(y)))
    assert st.selected == 2
    want = np.clip(rows[2]["sym"][1], -st.k_sd, st.k_sd)
    assert st.score("sym", 1) == pytest.approx(want) and errors == []
    qtbot.waitUntil(lambda: plot.marker_position()[0] == pytest.approx(want), timeout=2000)


def test_mode_sweep_and_tables_from_the_window(window, qtbot, tmp_path, errors, monkeypatch):
    """File > Export mode sweep… and Export model tables (CSV)…: the files are written and the
    live view is left as it was."""
    from PySide6.QtWidgets import QDialog, QLineEdit

    seen = {}

    def fake_exec(dialog):  # the dialog is built; its fields say what will be swept
        seen.update({i: w.text() for i, w in enumerate(dialog.findChildren(QLineEdit))})
        return QDialog.Rejected

    monkeypatch.setattr(QDialog, "exec", fake_exec)
    assert window.sweep_dialog() is None and seen[1] == "-3,-1.5,0,1.5,3" and seen[2] == "800x600"
    st = window.state
    st.view = "mode"
    window.redraw(reset_camera=True)
    before = live_pixels(window, qtbot)
    out = window.export_sweep(tmp_path / "sweep", "sym:0", "-2,2", (200, 150), "gif")
    assert out is not None and errors == []
    assert sorted(p.name for p in out.iterdir()) == ["sweep.csv", "sym0.gif", "sym0_k+2.ply", "sym0_k+2.png",
                                                     "sym0_k-2.ply", "sym0_k-2.png"]
    window.redraw()
    after = live_pixels(window, qtbot)
    assert (np.abs(before.astype(int) - after).max(axis=2) > 8).mean() < 0.001
    paths = window.export_tables(tmp_path / "tables")
    assert [p.name for p in paths] == ["scores.csv", "variances.csv", "modes.csv"] and errors == []
    # the dialog's colour-range choice: one range per mode, or the viewer's fixed range (±its larger end)
    import csv

    def ranges(folder):
        with open(folder / "sweep.csv", newline="") as fh:
            return {(r["group"], float(r["range_lo_mm"]), float(r["range_hi_mm"])) for r in csv.DictReader(fh)}

    per = window.export_sweep(tmp_path / "per", "sym:0,asym:0", "-2,2", (160, 120), "none", "per-mode")
    got = ranges(per)
    assert len(got) == 2 and all(lo == -hi for _, lo, hi in got) and "asym 0 ±" in window.status_label.text()
    st.color_range = (1.0, 7.5)
    fixed = window.export_sweep(tmp_path / "viewer", "asym:0", "2", (160, 120), "none", "viewer")
    assert ranges(fixed) == {("asym", -7.5, 7.5)} and errors == []


def test_plane_fit_method_is_chosen_in_the_viewer_and_kept_in_the_settings(qtbot, errors, settings_file):
    """Issue 13 item 2 in the viewer: the plane fit (midpoints, eq3, robust) is chosen in the
    Symmetry and Symmetrisation tabs (one state), used for the plane and the symmetrisation,
    and kept between launches."""
    from symfactor_app.demo import demo_subject
    from symfactor_core.alignment import fit_symmetry_plane

    w = MainWindow(settings=settings_file())
    qtbot.addWidget(w)
    st = w.state
    st.add_subject(demo_subject())
    sp, cp = w.symmetry_panel, w.compare_panel
    assert st.plane_method == "midpoints" and sp.plane_method.currentData() == "midpoints"
    sp.plane_method.setCurrentIndex(sp.plane_method.findData("robust"))
    assert st.plane_method == "robust" and cp.plane_method.currentData() == "robust"
    subj = st.subject
    want = fit_symmetry_plane(subj.vertices, subj.topology, method="robust")
    np.testing.assert_allclose(st.plane()[0], want.normal, atol=1e-12)
    mid = fit_symmetry_plane(subj.vertices, subj.topology, method="midpoints")
    assert np.degrees(np.arccos(abs(want.normal @ mid.normal))) > 1e-3  # a different plane
    a = st.compute_analysis()
    assert a.plane_method == "robust" and st.analysis() is a
    cp.plane_method.setCurrentIndex(cp.plane_method.findData("eq3"))
    assert st.analysis() is None  # the robust result is not shown for eq3
    w.close()
    w2 = MainWindow(settings=settings_file())
    qtbot.addWidget(w2)
    assert w2.state.plane_method == "eq3" and errors == []
    w2.close()


def test_a_slider_drag_draws_cheaper_frames_and_the_release_a_full_one(window, qtbot):
    """Issue 12 defect 10 and issue 15: while a slider is dragged the frames use one light
    instead of the five of pyvista's light kit (about 40 % less per frame in software OpenGL)
    and draw the model's drag proxy (about a quarter of the vertices, at the dragged scores);
    the release draws the last position on the full mesh with full lighting."""
    from PySide6.QtCore import QPoint, Qt
    from PySide6.QtWidgets import QStyle, QStyleOptionSlider

    from symfactor_app.render import DRAG_HEADLIGHT_INTENSITY

    st, r = window.state, window.renderer
    st.view = "mode"
    ren = window.plotter.renderers[0]

    def lights_on() -> int:
        lights = ren.GetLights()
        return sum(lights.GetItemAsObject(i).GetSwitch() for i in range(lights.GetNumberOfItems()))

    full = lights_on()
    assert full >= 2 and not r.interactive
    sl = window.model_panel.sliders[("sym", 0)]
    opt = QStyleOptionSlider()
    sl.initStyleOption(opt)
    handle = sl.style().subControlRect(QStyle.CC_Slider, opt, QStyle.SC_SliderHandle, sl).center()
    head = ren.GetLights().GetItemAsObject(0)
    still = head.GetIntensity()
    scores_text = window.model_panel.score_label.text()
    qtbot.mousePress(sl, Qt.LeftButton, pos=handle)
    assert r.interactive and lights_on() == 1
    assert head.GetSwitch() and head.GetIntensity() == DRAG_HEADLIGHT_INTENSITY > still  # not a dark head
    frames = r.n_updates
    for dx in (10, 25, 40):
        qtbot.mouseMove(sl, QPoint(handle.x() + dx, handle.y()))
    assert r.n_updates > frames and st.score("sym", 0) > 0  # the drag is drawn, in the cheap mode
    proxy = window.drag_proxy()
    poly, _ = r._items["model_draft"]
    assert "model" not in r._items and poly.n_points == proxy.n_vertices < st.model.n_vertices // 3
    np.testing.assert_allclose(poly.points, st.model.fast_shape(st.scores)[proxy.keep])
    # the panel's scores line waits for the release (its re-layout cost 5 ms a drag frame); the
    # dragged slider's own value field follows the drag
    assert window.model_panel.score_label.text() == scores_text
    assert window.model_panel.value_labels[("sym", 0)].text() == f"{st.score('sym', 0):+.2f}"
    qtbot.mouseRelease(sl, Qt.LeftButton, pos=QPoint(handle.x() + 40, handle.y()))
    assert f"b_sym = [{st.score('sym', 0):+.2f}" in window.model_panel.score_label.text()
    assert not r.interactive and lights_on() == full and head.GetIntensity() == still
    poly, _ = r._items["model"]
    assert "model_draft" not in r._items and poly.n_points == st.model.n_vertices
    np.testing.assert_allclose(poly.points, st.model.fast_shape(st.scores))


def test_the_drag_proxy_of_a_new_model_is_made_after_its_first_frame(window, qtbot):
    """The proxy (0.1-0.2 s of decimation) waits for the new model's first frame, so it never
    delays that frame (it used to be made 250 ms after the model was set, drawn or not); it is
    made 250 ms after the frame, before any drag needs it."""
    from dataclasses import replace

    st = window.state
    st.view = "mode"
    window.redraw()
    qtbot.wait(400)  # the fixture's model's proxy, scheduled by its frame, is made
    model = replace(st.model, name="again")  # a new view model of the same model
    window._suspended += 1  # no frame yet (as while a session is restored)
    try:
        st.model = model
        qtbot.wait(600)
        assert window._proxy is None or window._proxy[0] is not model
    finally:
        window._suspended -= 1
    window.redraw()  # the model's first frame
    qtbot.waitUntil(lambda: window._proxy is not None and window._proxy[0] is model, timeout=5000)
    assert window._proxy[1].n_vertices < model.n_vertices // 3


def test_the_score_plot_waits_for_the_first_frame(qapp, qtbot, errors):
    """Issue 15 cold start: the score plot (matplotlib's figure, 0.3-0.5 s to import) is made
    only after the window has painted a frame with a mesh; made before it, it held the first
    frame back by that much (the frame's paint waited behind it in the event queue)."""
    from PySide6.QtTest import QTest

    w = MainWindow()
    try:
        w.show()
        QTest.qWaitForWindowExposed(w)
        w.tabs.setCurrentIndex(2)                                   # the model panel is shown
        QTest.qWait(400)
        assert w.model_panel._score_plot is None and not w.model_panel.plot_ready
        w.load_demo()
        w.wait_job()
        qtbot.waitUntil(lambda: w.model_panel._score_plot is not None, timeout=5000)
        assert w.model_panel.plot_ready
        qtbot.waitUntil(w.model_panel._score_plot.isVisible, timeout=2000)
    finally:
        w.close()


def test_the_landmark_list_is_filled_when_its_panel_is_shown(qapp, qtbot, errors):
    """Issue 15 cold start: the raw-scan panel's list of template landmarks (which loads the
    template, about 50 ms) is filled when the panel is first shown, not when the window is built."""
    from PySide6.QtTest import QTest

    w = MainWindow()
    try:
        w.show()
        QTest.qWaitForWindowExposed(w)
        panel = w.correspondence_panel
        assert not panel.isVisible() and panel.names.count() == 0
        w.tabs.setCurrentWidget(panel)
        qtbot.waitUntil(lambda: panel.names.count() == len(w.state.correspondence.names), timeout=5000)
        assert panel.names.count() > 0
    finally:
        w.close()
