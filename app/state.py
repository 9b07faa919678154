"""Headless viewer state: what is loaded and what is shown (no Qt, no VTK).

The Qt widgets in :mod:`symfactor_app.qt` only *bind* to a :class:`ViewerState`: they connect
to its events and write back through its setters; what the user's commands do (load,
symmetrise all, build, accept a morph) is in :mod:`symfactor_app.actions`. The state stores
results; it computes only what is cheap (the plane fit of a subject, a few ms, when the subject
is added). The symmetrisation of a subject takes seconds: :meth:`ViewerState.compute_analysis`
runs it (the actions layer calls it, in a worker for the GUI) and :meth:`ViewerState.analysis`
only reads what is stored, which is all the scene layer does.

Units: vertices in mm; slider values (``scores``) in standard deviations (SD) of each mode.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from symfactor_core.alignment import PLANE_METHODS
from symfactor_core.geometry import apply_similarity, similarity_fit
from symfactor_core.methods import DEFAULT_METHOD, METHODS
from symfactor_core.topology import SymmetricTopology

from .clinical import ClinicalState
from .events import Events, next_tick
from .landmarking import CorrespondenceState
from .subjects import Plane, Subject, SymmetryAnalysis, analyse_subject, fit_plane
from .viewmodel import ViewModel

__all__ = ["ViewerState", "DatasetEdit", "MAX_DATASET_UNDO", "VIEWS",
           "RANGE_MODES", "DEFAULT_FIXED_RANGE", "SETTINGS_KEYS", "resolved_path",
           "recent_missing_text", "range_caption", "range_text"]

VIEWS = ("contour", "compare", "mode", "correspondence", "clinical")
#: How the colour maps are scaled: ``"fixed"`` (one range shared by every map) or ``"auto"``
#: (each map from 0 to its own maximum). The model explorer's signed map is drawn over
#: ``(-x, x)``: x the fixed range's larger end, or its own largest value in size.
RANGE_MODES = ("fixed", "auto")
#: The shared range a new session starts with, mm (issue 12: a fixed range is the default, so
#: switching symmetrisation methods does not silently rescale the map).
DEFAULT_FIXED_RANGE = (0.0, 10.0)
#: What is kept between launches (:meth:`ViewerState.settings` / :meth:`ViewerState.restore_settings`).
SETTINGS_KEYS = ("method", "plane_method", "range_mode", "fixed_range", "recent")


#: Dataset edits (accept, remove, build) kept for undo; each holds a subject or a model.
MAX_DATASET_UNDO = 50


@dataclass(eq=False)
class DatasetEdit:
    """One undoable edit of the dataset or the model: accepting a morph, removing a subject,
    building a model (issue 12: undo for more than landmark edits).

    Attributes
    ----------
    label : str
        For the Edit menu, e.g. ``"accept raw scan (morphed)"``, ``"remove demo head 2"``.
    undo, redo : callable () -> str or None
        Reverse / repeat the edit on the state; return None when done, else why it could not
        be (the thing it changed is no longer there).
    tick : int
        When it was made (:func:`symfactor_app.events.next_tick`).
    undone_at : int
        When it was last undone (0: never).
    """

    label: str
    undo: Callable[[], str | None]
    redo: Callable[[], str | None]
    tick: int = field(default_factory=next_tick)
    undone_at: int = 0


def range_caption(mode: str, clim: tuple[float, float]) -> str:
    """What a colour bar's title says about its range: ``"fixed 0.0-10.0"`` for the app-wide
    fixed range (``"fixed ±10.0"`` for a range symmetric about 0, the model explorer's signed
    map), ``"own range"`` when the map scales itself (its tick labels give the ends; the numbers
    stay out of the title so a slider drag keeps the same actors).

    Parameters
    ----------
    mode : {"fixed", "auto"}
    clim : (lo, hi) mm, the range the map is drawn with
    """
    if mode not in RANGE_MODES:
        raise ValueError(f"range mode must be one of {RANGE_MODES}, got {mode!r}")
    return "own range" if mode == "auto" else f"fixed {range_text(clim)}"


def range_text(clim: tuple[float, float]) -> str:
    """A colour range in words, mm without the unit: ``"0.0-10.0"``, or ``"±21.4"`` when it is
    symmetric about 0 (the model explorer's signed map)."""
    return f"±{clim[1]:.1f}" if clim[0] == -clim[1] else f"{clim[0]:.1f}-{clim[1]:.1f}"


def resolved_path(path: str | Path) -> Path:
    """The absolute path of a file (``~`` expanded, links and ``..`` resolved); the file need
    not exist. A relative path is taken from the current working directory."""
    return Path(path).expanduser().resolve()


def recent_missing_text(missing: Sequence[Path]) -> str:
    """The status line for recent files that were not found (see :meth:`ViewerState.restore_recent`)."""
    return (f"{len(missing)} recent file(s) no longer found, removed from the recent list "
            f"(moved, renamed or on a drive that is not connected): {', '.join(str(p) for p in missing)}")


class ViewerState:
    """Everything the viewer shows, with an event per field.

    Events (each emitted with the new value): ``subjects``, ``selected``, ``model``, ``view``,
    ``method``, ``color_range``, ``scores``, ``selected_mode``, ``k_sd``, ``n_sliders``,
    ``show_plane``, ``show_pairs``, ``show_contour``, ``overlay``, ``recent``, ``analysis``,
    ``error`` (a message for the user), ``history`` (no value: what :meth:`undo` / :meth:`redo`
    would do changed).

    Undo / redo (:meth:`undo`, :meth:`redo`) run on one time line over the landmark edits of
    :attr:`correspondence` and this state's dataset edits (:class:`DatasetEdit`: accepting a
    morph, removing a subject, building a model).

    Parameters
    ----------
    n_sliders : int
        Sliders per mode group (the first n symmetric and first n asymmetric modes).
    k_sd : float
        Slider range is ``[-k_sd, +k_sd]`` SD.
    """

    _TOGGLES = ("show_plane", "show_pairs", "show_contour", "overlay")

    def __init__(self, n_sliders: int = 5, k_sd: float = 3.0, max_recent: int = 10) -> None:
        self.events = Events("subjects", "selected", "model", "view", "method", "color_range",
                             "scores", "selected_mode", "k_sd", "n_sliders", "show_plane",
                             "show_pairs", "show_contour", "overlay", "recent", "analysis", "error",
                             "history", "plane_method")
        self.subjects: list[Subject] = []
        self._selected: int | None = None
        self._model: ViewModel | None = None
        self._view = "contour"
        self._method = DEFAULT_METHOD
        self._plane_method = "midpoints"
        self._range_mode = "fixed"
        self._fixed_range: tuple[float, float] = DEFAULT_FIXED_RANGE
        self._scores: dict[str, NDArray[np.float64]] = {}
        self._selected_mode: tuple[str, int] = ("sym", 0)
        self._k_sd = float(k_sd)
        self._n_sliders = int(n_sliders)
        self._toggles = {"show_plane": True, "show_pairs": False, "show_contour": True, "overlay": False}
        self.n_pairs_shown = 60
        self.recent: list[Path] = []
        self.max_recent = max_recent
        self._analyses: dict[tuple[int, str], SymmetryAnalysis] = {}
        self._planes: dict[int, Plane] = {}
        self._subject_scores: dict[int, dict[str, NDArray[np.float64]]] = {}
        #: The raw scan being put into correspondence (the "correspondence" view).
        self.correspondence = CorrespondenceState()
        #: The clinical assessment shown in the "clinical" view.
        self.clinical = ClinicalState()
        self._model_unsaved = False
        self._unsaved_morphs: list[Subject] = []  # accepted morphs (by identity) not written to a file
        self._undo: list[DatasetEdit] = []
        self._redo: list[DatasetEdit] = []
        #: The session file last saved or opened (:mod:`symfactor_app.session`), or None.
        self.session_path: Path | None = None
        self._session_mark: tuple | None = None  # the state's fingerprint when it was saved

    # -------------------------------------------------------------- subjects
    def add_subject(self, subject: Subject, select: bool = True) -> int:
        """Append a subject; one without a topology gets the model's / a loaded subject's topology
        of its vertex count. The caller's ``subject`` is not changed (a copy gets the topology).

        A subject read from a file that is already open (:meth:`index_of_file`) is not added
        again: the one loaded is kept and selected.

        Returns
        -------
        int
            Index of the new subject, or of the one already loaded from the same file.
        """
        if subject.path is not None:
            existing = self.index_of_file(subject.path)
            if existing is not None:
                self.selected = existing
                return existing
        if subject.topology is None:
            topo = self.topology_for(subject.n_vertices)
            if topo is not None:
                subject = replace(subject, topology=topo)
        self.subjects.append(subject)
        self._store_plane(len(self.subjects) - 1)
        if subject.path is not None:
            self.add_recent(subject.path)
        self.events.subjects.emit(self.subjects)
        if select or self._selected is None:
            self.selected = len(self.subjects) - 1
        return len(self.subjects) - 1

    def index_of_file(self, path: str | Path) -> int | None:
        """Index of the subject read from ``path`` (compared as resolved absolute paths), or None."""
        target = resolved_path(path)
        return next((k for k, s in enumerate(self.subjects)
                     if s.path is not None and resolved_path(s.path) == target), None)

    def index_of_mesh(self, vertices: ArrayLike, faces: ArrayLike) -> int | None:
        """Index of a subject with exactly these vertices (mm) and faces, or None."""
        v, f = np.asarray(vertices), np.asarray(faces)
        return next((k for k, s in enumerate(self.subjects)
                     if np.array_equal(s.vertices, v) and np.array_equal(s.faces, f)), None)

    def accepted_morph_index(self) -> int | None:
        """Index of the subject that is the current morph result (already accepted), or None."""
        result = self.correspondence.result
        if result is None:
            return None
        return self.index_of_mesh(result.vertices, self.correspondence.template.faces)

    @property
    def can_accept_morph(self) -> bool:
        """There is a morph result and it is not yet a subject ("Accept into dataset" enabled)."""
        return self.correspondence.result is not None and self.accepted_morph_index() is None

    def topology_for(self, n_vertices: int) -> SymmetricTopology | None:
        """The model's or a loaded subject's topology with ``n_vertices`` vertices, or None."""
        return next((t for t in self._known_topologies() if t.n_vertices == n_vertices), None)

    def _store_plane(self, index: int) -> None:
        """The plane fit of a subject with a topology (about 10 ms for 11k vertices)."""
        s = self.subjects[index]
        if s.topology is not None:
            self._planes[index] = fit_plane(s.vertices, s.topology, self._plane_method)

    def plane(self, index: int | None = None) -> Plane | None:
        """The stored symmetry plane of a subject (default: the selected one), from its analysis
        if there is one, else from its plane fit; None without a topology."""
        index = self._selected if index is None else index
        if index is None:
            return None
        a = self.analysis(index)
        if a is not None:
            return a.plane_normal, a.plane_offset, a.plane_point
        return self._planes.get(index)

    def _known_topologies(self) -> list[SymmetricTopology]:
        out = []
        if self._model is not None and self._model.topology is not None:
            out.append(self._model.topology)
        out += [s.topology for s in self.subjects if s.topology is not None]
        return out

    def remove_subject(self, index: int, record: bool = True) -> None:
        """Remove a subject; the selection moves to its neighbour (None when none is left).

        With ``record`` the removal can be undone (:meth:`undo`: the subject comes back at its
        place, with its stored symmetrisations and its unsaved-morph mark, and selected if it was)."""
        subject = self.subjects[index]
        morph = any(m is subject for m in self._unsaved_morphs)
        kept = {m: a for (k, m), a in self._analyses.items() if k == index}
        was_selected = self._selected == index
        self._remove_at(index)
        if record:
            def undo() -> str | None:
                at = self.insert_subject(index, subject, morph, kept)
                if was_selected:
                    self.selected = at
                return None

            def redo() -> str | None:
                at = self._index_of(subject)
                if at is None:
                    return f"{subject.name} is no longer loaded"
                self._remove_at(at)
                return None

            self.record_edit(f"remove {subject.name}", undo, redo)

    def _remove_at(self, index: int) -> None:
        removed = self.subjects.pop(index)
        self._unsaved_morphs = [m for m in self._unsaved_morphs if m is not removed]
        self._analyses = {(k - (k > index), m): a for (k, m), a in self._analyses.items() if k != index}
        self._planes = {k - (k > index): p for k, p in self._planes.items() if k != index}
        self._subject_scores.clear()
        old = self._selected
        if not self.subjects:
            self._selected = None
        elif old is not None and (old > index or old >= len(self.subjects)):
            self._selected = old - 1 if old > index else len(self.subjects) - 1
        self.events.subjects.emit(self.subjects)
        if self._selected != old or old == index:
            self.events.selected.emit(self._selected)

    def insert_subject(self, index: int, subject: Subject, morph: bool = False,
                        analyses: Mapping[str, SymmetryAnalysis] | None = None) -> int:
        """Put ``subject`` back at ``index`` (at the end when fewer are loaded); the selection
        stays on the subject it was on."""
        index = min(index, len(self.subjects))
        self.subjects.insert(index, subject)
        self._analyses = {(k + (k >= index), m): a for (k, m), a in self._analyses.items()}
        self._analyses.update({(index, m): a for m, a in (analyses or {}).items()})
        self._planes = {k + (k >= index): p for k, p in self._planes.items()}
        self._store_plane(index)
        self._subject_scores.clear()
        if morph and not any(m is subject for m in self._unsaved_morphs):
            self._unsaved_morphs.append(subject)
        self.events.subjects.emit(self.subjects)
        if self._selected is None:
            self.selected = index
        elif self._selected >= index:
            self._selected += 1
            self.events.selected.emit(self._selected)
        return index

    def _index_of(self, subject: Subject) -> int | None:
        return next((k for k, s in enumerate(self.subjects) if s is subject), None)

    # -------------------------------------------------------------- undo / redo (one time line)
    def record_edit(self, label: str, undo: Callable[[], str | None], redo: Callable[[], str | None]) -> None:
        """Push a dataset edit just made; what could be redone (landmark edits too) is dropped."""
        self._undo.append(DatasetEdit(label, undo, redo))
        del self._undo[:-MAX_DATASET_UNDO]
        self._redo.clear()
        self.correspondence.drop_redo()
        self.events.history.emit()

    def _drop_stale_redo(self) -> None:
        """A landmark edit made after a dataset undo drops the dataset redo list (checked when
        asked, so the state needs no connection to its own events)."""
        tick = self.correspondence.latest_tick
        if self._redo and tick is not None and tick > max(e.undone_at for e in self._redo):
            self._redo.clear()

    def clear_history(self) -> None:
        """Forget every undoable edit (a session was opened or closed)."""
        self._undo.clear()
        self._redo.clear()
        self.correspondence._clear_history()
        self.events.history.emit()

    def _next_is_landmarks(self, redo: bool) -> bool | None:
        """Whether the next undo (redo) is a landmark edit (True), a dataset edit (False) or
        there is none (None): the most recent edit (the most recently undone one)."""
        cs = self.correspondence
        if redo:
            self._drop_stale_redo()
            lm, ds = cs.redo_tick, (self._redo[-1].undone_at if self._redo else None)
        else:
            lm, ds = cs.undo_tick, (self._undo[-1].tick if self._undo else None)
        if lm is None and ds is None:
            return None
        return ds is None or (lm is not None and lm > ds)

    @property
    def undo_label(self) -> str | None:
        """What :meth:`undo` would undo (``"delete lm05 (landmarks)"``, ``"accept ..."``), or None."""
        which = self._next_is_landmarks(False)
        if which is None:
            return None
        return f"{self.correspondence.undo_label} (landmarks)" if which else self._undo[-1].label

    @property
    def redo_label(self) -> str | None:
        """What :meth:`redo` would redo, or None."""
        which = self._next_is_landmarks(True)
        if which is None:
            return None
        return f"{self.correspondence.redo_label} (landmarks)" if which else self._redo[-1].label

    def undo(self) -> str | None:
        """Undo the most recent edit (landmarks, accept, remove or build).

        Returns
        -------
        str or None
            What was undone (:attr:`undo_label`), with why not when it could not be (the edit
            is then dropped); None when there is nothing to undo.
        """
        which = self._next_is_landmarks(False)
        if which is None:
            return None
        if which:
            label = self.correspondence.undo()
            return None if label is None else f"{label} (landmarks)"
        edit = self._undo.pop()
        problem = edit.undo()
        if problem is None:
            edit.undone_at = next_tick()
            self._redo.append(edit)
        self.events.history.emit()
        return edit.label if problem is None else f"{edit.label}: not undone, {problem}"

    def redo(self) -> str | None:
        """Redo the most recently undone edit; returns its label (see :meth:`undo`) or None."""
        which = self._next_is_landmarks(True)
        if which is None:
            return None
        if which:
            label = self.correspondence.redo()
            return None if label is None else f"{label} (landmarks)"
        edit = self._redo.pop()
        problem = edit.redo()
        if problem is None:
            edit.tick = next_tick()
            self._undo.append(edit)
        self.events.history.emit()
        return edit.label if problem is None else f"{edit.label}: not redone, {problem}"

    def replace_model(self, model: ViewModel | None, scores: Mapping[str, NDArray[np.float64]] | None = None,
                      unsaved: bool = False) -> None:
        """Show ``model`` with the given slider scores (SD; default zero) and unsaved mark (undo of a build)."""
        self.model = model
        self._model_unsaved = unsaved and model is not None
        if scores:
            self.set_scores({g: v for g, v in scores.items() if g in self._scores})

    @property
    def selected(self) -> int | None:
        return self._selected

    @selected.setter
    def selected(self, index: int | None) -> None:
        if index is not None and not 0 <= index < len(self.subjects):
            raise IndexError(f"no subject {index}; {len(self.subjects)} loaded")
        if index != self._selected:
            self._selected = index
            self.events.selected.emit(index)

    @property
    def subject(self) -> Subject | None:
        return None if self._selected is None else self.subjects[self._selected]

    def add_recent(self, path: str | Path) -> None:
        """Put a file first in the recent files, as its resolved absolute path (once)."""
        p = resolved_path(path)
        self.recent = ([p] + [r for r in self.recent if r != p])[: self.max_recent]
        self.events.recent.emit(self.recent)

    def restore_recent(self, saved: Iterable[str | Path]) -> list[Path]:
        """Replace the recent files by a saved list (most recent first), e.g. from the settings.

        Entries are resolved to absolute paths (a relative one, from older settings, from the
        current working directory); files that no longer exist are left out of the list and
        returned so the caller can name them.

        Returns
        -------
        list of Path
            The saved files that were not found (absolute paths), in the saved order.
        """
        found: list[Path] = []
        missing: list[Path] = []
        for entry in saved:
            p = resolved_path(entry)
            if p in found or p in missing:
                continue
            (found if p.exists() else missing).append(p)
        self.recent = found[: self.max_recent]
        self.events.recent.emit(self.recent)
        return missing

    # -------------------------------------------------------------- settings kept between launches
    def settings(self) -> dict[str, Any]:
        """The choices kept between launches (:data:`SETTINGS_KEYS`), as plain values a settings
        store can hold: ``method`` (str), ``plane_method`` (str), ``range_mode`` (str), ``fixed_range`` ([lo, hi] mm,
        floats), ``recent`` (absolute paths as str, most recent first)."""
        lo, hi = self._fixed_range
        return {"method": self._method, "plane_method": self._plane_method, "range_mode": self._range_mode,
                "fixed_range": [lo, hi], "recent": [str(p) for p in self.recent]}

    def restore_settings(self, saved: Mapping[str, Any]) -> list[str]:
        """Apply settings saved by an earlier launch (:meth:`settings`); absent keys keep the
        defaults. Values as a settings store gives them back are accepted (numbers as strings,
        a one-item list as a plain string).

        Returns
        -------
        list of str
            One message per value that was not used (unknown method, malformed range) and for
            recent files that no longer exist (:func:`recent_missing_text`); empty when all
            was restored.
        """
        problems: list[str] = []
        if saved.get("method") is not None:
            try:
                self.method = str(saved["method"])
            except ValueError:
                problems.append(f"saved method {saved['method']!r} is not one of {', '.join(METHODS)}; "
                                f"using {self._method}")
        if saved.get("plane_method") is not None:
            try:
                self.plane_method = str(saved["plane_method"])
            except ValueError:
                problems.append(f"saved plane fit {saved['plane_method']!r} is not one of {', '.join(PLANE_METHODS)}; "
                                f"using {self._plane_method}")
        if saved.get("fixed_range") is not None:
            rng = saved["fixed_range"]
            try:
                if isinstance(rng, str):
                    rng = rng.replace(",", " ").split()
                lo, hi = (float(x) for x in rng)
                self.fixed_range = (lo, hi)
            except (TypeError, ValueError):
                problems.append(f"saved colour range {rng!r} is not two numbers lo < hi; "
                                f"using {self._fixed_range[0]:g}-{self._fixed_range[1]:g} mm")
        if saved.get("range_mode") is not None:
            try:
                self.range_mode = str(saved["range_mode"])
            except ValueError:
                problems.append(f"saved colour range mode {saved['range_mode']!r} is not one of "
                                f"{', '.join(RANGE_MODES)}; using {self._range_mode}")
        if saved.get("recent") is not None:
            recent = saved["recent"]
            recent = [recent] if isinstance(recent, str | Path) else list(recent)
            missing = self.restore_recent(recent)
            if missing:
                problems.append(recent_missing_text(missing))
        return problems

    # -------------------------------------------------------------- model
    @property
    def model(self) -> ViewModel | None:
        return self._model

    @model.setter
    def model(self, model: ViewModel | None) -> None:
        self._model = model
        self._model_unsaved = False
        self.correspondence.prior_model = None if model is None else model.source
        self._subject_scores.clear()
        self._scores = {} if model is None else {n: np.zeros(g.n_modes) for n, g in model.groups.items()}
        if model is not None:
            if model.path is not None:
                self.add_recent(model.path)
            for k, s in enumerate(self.subjects):
                if s.topology is None and model.topology is not None and s.n_vertices == model.n_vertices:
                    self._replace_subject(k, replace(s, topology=model.topology))  # callers' subjects stay
                    self._store_plane(k)
            if self._selected_mode[0] not in model.groups:
                self._selected_mode = (next(iter(model.groups)), 0)
        self.events.model.emit(model)
        self.events.scores.emit(self.scores)

    # -------------------------------------------------------------- unsaved work
    def _replace_subject(self, index: int, subject: Subject) -> None:
        """Put ``subject`` in place of subject ``index``, keeping its unsaved-morph mark."""
        old = self.subjects[index]
        self.subjects[index] = subject
        self._unsaved_morphs = [subject if m is old else m for m in self._unsaved_morphs]

    @property
    def model_unsaved(self) -> bool:
        """The current model was built in this session and is in no file."""
        return self._model_unsaved and self._model is not None

    def mark_model_built(self) -> None:
        """The current model was built in this session and is in no file yet (see :meth:`unsaved_work`)."""
        self._model_unsaved = self._model is not None

    def mark_model_saved(self, path: str | Path) -> None:
        """The current model was written to ``path`` (added to the recent files)."""
        self._model_unsaved = False
        self.add_recent(path)

    def mark_morph_accepted(self, index: int) -> None:
        """Subject ``index`` is a morph accepted into the dataset, in no file yet."""
        s = self.subjects[index]
        if not any(m is s for m in self._unsaved_morphs):
            self._unsaved_morphs.append(s)

    def mark_mesh_saved(self, vertices: ArrayLike, faces: ArrayLike) -> None:
        """A mesh was written to a file: an accepted morph with exactly these vertices (mm) and
        faces no longer counts as unsaved."""
        v, f = np.asarray(vertices), np.asarray(faces)
        self._unsaved_morphs = [m for m in self._unsaved_morphs
                                if not (np.array_equal(m.vertices, v) and np.array_equal(m.faces, f))]

    def _fingerprint(self) -> tuple:
        """What a session keeps of the work, cheaply compared: the subjects and model (by
        identity), sliders, method, plane fit, colour range, raw scan, landmarks and morph."""
        cs = self.correspondence
        return (tuple(id(s) for s in self.subjects), id(self._model),
                tuple((g, v.tobytes()) for g, v in self._scores.items()), self._method, self._plane_method,
                self.color_range, id(cs.scan), tuple((n, p.tobytes()) for n, p in cs.landmarks.items()),
                id(cs.result))

    def mark_session_saved(self, path: str | Path) -> None:
        """The state was just written to (or read from) the session file ``path``: nothing in it
        is unsaved any more (the built model and the accepted morphs are in the session)."""
        self.session_path = resolved_path(path)
        self._session_mark = self._fingerprint()
        self._model_unsaved = False
        self._unsaved_morphs = []

    def close_session(self) -> None:
        """Drop everything loaded (subjects, model, raw scan, landmarks, undo history)."""
        while self.subjects:
            self._remove_at(len(self.subjects) - 1)
        self.model = None
        self.correspondence.reset()
        self._unsaved_morphs = []
        self.session_path = None
        self._session_mark = None
        self.clear_history()

    def unsaved_work(self) -> list[str]:
        """What quitting now would lose, one line per item (empty when nothing would be lost).

        A model built in this session and not saved, and morphs accepted into the dataset (still
        loaded) and not exported. A model opened from a file or the demo model is not listed.
        With a session file open (:attr:`session_path`), also changes made since it was saved
        or opened (subjects, model, sliders, method, colour range, the raw scan, landmarks, morph).
        """
        out = []
        if self.session_path is not None and self._fingerprint() != self._session_mark:
            out.append(f"changes since the session {self.session_path.name} was saved")
        if self._model_unsaved and self._model is not None:
            out.append(f"the model built in this session ({self._model.name}), not saved")
        for k, s in enumerate(self.subjects):
            if any(m is s for m in self._unsaved_morphs):
                out.append(f"the morph accepted as subject {k + 1} ({s.name}), not exported")
        return out

    # -------------------------------------------------------------- simple fields
    @property
    def view(self) -> str:
        return self._view

    @view.setter
    def view(self, view: str) -> None:
        if view not in VIEWS:
            raise ValueError(f"view must be one of {VIEWS}, got {view!r}")
        if view != self._view:
            self._view = view
            self.events.view.emit(view)

    @property
    def method(self) -> str:
        return self._method

    @method.setter
    def method(self, method: str) -> None:
        if method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {method!r}")
        if method != self._method:
            self._method = method
            self.events.method.emit(method)

    @property
    def plane_method(self) -> str:
        """How symmetry planes are fitted (``symfactor_core.alignment.PLANE_METHODS``:
        ``"midpoints"``, the paper's recipe and the default; ``"eq3"``, the minimiser of eq. (3);
        ``"robust"``, eq. (3) with reweighted pairs (Welsch weights), for heads with a local deformity).
        Used by the symmetry view's plane and every symmetrisation; changing it refits the stored
        planes (milliseconds each) and keeps the analyses of each method apart."""
        return self._plane_method

    @plane_method.setter
    def plane_method(self, method: str) -> None:
        if method not in PLANE_METHODS:
            raise ValueError(f"plane method must be one of {PLANE_METHODS}, got {method!r}")
        if method != self._plane_method:
            self._plane_method = method
            for k in range(len(self.subjects)):
                self._store_plane(k)
            self.events.plane_method.emit(method)

    # -------------------------------------------------------------- colour range (app-wide)
    @property
    def color_range(self) -> tuple[float, float] | None:
        """The colour range (lo, hi) in mm every colour map is drawn with, or None when each map
        scales itself (:attr:`range_mode` ``"auto"``).

        Setting a range makes it the fixed range and the mode ``"fixed"``; setting None makes the
        mode ``"auto"`` and keeps the fixed range for later. One ``color_range`` event (with
        the new value) per change.
        """
        return self._fixed_range if self._range_mode == "fixed" else None

    @color_range.setter
    def color_range(self, value: tuple[float, float] | None) -> None:
        if value is None:
            self.range_mode = "auto"
            return
        old = self.color_range
        self._fixed_range = self._checked_range(value)
        self._range_mode = "fixed"
        if self.color_range != old:
            self.events.color_range.emit(self.color_range)

    @staticmethod
    def _checked_range(value: tuple[float, float]) -> tuple[float, float]:
        lo, hi = float(value[0]), float(value[1])
        if not (np.isfinite(lo) and np.isfinite(hi) and hi > lo):
            raise ValueError(f"colour range must have hi > lo, got {value}")
        return lo, hi

    @property
    def range_mode(self) -> str:
        """``"fixed"`` (default: every map uses :attr:`fixed_range`) or ``"auto"`` (each map from
        0 to its own maximum; the model explorer's signed map from -x to x, see
        :data:`RANGE_MODES`)."""
        return self._range_mode

    @range_mode.setter
    def range_mode(self, mode: str) -> None:
        if mode not in RANGE_MODES:
            raise ValueError(f"range mode must be one of {RANGE_MODES}, got {mode!r}")
        if mode != self._range_mode:
            self._range_mode = mode
            self.events.color_range.emit(self.color_range)

    @property
    def fixed_range(self) -> tuple[float, float]:
        """The shared range (lo, hi) mm, kept also while :attr:`range_mode` is ``"auto"``."""
        return self._fixed_range

    @fixed_range.setter
    def fixed_range(self, value: tuple[float, float]) -> None:
        """Change the shared range without changing :attr:`range_mode`."""
        value = self._checked_range(value)
        if value != self._fixed_range:
            self._fixed_range = value
            if self._range_mode == "fixed":
                self.events.color_range.emit(self.color_range)

    @property
    def k_sd(self) -> float:
        return self._k_sd

    @k_sd.setter
    def k_sd(self, k: float) -> None:
        k = float(k)
        if not k > 0:
            raise ValueError(f"k SD must be positive, got {k}")
        if k != self._k_sd:
            self._k_sd = k
            self.events.k_sd.emit(k)
            changed = False
            for s in self._scores.values():
                c = np.clip(s, -k, k)
                changed |= not np.array_equal(c, s)
                s[:] = c
            if changed:
                self.events.scores.emit(self.scores)

    @property
    def n_sliders(self) -> int:
        return self._n_sliders

    @n_sliders.setter
    def n_sliders(self, n: int) -> None:
        n = int(n)
        if n < 1:
            raise ValueError("at least one slider per group")
        if n != self._n_sliders:
            self._n_sliders = n
            self.events.n_sliders.emit(n)

    def slider_count(self, group: str) -> int:
        if self._model is None or group not in self._model.groups:
            return 0
        return min(self._n_sliders, self._model.groups[group].n_modes)

    def toggle(self, name: str) -> bool:
        return self._toggles[name]

    def set_toggle(self, name: str, value: bool) -> None:
        if name not in self._toggles:
            raise KeyError(name)
        if bool(value) != self._toggles[name]:
            self._toggles[name] = bool(value)
            getattr(self.events, name).emit(bool(value))

    show_plane = property(lambda self: self._toggles["show_plane"], lambda self, v: self.set_toggle("show_plane", v))
    show_pairs = property(lambda self: self._toggles["show_pairs"], lambda self, v: self.set_toggle("show_pairs", v))
    show_contour = property(lambda self: self._toggles["show_contour"], lambda self, v: self.set_toggle("show_contour", v))
    overlay = property(lambda self: self._toggles["overlay"], lambda self, v: self.set_toggle("overlay", v))

    # -------------------------------------------------------------- scores
    @property
    def scores(self) -> dict[str, NDArray[np.float64]]:
        """Copy of the current score vectors, SD units, one (k,) array per group."""
        return {n: s.copy() for n, s in self._scores.items()}

    def score(self, group: str, index: int) -> float:
        return float(self._scores[group][index])

    def set_score(self, group: str, index: int, value: float) -> None:
        """Set one slider (SD units), clipped to ``[-k_sd, k_sd]``."""
        if group not in self._scores:
            raise KeyError(f"the model has no {group!r} modes")
        v = float(np.clip(value, -self._k_sd, self._k_sd))
        if self._scores[group][index] != v:
            self._scores[group][index] = v
            self.events.scores.emit(self.scores)

    def set_scores(self, scores: Mapping[str, Mapping[int, float] | ArrayLike]) -> None:
        """Set several modes at once (others keep their values); one ``scores`` event."""
        for g, vals in scores.items():
            if g not in self._scores:
                raise KeyError(f"the model has no {g!r} modes")
            items = vals.items() if isinstance(vals, Mapping) else enumerate(np.asarray(vals, float).ravel())
            for i, v in items:
                if not 0 <= int(i) < self._scores[g].size:
                    raise IndexError(f"{g} mode {i} does not exist ({self._scores[g].size} modes)")
                self._scores[g][int(i)] = float(np.clip(v, -self._k_sd, self._k_sd))
        self.events.scores.emit(self.scores)

    def reset_scores(self) -> None:
        for s in self._scores.values():
            s[:] = 0.0
        self.events.scores.emit(self.scores)

    def random_scores(self, rng: np.random.Generator | int | None = None) -> None:
        """Draw N(0, 1) scores for every slider mode (clipped to ±k SD), zero for the rest."""
        rng = np.random.default_rng(rng)
        for g, s in self._scores.items():
            s[:] = 0.0
            n = self.slider_count(g)
            s[:n] = np.clip(rng.standard_normal(n), -self._k_sd, self._k_sd)
        self.events.scores.emit(self.scores)

    @property
    def selected_mode(self) -> tuple[str, int]:
        return self._selected_mode

    @selected_mode.setter
    def selected_mode(self, value: tuple[str, int]) -> None:
        g, i = value[0], int(value[1])
        if self._model is not None and (g not in self._model.groups or not 0 <= i < self._model.groups[g].n_modes):
            raise IndexError(f"the model has no {g} mode {i}")
        if (g, i) != self._selected_mode:
            self._selected_mode = (g, i)
            self.events.selected_mode.emit((g, i))

    def model_shape(self) -> NDArray[np.float64] | None:
        """The model mesh at the current scores, (N, 3) mm."""
        return None if self._model is None else self._model.shape(self._scores)

    # -------------------------------------------------------------- analyses
    def analysis(self, index: int | None = None, method: str | None = None) -> SymmetryAnalysis | None:
        """The stored plane fit + symmetrisation of a subject (default: the selected one, the
        current method; always the current :attr:`plane_method`), or None when it has not been computed. Never computes (see
        :meth:`compute_analysis`)."""
        index = self._selected if index is None else index
        if index is None:
            return None
        return self._analyses.get((index, (method or self._method, self._plane_method)))

    def compute_analysis(self, index: int | None = None, method: str | None = None) -> SymmetryAnalysis | None:
        """Compute (seconds for the Laplacian methods), store and return a subject's analysis;
        the stored one if there is one. None when no subject is selected.

        Raises
        ------
        MeshInputError
            If the subject has no symmetric topology.
        """
        index = self._selected if index is None else index
        if index is None:
            return None
        method = method or self._method
        a = self.analysis(index, method)
        if a is None:
            a = analyse_subject(self.subjects[index], method, self._plane_method)
            self.store_analysis(index, a)
        return a

    def store_analysis(self, index: int, result: SymmetryAnalysis) -> None:
        """Put a result computed elsewhere (e.g. in a worker thread) into the cache."""
        self._analyses[(index, (result.method, result.plane_method))] = result
        self.events.analysis.emit(index)

    def subject_scores(self) -> list[tuple[int, dict[str, NDArray[np.float64]]]]:
        """(index, scores) of each loaded subject with the model's vertex count: its score
        vectors (SD, one (k,) array per group) after the least-squares rigid transform
        (rotation + translation, no scale) onto the model mean. Computed once per subject and
        model (about 10 ms each for 11k vertices)."""
        if self._model is None:
            return []
        out = []
        for k, s in enumerate(self.subjects):
            if s.n_vertices != self._model.n_vertices:
                continue
            if k not in self._subject_scores:
                sc, r, t = similarity_fit(s.vertices, self._model.mean, scale=False)  # rigid, no scale
                self._subject_scores[k] = self._model.project(apply_similarity(s.vertices, sc, r, t))
            out.append((k, self._subject_scores[k]))
        return out

    def subject_positions(self, group: str | None = None, index: int | None = None) -> list[tuple[str, float]]:
        """Where each loaded subject falls along a mode, SD units (subjects that fit the model).

        Each subject is first moved onto the model mean by the least-squares rigid transform
        (rotation + translation, no scale), then projected onto the modes.
        """
        g, i = self._selected_mode if group is None else (group, index)
        return [(self.subjects[k].name, float(sc[g][i])) for k, sc in self.subject_scores()]

    def report_error(self, message: str) -> None:
        self.events.error.emit(message)
