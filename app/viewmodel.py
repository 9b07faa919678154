"""The shape model as the viewer draws it: :class:`ViewModel`, :class:`ModeGroup`, :func:`parse_mode_spec`.

Shapes and scores of a fitted core model (``SymmetryFactoredModel`` / ``PCAModel``, the
``source`` of a :class:`ViewModel`) come from the core model's own API:
``inverse_transform`` (the factored model's scores are ``[b_sym, b_asym]`` concatenated) for
shapes and ``transform`` for where a subject falls along a mode. Drawing a slider move uses
:meth:`ViewModel.fast_shape` instead (float32, only the modes set: 0.8 ms against 40 ms for
``inverse_transform`` on a 100 + 100-mode model; see there). A
:class:`ViewModel` built from plain arrays (:meth:`ViewModel.from_arrays`: tests, arrays
without a core model object) has no core model to ask, so the two small functions it needs
(:func:`shape_from_groups`, the least-squares :func:`project_onto_groups`) stay here.

No Qt, no VTK; imports nothing of the app above it (layers: :mod:`symfactor_app`).
Units: vertices in mm; scores in standard deviations (SD) of each mode.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from symfactor_core import geometry
from symfactor_core.errors import ModelFileError, SymfactorError
from symfactor_core.topology import SymmetricTopology

__all__ = ["ModeGroup", "ViewModel", "parse_mode_spec", "shape_from_groups", "project_onto_groups",
           "mode_label", "mode_tooltip", "group_share", "variance_summary"]

#: The order of the groups in a core model's combined scores (``inverse_transform``/``transform``).
SOURCE_GROUPS = {"factored": ("sym", "asym"), "pca": ("pca",)}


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
        Share of the group's variance explained by each mode (0..1).
    reduced : bool
        Whether ``basis`` lives in the reduced space of eq. (1).
    share : (k,) float or None
        Share of the model's *total* variance (all groups, full vertex space) explained by each
        mode (0..1); None when unknown.
    """

    name: str
    basis: NDArray[np.float32]
    std: NDArray[np.float64]
    ratio: NDArray[np.float64]
    reduced: bool
    share: NDArray[np.float64] | None = None

    @property
    def n_modes(self) -> int:
        return int(self.std.size)


@dataclass(eq=False)
class ViewModel:
    """A linear shape model as the viewer needs it: ``x = mean + sum_g basis_g^T (std_g * s_g)``.

    Build one with :meth:`from_model` (a fitted ``SymmetryFactoredModel`` / ``PCAModel``),
    :meth:`from_arrays` or :func:`symfactor_app.demo.demo_model`.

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
    #: Whether the groups' modes are the source's rows in order (then shapes and scores come
    #: from ``source``); set by :meth:`from_model`.
    source_in_order: bool = field(default=False, repr=False)
    _gram: Any = field(default=None, repr=False)  # project_onto_groups' cached Gram factor
    _mean_normals: Any = field(default=None, repr=False)  # mean_normals(), computed once
    _faces_outward: bool | None = field(default=None, repr=False)  # faces_point_outward(), with it

    @property
    def n_vertices(self) -> int:
        return int(self.mean.shape[0])

    def mean_normals(self) -> NDArray[np.float64]:
        """(N, 3) unit outward vertex normals of the mean (as ``geometry.outward_normals``), computed
        on first use and kept (the model explorer's signed map uses them every frame)."""
        if self._mean_normals is None:
            n = geometry.vertex_normals(self.mean, self.faces)
            self._faces_outward = geometry.points_outward(self.mean, n)
            self._mean_normals = n if self._faces_outward else -n
        return self._mean_normals

    def faces_point_outward(self) -> bool:
        """Whether the faces are wound so that their normals point out of the head (at the mean)."""
        self.mean_normals()
        return bool(self._faces_outward)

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
        model_total_variance: float | None = None,
    ) -> ViewModel:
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
        total_variance : mapping name -> float, mm^2, optional
            Each group's total variance, the denominator of :attr:`ModeGroup.ratio` (default:
            the sum of the group's variances).
        model_total_variance : float, mm^2, optional
            The model's total variance in full vertex space (e.g. ``total_variance_`` of a core
            model), the denominator of :attr:`ModeGroup.share` (default: the sum of every
            group's full-space variances).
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
        out = _with_total_shares(out, topology, model_total_variance)
        mr = None if mean_reduced is None else np.asarray(mean_reduced, dtype=np.float64).ravel()
        return cls(name=name, mean=mean, faces=np.asarray(faces, dtype=np.int64), topology=topology,
                   groups=out, mean_reduced=mr)

    @classmethod
    def from_model(cls, model: Any, topology: SymmetricTopology | None = None,
                   faces: ArrayLike | None = None, name: str = "model") -> ViewModel:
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
                topology=topo, mean_reduced=mean_sym, name=name,
                model_total_variance=getattr(model, "total_variance_", None))
            vm.source = model
            vm.source_in_order = _in_order(model.components_sym_, model.variance_sym_) and \
                _in_order(model.components_asym_, model.variance_asym_)
            return vm
        if hasattr(model, "components_") and hasattr(model, "explained_variance_"):
            vm = cls.from_arrays(model.mean_, f, {"pca": (model.components_, model.explained_variance_)},
                                 topology=topo, name=name,
                                 model_total_variance=getattr(model, "total_variance_", None))
            ratio = getattr(model, "explained_variance_ratio_", None)
            if ratio is not None and np.size(ratio) == vm.groups["pca"].n_modes:
                g = vm.groups["pca"]
                r = np.asarray(ratio, float)
                vm.groups["pca"] = ModeGroup(g.name, g.basis, g.std, r, False, r)
            vm.source = model
            vm.source_in_order = _in_order(model.components_, model.explained_variance_)
            return vm
        raise ModelFileError(f"{name}: not a fitted PCAModel or SymmetryFactoredModel")

    # -------------------------------------------------------------- shapes
    def _source_kind(self) -> str | None:
        """``"factored"`` / ``"pca"`` when shapes and scores come from :attr:`source`, else None."""
        src = self.source
        if src is None or not self.source_in_order:
            return None
        return "factored" if hasattr(src, "components_sym_") else "pca"

    def _source_variances(self) -> list[NDArray[np.float64]]:
        src = self.source
        if self._source_kind() == "factored":
            return [np.asarray(src.variance_sym_, float), np.asarray(src.variance_asym_, float)]
        return [np.asarray(src.explained_variance_, float)]

    def raw_scores(self, scores: Mapping[str, ArrayLike] | None) -> NDArray[np.float64]:
        """The core model's raw scores (mm) for slider ``scores`` (SD): ``[b_sym, b_asym]``
        (factored) or ``b`` (PCA), modes the view does not show set to 0.

        Raises
        ------
        ModelFileError
            If the view has no core model (:meth:`from_arrays`).
        """
        kind = self._source_kind()
        if kind is None:
            raise ModelFileError(f"model {self.name!r} has no fitted core model")
        parts = []
        for gname, var in zip(SOURCE_GROUPS[kind], self._source_variances()):
            b = np.zeros(var.size)
            s = (scores or {}).get(gname)
            if s is not None and gname in self.groups:
                s = np.asarray(s, dtype=np.float64).ravel()[: self.groups[gname].n_modes]
                b[: s.size] = s * np.sqrt(np.clip(var[: s.size], 0, None))
            parts.append(b)
        return np.concatenate(parts)

    def shape(self, scores: Mapping[str, ArrayLike] | None = None) -> NDArray[np.float64]:
        """Mesh at the given scores (SD units per group), (N, 3) mm.

        With a core model: ``source.inverse_transform(raw_scores(scores))``; a setting of
        symmetric modes alone is exactly symmetric (eq. 11). Without one:
        :func:`shape_from_groups`.
        """
        if self._source_kind() is not None:
            return np.asarray(self.source.inverse_transform(self.raw_scores(scores)), dtype=np.float64).reshape(-1, 3)
        return shape_from_groups(self, scores)

    def fast_shape(self, scores: Mapping[str, ArrayLike] | None = None) -> NDArray[np.float64]:
        """:meth:`shape` for drawing slider moves: :func:`shape_from_groups` (float32 bases, only
        the modes up to the last non-zero score), within 1e-5 mm of :meth:`shape`.

        Kept for speed, measured on the 100 + 100-mode model of ``bench/bench_viewer.py``
        (11,248 vertices, this machine): the core's ``inverse_transform`` takes 40 ms a call
        (two full float64 matrix-vector products of 100 x 17k and 100 x 34k), this 0.8 ms
        with five modes set (22 ms with all 200), against a 30 ms budget per slider frame.
        """
        return shape_from_groups(self, scores)

    def full_basis(self, group: str) -> NDArray[np.float64]:
        """(k, 3N) unit directions of ``group`` times 1, in the full vertex-interleaved space."""
        g = self.groups[group]
        b = g.basis.astype(np.float64)
        return self.topology.expand_basis(b) if g.reduced else b

    def project(self, vertices: ArrayLike) -> dict[str, NDArray[np.float64]]:
        """Scores (SD units) of meshes in the model's frame.

        With a core model its own decomposition (``source.transform``, how the training scores
        arise); without one the least-squares fit :func:`project_onto_groups`. Both recover
        the scores of a shape the model makes.

        Parameters
        ----------
        vertices : (K, N, 3) or (N, 3) float, mm

        Returns
        -------
        dict name -> (K, k) float (or (k,) for one mesh)
        """
        kind = self._source_kind()
        if kind is None:
            return project_onto_groups(self, vertices)
        v = np.asarray(vertices, dtype=np.float64)
        one = v.ndim == 2
        b = np.atleast_2d(np.asarray(self.source.transform(v.reshape(-1, self.n_vertices, 3)), dtype=np.float64))
        out, start = {}, 0
        for gname, var in zip(SOURCE_GROUPS[kind], self._source_variances()):
            sd = np.sqrt(np.clip(var, 0, None))
            c = b[:, start:start + var.size] / np.where(sd > 0, sd, 1.0)
            start += var.size
            if gname in self.groups:
                c = c[:, : self.groups[gname].n_modes]
                out[gname] = c[0] if one else c
        return out


def _full_variances(g: ModeGroup, topology: SymmetricTopology | None) -> NDArray[np.float64]:
    """Each mode's variance in full vertex space, mm^2: ``std^2 ||T basis_i||^2`` for a reduced
    group (``T`` expands reduced vectors, :meth:`SymmetricTopology.reduced_weights`), else ``std^2``."""
    var = g.std**2
    if not g.reduced or topology is None:
        return var
    b = g.basis.astype(np.float64)
    return var * (b**2 @ topology.reduced_weights())


def _with_total_shares(groups: Mapping[str, ModeGroup], topology: SymmetricTopology | None,
                       total: float | None) -> dict[str, ModeGroup]:
    """New groups with :attr:`ModeGroup.share` set: full-space variance over ``total`` (default
    the sum over all groups); shares stay None when the total is not positive."""
    full = {n: _full_variances(g, topology) for n, g in groups.items()}
    tot = float(total) if total is not None else float(sum(v.sum() for v in full.values()))
    if not tot > 0:
        return dict(groups)
    return {n: replace(g, share=full[n] / tot) for n, g in groups.items()}


_GROUP_TITLES = {"sym": "symmetric part", "asym": "asymmetric part", "pca": "PCA modes"}


def mode_label(vm: ViewModel, group: str, index: int) -> str:
    """A mode's slider label: share of the *total* variance and cumulative share of its group.

    E.g. ``"sym 0 (50.0 % of total; cum. 55.6 % of sym)"``; without a known total share the
    group share alone, ``"sym 0 (55.6 % of sym)"``.
    """
    g = vm.groups[group]
    cum = 100 * float(np.sum(g.ratio[: index + 1]))
    if g.share is None:
        return f"{group} {index} ({100 * g.ratio[index]:.1f} % of {group})"
    return f"{group} {index} ({100 * g.share[index]:.1f} % of total; cum. {cum:.1f} % of {group})"


def mode_tooltip(vm: ViewModel, group: str, index: int) -> str:
    """The slider label's tooltip: SD, share of the group and of the total variance, cumulative."""
    g = vm.groups[group]
    cum = 100 * float(np.sum(g.ratio[: index + 1]))
    total = "" if g.share is None else f" and {100 * g.share[index]:.2f} % of the total variance"
    return (f"SD {g.std[index]:.3g} mm; explains {100 * g.ratio[index]:.2f} % of the {group} variance"
            f"{total}; modes 0..{index} explain {cum:.2f} % of the {group} variance")


def group_share(vm: ViewModel, group: str) -> float | None:
    """Share (0..1) of the model's total variance carried by a group's modes, or None if unknown."""
    g = vm.groups[group]
    return None if g.share is None else float(np.sum(g.share))


def variance_summary(vm: ViewModel) -> str:
    """The model explorer's line on the groups' totals, e.g. ``"symmetric part 90.0 % / asymmetric
    part 10.0 % of the total variance"``; empty when the shares are unknown."""
    parts = []
    for name in vm.groups:
        s = group_share(vm, name)
        if s is None:
            return ""
        parts.append(f"{_GROUP_TITLES.get(name, name)} {100 * s:.1f} %")
    return " / ".join(parts) + " of the total variance"


def _in_order(components: ArrayLike, variance: ArrayLike) -> bool:
    """Unit-norm rows with non-increasing variance: :meth:`ViewModel.from_arrays` keeps their order."""
    c = np.atleast_2d(np.asarray(components, dtype=np.float64))
    v = np.asarray(variance, dtype=np.float64).ravel()
    if c.shape[0] != v.size:
        return False
    return bool(np.all(np.diff(v) <= 0) and np.allclose(np.linalg.norm(c.reshape(c.shape[0], -1), axis=1), 1.0, atol=1e-6))


def _weighted(g: ModeGroup, s: ArrayLike) -> NDArray[np.float64] | None:
    """``sum_i s_i std_i basis_i`` over the modes up to the last non-zero score (None if all 0)."""
    s = np.asarray(s, dtype=np.float64).ravel()[: g.n_modes]
    nz = np.flatnonzero(s)
    if nz.size == 0:
        return None
    m = int(nz[-1]) + 1
    w = (s[:m] * g.std[:m]).astype(np.float32)
    return (w @ g.basis[:m]).astype(np.float64)


def shape_from_groups(vm: ViewModel, scores: Mapping[str, ArrayLike] | None = None) -> NDArray[np.float64]:
    """Mesh at ``scores`` (SD) of a :class:`ViewModel` without a core model, (N, 3) mm.

    ``x = mean + sum_g basis_g^T (std_g * s_g)``; reduced (symmetric) groups are summed in the
    reduced space and expanded with the topology, so symmetric modes alone stay exactly
    symmetric. Kept because arrays-only view models have no core ``inverse_transform``.
    """
    reduced_mean = vm.mean_reduced is not None and vm.topology is not None
    red = vm.mean_reduced.copy() if reduced_mean else None
    full = np.zeros(3 * vm.n_vertices)
    for gname, s in (scores or {}).items():
        g = vm.groups.get(gname)
        if g is None:
            continue
        d = _weighted(g, s)
        if d is None:
            continue
        if g.reduced and red is not None:
            red += d
        elif g.reduced:
            full += vm.topology.expand(d).ravel()
        else:
            full += d
    base = vm.topology.expand(red) if red is not None else vm.mean
    return base + full.reshape(-1, 3)


def project_onto_groups(vm: ViewModel, vertices: ArrayLike) -> dict[str, NDArray[np.float64]]:
    """Least-squares scores (SD) of meshes on all of a :class:`ViewModel`'s modes together.

    For view models without a core model (no ``transform``). The Gram matrix of the float32
    bases is solved in float64 and cached on the view model.

    Parameters
    ----------
    vertices : (K, N, 3) or (N, 3) float, mm

    Returns
    -------
    dict name -> (K, k) float (or (k,) for one mesh)
    """
    v = np.asarray(vertices, dtype=np.float64)
    one = v.ndim == 2
    v = v.reshape(-1, vm.n_vertices * 3)
    if vm._gram is None:
        names = list(vm.groups)
        basis = np.concatenate([vm.full_basis(n).astype(np.float32) for n in names], axis=0)
        gram = (basis @ basis.T).astype(np.float64)
        sizes = [vm.groups[n].n_modes for n in names]
        vm._gram = (names, basis, np.linalg.cholesky(gram + 1e-9 * np.eye(len(gram))), sizes)
    names, basis, chol, sizes = vm._gram
    rhs = (basis @ (v - vm.mean.ravel()).astype(np.float32).T).astype(np.float64)
    import scipy.linalg as sla  # here: the viewer's first frame needs no scipy

    coef = sla.cho_solve((chol, True), rhs).T
    out, start = {}, 0
    for n, k in zip(names, sizes):
        c = coef[:, start:start + k] / vm.groups[n].std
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

