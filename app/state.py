"""Headless viewer state: what is loaded and what is shown (no Qt, no VTK).

The Qt widgets in :mod:`app.qt` only *bind* to a :class:`ViewerState`: they connect to its
events and write back through its setters. Everything that decides what the viewer shows is
here and in :mod:`app.scene`, so it is tested without a display.

Units: vertices in mm; slider values (``scores``) in standard deviations (SD) of each mode.
"""

from __future__ import annotations

from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator, Mapping

import numpy as np
from numpy.typing import ArrayLike, NDArray

from symfactor_core.alignment import align_to_symmetry_plane, fit_symmetry_plane
from symfactor_core.errors import MeshInputError, ModelFileError, SymfactorError
from symfactor_core.symmetrise import DEFAULT_METHOD, METHOD_LABELS, METHODS, symmetrise
from symfactor_core.topology import SymmetricTopology

__all__ = [
    "Signal",
    "Events",
    "ModeGroup",
    "ViewModel",
    "Subject",
    "SymmetryAnalysis",
    "ViewerState",
    "parse_mode_spec",
    "analyse_subject",
    "fit_plane",
    "rigid_onto",
    "VIEWS",
    "METHODS",
    "METHOD_LABELS",
    "DEFAULT_METHOD",
]

VIEWS = ("contour", "compare", "mode", "correspondence")


# ---------------------------------------------------------------------------- events
class Signal:
    """A list of callbacks called with the new value (a 30-line observer).

    Examples
    --------
    >>> s = Signal(); seen = []
    >>> _ = s.connect(seen.append); s.emit(3); seen
    [3]
    """

    def __init__(self) -> None:
        self._callbacks: list[Callable[..., Any]] = []
        self._blocked = 0

    def connect(self, callback: Callable[..., Any]) -> Callable[..., Any]:
        if callback not in self._callbacks:
            self._callbacks.append(callback)
        return callback

    def disconnect(self, callback: Callable[..., Any] | None = None) -> None:
        """Remove one callback, or all of them when ``callback`` is None."""
        if callback is None:
            self._callbacks.clear()
        elif callback in self._callbacks:
            self._callbacks.remove(callback)

    def emit(self, *args: Any) -> None:
        if self._blocked:
            return
        for cb in list(self._callbacks):
            cb(*args)

    @contextmanager
    def blocked(self) -> Iterator[None]:
        self._blocked += 1
        try:
            yield
        finally:
            self._blocked -= 1

    def __len__(self) -> int:
        return len(self._callbacks)


class Events:
    """A named group of :class:`Signal` (``events.view.connect(cb)``)."""

    def __init__(self, *names: str) -> None:
        self._names = names
        for n in names:
            setattr(self, n, Signal())

    def disconnect_all(self) -> None:
        for n in self._names:
            getattr(self, n).disconnect()

    def n_connections(self) -> int:
        return sum(len(getattr(self, n)) for n in self._names)


# ---------------------------------------------------------------------------- model view
@dataclass(frozen=True, eq=False)
class ModeGroup:
    """One family of modes (symmetric, asymmetric or plain PCA) as the viewer uses it.

    Attributes
    ----------
    name : str
        ``"sym"``, ``"asym"`` or ``"pca"``.
    basis : (k, D) float32
        Unit-norm directions, one per row. ``D = 3M + 2S`` (reduced, expand with the topology)
        when ``reduced`` else ``3N`` (vertex-interleaved).
    std : (k,) float
        Standard deviation of each mode's coefficient, mm (sqrt of the variance lambda).
    ratio : (k,) float
        Share of the variance explained by each mode (0..1).
    reduced : bool
        Whether ``basis`` lives in the reduced space of eq. (1).
    """

    name: str
    basis: NDArray[np.float32]
    std: NDArray[np.float64]
    ratio: NDArray[np.float64]
    reduced: bool

    @property
    def n_modes(self) -> int:
        return int(self.std.size)


@dataclass(eq=False)
class ViewModel:
    """A linear shape model as the viewer needs it: ``x = mean + sum_g basis_g^T (std_g * s_g)``.

    Build one with :meth:`from_model` (a fitted ``SymmetryFactoredModel`` / ``PCAModel``),
    :meth:`from_arrays` or :func:`app.demo.demo_model`.

    Attributes
    ----------
    mean : (N, 3) float64, mm
    faces : (F, 3) int64
    topology : SymmetricTopology or None
    groups : dict[str, ModeGroup]
    mean_reduced : (3M + 2S,) float64 or None
        The symmetric mean in reduced form (symmetry-factored models only).
    """

    name: str
    mean: NDArray[np.float64]
    faces: NDArray[np.int64]
    topology: SymmetricTopology | None
    groups: dict[str, ModeGroup]
    mean_reduced: NDArray[np.float64] | None = None
    path: Path | None = None
    source: Any = field(default=None, repr=False)  # the fitted core model, if any
    _gram: Any = field(default=None, repr=False)

    @property
    def n_vertices(self) -> int:
        return int(self.mean.shape[0])

    # -------------------------------------------------------------- construction
    @classmethod
    def from_arrays(
        cls,
        mean: ArrayLike,
        faces: ArrayLike,
        groups: Mapping[str, tuple[ArrayLike, ArrayLike]],
        topology: SymmetricTopology | None = None,
        mean_reduced: ArrayLike | None = None,
        name: str = "model",
        total_variance: Mapping[str, float] | None = None,
    ) -> "ViewModel":
        """Build from arrays.

        Parameters
        ----------
        mean : (N, 3) float, mm
        faces : (F, 3) int
        groups : mapping name -> (basis (k, D), variance (k,) mm^2)
            Rows of ``basis`` need not be unit norm: they are normalised and their norm folded
            into the SD. A ``"sym"`` group with ``D = 3M + 2S`` is taken as reduced.
        topology : SymmetricTopology, optional
        mean_reduced : (3M + 2S,) float, optional
        """
        mean = np.asarray(mean, dtype=np.float64).reshape(-1, 3)
        n = mean.shape[0]
        out: dict[str, ModeGroup] = {}
        for gname, (basis, var) in groups.items():
            b = np.atleast_2d(np.asarray(basis, dtype=np.float64))
            b = b.reshape(b.shape[0], -1)
            v = np.asarray(var, dtype=np.float64).ravel()
            if b.shape[0] != v.size:
                raise ModelFileError(f"model group {gname!r} has {b.shape[0]} modes but {v.size} variances")
            reduced = topology is not None and b.shape[1] == topology.n_reduced and b.shape[1] != 3 * n
            if not reduced and b.shape[1] != 3 * n:
                raise ModelFileError(
                    f"model group {gname!r} has modes of length {b.shape[1]}; the mean has {n} vertices"
                )
            norms = np.linalg.norm(b, axis=1)
            norms[norms == 0] = 1.0
            std = np.sqrt(np.clip(v, 0, None)) * norms
            order = np.argsort(-std, kind="stable")
            b = (b / norms[:, None])[order]
            std = std[order]
            tot = (total_variance or {}).get(gname) or float(np.sum(std**2)) or 1.0
            out[gname] = ModeGroup(gname, b.astype(np.float32), std, std**2 / tot, reduced)
        mr = None if mean_reduced is None else np.asarray(mean_reduced, dtype=np.float64).ravel()
        return cls(name=name, mean=mean, faces=np.asarray(faces, dtype=np.int64), topology=topology,
                   groups=out, mean_reduced=mr)

    @classmethod
    def from_model(cls, model: Any, topology: SymmetricTopology | None = None,
                   faces: ArrayLike | None = None, name: str = "model") -> "ViewModel":
        """Adapt a fitted ``SymmetryFactoredModel`` or ``PCAModel`` (see docs/architecture.md)."""
        topo = topology or getattr(model, "topology_", None) or getattr(model, "topology", None)
        f = faces if faces is not None else getattr(model, "faces_", None)
        if f is None:
            f = getattr(model, "faces", None)
        if f is None:
            raise ModelFileError(f"model {name!r} has no faces; it cannot be drawn")
        if hasattr(model, "components_sym_"):
            if topo is None:
                raise ModelFileError(f"model {name!r} has no symmetric topology")
            mean_sym = np.asarray(model.mean_sym_, dtype=np.float64)
            mean = topo.expand(mean_sym)
            vm = cls.from_arrays(
                mean, f,
                {"sym": (model.components_sym_, model.variance_sym_),
                 "asym": (model.components_asym_, model.variance_asym_)},
                topology=topo, mean_reduced=mean_sym, name=name)
            vm.source = model
            return vm
        if hasattr(model, "components_") and hasattr(model, "explained_variance_"):
            vm = cls.from_arrays(model.mean_, f, {"pca": (model.components_, model.explained_variance_)},
                                 topology=topo, name=name)
            ratio = getattr(model, "explained_variance_ratio_", None)
            if ratio is not None and np.size(ratio) == vm.groups["pca"].n_modes:
                g = vm.groups["pca"]
                vm.groups["pca"] = ModeGroup(g.name, g.basis, g.std, np.asarray(ratio, float), False)
            vm.source = model
            return vm
        raise ModelFileError(f"{name}: not a fitted PCAModel or SymmetryFactoredModel")

    # -------------------------------------------------------------- shapes
    def shape(self, scores: Mapping[str, ArrayLike] | None = None) -> NDArray[np.float64]:
        """Mesh at the given scores (SD units per group), (N, 3) mm.

        Symmetric (reduced) groups are summed in the reduced space and expanded with the
        topology, so a setting of symmetric modes alone is exactly symmetric.
        """
        if self.mean_reduced is not None and self.topology is not None:
            return self._shape_reduced(scores)
        return self.mean + self.displacement(scores)

    def _weighted(self, g: ModeGroup, s: ArrayLike) -> NDArray[np.float64] | None:
        s = np.asarray(s, dtype=np.float64).ravel()[: g.n_modes]
        nz = np.flatnonzero(s)
        if nz.size == 0:
            return None
        m = int(nz[-1]) + 1
        w = (s[:m] * g.std[:m]).astype(np.float32)
        return (w @ g.basis[:m]).astype(np.float64)

    def _shape_reduced(self, scores: Mapping[str, ArrayLike] | None) -> NDArray[np.float64]:
        red = self.mean_reduced.copy()
        full = np.zeros(3 * self.n_vertices)
        for gname, s in (scores or {}).items():
            g = self.groups.get(gname)
            if g is None:
                continue
            d = self._weighted(g, s)
            if d is None:
                continue
            if g.reduced:
                red += d
            else:
                full += d
        return self.topology.expand(red) + full.reshape(-1, 3)

    def displacement(self, scores: Mapping[str, ArrayLike] | None = None) -> NDArray[np.float64]:
        """Displacement from the mean at the given scores, (N, 3) mm."""
        out = np.zeros(3 * self.n_vertices)
        for gname, s in (scores or {}).items():
            g = self.groups.get(gname)
            if g is None:
                continue
            d = self._weighted(g, s)
            if d is None:
                continue
            out += self.topology.expand(d).ravel() if g.reduced else d
        return out.reshape(-1, 3)

    def full_basis(self, group: str) -> NDArray[np.float64]:
        """(k, 3N) unit directions of ``group`` times 1, in the full vertex-interleaved space."""
        g = self.groups[group]
        b = g.basis.astype(np.float64)
        return self.topology.expand_basis(b) if g.reduced else b

    def project(self, vertices: ArrayLike) -> dict[str, NDArray[np.float64]]:
        """Least-squares scores (SD units) of meshes in the model's frame.

        Parameters
        ----------
        vertices : (K, N, 3) or (N, 3) float, mm

        Returns
        -------
        dict name -> (K, k) float (or (k,) for one mesh)
        """
        v = np.asarray(vertices, dtype=np.float64)
        one = v.ndim == 2
        v = v.reshape(-1, self.n_vertices * 3)
        if self._gram is None:
            names = list(self.groups)
            # float32 products of (k, 3N) bases; the small Gram matrix is solved in float64
            basis = np.concatenate([self.full_basis(n).astype(np.float32) for n in names], axis=0)
            gram = (basis @ basis.T).astype(np.float64)
            sizes = [self.groups[n].n_modes for n in names]
            self._gram = (names, basis, np.linalg.cholesky(gram + 1e-9 * np.eye(len(gram))), sizes)
        names, basis, chol, sizes = self._gram
        rhs = (basis @ (v - self.mean.ravel()).astype(np.float32).T).astype(np.float64)
        import scipy.linalg as sla

        coef = sla.cho_solve((chol, True), rhs).T
        out, start = {}, 0
        for n, k in zip(names, sizes):
            c = coef[:, start:start + k] / self.groups[n].std
            out[n] = c[0] if one else c
            start += k
        return out


def parse_mode_spec(spec: str | None) -> dict[str, dict[int, float]]:
    """Parse ``"sym:0=+3,asym:1=-2"`` into ``{"sym": {0: 3.0}, "asym": {1: -2.0}}``.

    Raises
    ------
    SymfactorError
        On a malformed item, naming it.
    """
    out: dict[str, dict[int, float]] = {}
    if not spec:
        return out
    for item in spec.split(","):
        item = item.strip()
        if not item:
            continue
        try:
            group, rest = item.split(":", 1)
            idx, val = rest.split("=", 1)
            out.setdefault(group.strip(), {})[int(idx)] = float(val)
        except ValueError:
            raise SymfactorError(
                f"mode setting {item!r} is not of the form group:index=value, e.g. sym:0=+3"
            ) from None
    return out


# ---------------------------------------------------------------------------- subjects
@dataclass(eq=False)
class Subject:
    """A loaded mesh. ``topology`` is set when it is in correspondence with the template."""

    name: str
    vertices: NDArray[np.float64]
    faces: NDArray[np.int64]
    path: Path | None = None
    topology: SymmetricTopology | None = None

    @property
    def n_vertices(self) -> int:
        return int(self.vertices.shape[0])


@dataclass(frozen=True, eq=False)
class SymmetryAnalysis:
    """Plane fit + symmetrisation of one subject (all in the plane-aligned frame, mm).

    Attributes
    ----------
    plane_normal : (3,) unit normal of the fitted plane in the subject's own frame
    plane_offset : float, d of ``n . p = d`` (mm)
    plane_point : (3,) a point of the plane (mm)
    rotation, translation : (3, 3), (3,) mapping the subject onto x = 0: ``y = x @ R.T + t``
    aligned : (N, 3) the subject with its plane at x = 0
    symmetrised : (N, 3) exactly symmetric version of ``aligned``
    distance : (N,) per-vertex distance ``|aligned - symmetrised|``, mm
    method : str
    """

    plane_normal: NDArray[np.float64]
    plane_offset: float
    plane_point: NDArray[np.float64]
    rotation: NDArray[np.float64]
    translation: NDArray[np.float64]
    aligned: NDArray[np.float64]
    symmetrised: NDArray[np.float64]
    distance: NDArray[np.float64]
    method: str

    @property
    def mean_distance(self) -> float:
        return float(self.distance.mean())

    @property
    def max_distance(self) -> float:
        return float(self.distance.max())


def fit_plane(vertices: ArrayLike, topology: SymmetricTopology) -> tuple[np.ndarray, float, np.ndarray]:
    """Symmetry plane of §5.2 as (normal (3,), offset d mm, point (3,)).

    ``symfactor_core.alignment.fit_symmetry_plane`` as plain arrays for the scene layer.
    """
    p = fit_symmetry_plane(np.asarray(vertices, dtype=np.float64), topology)
    return np.asarray(p.normal, float), float(p.offset), np.asarray(p.point, float)


def rigid_onto(source: ArrayLike, target: ArrayLike) -> NDArray[np.float64]:
    """``source`` (N, 3) moved by the rigid transform (Kabsch, no scale) closest to ``target``."""
    a = np.asarray(source, dtype=np.float64)
    b = np.asarray(target, dtype=np.float64)
    ca, cb = a.mean(axis=0), b.mean(axis=0)
    u, _, vt = np.linalg.svd((a - ca).T @ (b - cb))
    d = np.sign(np.linalg.det(u @ vt))
    r = u @ np.diag([1.0, 1.0, d]) @ vt  # a @ r maps onto b
    return (a - ca) @ r + cb


def analyse_subject(subject: Subject, method: str = "euclidean") -> SymmetryAnalysis:
    """Fit the plane, align to x = 0 and symmetrise one subject (the compare view's data).

    Raises
    ------
    MeshInputError
        If the subject has no symmetric topology (not in correspondence with the template).
    """
    if subject.topology is None:
        raise MeshInputError(
            "this mesh is not in correspondence with the template (it has "
            f"{subject.n_vertices} vertices), so it has no symmetric partners to compare",
            subject.path or subject.name,
        )
    topo = subject.topology
    aligned, plane, tr = align_to_symmetry_plane(subject.vertices, topo)
    sym = symmetrise(aligned, topo, method=method, faces=subject.faces)
    dist = np.linalg.norm(aligned - sym, axis=1)
    return SymmetryAnalysis(plane.normal, plane.offset, plane.point, tr.rotation, tr.translation,
                            aligned, sym, dist, method)


# ---------------------------------------------------------------------------- viewer state
class ViewerState:
    """Everything the viewer shows, with an event per field.

    Events (each emitted with the new value): ``subjects``, ``selected``, ``model``, ``view``,
    ``method``, ``color_range``, ``scores``, ``selected_mode``, ``k_sd``, ``n_sliders``,
    ``show_plane``, ``show_pairs``, ``show_contour``, ``overlay``, ``recent``, ``analysis``,
    ``error`` (a message for the user).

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
                             "show_pairs", "show_contour", "overlay", "recent", "analysis", "error")
        self.subjects: list[Subject] = []
        self._selected: int | None = None
        self._model: ViewModel | None = None
        self._view = "contour"
        self._method = DEFAULT_METHOD
        self._color_range: tuple[float, float] | None = None
        self._scores: dict[str, NDArray[np.float64]] = {}
        self._selected_mode: tuple[str, int] = ("sym", 0)
        self._k_sd = float(k_sd)
        self._n_sliders = int(n_sliders)
        self._toggles = {"show_plane": True, "show_pairs": False, "show_contour": True, "overlay": False}
        self.n_pairs_shown = 60
        self.recent: list[Path] = []
        self.max_recent = max_recent
        self._analyses: dict[tuple[int, str], SymmetryAnalysis] = {}
        self._subject_scores: dict[int, dict[str, NDArray[np.float64]]] = {}
        from .landmarking import CorrespondenceState

        #: The raw scan being put into correspondence (the "correspondence" view).
        self.correspondence = CorrespondenceState()

    # -------------------------------------------------------------- subjects
    def add_subject(self, subject: Subject, select: bool = True) -> int:
        """Append a subject; give it the model's / first subject's topology if it fits."""
        if subject.topology is None:
            for topo in self._known_topologies():
                if topo.n_vertices == subject.n_vertices:
                    subject.topology = topo
                    break
        self.subjects.append(subject)
        if subject.path is not None:
            self.add_recent(subject.path)
        self.events.subjects.emit(self.subjects)
        if select or self._selected is None:
            self.selected = len(self.subjects) - 1
        return len(self.subjects) - 1

    def _known_topologies(self) -> list[SymmetricTopology]:
        out = []
        if self._model is not None and self._model.topology is not None:
            out.append(self._model.topology)
        out += [s.topology for s in self.subjects if s.topology is not None]
        return out

    def remove_subject(self, index: int) -> None:
        """Remove a subject; the selection moves to its neighbour (None when none is left)."""
        del self.subjects[index]
        self._analyses.clear()
        self._subject_scores.clear()
        old = self._selected
        if not self.subjects:
            self._selected = None
        elif old is not None and (old > index or old >= len(self.subjects)):
            self._selected = old - 1 if old > index else len(self.subjects) - 1
        self.events.subjects.emit(self.subjects)
        if self._selected != old or old == index:
            self.events.selected.emit(self._selected)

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
        p = Path(path)
        self.recent = [p] + [r for r in self.recent if r != p]
        del self.recent[self.max_recent:]
        self.events.recent.emit(self.recent)

    # -------------------------------------------------------------- model
    @property
    def model(self) -> ViewModel | None:
        return self._model

    @model.setter
    def model(self, model: ViewModel | None) -> None:
        self._model = model
        self.correspondence.prior_model = None if model is None else model.source
        self._subject_scores.clear()
        self._scores = {} if model is None else {n: np.zeros(g.n_modes) for n, g in model.groups.items()}
        if model is not None:
            if model.path is not None:
                self.add_recent(model.path)
            for s in self.subjects:
                if s.topology is None and model.topology is not None and s.n_vertices == model.n_vertices:
                    s.topology = model.topology
            if self._selected_mode[0] not in model.groups:
                self._selected_mode = (next(iter(model.groups)), 0)
        self.events.model.emit(model)
        self.events.scores.emit(self.scores)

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
    def color_range(self) -> tuple[float, float] | None:
        """Fixed colour range (lo, hi) in mm shared by every colour map, or None for auto."""
        return self._color_range

    @color_range.setter
    def color_range(self, value: tuple[float, float] | None) -> None:
        if value is not None:
            lo, hi = float(value[0]), float(value[1])
            if not (np.isfinite(lo) and np.isfinite(hi) and hi > lo):
                raise ValueError(f"colour range must have hi > lo, got {value}")
            value = (lo, hi)
        if value != self._color_range:
            self._color_range = value
            self.events.color_range.emit(value)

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
    def analysis(self, index: int | None = None, method: str | None = None,
                 compute: bool = True) -> SymmetryAnalysis | None:
        """Plane fit + symmetrisation of a subject (cached per subject and method)."""
        index = self._selected if index is None else index
        if index is None:
            return None
        key = (index, method or self._method)
        if key not in self._analyses and compute:
            self._analyses[key] = analyse_subject(self.subjects[index], key[1])
        return self._analyses.get(key)

    def store_analysis(self, index: int, result: SymmetryAnalysis) -> None:
        """Put a result computed elsewhere (e.g. in a worker thread) into the cache."""
        self._analyses[(index, result.method)] = result
        self.events.analysis.emit(index)

    def subject_positions(self, group: str | None = None, index: int | None = None) -> list[tuple[str, float]]:
        """Where each loaded subject falls along a mode, SD units (subjects that fit the model).

        Each subject is first moved onto the model mean by the least-squares rigid transform
        (rotation + translation, no scale), then projected onto the modes.
        """
        if self._model is None:
            return []
        g, i = self._selected_mode if group is None else (group, index)
        out = []
        for k, s in enumerate(self.subjects):
            if s.n_vertices != self._model.n_vertices:
                continue
            if k not in self._subject_scores:
                v = rigid_onto(s.vertices, self._model.mean)
                self._subject_scores[k] = self._model.project(v)
            out.append((s.name, float(self._subject_scores[k][g][i])))
        return out

    def report_error(self, message: str) -> None:
        self.events.error.emit(message)
