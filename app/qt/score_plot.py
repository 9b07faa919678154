"""The model explorer's score plot (issue 12): the loaded subjects' scores on two chosen modes,
the sliders' position marked and following them, a click on a subject loads it.

Matplotlib (Qt Agg canvas) in the side panel. It binds to :class:`~symfactor_app.state.ViewerState`
only: the subjects' scores are :meth:`ViewerState.subject_scores` (rigid fit onto the model
mean, then projection; SD), the marker is :attr:`ViewerState.scores`. A click on a subject's
point selects that subject and sets the sliders to its scores (clipped to ±k SD), so the model
explorer shows the model's version of it. The marker is blitted over the saved plot at most
every :data:`MARKER_INTERVAL_MS` during a slider drag (a few ms), so the plot does not slow
the 3D view.
"""

from __future__ import annotations

import numpy as np
from matplotlib.backends.backend_qtagg import FigureCanvasQTAgg
from matplotlib.figure import Figure
from PySide6.QtCore import QTimer
from PySide6.QtWidgets import QComboBox, QHBoxLayout, QLabel, QVBoxLayout, QWidget

from ..state import ViewerState

__all__ = ["ScorePlot", "MARKER_INTERVAL_MS"]

MARKER_INTERVAL_MS = 60


class ScorePlot(QWidget):
    """Scatter of the subjects' scores on mode ``x`` against mode ``y`` (SD), with the slider
    position as a red cross."""

    def __init__(self, state: ViewerState, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.state = state
        lay = QVBoxLayout(self)
        lay.setContentsMargins(0, 0, 0, 0)
        row = QHBoxLayout()
        self.x_choice, self.y_choice = QComboBox(), QComboBox()
        row.addWidget(QLabel("Score plot: x"))
        row.addWidget(self.x_choice, 1)
        row.addWidget(QLabel("y"))
        row.addWidget(self.y_choice, 1)
        lay.addLayout(row)
        self.figure = Figure(figsize=(3.6, 2.6), dpi=100, layout="constrained")
        self.canvas = FigureCanvasQTAgg(self.figure)
        self.canvas.setMinimumHeight(200)
        lay.addWidget(self.canvas)
        self.ax = self.figure.add_subplot(111)
        self._points = None
        self._labels: list = []
        self._indices: list[int] = []
        (self._marker,) = self.ax.plot([0.0], [0.0], "x", color="tab:red", ms=11, mew=2.5, zorder=5,
                                       label="sliders", animated=True)
        # the marker is blitted over a saved background: a slider drag redraws it in a few ms,
        # where a full redraw of the figure costs 80-160 ms on a loaded machine
        self._background = None
        self.canvas.mpl_connect("draw_event", self._on_draw)
        self.ax.axhline(0, color="0.8", lw=0.8, zorder=1)
        self.ax.axvline(0, color="0.8", lw=0.8, zorder=1)
        self._stale = True
        self._timer = QTimer(self)
        self._timer.setSingleShot(True)
        self._timer.setInterval(MARKER_INTERVAL_MS)
        self._timer.timeout.connect(self.update_marker)
        self.canvas.mpl_connect("pick_event", self._picked)
        self.x_choice.currentIndexChanged.connect(lambda _: self.refresh())
        self.y_choice.currentIndexChanged.connect(lambda _: self.refresh())
        self._connections = []
        for sig, cb in ((state.events.model, self._model_changed), (state.events.subjects, self._later_refresh),
                        (state.events.n_sliders, self._model_changed), (state.events.scores, self._scores_changed)):
            sig.connect(cb)
            self._connections.append((sig, cb))
        self._model_changed()

    def unbind(self) -> None:
        for sig, cb in self._connections:
            sig.disconnect(cb)
        self._connections.clear()
        self._timer.stop()

    # ---- modes offered
    def _model_changed(self, *_: object) -> None:
        m = self.state.model
        modes = [] if m is None else [(g, i) for g in m.groups for i in range(self.state.slider_count(g))]
        for combo, default in ((self.x_choice, 0), (self.y_choice, 1)):
            old = combo.blockSignals(True)
            combo.clear()
            for g, i in modes:
                combo.addItem(f"{g} {i}", (g, i))
            # default: the first symmetric against the first asymmetric mode
            pick = next((k for k, (g, i) in enumerate(modes) if i == 0 and g == ("asym" if default else "sym")),
                        min(default, len(modes) - 1))
            if modes:
                combo.setCurrentIndex(max(pick, 0))
            combo.blockSignals(old)
        self.refresh()

    def set_modes(self, x: tuple[str, int], y: tuple[str, int]) -> None:
        """Choose the plotted modes, e.g. ``("sym", 0), ("asym", 1)``."""
        for combo, mode in ((self.x_choice, x), (self.y_choice, y)):
            k = next((j for j in range(combo.count()) if tuple(combo.itemData(j)) == tuple(mode)), None)
            if k is None:
                raise KeyError(f"no slider for {mode[0]} mode {mode[1]}")
            combo.setCurrentIndex(k)
        self.refresh()

    def modes(self) -> tuple[tuple[str, int], tuple[str, int]] | None:
        x, y = self.x_choice.currentData(), self.y_choice.currentData()
        return None if x is None or y is None else (tuple(x), tuple(y))

    # ---- drawing
    def _later_refresh(self, *_: object) -> None:
        QTimer.singleShot(0, self.refresh)

    def showEvent(self, event) -> None:  # noqa: N802 (Qt name)
        super().showEvent(event)
        if self._stale:
            self.refresh()

    def refresh(self, force: bool = False) -> None:
        """Redraw the subjects' points and the marker (when shown: projecting the subjects
        costs about 10 ms each, once)."""
        if not (self.isVisible() or force):
            self._stale = True
            return
        self._stale = False
        if self._points is not None:
            self._points.remove()
            self._points = None
        for t in self._labels:
            t.remove()
        self._labels = []
        self._indices = []
        modes = self.modes()
        ax = self.ax
        if modes is None or self.state.model is None:
            ax.set_xlabel("")
            ax.set_ylabel("")
            self._marker.set_visible(False)
            self.canvas.draw_idle()
            return
        (gx, ix), (gy, iy) = modes
        rows = self.state.subject_scores()
        self._indices = [k for k, _ in rows]
        xs = np.array([sc[gx][ix] for _, sc in rows], dtype=float)
        ys = np.array([sc[gy][iy] for _, sc in rows], dtype=float)
        self._points = ax.scatter(xs, ys, s=36, c="tab:blue", picker=6, zorder=3, label="subjects")
        # each point named by its number in the subject list
        self._labels = [ax.annotate(str(k + 1), (x, y), xytext=(4, 3), textcoords="offset points", fontsize=8,
                                    color="0.25") for k, x, y in zip(self._indices, xs, ys, strict=True)]
        ax.set_xlabel(f"{gx} {ix} (SD)")
        ax.set_ylabel(f"{gy} {iy} (SD)")
        k = self.state.k_sd
        # a margin beyond ±k SD: the slider's marker at +k SD was cut in half by the axis
        lim = max(1.08 * k, float(np.max(np.abs(np.r_[xs, ys]))) * 1.1 if xs.size else 1.08 * k)
        ax.set_xlim(-lim, lim)
        ax.set_ylim(-lim, lim)
        self._marker.set_visible(True)
        sc = self.state.scores
        self._marker.set_data([float(sc[gx][ix])], [float(sc[gy][iy])])
        self._background = None
        self.canvas.draw_idle()  # the full draw; _on_draw then blits the marker

    def _scores_changed(self, *_: object) -> None:
        if not self._timer.isActive():
            self._timer.start()

    def _on_draw(self, _event) -> None:
        """After a full draw (refresh, resize): keep the background, put the marker on it."""
        self._background = self.canvas.copy_from_bbox(self.ax.bbox)
        # drawn into the buffer the paint in progress shows; a blit here would repaint the
        # widget inside its own paint event (Qt: "Recursive repaint detected")
        self._blit_marker(show=False)

    def _blit_marker(self, show: bool = True) -> None:
        if self._background is None:
            return
        self.canvas.restore_region(self._background)
        if self._marker.get_visible():
            self.ax.draw_artist(self._marker)
        if show:
            self.canvas.blit(self.ax.bbox)

    def update_marker(self) -> None:
        """Move the red cross to the sliders' scores now (blitted, no full redraw)."""
        if self._stale:
            return
        modes = self.modes()
        if modes is None or self.state.model is None:
            return
        (gx, ix), (gy, iy) = modes
        sc = self.state.scores
        self._marker.set_data([float(sc[gx][ix])], [float(sc[gy][iy])])
        self._blit_marker()

    def marker_position(self) -> tuple[float, float]:
        x, y = self._marker.get_data()
        return float(np.asarray(x)[0]), float(np.asarray(y)[0])

    def point_pixel(self, subject: int) -> tuple[float, float]:
        """Where subject ``subject``'s point is on the canvas, Qt widget pixels (x right, y down)."""
        j = self._indices.index(subject)
        xy = self._points.get_offsets()[j]
        px, py = self.ax.transData.transform(xy)
        ratio = self.canvas.device_pixel_ratio or 1.0
        return px / ratio, self.canvas.height() - py / ratio

    # ---- clicks
    def _picked(self, event) -> None:
        if event.artist is not self._points or not len(event.ind):
            return
        self.load_subject(self._indices[int(event.ind[0])])

    def load_subject(self, index: int) -> None:
        """Select subject ``index`` and set the sliders to its scores (clipped to ±k SD)."""
        scores = dict(self.state.subject_scores()).get(index)
        self.state.selected = index
        if scores is not None:
            self.state.set_scores(scores)
        self.update_marker()
