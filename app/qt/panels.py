"""Side panels of the viewer. Each binds to a :class:`~symfactor_app.state.ViewerState` both ways.

Over 500 lines because it holds the six panels of one window, each a thin binding of widgets
to the state (no rules of their own); splitting them would only scatter one window's layout.

Widget -> state: Qt signals call the state's setters. State -> widget: state events call
``_sync_*`` methods, which set widgets with their signals blocked (no feedback loops).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np
from PySide6.QtCore import QLocale, Qt, QTimer, Signal
from PySide6.QtGui import QDoubleValidator, QPixmap
from PySide6.QtWidgets import (
    QCheckBox,
    QComboBox,
    QDoubleSpinBox,
    QFormLayout,
    QGridLayout,
    QHBoxLayout,
    QLabel,
    QLineEdit,
    QListWidget,
    QPushButton,
    QRadioButton,
    QScrollArea,
    QSlider,
    QSpinBox,
    QVBoxLayout,
    QWidget,
)

from symfactor_core.alignment import PLANE_METHODS
from symfactor_core.methods import DEFAULT_METHOD, METHOD_LABELS, METHODS

from ..landmarking import describe_landmark
from ..state import RANGE_MODES, ViewerState
from ..viewmodel import mode_label, mode_tooltip, variance_summary

__all__ = ["SubjectPanel", "SymmetryPanel", "ComparePanel", "ModelPanel", "EvaluationPanel",
           "CorrespondencePanel", "ColourRangeBar",
           "set_blocked", "SLIDER_STEPS"]

#: Slider ticks per side: the slider runs -SLIDER_STEPS..+SLIDER_STEPS for -k..+k SD.
SLIDER_STEPS = 300
#: Largest score a mode's value field takes, SD (the Slider range spin box goes to 10).
MAX_TYPED_SD = 10.0


def set_blocked(widget: QWidget, setter: Callable, *value) -> None:
    """Call ``setter(*value)`` with the widget's signals blocked."""
    old = widget.blockSignals(True)
    try:
        setter(*value)
    finally:
        widget.blockSignals(old)


def _set_text(label, text: str) -> None:
    """``label.setText(text)`` only when the text differs (no needless repaint / relayout)."""
    if label.text() != text:
        label.setText(text)


class _Bound(QWidget):
    """A panel that connects to state events and disconnects them on :meth:`unbind`."""

    def __init__(self, state: ViewerState, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.state = state
        self._connections: list[tuple[object, Callable]] = []

    def _on(self, signal, cb: Callable) -> None:
        signal.connect(cb)
        self._connections.append((signal, cb))

    def unbind(self) -> None:
        for sig, cb in self._connections:
            sig.disconnect(cb)
        self._connections.clear()


# ---------------------------------------------------------------------------- subjects
class SubjectPanel(_Bound):
    """Subject list, open / demo buttons and recent files."""

    open_requested = Signal()
    open_model_requested = Signal()
    demo_requested = Signal()
    recent_requested = Signal(str)

    def __init__(self, state: ViewerState, parent: QWidget | None = None) -> None:
        super().__init__(state, parent)
        lay = QVBoxLayout(self)
        row = QHBoxLayout()
        self.open_button = QPushButton("Open scans…")
        self.model_button = QPushButton("Open model…")
        self.demo_button = QPushButton("Demo")
        self.demo_button.setToolTip("Load the demo model (the pipeline on 60 generated ICT heads), an unseen "
                                    "demo head with its asymmetry x3, and 3 training heads")
        for b in (self.open_button, self.model_button, self.demo_button):
            row.addWidget(b)
        lay.addLayout(row)
        lay.addWidget(QLabel("Subjects (drop mesh files on the window):"))
        self.list = QListWidget()
        lay.addWidget(self.list)
        self.remove_button = QPushButton("Remove selected")
        lay.addWidget(self.remove_button)
        lay.addWidget(QLabel("Recent files:"))
        self.recent = QListWidget()
        self.recent.setMaximumHeight(90)
        lay.addWidget(self.recent)
        self.model_label = QLabel("model: none")
        self.model_label.setWordWrap(True)
        lay.addWidget(self.model_label)

        self.open_button.clicked.connect(self.open_requested)
        self.model_button.clicked.connect(self.open_model_requested)
        self.demo_button.clicked.connect(self.demo_requested)
        self.list.currentRowChanged.connect(self._row_changed)
        self.remove_button.clicked.connect(self._remove)
        self.recent.itemActivated.connect(lambda item: self.recent_requested.emit(item.text()))
        self._on(state.events.subjects, self._sync_subjects)
        self._on(state.events.selected, self._sync_selected)
        self._on(state.events.recent, self._sync_recent)
        self._on(state.events.model, self._sync_model)
        self._sync_subjects()
        self._sync_recent()

    def _row_changed(self, row: int) -> None:
        if 0 <= row < len(self.state.subjects):
            self.state.selected = row

    def _remove(self) -> None:
        row = self.list.currentRow()
        if 0 <= row < len(self.state.subjects):
            self.state.remove_subject(row)

    def _sync_subjects(self, *_: object) -> None:
        def fill() -> None:
            self.list.clear()
            for s in self.state.subjects:
                tag = "" if s.topology is not None else "  (no correspondence)"
                self.list.addItem(f"{s.name}  [{s.n_vertices} v]{tag}")
        set_blocked(self.list, fill)
        self._sync_selected()

    def _sync_selected(self, *_: object) -> None:
        set_blocked(self.list, self.list.setCurrentRow, -1 if self.state.selected is None else self.state.selected)

    def _sync_recent(self, *_: object) -> None:
        self.recent.clear()
        for p in self.state.recent:
            self.recent.addItem(str(p))

    def _sync_model(self, *_: object) -> None:
        m = self.state.model
        if m is None:
            self.model_label.setText("model: none")
        else:
            groups = ", ".join(f"{g.n_modes} {n}" for n, g in m.groups.items())
            self.model_label.setText(f"model: {m.name} ({m.n_vertices} vertices; {groups} modes)")


#: The plane fits offered, as the combo boxes name them (``symfactor_core.alignment.PLANE_METHODS``).
PLANE_LABELS = {
    "midpoints": "midpoints (the paper's recipe)",
    "eq3": "eq. (3) minimiser",
    "robust": "robust (reweighted pairs; local deformities)",
}


def plane_method_box(state: ViewerState, panel: _Bound) -> QComboBox:
    """A combo box bound both ways to :attr:`ViewerState.plane_method` (issue 13 item 2: the
    plane fit chosen where planes and symmetrisations are computed; kept in the settings)."""
    box = QComboBox()
    for m in PLANE_METHODS:
        box.addItem(PLANE_LABELS.get(m, m), m)
    box.setToolTip("How the symmetry plane is fitted, for the symmetry view and every symmetrisation: "
                   "midpoints of the symmetric pairs (default), the minimiser of eq. (3), or eq. (3) "
                   "with Welsch-reweighted pairs (robust to a local deformity)")

    def sync(*_: object) -> None:
        set_blocked(box, box.setCurrentIndex, PLANE_METHODS.index(state.plane_method))

    box.currentIndexChanged.connect(lambda i: setattr(state, "plane_method", box.itemData(i)))
    panel._on(state.events.plane_method, sync)
    sync()
    return box


# ---------------------------------------------------------------------------- symmetry view
class SymmetryPanel(_Bound):
    """Toggles of the symmetry view and the plane's numbers."""

    def __init__(self, state: ViewerState, parent: QWidget | None = None) -> None:
        super().__init__(state, parent)
        lay = QVBoxLayout(self)
        self.contour = QCheckBox("Symmetry contour (midline)")
        self.plane = QCheckBox("Fitted symmetry plane")
        self.pairs = QCheckBox("Lines joining a sample of symmetric pairs")
        self.n_pairs = QSpinBox()
        self.n_pairs.setRange(1, 2000)
        self.n_pairs.setValue(state.n_pairs_shown)
        for w in (self.contour, self.plane, self.pairs):
            lay.addWidget(w)
        form = QFormLayout()
        form.addRow("pairs shown", self.n_pairs)
        self.plane_method = plane_method_box(state, self)
        form.addRow("Plane fit", self.plane_method)
        lay.addLayout(form)
        self.numbers = QLabel("")
        self.numbers.setWordWrap(True)
        self.numbers.setTextInteractionFlags(Qt.TextSelectableByMouse)
        lay.addWidget(self.numbers)
        lay.addStretch(1)
        for name, w in (("show_contour", self.contour), ("show_plane", self.plane), ("show_pairs", self.pairs)):
            w.toggled.connect(lambda v, n=name: self.state.set_toggle(n, v))
            self._on(getattr(state.events, name), lambda v, w=w: set_blocked(w, w.setChecked, v))
            w.setChecked(state.toggle(name))
        self.n_pairs.valueChanged.connect(self._n_pairs_changed)

    def _n_pairs_changed(self, n: int) -> None:
        self.state.n_pairs_shown = int(n)
        self.state.events.show_pairs.emit(self.state.show_pairs)

    def set_plane_text(self, text: str) -> None:
        self.numbers.setText(text)


# ---------------------------------------------------------------------------- compare view
class ComparePanel(_Bound):
    """Method chooser, overlay and the summary numbers (the colour range is app-wide:
    :class:`ColourRangeBar`)."""

    symmetrise_all_requested = Signal()

    def __init__(self, state: ViewerState, parent: QWidget | None = None) -> None:
        super().__init__(state, parent)
        lay = QVBoxLayout(self)
        form = QFormLayout()
        self.method = QComboBox()
        self.method.addItems([METHOD_LABELS[m] for m in METHODS])
        form.addRow("Symmetrisation", self.method)
        self.plane_method = plane_method_box(state, self)
        form.addRow("Plane fit", self.plane_method)
        lay.addLayout(form)
        self.method_note = QLabel(
            f"Default: {METHOD_LABELS[DEFAULT_METHOD].split(' (')[0]}, the closest exactly symmetric "
            "mesh; its distance map is the asymmetry itself. The pure Laplacian keeps bending "
            "but drifts many mm on open meshes (neck, mouth, eyes).")
        self.method_note.setWordWrap(True)
        lay.addWidget(self.method_note)
        self.overlay = QCheckBox("Overlay (symmetrised as wireframe over the original)")
        lay.addWidget(self.overlay)
        self.summary = QLabel("")
        self.summary.setWordWrap(True)
        lay.addWidget(self.summary)
        self.all_button = QPushButton("Symmetrise all subjects")
        lay.addWidget(self.all_button)
        lay.addStretch(1)

        self.method.currentIndexChanged.connect(lambda i: setattr(self.state, "method", METHODS[i]))
        self.overlay.toggled.connect(lambda v: self.state.set_toggle("overlay", v))
        self.all_button.clicked.connect(self.symmetrise_all_requested)
        self._on(state.events.method, self._sync_method)
        self._on(state.events.overlay, lambda v: set_blocked(self.overlay, self.overlay.setChecked, v))
        self._sync_method()

    def _sync_method(self, *_: object) -> None:
        set_blocked(self.method, self.method.setCurrentIndex, METHODS.index(self.state.method))

    def set_summary(self, text: str) -> None:
        self.summary.setText(text)


# ---------------------------------------------------------------------------- colour range
class ColourRangeBar(_Bound):
    """The app-wide colour range: one row above the view tabs, visible in every view.

    A mode chooser (fixed range shared by every map / each map its own range) and the fixed
    range's ends in mm, bound to ``state.range_mode`` and ``state.fixed_range``; the ends stay
    editable in "own range" mode (they are kept for when the fixed range is chosen again).
    """

    #: The chooser's entries, in :data:`symfactor_app.state.RANGE_MODES` order.
    MODE_LABELS = ("Fixed, all maps", "Each map its own")

    def __init__(self, state: ViewerState, parent: QWidget | None = None) -> None:
        super().__init__(state, parent)
        self.setObjectName("colour_range")
        lay = QHBoxLayout(self)
        lay.setContentsMargins(4, 2, 4, 2)
        self.mode = QComboBox()
        self.mode.addItems(list(self.MODE_LABELS))
        self.mode.setToolTip("Fixed: one colour range (mm, the two boxes) shared by every colour map: "
                             "symmetrisation distances, the model explorer's displacement and the "
                             "morph residual, so maps can be compared. The model explorer's map is "
                             "signed (red out, blue in) and runs from -x to +x, x the larger box. "
                             "Each map its own: every map runs from 0 (the model explorer's from "
                             "-x) to its own largest value x. Each colour bar's title says which.")
        self.lo = QDoubleSpinBox()
        self.hi = QDoubleSpinBox()
        for sb in (self.lo, self.hi):
            sb.setRange(0.0, 1000.0)
            sb.setDecimals(1)
            sb.setSingleStep(0.5)
            sb.setSuffix(" mm")
            sb.setToolTip("The fixed range's ends, mm. The model explorer's map is signed (red out, blue "
                          "in) and runs from -x to +x, x the larger end; the other maps from the low to "
                          "the high end.")
        lay.addWidget(QLabel("Colour range:"))
        lay.addWidget(self.mode, 1)
        lay.addWidget(self.lo)
        lay.addWidget(QLabel("to"))
        lay.addWidget(self.hi)
        self.mode.currentIndexChanged.connect(self._mode_chosen)
        self.lo.valueChanged.connect(self._range_edited)
        self.hi.valueChanged.connect(self._range_edited)
        self._on(state.events.color_range, self._sync)
        self._on(state.events.view, self._sync_view)
        self._sync()
        self._sync_view()

    def _sync_view(self, *_: object) -> None:
        """Off in the Clinical view, which draws the report's fixed ranges (its colour bar says which)."""
        clinical = self.state.view == "clinical"
        self.setEnabled(not clinical)
        self.setToolTip("The Clinical view draws the report's fixed ranges (signed and change ±6 mm, z ±4 SD), "
                        "the same for every visit; its colour bar says which." if clinical else "")

    def _mode_chosen(self, i: int) -> None:
        self.state.range_mode = RANGE_MODES[i]

    def _range_edited(self, *_: object) -> None:
        lo, hi = self.lo.value(), self.hi.value()
        if hi > lo:
            self.state.fixed_range = (lo, hi)
        else:  # not a range: show the one in use again
            self._sync()

    def _sync(self, *_: object) -> None:
        set_blocked(self.mode, self.mode.setCurrentIndex, RANGE_MODES.index(self.state.range_mode))
        lo, hi = self.state.fixed_range
        set_blocked(self.lo, self.lo.setValue, lo)
        set_blocked(self.hi, self.hi.setValue, hi)


# ---------------------------------------------------------------------------- model explorer
class ModelPanel(_Bound):
    """±k SD sliders for the first n symmetric and asymmetric modes, and what they mean.

    ``drag_started`` / ``drag_finished``: a slider was pressed / released (the window draws
    cheaper frames in between)."""

    drag_started = Signal()
    drag_finished = Signal()

    def __init__(self, state: ViewerState, parent: QWidget | None = None) -> None:
        super().__init__(state, parent)
        lay = QVBoxLayout(self)
        form = QFormLayout()
        self.k = QDoubleSpinBox()
        self.k.setRange(0.5, 10.0)
        self.k.setSingleStep(0.5)
        self.k.setSuffix(" SD")
        self.n = QSpinBox()
        self.n.setRange(1, 50)
        form.addRow("Slider range ±", self.k)
        form.addRow("Modes per group", self.n)
        lay.addLayout(form)
        row = QHBoxLayout()
        self.reset_button = QPushButton("Reset")
        self.random_button = QPushButton("Random sample")
        row.addWidget(self.reset_button)
        row.addWidget(self.random_button)
        lay.addLayout(row)
        #: the groups' shares of the total variance (symmetric X % / asymmetric Y %)
        self.variance_label = QLabel("")
        self.variance_label.setObjectName("variance_summary")
        self.variance_label.setWordWrap(True)
        lay.addWidget(self.variance_label)
        self.slider_box = QWidget()
        self.grid = QGridLayout(self.slider_box)
        self.grid.setContentsMargins(0, 0, 0, 0)
        scroll = QScrollArea()
        scroll.setWidgetResizable(True)
        scroll.setWidget(self.slider_box)
        lay.addWidget(scroll, 1)
        self.score_label = QLabel("")
        # not rewritten during a slider drag: its re-layout of the panel cost 5 of a drag frame's
        # 25 ms (the sliders' own value fields follow the drag); written again on release
        #: a slider of this panel is pressed (set before the window's own drag slots run)
        self.dragging = False
        self.drag_started.connect(lambda: setattr(self, "dragging", True))
        self.drag_finished.connect(self._drag_done)
        self.score_label.setWordWrap(True)
        self.score_label.setTextInteractionFlags(Qt.TextSelectableByMouse)
        lay.addWidget(self.score_label)
        form2 = QFormLayout()
        self.mode_choice = QComboBox()
        form2.addRow("Subjects along", self.mode_choice)
        lay.addLayout(form2)
        self.positions = QLabel("")
        self.positions.setWordWrap(True)
        lay.addWidget(self.positions)
        # the subjects' scores on two modes, the sliders marked (matplotlib): made when the
        # panel is shown after the window's first frame with a mesh (importing matplotlib's
        # figure costs 0.3-0.5 s, spent neither at start-up nor before that frame is painted)
        self._plot_box = QVBoxLayout()
        lay.addLayout(self._plot_box)
        self._score_plot = None
        self.plot_ready = False
        self.sliders: dict[tuple[str, int], QSlider] = {}
        self.value_labels: dict[tuple[str, int], QLineEdit] = {}
        self._rng = np.random.default_rng()

        self.k.valueChanged.connect(lambda v: setattr(self.state, "k_sd", v))
        self.n.valueChanged.connect(lambda v: setattr(self.state, "n_sliders", v))
        self.reset_button.clicked.connect(self.state.reset_scores)
        self.random_button.clicked.connect(lambda: self.state.random_scores(self._rng))
        self.mode_choice.currentIndexChanged.connect(self._mode_chosen)
        self._on(state.events.model, self._rebuild)
        self._on(state.events.n_sliders, self._rebuild)
        self._on(state.events.k_sd, self._sync_k)
        self._on(state.events.scores, self._sync_scores)
        self._on(state.events.selected_mode, self._sync_mode_choice)
        self._on(state.events.subjects, self._sync_positions)
        self._on(state.events.analysis, self._sync_positions)
        self._sync_k()
        self._rebuild()

    @property
    def score_plot(self):  # noqa: ANN201 - ScorePlot, imported on first use
        """The score plot (:class:`symfactor_app.qt.score_plot.ScorePlot`), made on first use."""
        if self._score_plot is None:
            from .score_plot import ScorePlot

            self._score_plot = ScorePlot(self.state)
            self._plot_box.addWidget(self._score_plot)
        return self._score_plot

    def unbind(self) -> None:
        super().unbind()
        if self._score_plot is not None:
            self._score_plot.unbind()

    # ---- building
    def _rebuild(self, *_: object) -> None:
        while self.grid.count():
            item = self.grid.takeAt(0)
            w = item.widget()
            if w is not None:
                w.hide()
                w.setParent(None)
                w.deleteLater()
        for r in range(self.grid.rowCount()):  # the grid keeps its rows: a stretch left on a row
            self.grid.setRowStretch(r, 0)      # that now holds a slider opened a gap there
        self.sliders.clear()
        self.value_labels.clear()
        set_blocked(self.n, self.n.setValue, self.state.n_sliders)
        m = self.state.model
        set_blocked(self.mode_choice, self.mode_choice.clear)
        _set_text(self.variance_label, "" if m is None else variance_summary(m))
        if m is None:
            self.grid.addWidget(QLabel("Open a model (or the demo) to explore its modes."), 0, 0)
            self._sync_scores()
            return
        row = 0
        for gname in m.groups:
            title = {"sym": "Symmetric modes", "asym": "Asymmetric modes", "pca": "PCA modes"}.get(gname, gname)
            self.grid.addWidget(QLabel(f"<b>{title}</b>  (SD; % of total variance, cumulative % of group)"),
                                row, 0, 1, 3)
            row += 1
            for i in range(self.state.slider_count(gname)):
                name = QLabel(mode_label(m, gname, i))
                name.setToolTip(mode_tooltip(m, gname, i))
                sl = QSlider(Qt.Horizontal)
                sl.setRange(-SLIDER_STEPS, SLIDER_STEPS)
                sl.setObjectName(f"slider_{gname}_{i}")
                val = QLineEdit("+0.00")  # a typed value sets the mode (issue 12)
                val.setObjectName(f"value_{gname}_{i}")
                val.setMaximumWidth(64)
                validator = QDoubleValidator(-MAX_TYPED_SD, MAX_TYPED_SD, 3, val)
                validator.setLocale(QLocale.c())  # "1.5" whatever the desktop's locale
                val.setValidator(validator)
                val.setToolTip(f"type a score in SD and press Enter; beyond the slider range ±k the range "
                               f"grows to it (at most ±{MAX_TYPED_SD:g} SD)")
                val.editingFinished.connect(lambda gn=gname, ii=i, w=val: self._value_typed(gn, ii, w.text()))
                sl.valueChanged.connect(lambda v, gn=gname, ii=i: self._slider_moved(gn, ii, v))
                sl.sliderPressed.connect(lambda gn=gname, ii=i: self._select_mode(gn, ii))
                sl.sliderPressed.connect(self.drag_started)
                sl.sliderReleased.connect(self.drag_finished)
                self.grid.addWidget(name, row, 0)
                self.grid.addWidget(sl, row, 1)
                self.grid.addWidget(val, row, 2)
                self.sliders[(gname, i)] = sl
                self.value_labels[(gname, i)] = val
                row += 1
                set_blocked(self.mode_choice, self.mode_choice.addItem, f"{gname} {i}", (gname, i))
        self.grid.setRowStretch(row, 1)
        self._sync_scores()
        self._sync_mode_choice()

    # ---- widget -> state
    def _slider_moved(self, group: str, index: int, value: int) -> None:
        self.state.set_score(group, index, value / SLIDER_STEPS * self.state.k_sd)

    def _select_mode(self, group: str, index: int) -> None:
        self.state.selected_mode = (group, index)

    def _value_typed(self, group: str, index: int, text: str) -> None:
        """A score typed into a mode's value field (SD): set it, widening the slider range ±k
        to it when it lies beyond (at most :data:`MAX_TYPED_SD`)."""
        try:
            v = float(text.replace(",", "."))
        except ValueError:
            self._sync_scores()
            return
        v = float(np.clip(v, -MAX_TYPED_SD, MAX_TYPED_SD))
        if abs(v) > self.state.k_sd:
            self.state.k_sd = abs(v)
        self.state.selected_mode = (group, index)
        self.state.set_score(group, index, v)
        self._sync_scores(force=True)

    def _mode_chosen(self, i: int) -> None:
        data = self.mode_choice.itemData(i)
        if data is not None:
            self.state.selected_mode = tuple(data)

    # ---- state -> widget
    def _sync_k(self, *_: object) -> None:
        set_blocked(self.k, self.k.setValue, self.state.k_sd)
        self._sync_scores()

    def _sync_scores(self, *_: object, force: bool = False) -> None:
        scores = self.state.scores
        k = self.state.k_sd
        # Only touch widgets whose value changed: every setText schedules a repaint (and a
        # relayout of the panel), which costs more than the 3D update of a slider drag.
        for (g, i), sl in self.sliders.items():
            v = float(scores[g][i])
            tick = int(round(v / k * SLIDER_STEPS))
            if sl.value() != tick:
                set_blocked(sl, sl.setValue, tick)
            field = self.value_labels[(g, i)]
            if force or not field.hasFocus():  # not while the user is typing into it
                _set_text(field, f"{v:+.2f}")
        if self.dragging:
            return
        parts = []
        for g, s in scores.items():
            n = self.state.slider_count(g)
            parts.append(f"b_{g} = [" + ", ".join(f"{x:+.2f}" for x in s[:n]) + (", …]" if s.size > n else "]"))
        _set_text(self.score_label, "scores (SD): " + "; ".join(parts) if parts else "")

    def _drag_done(self) -> None:
        self.dragging = False
        self._sync_scores()

    def _sync_mode_choice(self, *_: object) -> None:
        for i in range(self.mode_choice.count()):
            if tuple(self.mode_choice.itemData(i)) == tuple(self.state.selected_mode):
                set_blocked(self.mode_choice, self.mode_choice.setCurrentIndex, i)
                break
        self._sync_positions()

    def showEvent(self, event) -> None:  # noqa: N802 (Qt name)
        super().showEvent(event)
        self._schedule_plot()
        self._sync_positions()

    def first_frame_drawn(self) -> None:
        """The window has painted its first frame with a mesh: the score plot may be made now."""
        self.plot_ready = True
        self._schedule_plot()

    def _schedule_plot(self) -> None:
        if self._score_plot is None and self.plot_ready:  # after this event: not added while painting
            QTimer.singleShot(0, lambda: self.score_plot if self.isVisible() else None)

    def _sync_positions(self, *_: object) -> None:
        if not self.isVisible():  # computed when the panel is shown (projection costs ~0.3 s once)
            return
        try:
            pos = self.state.subject_positions()
        except Exception as exc:  # positions are informative only
            self.positions.setText(f"(positions unavailable: {exc})")
            return
        if not pos:
            self.positions.setText("no loaded subject fits the model")
            return
        g, i = self.state.selected_mode
        self.positions.setText(f"along {g} {i}: " + ", ".join(f"{n} {v:+.2f} SD" for n, v in pos))


# ---------------------------------------------------------------------------- evaluation
class EvaluationPanel(QWidget):
    """Shows the PNG plots of an evaluation report directory, if there is one."""

    choose_requested = Signal()

    def __init__(self, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        lay = QVBoxLayout(self)
        self.button = QPushButton("Open evaluation report folder…")
        lay.addWidget(self.button)
        self.info = QLabel("No evaluation report loaded. Run `symfactor evaluate` and open its output folder.")
        self.info.setWordWrap(True)
        lay.addWidget(self.info)
        self.box = QWidget()
        self.vbox = QVBoxLayout(self.box)
        scroll = QScrollArea()
        scroll.setWidgetResizable(True)
        scroll.setWidget(self.box)
        lay.addWidget(scroll, 1)
        self.images: list[Path] = []
        self.button.clicked.connect(self.choose_requested)

    def show_report(self, folder: str | Path) -> int:
        """Show every PNG in ``folder`` (sorted); returns how many."""
        while self.vbox.count():
            w = self.vbox.takeAt(0).widget()
            if w is not None:
                w.hide()
                w.setParent(None)
                w.deleteLater()
        folder = Path(folder)
        self.images = sorted(folder.glob("*.png"))
        if not self.images:
            self.info.setText(f"{folder}: no PNG plots in this folder")
            return 0
        self.info.setText(f"{folder}: {len(self.images)} plots")
        for p in self.images:
            title = QLabel(p.stem)
            img = QLabel()
            pix = QPixmap(str(p))
            if not pix.isNull():
                img.setPixmap(pix.scaledToWidth(min(480, pix.width()), Qt.SmoothTransformation))
            self.vbox.addWidget(title)
            self.vbox.addWidget(img)
        self.vbox.addStretch(1)
        return len(self.images)


# ---------------------------------------------------------------------------- raw scan / correspondence
class CorrespondencePanel(_Bound):
    """Raw scan landmarking and template morphing, bound to ``state.correspondence`` both ways.

    Widget -> state: the name list sets ``selected_name``, the mode buttons ``mode``, the
    delete button deletes the selected landmark. State -> widget: ``landmarks``,
    ``selected_name``, ``mode``, ``scan`` and ``result`` events refresh the widgets with their
    signals blocked. File dialogs and the morph job are the main window's (signals below).
    """

    open_scan_requested = Signal()
    load_landmarks_requested = Signal()
    save_landmarks_requested = Signal()
    morph_requested = Signal()
    accept_requested = Signal()

    def __init__(self, state: ViewerState, parent: QWidget | None = None) -> None:
        super().__init__(state, parent)
        self.cs = state.correspondence
        lay = QVBoxLayout(self)
        row = QHBoxLayout()
        self.open_button = QPushButton("Open raw scan…")
        self.open_button.setToolTip("Any topology: OBJ, PLY, STL, OFF, VTK, VTP")
        row.addWidget(self.open_button)
        lay.addLayout(row)
        self.scan_label = QLabel("No raw scan loaded.")
        self.scan_label.setWordWrap(True)
        lay.addWidget(self.scan_label)
        self.place_mode = QRadioButton("Click places / moves the selected landmark")
        self.delete_mode = QRadioButton("Click deletes the nearest landmark")
        self.place_mode.setChecked(True)
        lay.addWidget(self.place_mode)
        lay.addWidget(self.delete_mode)
        lay.addWidget(QLabel("Template landmarks (pick the one to place next):"))
        self.names = QListWidget()
        self.names.setObjectName("landmark_names")
        lay.addWidget(self.names, 1)
        row = QHBoxLayout()
        self.delete_button = QPushButton("Delete selected")
        self.clear_button = QPushButton("Clear all")
        row.addWidget(self.delete_button)
        row.addWidget(self.clear_button)
        lay.addLayout(row)
        row = QHBoxLayout()
        self.load_button = QPushButton("Load landmarks…")
        self.save_button = QPushButton("Save landmarks…")
        for b in (self.load_button, self.save_button):
            b.setToolTip("CSV (name,x,y,z), MeshLab .pp or Slicer .fcsv; scan frame, mm")
            row.addWidget(b)
        lay.addLayout(row)
        self.symmetric = QCheckBox("Symmetry-aware morph (keeps the symmetry contour from drifting)")
        self.symmetric.setChecked(self.cs.settings.symmetric)
        lay.addWidget(self.symmetric)
        self.use_prior = QCheckBox("Start from the loaded shape model (stops sliding on the cranium)")
        self.use_prior.setObjectName("use_prior")
        self.use_prior.setChecked(self.cs.settings.use_prior)
        lay.addWidget(self.use_prior)
        row = QHBoxLayout()
        self.morph_button = QPushButton("Morph template onto scan")
        self.accept_button = QPushButton("Accept into dataset")
        self.accept_button.setToolTip("Add the morphed template (template topology) as a subject")
        row.addWidget(self.morph_button)
        row.addWidget(self.accept_button)
        lay.addLayout(row)
        self.result_label = QLabel("")
        self.result_label.setWordWrap(True)
        self.result_label.setTextInteractionFlags(Qt.TextSelectableByMouse)
        lay.addWidget(self.result_label)

        self.open_button.clicked.connect(self.open_scan_requested)
        self.load_button.clicked.connect(self.load_landmarks_requested)
        self.save_button.clicked.connect(self.save_landmarks_requested)
        self.morph_button.clicked.connect(self.morph_requested)
        self.accept_button.clicked.connect(self.accept_requested)
        self.names.currentRowChanged.connect(self._row_changed)
        self.place_mode.toggled.connect(lambda v: v and setattr(self.cs, "mode", "place"))
        self.delete_mode.toggled.connect(lambda v: v and setattr(self.cs, "mode", "delete"))
        self.delete_button.clicked.connect(self._delete_selected)
        self.clear_button.clicked.connect(self.cs.clear_landmarks)
        self.symmetric.toggled.connect(lambda v: self._set_setting(symmetric=bool(v)))
        self.use_prior.toggled.connect(lambda v: self._set_setting(use_prior=bool(v)))
        ev = self.cs.events
        self._on(ev.scan, self._sync_scan)
        self._on(ev.landmarks, self._sync_names)
        self._on(ev.selected_name, self._sync_selected)
        self._on(ev.mode, self._sync_mode)
        self._on(ev.result, self._sync_result)
        self._on(ev.prior, self._sync_prior)
        self._on(state.events.subjects, self._sync_accept)
        self._names_filled = False
        self._sync_scan()
        self._sync_result()
        self._sync_prior()

    def _all_names(self) -> list[str]:
        names = list(self.cs.names)
        return names + [n for n in self.cs.landmarks if n not in names]

    # ---- widget -> state
    def _row_changed(self, row: int) -> None:
        names = self._all_names()
        if 0 <= row < len(names):
            self.cs.selected_name = names[row]

    def _delete_selected(self) -> None:
        n = self.cs.selected_name
        if n is not None and self.cs.point(n) is not None:
            self.cs.delete(n)

    def _set_setting(self, **change: bool) -> None:

        self.cs.settings = replace(self.cs.settings, **change)

    # ---- state -> widget
    def _sync_scan(self, *_: object) -> None:
        s = self.cs.scan
        self.scan_label.setText("No raw scan loaded." if s is None else
                                f"{s.name}: {s.n_vertices} vertices, {len(s.faces)} triangles"
                                + (f"\n{s.path}" if s.path is not None else ""))
        has = s is not None
        for w in (self.morph_button, self.save_button, self.load_button, self.delete_button, self.clear_button):
            w.setEnabled(has)
        self._sync_names()

    def item_text(self, name: str) -> str:

        p = self.cs.point(name)
        known = name in self.cs.names
        what = describe_landmark(name) if known else ""
        label = f"{name}  {what}" if what else name
        if p is None:
            return f"{label}   —"
        tag = "" if known else "  (not a template landmark)"
        return f"{label}   ({p[0]:+.1f}, {p[1]:+.1f}, {p[2]:+.1f}) mm{tag}"

    def showEvent(self, event) -> None:  # noqa: N802 (Qt name)
        super().showEvent(event)
        if not self._names_filled:
            self._sync_names()

    def _sync_names(self, *_: object) -> None:
        if not (self._names_filled or self.isVisible()):
            return  # filled when first shown: the template's names load the template (50 ms of the start)
        self._names_filled = True
        names = self._all_names()

        def fill() -> None:
            if self.names.count() != len(names):
                self.names.clear()
                self.names.addItems([self.item_text(n) for n in names])
            else:
                for i, n in enumerate(names):
                    self.names.item(i).setText(self.item_text(n))
        set_blocked(self.names, fill)
        self._sync_selected()

    def _sync_selected(self, *_: object) -> None:
        names = self._all_names()
        sel = self.cs.selected_name
        set_blocked(self.names, self.names.setCurrentRow, names.index(sel) if sel in names else -1)

    def _sync_mode(self, *_: object) -> None:
        set_blocked(self.place_mode, self.place_mode.setChecked, self.cs.mode == "place")
        set_blocked(self.delete_mode, self.delete_mode.setChecked, self.cs.mode == "delete")

    def _sync_prior(self, *_: object) -> None:
        m = self.cs.prior_model
        usable = self.cs.prior_usable
        self.use_prior.setEnabled(usable)
        # ticked only when it will be used; the user's choice stays in the settings
        set_blocked(self.use_prior, self.use_prior.setChecked, usable and self.cs.settings.use_prior)
        self.use_prior.setText(
            "Start from the loaded shape model (stops sliding on the cranium)" if usable else
            "No shape model loaded: the template alone is morphed" if m is None else
            "The loaded model is not in the template's correspondence: the template alone is morphed")
        if m is None:
            tip = "Load a model (or the demo) built from heads in the template's correspondence."
        elif not usable:
            tip = (f"The loaded model has {getattr(m, 'n_vertices_', '?')} vertices, the template "
                   f"{self.cs.template_vertices.shape[0]}: it cannot guide this template.")
        else:
            tip = ("The model is fitted to the scan first (point-to-plane MAP fit); the NICP starts "
                   "from that fit, so points on smooth regions go where the model puts them.")
        self.use_prior.setToolTip(tip)

    def _sync_accept(self, *_: object) -> None:
        ok = self.state.can_accept_morph
        self.accept_button.setEnabled(ok)
        self.accept_button.setToolTip(
            "Add the morphed template (template topology) as a subject" if ok else
            "No morph result yet: morph the template onto the scan first" if self.cs.result is None else
            "This morph is already in the dataset")

    def _sync_result(self, *_: object) -> None:
        r = self.cs.result
        self._sync_accept()
        if r is None:
            self.result_label.setText("")
            return
        rep = r.report
        res = np.asarray(r.residual)
        lm = rep.get("landmark_error_mm")
        self.result_label.setText(
            f"morphed ({rep.get('initialisation', '?')} initialisation, "
            f"{sum(rep.get('iterations', []))} iterations, {rep.get('seconds', float('nan')):.1f} s): "
            f"residual median {np.median(res):.2f} mm, 95% {np.percentile(res, 95):.2f} mm, max {res.max():.1f} mm"
            + (f"; landmark rms {lm:.2f} mm" if lm is not None else "")
            + ("; started from the shape model" if rep.get("shape_prior") else "; template only (no shape model)"))
