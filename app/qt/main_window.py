"""The viewer's main window: a 3D view (:func:`symfactor_app.qt.interactor.create_interactor`)
drawn by :class:`symfactor_app.render.SceneRenderer` and panels bound to one
:class:`symfactor_app.state.ViewerState`.

The window only binds: menus and buttons call the headless commands of
:mod:`symfactor_app.actions` (their rules and messages are there) and run their slow half in a
worker (:mod:`symfactor_app.qt.workers`). Over 500 lines: one window's wiring (menus, docks,
the job runner, file dialogs, export, drag and drop, closing), no rules of its own."""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import Future
from pathlib import Path
from typing import Any

os.environ.setdefault("QT_API", "pyside6")

import numpy as np
from PySide6.QtCore import QSettings, Qt, QTimer, Slot
from PySide6.QtGui import QAction, QKeySequence
from PySide6.QtWidgets import (
    QApplication,
    QDockWidget,
    QFileDialog,
    QInputDialog,
    QLabel,
    QMainWindow,
    QMessageBox,
    QProgressBar,
    QPushButton,
    QTabWidget,
    QVBoxLayout,
    QWidget,
)

from symfactor_core.errors import SymfactorError
from symfactor_core.modelfile import save_model

from .. import actions
from .. import session as sessions
from ..actions import Action
from ..clinical_scene import clinical_scene
from ..loading import MESH_SUFFIXES, save_mesh
from ..lod import ProxyMesh
from ..render import SceneRenderer, decimated_proxy, parse_size, pyvista_module, render_scene
from ..scene import Camera, Scene, build_scene, export_name, midline_segments
from ..state import SETTINGS_KEYS, ViewerState
from ..subjects import NO_TOPOLOGY_TEXT, distance_summary, plane_text
from .clinical_panel import ClinicalPanel
from .interactor import create_interactor, interactor_kind, reclaim_gl_context
from .panels import (
    ColourRangeBar,
    ComparePanel,
    CorrespondencePanel,
    EvaluationPanel,
    ModelPanel,
    SubjectPanel,
    SymmetryPanel,
)
from .workers import Worker, start_worker

__all__ = ["MainWindow", "run_viewer"]

#: Python's garbage collector, paused for the start (:func:`symfactor_app.qt.launch.pause_gc`),
#: runs again at the first frame or after this many milliseconds, whichever is first.
GC_RESUME_AT_THE_LATEST_MS = 10_000
_VIEW_TABS = ("contour", "compare", "mode", "correspondence", "clinical")
_LANDMARK_FILTER = "Landmarks (*.csv *.pp *.fcsv);;CSV (*.csv);;MeshLab picked points (*.pp);;Slicer markups (*.fcsv)"
_MESH_FILTER = "Meshes (" + " ".join(f"*{s}" for s in MESH_SUFFIXES) + ")"


class MainWindow(QMainWindow):
    """The symfactor viewer.

    Parameters
    ----------
    state : ViewerState, optional
        The state to bind to (a new one by default).
    """

    def __init__(self, state: ViewerState | None = None, parent: QWidget | None = None,
                 persist_recent: bool = False, settings: QSettings | None = None) -> None:
        super().__init__(parent)
        pyvista_module()
        self.setWindowTitle("symfactor viewer")
        self.resize(1400, 900)
        self.state = state or ViewerState()
        central = QWidget()
        lay = QVBoxLayout(central)
        lay.setContentsMargins(0, 0, 0, 0)
        self.setCentralWidget(central)
        # native X window (GLX) by default, pyvistaqt's QOpenGLWidget as the fallback
        self.plotter = create_interactor(central, shape=(1, 2))
        #: ``"native"`` or ``"pyvistaqt"``: which 3D widget this window got
        self.interactor_kind = interactor_kind(self.plotter)
        self.interactors = [self.plotter]
        self.renderer = SceneRenderer(self.plotter)
        self._camera_key: tuple | None = None
        self._job: tuple[Worker, Any, str] | None = None
        self._job_error = False
        self._job_message: str | None = None
        self._closing = False
        self.last_error: str | None = None
        self.first_frame_callbacks: list[Callable[[], None]] = []
        self._proxy_pending = False  # a model was loaded and its drag proxy is not scheduled yet
        self._plot_pending = True    # the score plot waits for the first frame with a mesh
        lay.addWidget(self.plotter.interactor)

        self.subject_panel = SubjectPanel(self.state)
        self.symmetry_panel = SymmetryPanel(self.state)
        self.compare_panel = ComparePanel(self.state)
        self.model_panel = ModelPanel(self.state)
        self.correspondence_panel = CorrespondencePanel(self.state)
        self.evaluation_panel = EvaluationPanel()
        self.clinical_panel = ClinicalPanel(self.state.clinical)
        self.panels = [self.subject_panel, self.symmetry_panel, self.compare_panel, self.model_panel,
                       self.correspondence_panel, self.clinical_panel]
        self._picking = False
        self._defer_redraw = 0
        self._redraw_pending = False
        self._suspended = 0  # > 0: no frames (a session is being restored; one frame after it)
        self._proxy: tuple[Any, ProxyMesh] | None = None

        left = QDockWidget("Data", self)
        left.setObjectName("data_dock")
        left.setWidget(self.subject_panel)
        left.setFeatures(QDockWidget.DockWidgetMovable)
        self.addDockWidget(Qt.LeftDockWidgetArea, left)
        self.tabs = QTabWidget()
        self.tabs.addTab(self.symmetry_panel, "Symmetry")
        self.tabs.addTab(self.compare_panel, "Symmetrisation")
        self.tabs.addTab(self.model_panel, "Model explorer")
        self.tabs.addTab(self.correspondence_panel, "Raw scan")
        self.tabs.addTab(self.clinical_panel, "Clinical")
        self.tabs.addTab(self.evaluation_panel, "Evaluation")
        #: the app-wide colour range, above the tabs so it is visible in every view
        self.range_bar = ColourRangeBar(self.state)
        self.panels.append(self.range_bar)
        view_box = QWidget()
        view_lay = QVBoxLayout(view_box)
        view_lay.setContentsMargins(0, 0, 0, 0)
        view_lay.addWidget(self.range_bar)
        view_lay.addWidget(self.tabs, 1)
        right = QDockWidget("View", self)
        right.setObjectName("view_dock")
        right.setWidget(view_box)
        right.setFeatures(QDockWidget.DockWidgetMovable)
        right.setMinimumWidth(430)
        self.addDockWidget(Qt.RightDockWidgetArea, right)

        self.progress = QProgressBar()
        self.progress.setMaximumWidth(260)
        self.cancel_button = QPushButton("Cancel")
        self.status_label = QLabel("")
        self.statusBar().addWidget(self.status_label, 1)
        self.statusBar().addPermanentWidget(self.progress)
        self.statusBar().addPermanentWidget(self.cancel_button)
        self.progress.hide()
        self.cancel_button.hide()
        self.cancel_button.clicked.connect(self.cancel_job)

        self._build_menus()
        self.setAcceptDrops(True)

        # slider drags draw cheaper frames (one light) and the last position at full quality
        self.model_panel.drag_started.connect(self._drag_started)
        self.model_panel.drag_finished.connect(self._drag_finished)
        self.subject_panel.open_requested.connect(self.open_dialog)
        self.subject_panel.open_model_requested.connect(self.open_model_dialog)
        self.subject_panel.demo_requested.connect(lambda: self.load_demo())
        self.subject_panel.recent_requested.connect(lambda p: self.open_files([p]))
        self.compare_panel.symmetrise_all_requested.connect(self.symmetrise_all)
        self.evaluation_panel.choose_requested.connect(self.open_evaluation_dialog)
        cp = self.correspondence_panel
        cp.open_scan_requested.connect(self.open_raw_scan_dialog)
        cp.load_landmarks_requested.connect(lambda: self.load_landmarks())
        cp.save_landmarks_requested.connect(lambda: self.save_landmarks())
        cp.morph_requested.connect(self.morph_scan)
        cp.accept_requested.connect(self.accept_morph)
        kp = self.clinical_panel
        kp.assess_requested.connect(self.assess_scan_dialog)
        kp.open_requested.connect(self.open_assessment_dialog)
        kp.export_requested.connect(self.export_assessment_dialog)
        self.tabs.currentChanged.connect(self._tab_changed)

        ev = self.state.events
        self._state_connections: list[tuple[Any, Callable]] = []
        for sig in (ev.subjects, ev.selected, ev.model, ev.method, ev.plane_method, ev.color_range, ev.show_plane,
                    ev.show_pairs, ev.show_contour, ev.overlay, ev.analysis):
            self._connect(sig, self._redraw_event)
        self._connect(ev.scores, self._scores_changed)
        # the drag proxy of a new model is made once the model's first frame is out (redraw)
        self._connect(ev.model, self._model_changed_for_proxy)
        self._connect(ev.view, self._view_changed)
        self._connect(ev.error, self._error_event)
        self._connect(ev.recent, self._sync_recent_menu)
        cev = self.state.correspondence.events
        for sig in (cev.scan, cev.landmarks, cev.mode, cev.result):
            self._connect(sig, self._correspondence_changed)
        kev = self.state.clinical.events
        for sig in (kev.view, kev.map_kind, kev.region):
            self._connect(sig, self._clinical_changed)
        self._connect(kev.error, self._error_event)
        # list steps: one frame for a burst of key presses (drawn once the queued ones are handled)
        self._connect(cev.selected_name, self._selection_changed)
        self._frame_timer = QTimer(self)
        self._frame_timer.setSingleShot(True)
        self._frame_timer.setInterval(0)
        self._frame_timer.timeout.connect(self._draw_scheduled_frame)
        self._connect(cev.error, self._error_event)
        self._connect(ev.history, self._sync_edit_menu)
        self._connect(cev.history, self._sync_edit_menu)
        self._sync_edit_menu()
        # settings kept between launches: the given store (tests: a file in a temporary
        # folder), or with persist_recent the user's (QSettings "symfactor" / "viewer")
        self._settings = settings if settings is not None else (
            QSettings("symfactor", "viewer") if persist_recent else None)
        if self._settings is not None:
            self._restore_settings()
            self._restore_layout()
            for sig in (ev.method, ev.plane_method, ev.color_range, ev.recent):
                self._connect(sig, self._save_settings)
        self._view_changed(self.state.view)
        self.redraw()

    # ------------------------------------------------------------------ wiring
    def _connect(self, signal, cb: Callable) -> None:
        signal.connect(cb)
        self._state_connections.append((signal, cb))

    def _build_menus(self) -> None:
        m = self.menuBar().addMenu("&File")
        self.action_open = QAction("Open scans…", self, shortcut=QKeySequence.Open, triggered=self.open_dialog)
        self.action_open_model = QAction("Open model…", self, triggered=self.open_model_dialog)
        self.action_demo = QAction("Load demo", self, triggered=lambda _=False: self.load_demo())
        self.recent_menu = m.addMenu("Recent files")
        self.action_build = QAction("Build model from subjects", self, triggered=self.build_model)
        self.action_export_mesh = QAction("Export mesh…", self, triggered=lambda: self.export_mesh())
        self.action_screenshot = QAction("Export screenshot…", self, triggered=lambda: self.export_screenshot())
        self.action_save_model = QAction("Save model…", self, triggered=lambda: self.save_model())
        self.action_save_session = QAction("Save session…", self, shortcut=QKeySequence.Save,
                                           triggered=lambda: self.save_session())
        self.action_sweep = QAction("Export mode sweep…", self, triggered=lambda: self.sweep_dialog())
        self.action_tables = QAction("Export model tables (CSV)…", self, triggered=lambda: self.export_tables())
        self.action_open_session = QAction("Open session…", self, triggered=lambda: self.open_session())
        self.action_close_session = QAction("Close session", self, triggered=lambda: self.close_session())
        self.action_quit = QAction("Quit", self, shortcut=QKeySequence.Quit, triggered=self.close)
        m.insertAction(self.recent_menu.menuAction(), self.action_open)
        m.insertAction(self.recent_menu.menuAction(), self.action_open_model)
        m.insertAction(self.recent_menu.menuAction(), self.action_demo)
        m.addSeparator()
        for a in (self.action_open_session, self.action_save_session, self.action_close_session):
            m.addAction(a)
        m.addSeparator()
        for a in (self.action_build, self.action_export_mesh, self.action_screenshot, self.action_save_model,
                  self.action_sweep, self.action_tables):
            m.addAction(a)
        m.addSeparator()
        m.addAction(self.action_quit)
        e = self.menuBar().addMenu("&Edit")
        self.action_undo = QAction("Undo", self, shortcut=QKeySequence("Ctrl+Z"), triggered=self.undo)
        self.action_redo = QAction("Redo", self, shortcut=QKeySequence("Ctrl+Shift+Z"), triggered=self.redo)
        for a in (self.action_undo, self.action_redo):
            a.setShortcutContext(Qt.ApplicationShortcut)  # also with the focus in a side panel
            e.addAction(a)
        v = self.menuBar().addMenu("&View")
        for i, (name, label) in enumerate((("contour", "Symmetry"), ("compare", "Symmetrisation"),
                                           ("mode", "Model explorer"), ("correspondence", "Raw scan"),
                                           ("clinical", "Clinical"))):
            v.addAction(QAction(label, self, shortcut=f"Ctrl+{i + 1}",
                                triggered=lambda _=False, n=name: setattr(self.state, "view", n)))
        v.addAction(QAction("Reset camera", self, shortcut="R", triggered=lambda: self.redraw(reset_camera=True)))

    # ------------------------------------------------------------------ undo / redo
    def _sync_edit_menu(self, *_: object) -> None:
        """Edit > Undo / Redo name the edit they would undo / redo (landmarks, accept, remove,
        build; disabled: none)."""
        st = self.state
        for action, verb, label in ((self.action_undo, "Undo", st.undo_label),
                                    (self.action_redo, "Redo", st.redo_label)):
            action.setEnabled(label is not None)
            action.setText(f"{verb} {label}" if label else verb)

    def undo(self) -> str | None:
        """Undo the last edit (Edit > Undo, Ctrl+Z; :meth:`ViewerState.undo`); returns its label or None."""
        label = self.state.undo()
        self.status_label.setText(f"undid: {label}" if label else "nothing to undo")
        return label

    def redo(self) -> str | None:
        """Redo the last undone edit (Edit > Redo, Ctrl+Shift+Z); returns its label or None."""
        label = self.state.redo()
        self.status_label.setText(f"redid: {label}" if label else "nothing to redo")
        return label

    def _restore_settings(self) -> None:
        """Apply the saved settings (:meth:`ViewerState.restore_settings`); what could not be
        used is said in the status line."""
        st = self._settings
        saved = {k: st.value(k) for k in SETTINGS_KEYS if st.contains(k)}
        problems = self.state.restore_settings(saved)
        if problems:
            self.status_label.setText("; ".join(problems))

    def _restore_layout(self) -> None:
        """The window's size, position and docks as the last launch left them (Qt's own
        encodings, ``layout/geometry`` and ``layout/state``); nothing when none is saved."""
        geometry = self._settings.value("layout/geometry")
        dock_state = self._settings.value("layout/state")
        if geometry is not None:
            self.restoreGeometry(geometry)
        if dock_state is not None:
            self.restoreState(dock_state)

    def _save_settings(self, *_: object) -> None:
        """Write :meth:`ViewerState.settings` to the store (on every change of them)."""
        if self._settings is None:
            return
        for key, value in self.state.settings().items():
            self._settings.setValue(key, value)

    def _sync_recent_menu(self, *_: object) -> None:
        self.recent_menu.clear()
        for p in self.state.recent:
            self.recent_menu.addAction(QAction(str(p), self, triggered=lambda _=False, q=str(p): self.open_files([q])))

    def _tab_changed(self, index: int) -> None:
        if index < len(_VIEW_TABS):
            self.state.view = _VIEW_TABS[index]

    def _view_changed(self, view: str) -> None:
        old = self.tabs.blockSignals(True)
        if self.tabs.currentIndex() >= len(_VIEW_TABS) or _VIEW_TABS[self.tabs.currentIndex()] != view:
            self.tabs.setCurrentIndex(_VIEW_TABS.index(view))
        self.tabs.blockSignals(old)
        if not self._closing:
            self._set_picking(view in ("correspondence", "clinical"))
        self.redraw()

    def _redraw_event(self, *_: object) -> None:
        self.redraw()

    def _correspondence_changed(self, *_: object) -> None:
        if self.state.view != "correspondence":
            return
        if self._defer_redraw:
            self._redraw_pending = True  # one frame for a click's several events
        else:
            self.redraw()

    def _clinical_changed(self, *_: object) -> None:
        if self.state.view == "clinical" and not self._closing:
            self.redraw()

    def _selection_changed(self, *_: object) -> None:
        """A landmark selection change: the frame is drawn when the event loop is next idle, so
        a burst of list key presses costs one frame, not one per press (issue 12 defect 4).
        The state (what a click places) changes at once; the frame reads it when drawn, so
        the 3D hint and the list name the same landmark whenever a frame is on screen."""
        if self.state.view != "correspondence":
            return
        if self._defer_redraw:
            self._redraw_pending = True
        elif not self._frame_timer.isActive():
            self._frame_timer.start()

    def _draw_scheduled_frame(self) -> None:
        if self.state.view == "correspondence" and not self._closing:
            self.redraw()

    def flush_frames(self) -> None:
        """Draw a scheduled selection frame now (tests, and before anything reads the view)."""
        if self._frame_timer.isActive():
            self._frame_timer.stop()
            self._draw_scheduled_frame()

    def _set_picking(self, on: bool) -> None:
        """Landmark clicks on the scan: left click in the Raw scan view only."""
        if on == self._picking:
            return
        if on:
            self.plotter.enable_surface_point_picking(
                callback=self.on_scan_picked, left_clicking=True, show_message=False, show_point=False,
                pickable_window=False, clear_on_no_selection=False)
        else:
            self.plotter.disable_picking()
        self._picking = on

    def on_scan_picked(self, point: Any) -> None:
        """The picking callback: a point picked on the scan, (3,) mm, or None."""
        if point is None:
            return
        if self.state.view == "clinical":  # a click on the head selects its region
            v = self.state.clinical.view
            if v is not None:
                i = int(np.argmin(np.linalg.norm(v.vertices - np.asarray(point, dtype=np.float64), axis=1)))
                self.state.clinical.pick_vertex(i)
            return
        self._defer_redraw += 1
        try:
            self.state.correspondence.handle_pick(np.asarray(point, dtype=np.float64))
        finally:
            self._defer_redraw -= 1
        if self._redraw_pending and not self._defer_redraw:
            self._redraw_pending = False
            self.redraw()

    def _scores_changed(self, *_: object) -> None:
        if self.state.view == "mode":
            self.redraw(texts=False)  # slider drags: points, normals and scalars only

    def _drag_started(self) -> None:
        """A slider drag: cheaper frames (one light, the model's drag proxy) until it ends."""
        self.renderer.set_interactive(True)

    def _drag_finished(self) -> None:
        self.renderer.set_interactive(False)
        if not self._closing:
            self.redraw(texts=False)  # the full mesh, in full light

    def _model_changed_for_proxy(self, *_: Any) -> None:
        self._proxy_pending = self.state.model is not None

    def _prepare_drag_proxy(self) -> None:
        if not self._closing:
            self.drag_proxy()

    def drag_proxy(self) -> ProxyMesh | None:
        """The loaded model's drag proxy (:func:`symfactor_app.render.decimated_proxy`, made on the
        first drag of each model and kept), or None without a model."""
        model = self.state.model
        if model is None:
            return None
        if self._proxy is None or self._proxy[0] is not model:
            segments = midline_segments(model.faces, model.topology) if model.topology is not None else None
            self._proxy = (model, decimated_proxy(model.mean, model.faces, segments=segments))
        return self._proxy[1]

    def _error_event(self, message: str) -> None:
        self.show_error(message)

    # ------------------------------------------------------------------ drawing
    def current_scene(self) -> Scene:
        """The scene of the current view; a compare view still symmetrising starts its job."""
        st = self.state
        if st.view == "clinical":
            return clinical_scene(st.clinical)
        try:
            scene = build_scene(st, proxy=self.drag_proxy() if self.model_panel.dragging and st.view == "mode" else None)
        except SymfactorError as exc:
            return Scene(view=f"{st.view}-error", texts=[(0, str(exc))])
        if scene.view == "compare-pending":
            self._start_analysis()
        return scene

    def redraw(self, reset_camera: bool | None = None, texts: bool = True) -> str:
        """Rebuild or update the 3D view from the state; returns ``"update"`` or ``"rebuild"``."""
        if self._closing:
            return "closed"
        if self._suspended:
            return "suspended"
        if self._frame_timer.isActive():
            self._frame_timer.stop()  # this frame shows the selection too
        scene = self.current_scene()
        # a compare view keeps the camera of its pending frame when the result arrives
        view = "compare" if scene.view == "compare-pending" else scene.view
        key = (view, self.state.selected, id(self.state.model), self.state.overlay)
        if scene.view == "correspondence":
            cs = self.state.correspondence
            key = (scene.view, id(cs.scan), id(cs.result))
        elif scene.view == "clinical":  # a new assessment or region: the camera goes to it
            key = (scene.view, id(self.state.clinical.view), self.state.clinical.region)
        if reset_camera is None:
            reset_camera = key != self._camera_key
        self._camera_key = key
        kind = self.renderer.show(scene, reset_camera=reset_camera)
        self.plotter.render()
        if texts:
            self._update_texts()
        if self.first_frame_callbacks and scene.meshes:
            cbs, self.first_frame_callbacks = self.first_frame_callbacks, []
            for cb in cbs:
                cb()
        if self._plot_pending and scene.meshes:  # the score plot once this frame is painted
            self._plot_pending = False
            QTimer.singleShot(250, self.model_panel.first_frame_drawn)
        if self._proxy_pending and scene.meshes:  # a new model's first frame is out: its proxy next
            self._proxy_pending = False
            QTimer.singleShot(250, self._prepare_drag_proxy)
        return kind

    def _update_texts(self) -> None:
        st = self.state
        subj = st.subject
        a = st.analysis() if subj is not None else None
        plane = st.plane() if subj is not None else None
        if plane is not None:
            self.symmetry_panel.set_plane_text(plane_text(plane[0], plane[1]))
            self.compare_panel.set_summary(distance_summary(a) if a is not None else "")
        else:
            msg = "" if subj is None else NO_TOPOLOGY_TEXT
            self.symmetry_panel.set_plane_text(msg)
            self.compare_panel.set_summary(msg)

    def current_camera(self) -> Camera:
        cam = self.plotter.renderers[0].GetActiveCamera()
        return Camera(tuple(cam.GetPosition()), tuple(cam.GetFocalPoint()), tuple(cam.GetViewUp()))

    # ------------------------------------------------------------------ jobs
    @property
    def busy(self) -> bool:
        return self._job is not None

    def run_action(self, action: Action) -> bool:
        """Run an :class:`~symfactor_app.actions.Action`: its work in a worker, its result
        applied to the state when it is done. An empty action only says why in the status line."""
        if action.empty:
            self.status_label.setText(action.title)
            return False
        return self.run_job(action.title, action.run, action.apply)

    def run_job(self, name: str, fn: Callable, on_result: Callable[[Any], Any]) -> bool:
        """Run ``fn(progress, cancel)`` off the UI thread; ``on_result`` gets its return value and
        may return the status message to show (else "<name>: done")."""
        if self._job is not None:
            self.status_label.setText(f"busy with {self._job[2]}; try again when it is done")
            return False
        w = Worker(fn, name)
        w.on_result = on_result  # type: ignore[attr-defined]
        w.progressed.connect(self._job_progress)
        w.finished.connect(self._job_finished)
        w.failed.connect(self._job_failed)
        w.cancelled.connect(self._job_cancelled)
        w.done.connect(self._job_done)
        self.progress.setRange(0, 0)
        self.progress.show()
        self.cancel_button.show()
        self.status_label.setText(f"{name}…")
        thread = start_worker(self, w)
        self._job = (w, thread, name)
        return True

    def cancel_job(self) -> None:
        if self._job is not None:
            self._job[0].request_cancel()
            self.status_label.setText(f"cancelling {self._job[2]}…")

    def wait_job(self, timeout_ms: int = 30000) -> None:
        """Process events until the running job has ended (tests, closing); at most ``timeout_ms``.

        (Waiting on the QThread alone would block the queued ``quit`` it needs.)
        """
        deadline = time.perf_counter() + timeout_ms / 1000.0
        while self._job is not None and time.perf_counter() < deadline:
            QApplication.processEvents()
            time.sleep(0.002)
        QApplication.processEvents()

    @Slot(int, int, str)
    def _job_progress(self, done: int, total: int, text: str) -> None:
        self.progress.setRange(0, max(total, 1))
        self.progress.setValue(done)
        if text:
            self.status_label.setText(text)

    @Slot(object)
    def _job_finished(self, result: object) -> None:
        w = self._job[0] if self._job else None
        if w is not None and not self._closing:
            try:
                message = w.on_result(result)  # type: ignore[attr-defined]
                # what the action says it did ("opened 3 of 5 file(s)") replaces "…: done"
                self._job_message = message if isinstance(message, str) and message else None
            except SymfactorError as exc:
                self._job_error = True
                self.show_error(str(exc))

    @Slot()
    def _job_cancelled(self) -> None:
        self.status_label.setText("cancelled; the data already loaded is kept")

    @Slot(str)
    def _job_failed(self, message: str) -> None:
        self._job_error = True
        if not self._closing:
            self.show_error(message)

    @Slot()
    def _job_done(self) -> None:
        name = self._job[2] if self._job else ""
        self._job = None
        self.progress.hide()
        self.cancel_button.hide()
        text = self.status_label.text()
        # the last progress message ("reading x.ply") is replaced unless the job was cancelled
        # or failed (then the status line says so)
        if not self._job_error and not text.startswith(("cancelling", "cancelled")):
            self.status_label.setText(self._job_message or f"{name}: done")
        self._job_error = False
        self._job_message = None
        if not self._closing:
            QTimer.singleShot(0, self.redraw)  # a pending compare view may now start its own job

    # ------------------------------------------------------------------ loading
    def open_dialog(self) -> None:
        files, _ = QFileDialog.getOpenFileNames(self, "Open scans or a model", "",
                                                f"{_MESH_FILTER};;Models (*.npz);;All files (*)")
        if files:
            self.open_files(files)

    def open_model_dialog(self) -> None:
        f, _ = QFileDialog.getOpenFileName(self, "Open a model", "", "Models (*.npz)")
        if f:
            self.open_files([f], models_only=True)

    def open_evaluation_dialog(self) -> None:
        d = QFileDialog.getExistingDirectory(self, "Evaluation report folder")
        if d:
            self.evaluation_panel.show_report(d)
            self.tabs.setCurrentWidget(self.evaluation_panel)

    def open_files(self, paths: Sequence[str | Path], models_only: bool = False,
                   prefetched: Mapping[Path, Future] | None = None) -> bool:
        """Load mesh and model files off the UI thread; bad files are reported, the rest kept.
        With ``models_only`` (Open model…) a mesh file is refused, not added as a subject.
        A session file (``.symfactor``) is opened as a session (:meth:`open_session`)."""
        found = [p for p in paths if sessions.is_session_file(p)]
        if found and not models_only:
            ok = self.open_session(found[0])
            paths = [p for p in paths if not sessions.is_session_file(p)]
            if not paths:
                return ok
        action = actions.load_files(self.state, paths, models_only=models_only, prefetched=prefetched)

        def done(result: tuple[list, list[str], list[str]]) -> str:
            message = action.apply(result)
            for kind, obj in result[0]:
                if kind == "model":
                    folder = actions.evaluation_folder(obj)
                    if folder is not None:
                        self.evaluation_panel.show_report(folder)
            return message

        return self.run_job(action.title, action.run, done)

    def load_demo(self, n_training: int = 3) -> None:
        """The demo model, an unseen demo head (selected) and ``n_training`` training heads
        (:func:`symfactor_app.actions.load_demo`)."""
        try:
            self.status_label.setText(actions.load_demo(self.state, n_training))
        except SymfactorError as exc:
            self.show_error(str(exc))

    def symmetrise_all(self) -> bool:
        """Symmetrise every subject in correspondence off the UI thread (``actions.symmetrise_all``)."""
        return self.run_action(actions.symmetrise_all(self.state))

    def _start_analysis(self) -> None:
        if self._job is not None:
            return
        try:
            action = actions.analyse_selected(self.state)
        except SymfactorError:
            return  # the scene already says why there is nothing to compare
        self.run_action(action)

    def build_model(self) -> bool:
        """Build a symmetry-factored model from the subjects off the UI thread (``actions.build_model``)."""
        try:
            action = actions.build_model(self.state)
        except SymfactorError as exc:
            self.show_error(str(exc))
            return False
        return self.run_action(action)

    # ------------------------------------------------------------------ raw scans
    # ------------------------------------------------------------------ clinical
    def assess_scan_dialog(self) -> None:
        f, _ = QFileDialog.getOpenFileName(self, "Assess a scan (landmarks next to it are used)", "",
                                           f"{_MESH_FILTER};;All files (*)")
        if not f:
            return
        previous = None
        if QMessageBox.question(self, "Follow-up", "Compare with a previous visit (an assessment folder)?",
                                QMessageBox.Yes | QMessageBox.No, QMessageBox.No) == QMessageBox.Yes:
            previous = QFileDialog.getExistingDirectory(self, "The previous visit's assessment folder") or None
        self.assess_scan(f, previous=previous)

    def assess_scan(self, path: str | Path, landmarks: str | Path | None = None,
                    previous: str | Path | None = None) -> bool:
        """Assess a scan off the UI thread (``actions.assess_scan``, with an optional previous visit)
        and show the Clinical view."""
        return self.run_action(actions.assess_scan(self.state, path, landmarks, previous))

    def open_assessment_dialog(self) -> None:
        d = QFileDialog.getExistingDirectory(self, "Open an assessment folder (written by symfactor assess)")
        if d:
            self.open_assessment(d)

    def open_assessment(self, folder: str | Path) -> bool:
        try:
            self.status_label.setText(actions.open_assessment(self.state, folder))
        except SymfactorError as exc:
            self.show_error(str(exc))
            return False
        return True

    def export_assessment_dialog(self) -> None:
        d = QFileDialog.getExistingDirectory(self, "Export the assessment into a folder")
        if d:
            self.export_assessment(d)

    def export_assessment(self, parent: str | Path) -> Path | None:
        """Write the shown assessment (report.pdf, report.html, CSVs, JSON, meshes) into ``parent``."""
        from ..clinical_views import render_clinical_views

        try:
            out = actions.export_assessment(self.state, parent, render_clinical_views)
        except SymfactorError as exc:
            self.show_error(str(exc))
            return None
        self.status_label.setText(f"exported the assessment to {out}")
        return out

    def open_raw_scan_dialog(self) -> None:
        f, _ = QFileDialog.getOpenFileName(self, "Open a raw scan", "", f"{_MESH_FILTER};;All files (*)")
        if f:
            self.open_raw_scan(f)

    def open_raw_scan(self, path: str | Path) -> bool:
        """Read a raw scan (any topology) off the UI thread and show it in the Raw scan view."""
        return self.run_action(actions.open_raw_scan(self.state, path))

    def load_landmarks(self, path: str | Path | None = None) -> bool:
        if path is None:
            f, _ = QFileDialog.getOpenFileName(self, "Load landmarks", "", _LANDMARK_FILTER)
            if not f:
                return False
            path = f
        try:
            unknown = self.state.correspondence.load_landmarks(path)
        except SymfactorError as exc:
            self.show_error(str(exc))
            return False
        msg = f"read {self.state.correspondence.n_placed} landmarks from {Path(path).name}"
        if unknown:
            msg += f"; not template landmarks (kept, not used): {', '.join(unknown[:5])}"
        self.status_label.setText(msg)
        return True

    def save_landmarks(self, path: str | Path | None = None) -> Path | None:
        cs = self.state.correspondence
        stem = cs.scan.name if cs.scan is not None else "landmarks"
        path = self._save_target(path, "Save landmarks", f"{stem}_landmarks.csv", _LANDMARK_FILTER)
        if path is None:
            return None
        try:
            out = cs.save_landmarks(path)
        except SymfactorError as exc:
            self.show_error(str(exc))
            return None
        self.status_label.setText(f"wrote {out}")
        return out

    def morph_scan(self) -> bool:
        """Morph the template onto the raw scan off the UI thread (progress, cancel)."""
        try:
            action = actions.morph_scan(self.state)
        except SymfactorError as exc:
            self.show_error(str(exc))
            return False
        return self.run_action(action)

    def accept_morph(self) -> int | None:
        """Add the morphed template to the subjects (``actions.accept_morph``)."""
        try:
            i, message = actions.accept_morph(self.state)
        except SymfactorError as exc:
            self.show_error(str(exc))
            return None
        self.status_label.setText(message)
        return i

    # ------------------------------------------------------------------ export
    def _save_target(self, path: str | Path | None, title: str, default: str, filters: str) -> Path | None:
        """Where to write: ``path`` (asking before replacing a file) or a save dialog's answer
        (the dialog asks about replacing itself); None when the user cancels."""
        if path is None:
            f, _ = QFileDialog.getSaveFileName(self, title, default, filters)
            return Path(f) if f else None
        path = Path(path)
        return path if self._ask_overwrite(path) else None

    def _ask_overwrite(self, path: Path) -> bool:
        if not path.exists():
            return True
        ans = QMessageBox.question(self, "symfactor", f"{path} exists. Replace it?",
                                   QMessageBox.Yes | QMessageBox.No, QMessageBox.No)
        return ans == QMessageBox.Yes

    def current_mesh(self) -> tuple[np.ndarray, np.ndarray] | None:
        st = self.state
        if st.view == "mode" and st.model is not None:
            return st.model_shape(), st.model.faces
        if st.view == "correspondence":
            cs = st.correspondence
            if cs.result is not None:
                return np.asarray(cs.result.vertices), np.asarray(cs.template.faces)
            return None if cs.scan is None else (cs.scan.vertices, cs.scan.faces)
        s = st.subject
        if s is None:
            return None
        if st.view == "compare":
            a = st.analysis()
            if a is not None:
                return a.symmetrised, s.faces
        return s.vertices, s.faces

    def export_mesh(self, path: str | Path | None = None) -> Path | None:
        mesh = self.current_mesh()
        if mesh is None:
            self.show_error("There is no mesh to export: open a scan or a model first.")
            return None
        path = self._save_target(path, "Export mesh", export_name(self.state, ".ply"),
                                 "PLY (*.ply);;OBJ (*.obj);;STL (*.stl)")
        if path is None:
            return None
        try:
            save_mesh(path, mesh[0], mesh[1], overwrite=True)
        except SymfactorError as exc:
            self.show_error(str(exc))
            return None
        self.state.mark_mesh_saved(mesh[0], mesh[1])
        self.status_label.setText(f"wrote {path}")
        return path

    def export_screenshot(self, path: str | Path | None = None, size: tuple[int, int] | None = None) -> Path | None:
        """Write the current view as a PNG of the chosen size (offscreen, current camera)."""
        if size is None:
            text, ok = QInputDialog.getText(self, "Screenshot size", "width x height (pixels):", text="1600x1200")
            if not ok:
                return None
            try:
                size = parse_size(text)
            except SymfactorError as exc:
                self.show_error(str(exc))
                return None
        path = self._save_target(path, "Export screenshot", export_name(self.state, ".png"), "PNG (*.png)")
        if path is None:
            return None
        scene = self.current_scene()
        scene.camera = self.current_camera()
        try:
            # a separate offscreen plotter: the live window's size and camera are not touched
            render_scene(scene, size, path)
        finally:
            reclaim_gl_context(self.plotter)  # the export's GL context must not leak into the live view
            self.plotter.render()
        self.status_label.setText(f"wrote {path}")
        return path

    # ------------------------------------------------------------------ researcher exports
    def sweep_dialog(self) -> Path | None:
        """File > Export mode sweep…: modes, k list, size, animation and folder in one dialog."""
        from PySide6.QtWidgets import QComboBox, QDialog, QDialogButtonBox, QFormLayout, QLineEdit

        from ..sweep import mp4_available

        d = QDialog(self)
        d.setWindowTitle("Export mode sweep")
        form = QFormLayout(d)
        g, i = self.state.selected_mode
        modes = QLineEdit(f"{g}:{i}" if g != "sym" or i else "sym:0,asym:0")
        modes.setToolTip("modes as GROUP:INDEX, comma separated, e.g. sym:0,asym:1")
        ks = QLineEdit("-3,-1.5,0,1.5,3")
        ks.setToolTip("scores in SD")
        ranges = QComboBox()
        for text, key in (("shared by every frame", "shared"), ("one per mode", "per-mode"),
                          ("the viewer's colour range", "viewer")):
            ranges.addItem(text, key)
        ranges.setToolTip("The maps' colour range, symmetric about 0: one for the whole sweep (to its "
                          "largest displacement), one for each mode's frames (a mode of a few mm is not "
                          "drawn pale beside one of 30 mm), or the viewer's fixed range (±its larger end)")
        size = QLineEdit("800x600")
        anim = QComboBox()
        anim.addItem("GIF", "gif")
        if mp4_available():
            anim.addItem("MP4", "mp4")
        anim.addItem("none", "none")
        folder = QLineEdit(str(Path.cwd() / "sweep"))
        for label, w in (("Modes", modes), ("k (SD)", ks), ("Colour range", ranges), ("Image size", size),
                         ("Animation", anim), ("Folder", folder)):
            form.addRow(label, w)
        buttons = QDialogButtonBox(QDialogButtonBox.Ok | QDialogButtonBox.Cancel)
        buttons.accepted.connect(d.accept)
        buttons.rejected.connect(d.reject)
        form.addRow(buttons)
        if d.exec() != QDialog.Accepted:
            return None
        try:
            sz = parse_size(size.text())
        except SymfactorError as exc:
            self.show_error(str(exc))
            return None
        return self.export_sweep(folder.text(), modes.text(), ks.text(), sz, anim.currentData(),
                                 ranges.currentData())

    def export_sweep(self, folder: str | Path, modes: str = "sym:0,asym:0", ks: str = "-3,-1.5,0,1.5,3",
                     size: tuple[int, int] = (800, 600), animation: str = "gif",
                     colour_range: str = "shared") -> Path | None:
        """Write meshes, PNGs and an animation per mode along the modes
        (:func:`symfactor_app.sweep.export_sweep`, offscreen; the live view is untouched).

        ``colour_range``: ``"shared"`` (one for every frame), ``"per-mode"`` (one per mode) or
        ``"viewer"`` (the viewer's fixed range, drawn as ±its larger end; its own-range setting
        gives the shared one).
        """
        from ..scene import signed_range
        from ..sweep import export_sweep, parse_k_list, parse_sweep

        if colour_range not in ("shared", "per-mode", "viewer"):
            raise ValueError(f"colour_range must be 'shared', 'per-mode' or 'viewer', got {colour_range!r}")
        viewer = self.state.color_range if colour_range == "viewer" else None   # None: own range
        clim = None if viewer is None else signed_range(viewer, None)

        m = self.state.model
        if m is None:
            self.show_error("There is no model to sweep: open a model, load the demo or build one.")
            return None
        out = Path(folder)
        if out.is_dir() and any(out.iterdir()) and not self._ask_overwrite_folder(out):
            return None
        try:
            res = export_sweep(m, parse_sweep(modes), parse_k_list(ks), out, size, clim=clim, animation=animation,
                               overwrite=True, per_mode=colour_range == "per-mode",
                               progress=lambda done, total, text="": (self.status_label.setText(text),
                                                                       QApplication.processEvents()))
        except SymfactorError as exc:
            self.show_error(str(exc))
            return None
        finally:
            reclaim_gl_context(self.plotter)
            self.plotter.render()
        self.status_label.setText(f"wrote {len(res.images)} PNGs, {len(res.meshes)} meshes and "
                                  f"{len(res.animations)} animation(s) to {out} ({res.ranges_text()})"
                                  + "".join(f"; {n}" for n in res.notes))
        return out

    def _ask_overwrite_folder(self, folder: Path) -> bool:
        ans = QMessageBox.question(self, "symfactor", f"{folder} is not empty. Replace files of the same names in it?",
                                   QMessageBox.Yes | QMessageBox.No, QMessageBox.No)
        return ans == QMessageBox.Yes

    def export_tables(self, folder: str | Path | None = None) -> list[Path] | None:
        """File > Export model tables (CSV)…: scores.csv, variances.csv, modes.csv
        (:func:`symfactor_app.exports.export_tables`) into a folder."""
        from ..exports import export_tables

        if folder is None:
            folder = QFileDialog.getExistingDirectory(self, "Folder for scores.csv, variances.csv, modes.csv")
            if not folder:
                return None
        out = Path(folder)
        names = [out / n for n in ("scores.csv", "variances.csv", "modes.csv")]
        if any(p.exists() for p in names) and not self._ask_overwrite_folder(out):
            return None
        try:
            paths = export_tables(self.state, out, overwrite=True)
        except SymfactorError as exc:
            self.show_error(str(exc))
            return None
        self.status_label.setText(f"wrote {', '.join(p.name for p in paths)} to {out}")
        return paths

    # ------------------------------------------------------------------ sessions
    def _camera_dict(self) -> dict[str, tuple[float, ...]]:
        c = self.current_camera()
        return {"position": c.position, "focal_point": c.focal_point, "up": c.up}

    def save_session(self, path: str | Path | None = None, embed: bool = False) -> Path | None:
        """File > Save session…: everything loaded and shown into a ``.symfactor`` file
        (:func:`symfactor_app.session.save_session`, atomic; asks before replacing a file)."""
        default = str(self.state.session_path or f"session{sessions.SESSION_SUFFIX}")
        path = self._save_target(path, "Save session", default, f"Sessions (*{sessions.SESSION_SUFFIX})")
        if path is None:
            return None
        if path.suffix.lower() != sessions.SESSION_SUFFIX:
            path = path.with_name(path.name + sessions.SESSION_SUFFIX)
        try:
            out = sessions.save_session(path, self.state, self._camera_dict(), embed=embed, overwrite=True)
        except SymfactorError as exc:
            self.show_error(str(exc))
            return None
        self.state.add_recent(out)
        self.status_label.setText(f"saved the session {out}")
        return out

    def _confirm_discard(self, doing: str) -> bool:
        """True when nothing unsaved would be lost by ``doing`` ("opening a session"), else the
        user's answer to a dialog listing what would be."""
        items = self.state.unsaved_work()
        if not items:
            return True
        text = (f"{doing.capitalize()} loses work that is not saved:\n\n"
                + "\n".join(f"- {it}" for it in items)
                + "\n\nSave it with File > Save session… (or Save model… / Export mesh…), or discard it.")
        ans = QMessageBox.question(self, f"symfactor: {doing} without saving?", text,
                                   QMessageBox.Discard | QMessageBox.Cancel, QMessageBox.Cancel)
        return ans == QMessageBox.Discard

    def open_session(self, path: str | Path | None = None) -> bool:
        """File > Open session… (and ``symfactor view SESSION``): replace everything by a saved
        session, with its camera; asks first when unsaved work would be lost."""
        if path is None:
            f, _ = QFileDialog.getOpenFileName(self, "Open session", "", f"Sessions (*{sessions.SESSION_SUFFIX})")
            if not f:
                return False
            path = f
        if self._job is not None:
            self.status_label.setText(f"busy with {self._job[2]}; try again when it is done")
            return False
        if not self._confirm_discard("opening a session"):
            return False
        self._suspended += 1  # one frame for the restored session, not one per restored field
        try:
            sessions.read_session(path).zf.close()  # refuse a bad file before dropping anything
            camera, problems = sessions.restore(self.state, path)
        except SymfactorError as exc:
            self.show_error(str(exc))
            return False
        finally:
            self._suspended -= 1
        self.state.add_recent(path)
        self.redraw(reset_camera=True)
        if camera is not None:
            self.renderer.set_camera(Camera(tuple(camera["position"]), tuple(camera["focal_point"]),
                                            tuple(camera["up"])))
            self.plotter.render()
        if problems:
            self.show_error("Parts of the session could not be restored:\n\n" + "\n\n".join(problems))
        self.status_label.setText(f"opened the session {Path(path).name}"
                                  + (f"; {len(problems)} part(s) not restored" if problems else ""))
        return True

    def close_session(self) -> bool:
        """File > Close session: drop everything loaded; asks first when unsaved work would be lost."""
        if self._job is not None:
            self.status_label.setText(f"busy with {self._job[2]}; try again when it is done")
            return False
        if not self._confirm_discard("closing the session"):
            return False
        self._suspended += 1
        try:
            self.state.close_session()
        finally:
            self._suspended -= 1
        self.redraw(reset_camera=True)
        self.status_label.setText("closed the session")
        return True

    def save_model(self, path: str | Path | None = None) -> Path | None:
        m = self.state.model
        if m is None or m.source is None:
            self.show_error("There is no built model to save: open a model, load the demo or use "
                            "File > Build model from subjects.")
            return None
        path = self._save_target(path, "Save model", "model.npz", "Models (*.npz)")
        if path is None:
            return None
        try:
            save_model(path, m.source, overwrite=True)
        except SymfactorError as exc:
            self.show_error(str(exc))
            return None
        self.state.mark_model_saved(path)
        self.status_label.setText(f"wrote {path}")
        return path

    # ------------------------------------------------------------------ errors, drag and drop, close
    def show_error(self, message: str) -> None:
        """An error dialog naming the file and the problem; loaded data is untouched."""
        self.last_error = message
        self.status_label.setText(message.splitlines()[0] if message else "")
        QMessageBox.critical(self, "symfactor", message)

    def dragEnterEvent(self, event) -> None:  # noqa: N802 (Qt name)
        if event.mimeData().hasUrls():
            event.acceptProposedAction()

    def dropEvent(self, event) -> None:  # noqa: N802
        paths = [u.toLocalFile() for u in event.mimeData().urls() if u.isLocalFile()]
        if paths:
            self.open_files(paths)
            event.acceptProposedAction()

    def confirm_quit(self) -> bool:
        """Whether to quit: True when nothing unsaved would be lost
        (:meth:`ViewerState.unsaved_work`), else the user's answer to a dialog listing it."""
        items = self.state.unsaved_work()
        if not items:
            return True
        text = ("Quitting now loses work that is not saved:\n\n"
                + "\n".join(f"- {it}" for it in items)
                + "\n\nSave everything with File > Save session…, the model with File > Save model… "
                  "and accepted morphs with File > Export mesh…, or quit without saving.")
        ans = QMessageBox.question(self, "symfactor: quit without saving?", text,
                                   QMessageBox.Discard | QMessageBox.Cancel, QMessageBox.Cancel)
        return ans == QMessageBox.Discard

    def closeEvent(self, event) -> None:  # noqa: N802
        if not self._closing and not self.confirm_quit():
            event.ignore()
            return
        self._closing = True
        try:
            self._set_picking(False)
        except Exception:  # the interactor may already be gone
            pass
        if self._job is not None:
            self._job[0].request_cancel()
            self.wait_job(10000)
            if self._job is not None:
                self._job[1].wait(2000)
        for sig, cb in self._state_connections:
            sig.disconnect(cb)
        self._state_connections.clear()
        for p in self.panels:
            p.unbind()
        for it in self.interactors:
            it.close()
        if self._settings is not None:
            self._save_settings()
            self._settings.setValue("layout/geometry", self.saveGeometry())
            self._settings.setValue("layout/state", self.saveState())
            self._settings.sync()
        super().closeEvent(event)


def run_viewer(files: Sequence[str] = (), demo: bool = False, exit_after_first_frame: bool = False,
               start_view: str | None = None, splash: QWidget | None = None,
               prefetched: Mapping[Path, Future] | None = None,
               resume_gc: Callable[[], None] | None = None) -> int:
    """Start the viewer (``symfactor view``, ``python -m symfactor_app``); returns the exit status.

    Parameters
    ----------
    files : mesh and model files to open
    demo : also load the demo model and subjects
    exit_after_first_frame : quit once the first frame with a mesh is drawn, printing
        ``first frame after T s in run_viewer (view V, model M)`` (tests, benchmarks)
    start_view : {"contour", "compare", "mode", "correspondence"}, optional
    splash : QWidget, optional
        The start-up window (:func:`symfactor_app.qt.launch.launch`), closed once the main
        window is shown.
    prefetched : mapping of model file -> Future, optional
        Model files of ``files`` already being read (:func:`symfactor_app.qt.launch.launch`
        starts that before the window is built).
    resume_gc : callable, optional
        From :func:`symfactor_app.qt.launch.pause_gc`: called once the first frame with a mesh
        is drawn, or once the window is shown when nothing is opened, and at the latest when
        the event loop ends.
    """
    t0 = time.perf_counter()
    app = QApplication.instance() or QApplication(sys.argv[:1])
    w = MainWindow(persist_recent=True)
    w.show()
    if splash is not None:
        splash.close()
    if exit_after_first_frame:
        app.processEvents()  # mapped and painted once
        # epoch seconds too, so a caller can time from its own launch of the process (bench)
        print(f"window shown after {time.perf_counter() - t0:.3f} s in run_viewer (at {time.time():.3f})",
              flush=True)

        def done() -> None:
            QApplication.processEvents()  # let the GL widget paint the frame
            m = w.state.model
            print(f"first frame after {time.perf_counter() - t0:.3f} s in run_viewer (view {w.state.view}, "
                  f"model {m.name if m is not None else None}, {len(w.state.subjects)} subjects) "
                  f"(at {time.time():.3f})", flush=True)
            QTimer.singleShot(0, w.close)
            QTimer.singleShot(0, app.quit)  # also when other windows are open (tests)
        w.first_frame_callbacks.append(done)
    if resume_gc is not None:
        if files or demo:
            w.first_frame_callbacks.insert(0, resume_gc)
            QTimer.singleShot(GC_RESUME_AT_THE_LATEST_MS, resume_gc)   # a load that fails draws no frame
        else:
            QTimer.singleShot(0, resume_gc)
    if demo:
        w.load_demo()
    if start_view is not None:
        w.state.view = start_view
    if files:  # opened from the event loop: the window is on screen and painted first
        QTimer.singleShot(0, lambda: w.open_files(list(files), prefetched=prefetched))
    elif exit_after_first_frame and not demo:
        QTimer.singleShot(0, w.close)
        QTimer.singleShot(0, app.quit)
    try:
        return int(app.exec())
    finally:
        if resume_gc is not None:
            resume_gc()
