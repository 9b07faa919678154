"""Asymmetry a clinician can read, and the morphometric decomposition of asymmetry.

Per subject
    :func:`asymmetry_map` is the distance (mm) from each vertex of a mesh to the same vertex of
    its symmetrised version, after aligning the mesh to its own symmetry plane (§5.2, §5.3);
    :func:`asymmetry_indices` summarises such a map over the whole head and per region.

Per population (object symmetry, as Morpho's ``procSym(pairedLM=...)`` defines it)
    :func:`object_symmetry` runs one GPA of the 2n configurations ``[X_1..X_n, X_1*..X_n*]``
    (``X*`` = reflected about x = 0 with partners swapped), then splits each subject into its
    symmetric component ``Sym_i = (Y_i + Y_i*) / 2`` and asymmetric component
    ``Asym_i = (Y_i - Y_i*) / 2``; the directional asymmetry is ``DA = mean_i Asym_i`` and the
    fluctuating asymmetry of subject i is ``Asym_i - DA``. :func:`procrustes_anova` gives the
    Procrustes ANOVA table (individual, side, individual x side) with one replicate:
    ``SS_side = n ||DA||^2``, ``SS_ind = sum ||Sym_i - M||^2``,
    ``SS_ind x side = sum ||Asym_i - DA||^2``, F tests against individual x side.

geomorph's ``bilat.symmetry(object.sym=TRUE)`` reports the same components up to fixed factors
(its asymmetric components are ``2 Asym``, its sums of squares over 2n rows are twice these).
The paper's asymmetric model (§5.5) keeps DA in its first mode instead (no centring).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import stats

from .alignment import align_to_symmetry_plane
from .errors import FittingError, MeshInputError
from .procrustes import generalized_procrustes
from .symmetrise import Method, symmetrise
from .topology import SymmetricTopology

__all__ = [
    "asymmetry_map",
    "asymmetry_maps",
    "asymmetry_indices",
    "ObjectSymmetry",
    "decompose_object_symmetry",
    "object_symmetry",
    "AnovaRow",
    "ProcrustesAnova",
    "procrustes_anova",
    "anova_degrees_of_freedom",
]


# ----------------------------------------------------------------------------- per subject
def asymmetry_map(vertices: ArrayLike, topology: SymmetricTopology, symmetrised: ArrayLike | None = None,
                  method: Method = "euclidean", faces: ArrayLike | None = None, aligned: bool = False,
                  ) -> NDArray[np.float64]:
    """Per-vertex asymmetry of one mesh: distance to its symmetrised version, (N,) mm.

    Parameters
    ----------
    vertices : (N, 3) float, mm
        The mesh in any pose (or already in its x = 0 frame with ``aligned=True``).
    topology : SymmetricTopology
    symmetrised : (N, 3) float, mm, optional
        The symmetrised mesh in the same frame as ``vertices`` (then nothing is aligned or
        symmetrised here).
    method : {"euclidean", "laplacian", "regularised"}
        Symmetrisation (§5.3) when ``symmetrised`` is not given; the Laplacian ones need ``faces``.
    faces : (F, 3) int, optional
    aligned : bool
        True if ``vertices`` already have their symmetry plane at x = 0.

    Returns
    -------
    (N,) float, mm
        With the Euclidean method this is ``|X - X*| / 2`` per vertex: half the distance
        between a vertex and the mirror image of its partner. Rigid motions do not change it.

    Examples
    --------
    >>> import numpy as np
    >>> from symfactor_core.topology import SymmetricTopology
    >>> top = SymmetricTopology.from_pairs([[0, 1]], 3)
    >>> X = np.array([[1.0, 0, 0], [-1.0, 0.2, 0], [0, 1, 1]])
    >>> np.round(asymmetry_map(X, top, aligned=True), 3)
    array([0.1, 0.1, 0. ])
    """
    v = topology.check_vertices(vertices, "mesh")
    if v.ndim != 2:
        raise MeshInputError(f"asymmetry_map takes one (N, 3) mesh, got shape {v.shape}; use asymmetry_maps")
    v = np.asarray(v, dtype=float)
    if symmetrised is not None:
        s = np.asarray(topology.check_vertices(symmetrised, "symmetrised mesh"), dtype=float)
        if s.shape != v.shape:
            raise MeshInputError(f"the symmetrised mesh has shape {s.shape}, the mesh {v.shape}")
        return np.sqrt(np.sum((v - s) ** 2, axis=-1))
    if not aligned:
        v, _, _ = align_to_symmetry_plane(v, topology)
    if method == "euclidean":
        s = topology.symmetric_part(v)
    else:
        s = symmetrise(v, topology, method=method, faces=faces)
    return np.sqrt(np.sum((v - s) ** 2, axis=-1))


def asymmetry_maps(shapes: ArrayLike, topology: SymmetricTopology, symmetrised: ArrayLike | None = None,
                   aligned: bool = True) -> NDArray[np.float64]:
    """Asymmetry maps of a stack, (K, N) mm (Euclidean symmetrisation unless ``symmetrised``)."""
    x = np.asarray(topology.check_vertices(shapes, "meshes"), dtype=float)
    if x.ndim != 3:
        raise MeshInputError(f"asymmetry_maps takes a (K, N, 3) stack, got shape {x.shape}")
    if symmetrised is not None:
        s = np.asarray(topology.check_vertices(symmetrised, "symmetrised meshes"), dtype=float)
        if s.shape != x.shape:
            raise MeshInputError(f"symmetrised meshes {s.shape} do not match the meshes {x.shape}")
        return np.sqrt(np.sum((x - s) ** 2, axis=-1))
    return np.stack([asymmetry_map(m, topology, aligned=aligned) for m in x])


def asymmetry_indices(amap: ArrayLike, region: ArrayLike | None = None,
                      region_names: Sequence[str] = ()) -> dict:
    """Whole-head and per-region asymmetry indices of an asymmetry map.

    Parameters
    ----------
    amap : (N,) float, mm
        From :func:`asymmetry_map`.
    region : (N,) int, optional
        Region id of each vertex (e.g. ``ict_head``: 0 = face, 1 = head and neck).
    region_names : sequence of str
        Name of each region id (default ``region <id>``).

    Returns
    -------
    dict
        ``{"whole": {...}, "regions": {name: {...}}}``, each with ``mean_mm``, ``rms_mm``,
        ``p95_mm``, ``max_mm`` and ``n_vertices``.
    """
    a = np.asarray(amap, dtype=float).ravel()
    if a.size == 0 or not np.all(np.isfinite(a)):
        raise MeshInputError("the asymmetry map is empty or has non-finite values")

    def stats(x: NDArray) -> dict:
        return {"mean_mm": float(x.mean()), "rms_mm": float(np.sqrt(np.mean(x ** 2))),
                "p95_mm": float(np.percentile(x, 95)), "max_mm": float(x.max()), "n_vertices": int(x.size)}

    out = {"whole": stats(a), "regions": {}}
    if region is not None:
        reg = np.asarray(region).ravel()
        if reg.size != a.size:
            raise MeshInputError(f"the region array has {reg.size} entries, the asymmetry map {a.size}")
        names = list(region_names)
        for rid in np.unique(reg):
            name = names[int(rid)] if 0 <= int(rid) < len(names) else f"region {int(rid)}"
            out["regions"][str(name)] = stats(a[reg == rid])
    return out


# ----------------------------------------------------------------------------- object symmetry
@dataclass
class ObjectSymmetry:
    """Object-symmetry decomposition of a population (Morpho ``procSym`` definitions).

    Attributes
    ----------
    aligned : (2n, N, 3) float, mm
        GPA of ``[X_1..X_n, X_1*..X_n*]``.
    mean : (N, 3) float, mm
        Their Procrustes mean M (a symmetric shape).
    symmetric : (n, N, 3) float, mm
        ``Sym_i = (Y_i + Y_i*) / 2``.
    asymmetric : (n, N, 3) float, mm
        ``Asym_i = (Y_i - Y_i*) / 2``.
    directional : (N, 3) float, mm
        DA = mean of ``Asym_i``.
    fluctuating : (n, N, 3) float, mm
        ``Asym_i - DA``.
    scaled : bool
        Whether the GPA removed scale (then the units are Procrustes units, not mm).
    """

    aligned: NDArray[np.float64]
    mean: NDArray[np.float64]
    symmetric: NDArray[np.float64]
    asymmetric: NDArray[np.float64]
    directional: NDArray[np.float64]
    fluctuating: NDArray[np.float64]
    scaled: bool = False

    @property
    def n_subjects(self) -> int:
        return int(self.symmetric.shape[0])

    def directional_map(self) -> NDArray[np.float64]:
        """(N,) length of DA at each vertex, mm."""
        return np.sqrt(np.sum(self.directional ** 2, axis=-1))

    def fluctuating_map(self) -> NDArray[np.float64]:
        """(N,) rms over subjects of the length of FA at each vertex, mm."""
        return np.sqrt(np.mean(np.sum(self.fluctuating ** 2, axis=-1), axis=0))

    def summary(self) -> dict:
        """Sizes of DA and FA: root sum of squares over the mesh (mm) and per-vertex means."""
        fa = np.sqrt(np.sum(self.fluctuating ** 2, axis=(1, 2)))
        return {
            "directional_norm_mm": float(np.sqrt(np.sum(self.directional ** 2))),
            "fluctuating_norm_mean_mm": float(fa.mean()),
            "directional_vertex_mean_mm": float(self.directional_map().mean()),
            "fluctuating_vertex_rms_mean_mm": float(self.fluctuating_map().mean()),
            "directional_share_of_asymmetry": float(
                self.n_subjects * np.sum(self.directional ** 2) / max(np.sum(self.asymmetric ** 2), 1e-300)),
        }


def decompose_object_symmetry(aligned: ArrayLike, scaled: bool = False) -> ObjectSymmetry:
    """Split GPA-aligned originals and reflections into Sym, Asym, DA, FA.

    Parameters
    ----------
    aligned : (2n, N, 3) float, mm
        Rows 0..n-1 the aligned originals Y_i, rows n..2n-1 the aligned reflected-relabelled
        copies Y_i* (same vertex order).
    """
    y = np.asarray(aligned, dtype=float)
    if y.ndim != 3 or y.shape[-1] != 3 or y.shape[0] % 2 or y.shape[0] < 4:
        raise MeshInputError(f"expected (2n, N, 3) aligned originals and reflections with n >= 2, got {y.shape}")
    n = y.shape[0] // 2
    mean = y.mean(axis=0)
    sym = 0.5 * (y[:n] + y[n:])
    asym = 0.5 * (y[:n] - y[n:])
    da = asym.mean(axis=0)
    return ObjectSymmetry(y, mean, sym, asym, da, asym - da, scaled)


def object_symmetry(shapes: ArrayLike, topology: SymmetricTopology, scale: bool = False,
                    tol: float = 1e-10, max_iter: int = 500) -> ObjectSymmetry:
    """Object-symmetry analysis of a population (Morpho ``procSym(pairedLM=...)``).

    Parameters
    ----------
    shapes : (n, N, 3) float, mm, any pose; n >= 2
    topology : SymmetricTopology
        Gives the pairs (``pairedLM``) and the midline.
    scale : bool
        Remove scale in the GPA (Morpho's default); False keeps mm.
    tol, max_iter
        GPA convergence (mm rms change of the mean).

    Returns
    -------
    ObjectSymmetry
    """
    x = np.asarray(topology.check_vertices(shapes, "meshes"), dtype=float)
    if x.ndim != 3 or x.shape[0] < 2:
        raise FittingError("object symmetry needs a stack of at least two meshes (n, N, 3)")
    both = np.concatenate([x, topology.reflect(x)])
    gpa = generalized_procrustes(both, scale=scale, tol=tol, max_iter=max_iter)
    return decompose_object_symmetry(gpa.aligned, scaled=scale)


# ----------------------------------------------------------------------------- ANOVA
@dataclass(frozen=True)
class AnovaRow:
    """One effect of the Procrustes ANOVA (SS and MS in mm^2, or Procrustes units if scaled)."""

    effect: str
    ss: float
    df: int
    ms: float
    f: float
    p: float


@dataclass(frozen=True)
class ProcrustesAnova:
    """Procrustes ANOVA table: rows ``individual``, ``side``, ``individual x side``."""

    rows: tuple[AnovaRow, ...]

    def row(self, effect: str) -> AnovaRow:
        for r in self.rows:
            if r.effect == effect:
                return r
        raise KeyError(effect)

    def as_dict(self) -> dict:
        return {r.effect: {"SS": r.ss, "df": r.df, "MS": r.ms, "F": r.f, "p": r.p} for r in self.rows}


def anova_degrees_of_freedom(n: int, n_pairs: int, n_midline: int, scale: bool = True) -> dict[str, int]:
    """Degrees of freedom of the object-symmetry Procrustes ANOVA in 3D (Morpho).

    ``side = 3p + s - 3``, ``individual = (n - 1)(3p + 2s - 4)``,
    ``individual x side = (n - 1)(3p + s - 3)`` for p pairs and s midline landmarks. Without
    scaling the symmetric space keeps one more dimension: ``individual = (n - 1)(3p + 2s - 3)``.
    """
    p, s = int(n_pairs), int(n_midline)
    sym_dim = 3 * p + 2 * s - (4 if scale else 3)
    asym_dim = 3 * p + s - 3
    return {"individual": (n - 1) * sym_dim, "side": asym_dim, "individual x side": (n - 1) * asym_dim}


def procrustes_anova(result: ObjectSymmetry, topology: SymmetricTopology) -> ProcrustesAnova:
    """Procrustes ANOVA of object symmetry with one replicate (Morpho definitions).

    ``SS_side = n ||DA||^2``, ``SS_ind = sum_i ||Sym_i - M||^2``,
    ``SS_ind x side = sum_i ||Asym_i - DA||^2``; ``MS = SS / df``; individual and side are
    F-tested against individual x side, whose own F needs replicates (NaN here).

    Parameters
    ----------
    result : ObjectSymmetry
    topology : SymmetricTopology
        For the degrees of freedom (pairs and midline).
    """
    n = result.n_subjects
    if n < 2:
        raise FittingError("the Procrustes ANOVA needs at least two subjects")
    ss_side = float(n * np.sum(result.directional ** 2))
    ss_ind = float(np.sum((result.symmetric - result.mean) ** 2))
    ss_ixs = float(np.sum(result.fluctuating ** 2))
    df = anova_degrees_of_freedom(n, topology.n_pairs, topology.n_midline, scale=result.scaled)
    ms_ixs = ss_ixs / df["individual x side"]
    rows = []
    for name, ss in (("individual", ss_ind), ("side", ss_side)):
        ms = ss / df[name]
        f = ms / ms_ixs if ms_ixs > 0 else float("inf")
        p = float(stats.f.sf(f, df[name], df["individual x side"])) if np.isfinite(f) else 0.0
        rows.append(AnovaRow(name, ss, df[name], ms, float(f), p))
    rows.append(AnovaRow("individual x side", ss_ixs, df["individual x side"], ms_ixs, float("nan"), float("nan")))
    return ProcrustesAnova(tuple(rows))
