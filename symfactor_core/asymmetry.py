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
    fluctuating asymmetry of subject i is ``Asym_i - DA``. Optionally the coordinates are first
    projected onto the tangent space at the mean (Morpho's default ``orp=TRUE``), and the GPA
    can scale by partial Procrustes (geomorph's ``gpagen``). :func:`procrustes_anova` gives the
    Procrustes ANOVA table (individual, side, individual x side and, with replicates of each
    individual, the measurement error), F and p for every effect, parametric and by residual
    randomisation (:mod:`symfactor_core.rrpp`), under a stated degrees-of-freedom convention.

geomorph's ``bilat.symmetry(object.sym=TRUE)`` reports the same components up to fixed factors
(its asymmetric components are ``2 Asym``, its sums of squares over 2n rows are twice these).
``docs/anova.md`` maps our names, units and conventions to Morpho's and geomorph's.
The paper's asymmetric model (§5.5) keeps DA in its first mode instead (no centring).
"""

from __future__ import annotations

from collections.abc import Hashable, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import special  # fdtrc: F's survival function (scipy.stats costs 0.45 s to import)

from .alignment import align_to_symmetry_plane
from .errors import FittingError, MeshInputError, whole_count
from .procrustes import generalized_procrustes
from .rrpp import RrppTest, row_permutations, rrpp_pvalues
from .symmetrise import Method, symmetrise
from .topology import SymmetricTopology

__all__ = [
    "asymmetry_map",
    "asymmetry_maps",
    "asymmetry_indices",
    "ObjectSymmetry",
    "decompose_object_symmetry",
    "object_symmetry",
    "individual_codes",
    "tangent_projection",
    "AnovaRow",
    "ProcrustesAnova",
    "procrustes_anova",
    "anova_sums_of_squares",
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
        The mesh in any pose (or already in its x = 0 frame with ``aligned=True``). A mesh in
        any pose is moved to x = 0 with :func:`~symfactor_core.alignment.align_to_symmetry_plane`'s
        default plane fit, ``"midpoints"`` (the paper's §5.2 fit), not the ``"robust"`` fit the
        commands (``symmetrise``, ``build``, ``render``) use by default; for their numbers align
        first (``align_to_symmetry_plane(v, topology, method="robust")``) and pass ``aligned=True``.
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
Tangent = Literal["none", "orp"]
Scaling = Literal["full", "partial"]
DfConvention = Literal["exact", "morpho", "geomorph"]
#: individual ids, one per mesh: any hashable labels (str, int), as a sequence or 1-D array
Ids = Sequence[Hashable] | NDArray[Any]


@dataclass
class ObjectSymmetry:
    """Object-symmetry decomposition of a population (Morpho ``procSym`` definitions).

    Every mesh is one row: with replicates (repeated scans or digitisations of one person)
    several rows share an individual id. Units are mm throughout: with ``scaled=True`` the
    GPA keeps the mean at the average centroid size of the inputs (``centroid_size``), so
    Morpho's and geomorph's values (unit centroid size, "Procrustes units") are these divided
    by ``centroid_size ** 2`` for squared quantities.

    Attributes
    ----------
    aligned : (2n, N, 3) float, mm
        GPA of ``[X_1..X_n, X_1*..X_n*]`` (before any tangent projection).
    mean : (N, 3) float, mm
        The mean M of the coordinates the components are taken from (a symmetric shape); with
        ``tangent="orp"`` the tangent point, of centroid size ``centroid_size``.
    symmetric : (n, N, 3) float, mm
        ``Sym_i = (Y_i + Y_i*) / 2`` (Y the tangent coordinates when ``tangent="orp"``).
    asymmetric : (n, N, 3) float, mm
        ``Asym_i = (Y_i - Y_i*) / 2``.
    directional : (N, 3) float, mm
        DA = mean of ``Asym_i`` over all n meshes.
    fluctuating : (n, N, 3) float, mm
        ``Asym_i - DA`` (FA plus measurement error of each mesh).
    scaled : bool
        Whether the GPA removed scale (the coordinates stay in mm, see above).
    individuals : (n,) int or None
        Individual of each mesh, codes 0..n_individuals-1 (None: every mesh its own).
    centroid_size : float, mm
        Average centroid size of the inputs: the size the scaled GPA keeps.
    tangent : {"none", "orp"}
        Procrustes residuals, or Morpho's ``orp=TRUE`` orthogonal projection onto the tangent
        space at the mean.
    scaling : {"full", "partial"}
        With ``scaled``: full Procrustes (Morpho's ``ProcGPA``) or partial Procrustes, every
        configuration at the same centroid size (geomorph's ``gpagen``).
    """

    aligned: NDArray[np.float64]
    mean: NDArray[np.float64]
    symmetric: NDArray[np.float64]
    asymmetric: NDArray[np.float64]
    directional: NDArray[np.float64]
    fluctuating: NDArray[np.float64]
    scaled: bool = False
    individuals: NDArray[np.intp] | None = None
    centroid_size: float = float("nan")
    tangent: Tangent = "none"
    scaling: Scaling = "full"

    @property
    def n_subjects(self) -> int:
        """Number of meshes (rows), replicates counted separately."""
        return int(self.symmetric.shape[0])

    @property
    def individual_codes(self) -> NDArray[np.intp]:
        """(n,) individual code of each mesh (``arange(n)`` without replicates)."""
        if self.individuals is None:
            return np.arange(self.n_subjects)
        return self.individuals

    @property
    def n_individuals(self) -> int:
        return int(self.individual_codes.max()) + 1

    def individual_fluctuating(self) -> NDArray[np.float64]:
        """(n_individuals, N, 3) FA per individual, mm: ``mean_j Asym_ij - DA`` over its replicates.

        Averaging the replicates removes part of the measurement error from ``fluctuating``
        (each row of which is FA plus the error of that mesh); without replicates it equals
        ``fluctuating``.
        """
        codes = self.individual_codes
        return _group_means(self.fluctuating, codes, int(codes.max()) + 1)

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


def individual_codes(individuals: Ids | None, n: int) -> NDArray[np.intp] | None:
    """Individual ids (any hashable labels, one per mesh) as codes 0..m-1, in sorted label order.

    Meshes with the same id are replicates of one individual. Raises :class:`FittingError`
    if the count is not ``n`` or the design is unbalanced (Morpho and the ANOVA need every
    individual measured the same number of times).
    """
    if individuals is None:
        return None
    labels = list(individuals)
    if len(labels) != n:
        raise FittingError(f"{len(labels)} individual ids were given for {n} meshes; give one id per mesh "
                           "(replicates of one person share an id)")
    _, codes = np.unique(np.asarray(labels, dtype=object).astype(str), return_inverse=True)
    codes = codes.astype(np.intp)
    counts = np.bincount(codes)
    if counts.min() != counts.max():
        raise FittingError(f"every individual needs the same number of replicates; the counts range from "
                           f"{counts.min()} to {counts.max()}: drop the extra scans or add the missing ones")
    if counts.size < 2:
        raise FittingError("object symmetry needs at least two individuals")
    return codes


def tangent_projection(aligned: ArrayLike, mean: ArrayLike, size: float) -> NDArray[np.float64]:
    """Orthogonal projection onto the tangent space of the shape sphere at the mean (Morpho ``orp``).

    ``T = X - (X . u) u + size * u`` with ``u = mean / |mean|`` (configurations flattened); in
    unit centroid size and with ``size = 1`` this is Morpho's ``orp(A, mshape)`` and geomorph's
    projection in ``gpagen(Proj=TRUE)``.

    Parameters
    ----------
    aligned : (K, N, 3) float, mm
        Centred, Procrustes-aligned configurations.
    mean : (N, 3) float, mm
        Their mean (the tangent point direction).
    size : float, mm
        Centroid size of the tangent point.

    Returns
    -------
    (K, N, 3) float, mm
        A new array.
    """
    x = np.asarray(aligned, dtype=np.float64)
    u = np.asarray(mean, dtype=np.float64).ravel()
    u = u / np.linalg.norm(u)
    flat = x.reshape(x.shape[0], -1)
    out = flat - np.outer(flat @ u, u) + size * u
    return out.reshape(x.shape)


def decompose_object_symmetry(aligned: ArrayLike, scaled: bool = False, *,
                              individuals: Ids | None = None, tangent: Tangent = "none",
                              centroid_size: float | None = None, scaling: Scaling = "full") -> ObjectSymmetry:
    """Split GPA-aligned originals and reflections into Sym, Asym, DA, FA.

    Parameters
    ----------
    aligned : (2n, N, 3) float, mm
        Rows 0..n-1 the aligned originals Y_i, rows n..2n-1 the aligned reflected-relabelled
        copies Y_i* (same vertex order).
    scaled : bool
        Whether the GPA removed scale.
    individuals : sequence of n ids, optional
        Individual of each mesh (replicates share an id).
    tangent : {"none", "orp"}
        ``"orp"``: project onto the tangent space at the mean first (Morpho's default).
    centroid_size : float, mm, optional
        Size of the tangent point (default: the centroid size of the mean of ``aligned``).
    scaling : {"full", "partial"}
        Recorded on the result (how the GPA scaled).
    """
    y = np.asarray(aligned, dtype=float)
    if y.ndim != 3 or y.shape[-1] != 3 or y.shape[0] % 2 or y.shape[0] < 4:
        raise MeshInputError(f"expected (2n, N, 3) aligned originals and reflections with n >= 2, got {y.shape}")
    n = y.shape[0] // 2
    codes = individual_codes(individuals, n)
    gmean = y.mean(axis=0)
    size = float(np.linalg.norm(gmean - gmean.mean(axis=0))) if centroid_size is None else float(centroid_size)
    if tangent == "orp":
        c = tangent_projection(y, gmean, size)
    elif tangent == "none":
        c = y
    else:
        raise FittingError(f"tangent must be 'none' or 'orp', got {tangent!r}")
    mean = c.mean(axis=0)
    sym = 0.5 * (c[:n] + c[n:])
    asym = 0.5 * (c[:n] - c[n:])
    da = asym.mean(axis=0)
    return ObjectSymmetry(y, mean, sym, asym, da, asym - da, scaled, codes, size, tangent, scaling)


def object_symmetry(shapes: ArrayLike, topology: SymmetricTopology, scale: bool = False,
                    tol: float = 1e-10, max_iter: int = 500, *, individuals: Ids | None = None,
                    tangent: Tangent = "none", scaling: Scaling = "full") -> ObjectSymmetry:
    """Object-symmetry analysis of a population (Morpho ``procSym(pairedLM=...)``).

    Parameters
    ----------
    shapes : (n, N, 3) float, mm, any pose; n >= 2
        One row per mesh; replicates are separate rows.
    topology : SymmetricTopology
        Gives the pairs (``pairedLM``) and the midline.
    scale : bool
        Remove scale in the GPA (Morpho's default); False keeps mm and no scaling at all
        (Morpho ``scale=FALSE, CSinit=FALSE``). With True the coordinates still come out in
        mm, the mean at the average input centroid size (see :class:`ObjectSymmetry`).
    tol, max_iter
        GPA convergence (mm rms change of the mean).
    individuals : sequence of n ids, optional
        Individual of each mesh; meshes sharing an id are replicates (Morpho ``indnames``,
        geomorph ``ind``). Needed for the measurement-error row of :func:`procrustes_anova`.
    tangent : {"none", "orp"}
        ``"orp"``: Morpho's default ``orp=TRUE``, orthogonal projection onto the tangent space
        at the mean before splitting; needs ``scale=True`` (Morpho projects only then).
    scaling : {"full", "partial"}
        With ``scale=True``: ``"full"`` Procrustes, each configuration scaled to fit the mean
        (Morpho ``ProcGPA``); ``"partial"``, every configuration at the same centroid size
        and only rotated (geomorph ``gpagen``).

    Returns
    -------
    ObjectSymmetry
    """
    x = np.asarray(topology.check_vertices(shapes, "meshes"), dtype=float)
    if x.ndim != 3 or x.shape[0] < 2:
        raise FittingError("object symmetry needs a stack of at least two meshes (n, N, 3)")
    if tangent == "orp" and not scale:
        raise FittingError("tangent='orp' projects onto the shape sphere, which needs scale=True "
                           "(Morpho applies orp only with CSinit=TRUE); use tangent='none' for mm without scaling")
    if scaling not in ("full", "partial"):
        raise FittingError(f"scaling must be 'full' or 'partial', got {scaling!r}")
    both = np.concatenate([x, topology.reflect(x)])
    centred = both - both.mean(axis=1, keepdims=True)
    sizes = np.sqrt(np.einsum("kni,kni->k", centred, centred))
    size = float(sizes.mean())
    if scale and scaling == "partial":
        if np.any(sizes <= 0):
            raise FittingError("a mesh has all its vertices at one point; it cannot be scaled")
        gpa = generalized_procrustes(centred * (size / sizes)[:, None, None], scale=False, tol=tol,
                                     max_iter=max_iter)
    else:
        gpa = generalized_procrustes(both, scale=scale, tol=tol, max_iter=max_iter)
    return decompose_object_symmetry(gpa.aligned, scaled=scale, individuals=individuals, tangent=tangent,
                                     centroid_size=size, scaling=scaling)


# ----------------------------------------------------------------------------- ANOVA
@dataclass(frozen=True)
class AnovaRow:
    """One effect of the Procrustes ANOVA.

    Attributes
    ----------
    effect : str
        ``individual``, ``side``, ``individual x side`` or ``error`` (measurement error).
    ss, ms : float, mm^2
        Sum of squares and mean square (``ss / df``), Morpho's definitions, in mm^2 (also with
        a scaled GPA, whose mean keeps the average centroid size).
    df : int
        Degrees of freedom under the table's convention.
    f, p : float
        F ratio and its parametric p-value (F distribution); NaN where there is no test.
    ss_shape, ms_shape : float
        ``ss`` and ``ms`` divided by the squared centroid size of the mean: dimensionless, and
        with a scaled GPA exactly what Morpho (``procAOVsym``) reports.
    share : float
        ``ss`` over the total sum of squares (Morpho's ``exVar``).
    p_perm : float
        Permutation p-value by residual randomisation (NaN if no permutations were run).
    """

    effect: str
    ss: float
    df: int
    ms: float
    f: float
    p: float
    ss_shape: float = float("nan")
    ms_shape: float = float("nan")
    share: float = float("nan")
    p_perm: float = float("nan")


@dataclass(frozen=True)
class ProcrustesAnova:
    """Procrustes ANOVA table: rows ``individual``, ``side``, ``individual x side`` (, ``error``).

    Attributes
    ----------
    rows : tuple of AnovaRow
    df_convention : {"exact", "morpho", "geomorph"}
    n_individuals, n_replicates : int
    n_permutations : int
        Row permutations of the residual randomisation (0: none run).
    seed : int or None
        Seed of the permutations (:func:`symfactor_core.rrpp.row_permutations`).
    centroid_size : float, mm
        ``ss_shape = ss / centroid_size ** 2``.
    """

    rows: tuple[AnovaRow, ...]
    df_convention: DfConvention = "exact"
    n_individuals: int = 0
    n_replicates: int = 1
    n_permutations: int = 0
    seed: int | None = None
    centroid_size: float = float("nan")

    def row(self, effect: str) -> AnovaRow:
        for r in self.rows:
            if r.effect == effect:
                return r
        raise KeyError(effect)

    def as_dict(self) -> dict:
        """``{effect: {"SS", "df", "MS", "F", "p", "SS_shape", "MS_shape", "share", "p_perm"}}``."""
        return {r.effect: {"SS": r.ss, "df": r.df, "MS": r.ms, "F": r.f, "p": r.p, "SS_shape": r.ss_shape,
                           "MS_shape": r.ms_shape, "share": r.share, "p_perm": r.p_perm} for r in self.rows}

    def settings(self) -> dict:
        """How the table was made: df convention, design and permutations."""
        return {"df_convention": self.df_convention, "n_individuals": self.n_individuals,
                "n_replicates": self.n_replicates, "n_permutations": self.n_permutations, "seed": self.seed,
                "centroid_size_mm": self.centroid_size}


def anova_degrees_of_freedom(n: int, n_pairs: int, n_midline: int, scale: bool = True, *, n_replicates: int = 1,
                             convention: DfConvention = "exact") -> dict[str, int]:
    """Degrees of freedom of the object-symmetry Procrustes ANOVA in 3D.

    For ``n`` individuals measured ``r = n_replicates`` times, p pairs and s midline
    landmarks (k = 2p + s):

    ``"morpho"`` (``procAOVsym``, whatever the scaling)
        ``side = 3p + s - 3``, ``individual = (n - 1)(3p + 2s - 4)``,
        ``individual x side = (n - 1)(3p + s - 3)``, ``error = (r - 1) n (3k - 7)``.
    ``"exact"`` (default)
        As Morpho with a scaled GPA. Without scaling the shape space keeps the size dimension:
        ``individual = (n - 1)(3p + 2s - 3)`` and ``error = (r - 1) n (3k - 6)``.
    ``"geomorph"`` (``bilat.symmetry``: observations, not coordinates)
        ``individual = n - 1``, ``side = 1``, ``individual x side = n - 1``,
        ``error = 2 n (r - 1)``.

    The ``error`` key is present only with replicates (r > 1).
    """
    p, s, r = int(n_pairs), int(n_midline), int(n_replicates)
    if convention == "geomorph":
        out = {"individual": n - 1, "side": 1, "individual x side": n - 1}
        err = 2 * n * (r - 1)
    elif convention in ("exact", "morpho"):
        exact_unscaled = convention == "exact" and not scale
        sym_dim = 3 * p + 2 * s - (3 if exact_unscaled else 4)
        asym_dim = 3 * p + s - 3
        out = {"individual": (n - 1) * sym_dim, "side": asym_dim, "individual x side": (n - 1) * asym_dim}
        err = (r - 1) * n * (3 * (2 * p + s) - (6 if exact_unscaled else 7))
    else:
        raise FittingError(f"df convention must be 'exact', 'morpho' or 'geomorph', got {convention!r}")
    if r > 1:
        out["error"] = err
    return out


def _group_means(x: NDArray[np.float64], codes: NDArray[np.intp], m: int) -> NDArray[np.float64]:
    """(m, ...) mean of the rows of ``x`` per code."""
    out = np.zeros((m,) + x.shape[1:])
    np.add.at(out, codes, x)
    return out / np.bincount(codes, minlength=m).reshape((m,) + (1,) * (x.ndim - 1))


def anova_sums_of_squares(result: ObjectSymmetry) -> dict[str, float]:
    """Sums of squares of the object-symmetry ANOVA, mm^2 (Morpho ``procAOVsym``).

    With n meshes, individuals i measured r times (means over replicates written with a bar):
    ``side = n ||DA||^2``, ``individual = r sum_i ||mean_j Sym_ij - M||^2``,
    ``individual x side = r sum_i ||mean_j Asym_ij - DA||^2`` and ``error`` the within-individual
    rest, ``sum_ij ||Sym_ij - mean_j Sym_ij||^2 + ||Asym_ij - mean_j Asym_ij||^2`` (Morpho: the
    total minus the other three; equal). Also ``total`` = the sum of the four.
    """
    codes = result.individual_codes
    m = int(codes.max()) + 1
    r = result.n_subjects // m
    symtan = result.symmetric - result.mean
    asymtan = result.fluctuating
    sbar = _group_means(symtan, codes, m)
    abar = _group_means(asymtan, codes, m)
    out = {
        "individual": float(r * np.sum(sbar ** 2)),
        "side": float(result.n_subjects * np.sum(result.directional ** 2)),
        "individual x side": float(r * np.sum(abar ** 2)),
        "error": float(np.sum((symtan - sbar[codes]) ** 2) + np.sum((asymtan - abar[codes]) ** 2)),
    }
    out["total"] = float(sum(out.values()))
    return out


def _anova_designs(codes: NDArray[np.intp], m: int) -> list[NDArray[np.float64]]:
    """Cumulative designs on the 2n rows [originals, reflections]: 1, ind, ind + side, ind x side."""
    n = codes.size
    ind = np.concatenate([codes, codes])
    side = np.repeat([0, 1], n)
    d_ind = np.eye(m)[ind]
    d_side = side[:, None].astype(float)
    d_cell = np.eye(2 * m)[ind * 2 + side]
    return [np.ones((2 * n, 1)), d_ind, np.hstack([d_ind, d_side]), d_cell]


def _rows_gram(result: ObjectSymmetry) -> NDArray[np.float64]:
    """(2n, 2n) Gram matrix of the centred coordinates ``[Sym + Asym, Sym - Asym] - M``, mm^2."""
    s = (result.symmetric - result.mean).reshape(result.n_subjects, -1)
    a = result.asymmetric.reshape(result.n_subjects, -1)
    y = np.concatenate([s + a, s - a])
    return y @ y.T


def permutation_count(permutations: Any) -> int:
    """``permutations`` of the ANOVA as an int: a whole number >= 0 (3.0 too; 2.5, -1, True refused).

    Raises
    ------
    FittingError
        Not a whole number >= 0.
    """
    return whole_count(permutations, "permutations must be a whole number >= 0 (0 for none)")


def procrustes_anova(result: ObjectSymmetry, topology: SymmetricTopology, *, df_convention: DfConvention = "exact",
                     permutations: int = 0, seed: int | None = 0) -> ProcrustesAnova:
    """Procrustes ANOVA of object symmetry (Morpho ``procAOVsym`` definitions), with replicates.

    Sums of squares as :func:`anova_sums_of_squares`; ``MS = SS / df`` under ``df_convention``
    (see :func:`anova_degrees_of_freedom`); individual and side are F-tested against
    individual x side, individual x side against the measurement error (replicates needed,
    else its F and p are NaN and there is no error row). geomorph reports twice these sums
    of squares (its rows are the 2n configurations) and, with ``df_convention="geomorph"``,
    the same F and p.

    Parameters
    ----------
    result : ObjectSymmetry
        With ``individuals`` for replicates.
    topology : SymmetricTopology
        For the degrees of freedom (pairs and midline).
    df_convention : {"exact", "morpho", "geomorph"}
        Default ``"exact"``: Morpho's counts with a scaled GPA, and one more symmetric (and
        error) dimension per individual without scaling, where size is not removed. Morpho
        always subtracts 4 (and 7): choose ``"morpho"`` to reproduce its table.
    permutations : int
        Number of row permutations for permutation p-values by residual randomisation
        (geomorph ``procD.lm(RRPP=TRUE)`` style, :mod:`symfactor_core.rrpp`); 0 for none.
        geomorph's default is 999.
    seed : int or None
        Seed of the permutations (reproducible; see ``rrpp.row_permutations``).

    Returns
    -------
    ProcrustesAnova

    Raises
    ------
    FittingError
        Fewer than two individuals, or ``permutations`` not a whole number >= 0.
    """
    codes = result.individual_codes
    m = int(codes.max()) + 1
    if m < 2:
        raise FittingError("the Procrustes ANOVA needs at least two individuals")
    r = result.n_subjects // m
    permutations = permutation_count(permutations)
    ss = anova_sums_of_squares(result)
    df = anova_degrees_of_freedom(m, topology.n_pairs, topology.n_midline, scale=result.scaled, n_replicates=r,
                                  convention=df_convention)
    effects = ["individual", "side", "individual x side"] + (["error"] if r > 1 else [])
    ms = {e: ss[e] / df[e] if df[e] > 0 else float("nan") for e in effects}
    against = {"individual": "individual x side", "side": "individual x side"}
    if r > 1:
        against["individual x side"] = "error"
    p_perm: dict[str, float] = {}
    if permutations > 0:
        index = {"individual": 1, "side": 2, "individual x side": 3}
        tests = [RrppTest(index[e], index.get(d), df[e], df[d]) for e, d in against.items()]
        perms = row_permutations(2 * result.n_subjects, int(permutations), seed)
        _, pv = rrpp_pvalues(_rows_gram(result), _anova_designs(codes, m), tests, perms)
        p_perm = dict(zip(against, (float(v) for v in pv)))
    cs2 = result.centroid_size ** 2 if np.isfinite(result.centroid_size) else float("nan")
    rows = []
    for e in effects:
        f, p = float("nan"), float("nan")
        if e in against:
            den = ms[against[e]]
            f = ms[e] / den if den > 0 else float("inf")
            p = float(special.fdtrc(df[e], df[against[e]], f)) if np.isfinite(f) else 0.0
        rows.append(AnovaRow(e, ss[e], df[e], ms[e], float(f), p, ss[e] / cs2, ms[e] / cs2,
                             ss[e] / ss["total"] if ss["total"] > 0 else float("nan"), p_perm.get(e, float("nan"))))
    return ProcrustesAnova(tuple(rows), df_convention, m, r, int(permutations), seed, result.centroid_size)
