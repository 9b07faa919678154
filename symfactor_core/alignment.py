"""Symmetry plane alignment (paper §5.2).

The plane minimising ``sum_i ||Ref_p(v_i) - v_sym(i)||^2`` (eq. 3) is found in closed form:
take the midpoint of every vertex and its partner (all vertices; a midline vertex is its own
midpoint), fit a plane to the midpoints by PCA (normal = eigenvector of the smallest
eigenvalue of their covariance, point = their centroid), and orient the normal so that the
left vertices (``topology.left``, the subject's left) lie on its + side.

What the closed form recovers: write a mesh in its canonical frame as ``S + A``, S exactly
symmetric about x = 0 and A antisymmetric (``A = topology.asymmetric_part``). The midpoints
are then ``(A_x, S_y, S_z)`` per vertex, so the recovered plane is x = 0 *exactly* when the
x component of A has zero mean and is uncorrelated with S_y and S_z (a linear part of A_x in
y, z is an infinitesimal rotation about z or y, indistinguishable from pose), and in general
it is the PCA plane of those midpoints, carried rigidly with any pose.

The midpoint PCA is the paper's recipe but not the exact minimiser of eq. (3) for an
asymmetric mesh: ``fit_symmetry_plane(..., method="eq3")`` gives that minimiser, also in
closed form (the smallest eigenvector of ``4 C_m - C_d``, see :func:`fit_symmetry_plane`);
the two coincide for a symmetric mesh. ``method="robust"`` reweights the pairs of eq. (3)
(Welsch weights on each pair's reflection residual) so that strongly asymmetric regions do
not tilt the plane (:func:`robust_plane`).

The rigid transform onto x = 0 (normal -> +x, plane point -> origin) leaves one in-plane
rotation free. By default it is the rotation of least angle taking the normal to +x (no
in-plane twist is added; symmetry-aware GPA resolves the rest). Optionally, an ``up``
direction can be given, whose projection onto the plane is sent to +y; and
``align_to_symmetry_plane(..., upright=True)`` uses the principal axis of the midpoints
(largest variance) as ``up``, with the sign that keeps it closest to the input's +y.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import MeshInputError
from .geometry import add_per_mesh, transform_stack
from .topology import SymmetricTopology

__all__ = [
    "align_many",
    "SymmetryPlane",
    "RigidTransform",
    "fit_symmetry_plane",
    "plane_to_x0_transform",
    "align_to_symmetry_plane",
    "rotation_between",
    "PLANE_METHODS",
    "pair_terms",
    "weighted_eq3_plane",
    "pair_residuals",
    "robust_plane",
    "robust_planes",
]


def _vec3(a: ArrayLike, name: str) -> NDArray[np.float64]:
    v = np.asarray(a, dtype=float)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise MeshInputError(f"{name} must be a finite 3-vector, got {np.asarray(a).tolist()!r}")
    return v


@dataclass(frozen=True)
class SymmetryPlane:
    """A plane ``normal . p = offset`` (eq. 2 with ``[a, b, c] = normal``, ``d = offset``).

    Attributes
    ----------
    normal : (3,) float
        Unit normal, pointing to the subject's left.
    offset : float
        d, mm: ``normal . p = d`` for every point p of the plane.
    point : (3,) float
        A point of the plane (the centroid of the midpoints for a fitted plane), mm.
    """

    normal: NDArray[np.float64]
    offset: float
    point: NDArray[np.float64]

    def __post_init__(self) -> None:
        n = _vec3(self.normal, "plane normal")
        norm = np.linalg.norm(n)
        if not norm > 0:
            raise MeshInputError("plane normal is the zero vector")
        n = n / norm
        n.setflags(write=False)
        p = _vec3(self.point, "plane point").copy()
        p.setflags(write=False)
        object.__setattr__(self, "normal", n)
        object.__setattr__(self, "point", p)
        object.__setattr__(self, "offset", float(self.offset))

    @classmethod
    def from_point_normal(cls, point: ArrayLike, normal: ArrayLike) -> SymmetryPlane:
        """Plane through ``point`` (3,) mm with ``normal`` (3,) (normalised here)."""
        n = _vec3(normal, "plane normal")
        n = n / np.linalg.norm(n)
        p = _vec3(point, "plane point")
        return cls(normal=n, offset=float(n @ p), point=p)

    @property
    def abcd(self) -> NDArray[np.float64]:
        """(4,) ``[a, b, c, d]`` of eq. (2)."""
        return np.r_[self.normal, self.offset]

    def signed_distance(self, points: ArrayLike) -> NDArray[np.float64]:
        """Signed distance (mm) of points (..., 3) to the plane; + on the normal's side."""
        return np.asarray(points, dtype=float) @ self.normal - self.offset

    def reflect(self, points: ArrayLike) -> NDArray[np.float64]:
        """``Ref_p`` of eq. (3): mirror image of points (..., 3) about the plane, mm."""
        p = np.asarray(points, dtype=float)
        return p - 2.0 * self.signed_distance(p)[..., None] * self.normal

    def angle_to(self, other: SymmetryPlane) -> float:
        """Angle between the two normals, degrees (0..180)."""
        c = np.clip(self.normal @ other.normal, -1.0, 1.0)
        return float(np.degrees(np.arccos(c)))


@dataclass(frozen=True)
class RigidTransform:
    """Similarity ``y = s * x @ R.T + t``.

    Attributes
    ----------
    rotation : (3, 3) float
        Proper rotation R (orthonormal, det +1).
    translation : (3,) float
        t, mm.
    scale : float
        s > 0 (1 for a rigid transform).
    """

    rotation: NDArray[np.float64]
    translation: NDArray[np.float64]
    scale: float = 1.0

    def __post_init__(self) -> None:
        r = np.array(self.rotation, dtype=float)
        if r.shape != (3, 3) or not np.all(np.isfinite(r)):
            raise MeshInputError(f"rotation must be a finite (3, 3) matrix, got shape {r.shape}")
        if not np.allclose(r @ r.T, np.eye(3), atol=1e-8) or np.linalg.det(r) < 0:
            raise MeshInputError("rotation is not a proper rotation matrix (R R^T != I or det R < 0)")
        t = _vec3(self.translation, "translation").copy()
        s = float(self.scale)
        if not (np.isfinite(s) and s > 0):
            raise MeshInputError(f"scale must be a positive number, got {self.scale}")
        r.setflags(write=False)
        t.setflags(write=False)
        object.__setattr__(self, "rotation", r)
        object.__setattr__(self, "translation", t)
        object.__setattr__(self, "scale", s)

    @classmethod
    def _trusted(cls, rotation: NDArray[np.float64], translation: NDArray[np.float64], scale: float = 1.0,
                 ) -> RigidTransform:
        """A transform from values this module computed (a proper rotation, finite), unchecked."""
        obj = object.__new__(cls)
        r, t = np.array(rotation, dtype=np.float64), np.array(translation, dtype=np.float64)
        r.setflags(write=False)
        t.setflags(write=False)
        object.__setattr__(obj, "rotation", r)
        object.__setattr__(obj, "translation", t)
        object.__setattr__(obj, "scale", float(scale))
        return obj

    @classmethod
    def identity(cls) -> RigidTransform:
        return cls(np.eye(3), np.zeros(3), 1.0)

    @classmethod
    def from_matrix(cls, matrix: ArrayLike) -> RigidTransform:
        """From a (4, 4) homogeneous matrix ``[[s R, t], [0, 1]]``."""
        a = np.asarray(matrix, dtype=float)
        if a.shape != (4, 4):
            raise MeshInputError(f"a homogeneous transform is (4, 4), got {a.shape}")
        sr = a[:3, :3]
        s = float(np.cbrt(np.linalg.det(sr)))
        if not s > 0:
            raise MeshInputError("the (4, 4) matrix has no positive scale (det <= 0)")
        return cls(sr / s, a[:3, 3], s)

    def apply(self, points: ArrayLike) -> NDArray[np.float64]:
        """Transform points (..., 3) mm: ``s * p @ R.T + t``. Returns a new array."""
        p = np.asarray(points, dtype=float)
        if p.shape[-1:] != (3,):
            raise MeshInputError(f"points must have shape (..., 3), got {p.shape}")
        return self.scale * (p @ self.rotation.T) + self.translation

    def inverse(self) -> RigidTransform:
        """The transform ``x = (y - t) @ R / s``."""
        rt = self.rotation.T
        return RigidTransform(rt, -(self.translation @ self.rotation) / self.scale, 1.0 / self.scale)

    def compose(self, other: RigidTransform) -> RigidTransform:
        """``self ∘ other``: apply ``other`` first, then ``self`` (like ``A @ B`` of matrices)."""
        r = self.rotation @ other.rotation
        t = self.scale * (other.translation @ self.rotation.T) + self.translation
        return RigidTransform(r, t, self.scale * other.scale)

    def as_matrix(self) -> NDArray[np.float64]:
        """(4, 4) homogeneous matrix ``[[s R, t], [0, 1]]`` acting on column vectors."""
        a = np.eye(4)
        a[:3, :3] = self.scale * self.rotation
        a[:3, 3] = self.translation
        return a

    @property
    def angle_deg(self) -> float:
        """Rotation angle of R, degrees."""
        c = np.clip((np.trace(self.rotation) - 1.0) / 2.0, -1.0, 1.0)
        return float(np.degrees(np.arccos(c)))


def _midpoints(vertices: ArrayLike, topology: SymmetricTopology) -> NDArray[np.float64]:
    v = _single(vertices, topology)
    return 0.5 * (v + topology.swap(v))


def fit_symmetry_plane(
    vertices: ArrayLike,
    topology: SymmetricTopology,
    method: str = "midpoints",
) -> SymmetryPlane:
    """Best-fit symmetry plane of a mesh, closed form of §5.2 (eq. 3).

    Parameters
    ----------
    vertices : (N, 3) float
        Mesh in any pose, mm.
    topology : SymmetricTopology
        Its symmetric topology (pairs, midline).
    method : {"midpoints", "eq3", "robust"}
        "midpoints" (default, the paper's recipe): PCA of the pair midpoints ``m_i``.
        "eq3": the exact minimiser of eq. (3). With ``d_i = v_i - v_sym(i)`` and
        ``e_i = n . m_i - d`` the objective equals
        ``sum |d_i|^2 - sum (n . d_i)^2 + 4 sum e_i^2``, so the optimal offset is
        ``n . mean(m)`` and the optimal normal the eigenvector of the smallest eigenvalue of
        ``4 C_m - C_d`` (C_m the scatter of the midpoints about their centroid, C_d the
        second moment of the differences). The two agree exactly for a symmetric mesh; for
        an asymmetric one the midpoint PCA is only an approximation of eq. (3).
        "robust": eq. (3) iteratively reweighted over the pairs (Welsch weights with a
        lever-arm factor, :func:`robust_plane`), so that strongly asymmetric regions (a
        one-sided deformity) do not tilt the plane. On 100 ICT heads with directional and
        fluctuating asymmetry and a 10 mm one-sided occipital flattening, in random poses, the
        median / max error against the true plane is 0.30° / 0.65° against 0.58° / 1.87°
        (eq3) and 0.80° / 2.36° (midpoints) (``bench/bench_symmetry_plane.py``; the test on
        30 other heads: 0.22° / 0.70°); with a symmetric head and the deformity alone it is
        exact. The default stays "midpoints", although "robust" measured better: it is the
        paper's recipe, it is what other callers and every stored result were made with, and
        the full test suite has not been run with another default; "robust" costs about 10 ms
        per 11k-vertex head alone, a few ms each when many are fitted together (:func:`align_many`).
        The returned point is the weighted centroid of the midpoints.

    Returns
    -------
    SymmetryPlane
        Unit normal towards the subject's left (the side of ``topology.left``), the centroid
        of the midpoints as point, and its offset.

    Raises
    ------
    MeshInputError
        Wrong shape, non-finite coordinates, fewer than 3 vertices, no pairs, or a
        degenerate configuration (all midpoints on a line, or every pair coincident).

    Examples
    --------
    >>> import numpy as np
    >>> from symfactor_core.topology import SymmetricTopology
    >>> top = SymmetricTopology.from_pairs([[0, 1], [2, 3]], 5)
    >>> X = np.array([[1., 0, 0], [-1, 0, 0], [2, 1, 1], [-2, 1, 1], [0, 2, -1]]) + [5, 0, 0]
    >>> p = fit_symmetry_plane(X, top)
    >>> np.round(p.normal, 12) + 0.0, round(p.offset, 12)
    (array([1., 0., 0.]), 5.0)
    """
    return _fit_planes(_single(vertices, topology)[None], topology, method, what="mesh")[0]


def _single(vertices: ArrayLike, topology: SymmetricTopology) -> NDArray[np.float64]:
    v = topology.check_vertices(vertices, "mesh")
    if v.ndim != 2:
        raise MeshInputError(f"mesh has vertex array of shape {v.shape}; expected one (N, 3) mesh")
    return v.astype(np.float64, copy=False)


#: Weight function of the robust plane (issue 13 item 2): "welsch" ``exp(-(r / (c s))^2)``, or
#: "tukey" ``(1 - (r / (c s))^2)^2`` (0 beyond c s), s the median pair residual
ROBUST_RHO = "welsch"
ROBUST_RHOS = ("welsch", "tukey")
#: Welsch scale of the robust plane, in median pair residuals
ROBUST_WELSCH_C = 1.5
#: Tukey biweight cut-off, in median pair residuals (the robust plane's weight before 2026-12-18)
ROBUST_TUKEY_C = 3.0
#: Lever-arm exponent: each pair's weight is also ``(|d| / median |d| + 0.1) ** ROBUST_LEVER``
#: (|d| = the distance between the pair's vertices, a long lever on the plane's tilt); 0: none
ROBUST_LEVER = 0.25
#: at most this many reweighting iterations of the robust plane
ROBUST_MAX_ITER = 100

PLANE_METHODS = ("midpoints", "eq3", "robust")


def pair_terms(vertices: NDArray[np.float64], topology: SymmetricTopology,
               ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Per pair and midline vertex: difference, midpoint and vertex count.

    Parameters
    ----------
    vertices : (N, 3) float, mm
    topology : SymmetricTopology with M pairs and S midline vertices

    Returns
    -------
    d : (M + S, 3) float, mm
        ``v_left - v_right`` for the pairs, 0 for the midline vertices.
    m : (M + S, 3) float, mm
        Midpoints ``(v_left + v_right) / 2``; the vertex itself on the midline.
    count : (M + S,) float
        2 for a pair (two vertices), 1 for a midline vertex: with these weights the sums below
        are the sums over all N vertices of eq. (3).
    """
    v = np.asarray(vertices, dtype=np.float64)
    lv, rv, mv = v[topology.left], v[topology.right], v[topology.midline]
    d = np.concatenate([lv - rv, np.zeros_like(mv)])
    m = np.concatenate([0.5 * (lv + rv), mv])
    count = np.concatenate([np.full(len(lv), 2.0), np.ones(len(mv))])
    return d, m, count


def weighted_eq3_plane(d: NDArray[np.float64], m: NDArray[np.float64], w: NDArray[np.float64],
                       ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Minimiser of ``sum_i w_i ||Ref_p(v_i) - v_sym(i)||^2`` over planes p, closed form.

    Per pair the reflection residual is ``|d|^2 - (n . d)^2 + 4 (n . m - off)^2``, so the
    weighted optimum has ``off = n . m_bar`` (m_bar the weighted centroid of the midpoints)
    and n the eigenvector of the smallest eigenvalue of ``4 C_m - C_d``, with the weighted
    scatter ``C_m`` of the midpoints and second moment ``C_d`` of the differences.

    Parameters
    ----------
    d, m : (P, 3) float, mm (see :func:`pair_terms`)
    w : (P,) float >= 0, not all zero

    Returns
    -------
    normal : (3,) float, unit (sign arbitrary)
    point : (3,) float, mm, the weighted centroid of the midpoints
    """
    mbar = (w @ m) / w.sum()
    mc = m - mbar
    a = 4.0 * (mc * w[:, None]).T @ mc - (d * w[:, None]).T @ d
    _, vec = np.linalg.eigh(a)
    return vec[:, 0], mbar


def pair_residuals(d: NDArray[np.float64], m: NDArray[np.float64], normal: NDArray[np.float64],
                   point: NDArray[np.float64]) -> NDArray[np.float64]:
    """(P,) ``||Ref_p(v_left) - v_right||``, mm, for the plane through ``point`` with ``normal``.

    For a midline vertex it is twice its distance to the plane. At the true plane of a mesh
    ``S + A`` (S symmetric, A antisymmetric) it is ``2 |A|`` at the pair.
    """
    nd = d @ normal
    e = (m - point) @ normal
    return np.sqrt(np.maximum(np.einsum("ij,ij->i", d, d) - nd ** 2 + 4.0 * e ** 2, 0.0))


def robust_plane(vertices: NDArray[np.float64], topology: SymmetricTopology, c: float | None = None,
                 max_iter: int = ROBUST_MAX_ITER, rho: str = ROBUST_RHO, lever: float = ROBUST_LEVER,
                 ) -> tuple[NDArray[np.float64], NDArray[np.float64], int]:
    """Iteratively reweighted eq. (3) plane: Welsch (or Tukey) weights over the pairs' residuals.

    Start at the exact eq. (3) minimiser; then repeat: residual ``r_i`` of every pair and
    midline vertex (:func:`pair_residuals`), weight ``count_i g_i rho(r_i / (c med r))`` with
    ``rho(u) = exp(-u^2)`` (Welsch, the default) or ``(1 - u^2)^2``, 0 for u > 1 (Tukey), and
    the lever-arm factor ``g_i = (|d_i| / median |d| + 0.1) ** lever`` (|d_i| the distance
    between the pair's vertices, 0 on the midline, the median over the pairs), weighted
    closed-form plane (:func:`weighted_eq3_plane`), until the normal moves by less than
    1e-12. A one-sided
    deformity or any strongly asymmetric region then stops pulling on the plane; a symmetric
    mesh (median residual below 1e-7 of the pairs' rms difference, i.e. rounding) keeps the
    exact plane and the centroid. Many meshes at once: :func:`robust_planes` (the same result,
    vectorised).

    Parameters
    ----------
    vertices : (N, 3) float, mm
    topology : SymmetricTopology
    c : float, optional
        Scale in median residuals; default :data:`ROBUST_WELSCH_C` (1.5) for Welsch,
        :data:`ROBUST_TUKEY_C` (3) for Tukey.
    max_iter : int
    rho : {"welsch", "tukey"}
    lever : float
        Lever-arm exponent (0: every pair by its residual alone).

    Measured (``bench/bench_symmetry_plane.py``, heads with DA, FA and a 10 mm one-sided
    flattening; median / max degrees from the true plane): Welsch c = 1.5 with lever 0.25
    (the default) 0.296 / 0.646 on the bench's 100 heads, 0.376 / 1.131 and 0.337 / 0.917 on
    two other sets of 100, 0.222 / 0.700 on the 30 test heads; Tukey c = 3 without lever (the
    estimator before) 0.304 / 0.690, 0.386 / 1.165, 0.358 / 0.969 and 0.237 / 0.734. The
    variants tried and their numbers: ``BENCHMARKS.md``, "Symmetry plane".

    Returns
    -------
    normal : (3,) float, unit, sign arbitrary
    point : (3,) float, mm
    n_iter : int

    Raises
    ------
    MeshInputError
        Not one (N, 3) mesh of the topology's N vertices, non-finite coordinates, or a bad
        ``rho`` / ``c``.
    """
    d, m, count = pair_terms(_single(vertices, topology), topology)
    return _robust_from_terms(d, m, count, _robust_c(rho, c), max_iter, rho, lever)


def _robust_c(rho: str, c: float | None) -> float:
    if rho not in ROBUST_RHOS:
        raise MeshInputError(f"robust weight '{rho}' is unknown; use one of {', '.join(ROBUST_RHOS)}")
    if c is None:
        return ROBUST_WELSCH_C if rho == "welsch" else ROBUST_TUKEY_C
    c = float(c)
    if not (np.isfinite(c) and c > 0):
        raise MeshInputError(f"the robust plane's scale c must be a positive number, got {c}")
    return c


def _lever_factor(d: NDArray[np.float64], lever: float, norms: NDArray[np.float64] | None = None,
                  ) -> NDArray[np.float64]:
    """(..., P) ``(|d| / median |d| + 0.1) ** lever`` of pair differences d (..., P, 3); ones for lever 0.

    The median is over the pairs with |d| > 0 (the midline rows have d = 0 and get 0.1 ** lever).
    ``norms`` (..., P): the |d| already computed (``d`` is then not read).
    """
    dn = np.sqrt(np.einsum("...i,...i->...", d, d)) if norms is None else norms
    if lever == 0:
        return np.ones_like(dn)
    if dn.ndim == 1:
        med = np.median(dn[dn > 0]) if np.any(dn > 0) else 1.0
        return (dn / med + 0.1) ** lever
    pos = dn > 0
    if pos.any() and np.array_equal(pos, np.broadcast_to(pos[0], pos.shape)):
        med = np.median(dn[:, pos[0]], axis=1)                 # the same rows positive in every mesh
        return (dn / med[:, None] + 0.1) ** lever
    return np.stack([_lever_factor(di, lever) for di in d])


def _gather_pairs(stack: NDArray[np.float64], topology: SymmetricTopology,
                  ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The pairs and the midline vertices of a (K, N, 3) stack: (K, M, 6) ``[left, right]`` and (K, S, 3).

    One gather for both sides of each pair (a pair's two vertices side by side, so one batched
    product gives every second moment of the pairs). The pairs are taken in ascending order of
    their left index; every sum below is over pairs, so their order does not matter.
    """
    order = np.argsort(topology.left, kind="stable")
    both = np.stack([topology.left[order], topology.right[order]], axis=1).ravel()
    k = stack.shape[0]
    return (np.take(stack, both, axis=1).reshape(k, topology.n_pairs, 6),
            np.take(stack, topology.midline, axis=1))


def _bmm_t(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    """(K, 3, 3) ``a[k].T @ b[k]`` of (K, P, 3) stacks (one BLAS product per subject)."""
    return np.matmul(a.transpose(0, 2, 1), b)


def robust_planes(
    d: NDArray[np.float64], m: NDArray[np.float64], count: NDArray[np.float64],
    c: float | None = None, max_iter: int = ROBUST_MAX_ITER, rho: str = ROBUST_RHO, lever: float = ROBUST_LEVER,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.int64]]:
    """:func:`robust_plane` of K meshes at once, from their pair terms (vectorised over K).

    The fixed point of :func:`robust_plane`'s reweighting (the same start, weights and
    stopping point) is found for all meshes together: every evaluation of the reweighting map
    is a few batched products over the (K, P) pairs, one batched partition for the medians and
    one batched 3 x 3 ``eigh``, and the iterates are extrapolated by Anderson acceleration
    (memory 3, after 3 plain steps; the plane as two gnomonic angles about the eq. (3) normal
    and the offset), which takes about 14 evaluations where the plain iteration takes about 45.
    A mesh is done when one more plain step moves its normal by less than 1e-13 and its offset
    by less than 1e-10 mm; a mesh whose reweighting stops early in :func:`robust_plane`
    (median residual at rounding level, an exactly symmetric mesh, or no weight left) or that has not
    converged after ``max_iter`` evaluations is handed to :func:`robust_plane` itself. Equal
    to :func:`robust_plane` to 1e-9 degrees and 1e-8 mm (``tests/test_alignment_batched.py``).

    Parameters
    ----------
    d, m : (K, P, 3) float64, mm
        :func:`pair_terms` of each mesh (differences and midpoints; midline rows of d zero).
    count : (P,) float
        2 for a pair, 1 for a midline vertex.
    c, max_iter, rho, lever
        As :func:`robust_plane`.

    Returns
    -------
    normals : (K, 3) float64, unit, sign arbitrary
    points : (K, 3) float64, mm
    n_iter : (K,) int64
        Evaluations of the reweighting map per mesh.
    """
    k, p, _ = d.shape
    f = np.empty((k, 6, p))
    f[:, 0:3] = m.transpose(0, 2, 1)
    f[:, 3:6] = d.transpose(0, 2, 1)
    count = np.asarray(count, dtype=np.float64)
    c = _robust_c(rho, c)
    gain = count * _lever_factor(d, lever)
    normal, point, n_iter, failed = _robust_batch(f, count, gain, c, int(max_iter), rho)
    for i in np.flatnonzero(failed):
        normal[i], point[i], n_iter[i] = _robust_from_terms(d[i], m[i], count, c, max_iter, rho, lever)
    return normal, point, n_iter


#: Evaluations after which a mesh's accelerated robust fit is left to the plain iteration of
#: :func:`robust_plane` (a few meshes in a thousand, where the median residual keeps switching pairs)
_ANDERSON_MAX_EVALS = 50

#: A median pair residual below this fraction of the pairs' rms difference |d| is rounding (the
#: mesh is exactly symmetric; at head size about 1e-5 mm): the robust fit stops at its eq. (3)
#: start, whose point is then the centroid, instead of reweighting by rounding noise
_SCALE_FLOOR = 1e-7

#: Upper triangle (i <= j) of a 3 x 3 matrix, the order of the moment rows of :func:`_moment_rows`.
_TRIU = np.triu_indices(3)


def _moment_rows(f: NDArray[np.float64], count: NDArray[np.float64]) -> NDArray[np.float64]:
    """(K, 10, P) per-pair terms whose weighted sums are every moment of the weighted eq. (3) plane.

    Rows, each times the pair's fixed weight ``count`` ((P,) or (K, P): vertex count times the
    lever factor): ``4 m_i m_j - d_i d_j`` (i <= j, 6), ``m_i`` (3), 1 (so the last row is the
    fixed weights), from ``f`` (K, 6, P) with rows m_x, m_y, m_z, d_x, d_y, d_z. One
    matrix-vector product per mesh (``q @ u``, u the residual weights rho) gives them all, the
    total weight last (:func:`_plane_from_moments`).
    """
    k, _, p = f.shape
    q = np.empty((k, 10, p))
    tmp = np.empty((k, p))
    for row, (i, j) in enumerate(zip(*_TRIU)):
        np.multiply(f[:, i], f[:, j], out=q[:, row])
        q[:, row] *= 4.0
        np.multiply(f[:, 3 + i], f[:, 3 + j], out=tmp)
        q[:, row] -= tmp
    q[:, 6:9] = f[:, 0:3]
    q[:, 9] = 1.0
    q *= count[..., None, :] if count.ndim == 2 else count
    return q


def _plane_from_moments(mom: NDArray[np.float64], wsum: NDArray[np.float64],
                        ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Normals (sign arbitrary) and weighted centroids (K, 3) from (K, 10) weighted moments.

    The minimiser of :func:`weighted_eq3_plane`: the smallest eigenvector of
    ``4 (sum w m m^T - W mbar mbar^T) - sum w d d^T``.
    """
    k = mom.shape[0]
    mbar = mom[:, 6:9] / wsum[:, None]
    a = np.empty((k, 3, 3))
    i, j = _TRIU
    a[:, i, j] = mom[:, 0:6]
    a[:, j, i] = mom[:, 0:6]
    a -= (4.0 * wsum)[:, None, None] * mbar[:, :, None] * mbar[:, None, :]
    _, vec = np.linalg.eigh(a)
    return vec[:, :, 0].copy(), mbar


def _median_sqrt_rows(r2: NDArray[np.float64]) -> NDArray[np.float64]:
    """``np.median(sqrt(max(r2, 0)), axis=1)`` (the same values) from one partition of a copy of ``r2``.

    The square root is monotone, so the middle elements of ``r2`` are those of the residuals;
    for an even count the lower one is the largest of the lower half.
    """
    p = r2.shape[1]
    h = p // 2
    part = np.partition(r2, h, axis=1)
    upper = np.sqrt(np.maximum(part[:, h], 0.0))
    if p % 2:
        return upper
    lower = np.sqrt(np.maximum(part[:, :h].max(axis=1), 0.0))
    return (lower + upper) / 2.0


def _reweight(f: NDArray[np.float64], q: NDArray[np.float64], dd: NDArray[np.float64],
              c: float, normal: NDArray[np.float64], off: NDArray[np.float64], tiny: NDArray[np.float64],
              rho: str = ROBUST_RHO) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]:
    """One step of :func:`robust_plane` for K meshes from the plane ``n . x = off``.

    Squared residuals (:func:`pair_residuals`), the median residual, the weights
    ``exp(-r^2 / (c med)^2)`` (Welsch) or ``(1 - min(r^2 / (c med)^2, 1))^2`` (Tukey; the fixed
    weights are in ``q``, :func:`_moment_rows`), the weighted plane. Returns the new normals
    (sign arbitrary), points and whether the step was defined (median above rounding,
    :data:`_SCALE_FLOOR`, and some weight left; where it is not, :func:`robust_plane` stops).
    """
    nv = normal[:, None, :]
    e = np.matmul(nv, f[:, 0:3])[:, 0]
    e -= off[:, None]
    nd = np.matmul(nv, f[:, 3:6])[:, 0]
    nd *= nd
    r2 = np.subtract(dd, nd, out=nd)
    e *= e
    e *= 4.0
    r2 += e
    scale = _median_sqrt_rows(r2)
    ok = scale > tiny
    r2 *= (1.0 / (c * np.where(ok, scale, 1.0)) ** 2)[:, None]
    if rho == "welsch":
        np.negative(r2, out=r2)
        np.exp(r2, out=r2)
    else:
        np.minimum(r2, 1.0, out=r2)
        np.subtract(1.0, r2, out=r2)
        r2 *= r2                                               # the biweight, without the fixed weights
    mom = np.matmul(q, r2[:, :, None])[:, :, 0]
    wsum = mom[:, 9]
    ok &= wsum > 0
    new, point = _plane_from_moments(mom, np.where(ok, wsum, 1.0))
    return new, point, ok


def _robust_batch(f: NDArray[np.float64], count: NDArray[np.float64], gain: NDArray[np.float64], c: float,
                  max_iter: int, rho: str = ROBUST_RHO, mem: int = 3, plain: int = 3,
                  ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.int64], NDArray[np.bool_]]:
    """Anderson-accelerated fixed point of :func:`robust_plane` for K meshes (see :func:`robust_planes`).

    Returns normals, points, evaluations and a mask of the meshes left to :func:`robust_plane`.
    """
    k, _, p = f.shape
    dd = np.einsum("kip,kip->kp", f[:, 3:6], f[:, 3:6])
    q = _moment_rows(f, gain)
    mom0 = np.matmul(q, (count / gain)[:, :, None])[:, :, 0]  # the eq. (3) start: weights = counts
    n0, p0 = _plane_from_moments(mom0, mom0[:, 9])
    # a frame about the start normal: n = normalise(n0 + a u1 + b u2), plane n . x = off
    axis = np.eye(3)[np.argmin(np.abs(n0), axis=1)]
    u1 = np.cross(n0, axis)
    u1 /= np.linalg.norm(u1, axis=1)[:, None]
    u2 = np.cross(n0, u1)
    theta = np.zeros((k, 3))
    theta[:, 2] = np.einsum("ki,ki->k", n0, p0)
    normal, point = n0.copy(), p0.copy()
    n_iter = np.zeros(k, dtype=np.int64)
    failed = np.zeros(k, dtype=bool)
    hist_x: list[NDArray[np.float64]] = []
    hist_g: list[NDArray[np.float64]] = []
    act = np.arange(k)                                        # the meshes in the working arrays
    run = np.ones(k, dtype=bool)                              # ... and which of them still run
    ctiny = _SCALE_FLOOR * np.sqrt(dd.mean(axis=1))
    cf, cq, cdd, cn0, cu1, cu2 = f, q, dd, n0, u1, u2
    for it in range(1, min(max_iter, _ANDERSON_MAX_EVALS) + 1):
        th = theta[act]
        n = cn0 + th[:, 0:1] * cu1 + th[:, 1:2] * cu2
        n /= np.linalg.norm(n, axis=1)[:, None]
        new, pt, ok = _reweight(cf, cq, cdd, c, n, th[:, 2], ctiny, rho)
        new *= np.sign(np.einsum("ki,ki->k", new, cn0))[:, None]
        n_iter[act[run]] = it
        normal[act[run]] = new[run]
        point[act[run]] = pt[run]
        along = np.einsum("ki,ki->k", new, cn0)
        ok &= np.isfinite(along) & (np.abs(along) > 1e-6)       # else the plane left the frame: robust_plane
        along = np.where(ok, along, 1.0)
        g = np.stack([np.einsum("ki,ki->k", new, cu1) / along, np.einsum("ki,ki->k", new, cu2) / along,
                      np.einsum("ki,ki->k", new, pt)], axis=1)
        res = g - th
        done = (np.abs(res[:, 0:2]).max(axis=1) < 1e-13) & (np.abs(res[:, 2]) < 1e-10)
        failed[act[run & ~ok]] = True
        stop = done | ~ok | ~run
        hist_x.append(th)
        hist_g.append(g)
        if len(hist_x) > mem + 1:
            hist_x.pop(0)
            hist_g.pop(0)
        if it <= plain or len(hist_x) < 2:
            step = g
        else:
            gs = np.stack(hist_g, axis=1)                         # (Ka, h, 3)
            fs = gs - np.stack(hist_x, axis=1)
            df = np.diff(fs, axis=1)                              # (Ka, h - 1, 3)
            dg = np.diff(gs, axis=1)
            gamma = np.matmul(np.linalg.pinv(df.transpose(0, 2, 1), rcond=1e-12), fs[:, -1, :, None])
            step = g - np.matmul(dg.transpose(0, 2, 1), gamma)[:, :, 0]
        theta[act[~stop]] = step[~stop]
        run = ~stop
        if not run.any():
            break
        if run.sum() < 0.5 * run.size:                            # copy the running meshes' terms
            act = act[run]
            hist_x = [h[run] for h in hist_x]
            hist_g = [h[run] for h in hist_g]
            cf, cq, cdd, cn0, cu1, cu2, ctiny = (a[run] for a in (cf, cq, cdd, cn0, cu1, cu2, ctiny))
            run = run[run]
    failed[act[run]] = True                                       # not converged: the plain iteration
    return normal, point, n_iter, failed


def _robust_from_terms(d: NDArray[np.float64], m: NDArray[np.float64], count: NDArray[np.float64],
                       c: float, max_iter: int, rho: str = ROBUST_RHO, lever: float = ROBUST_LEVER,
                       ) -> tuple[NDArray[np.float64], NDArray[np.float64], int]:
    """:func:`robust_plane`'s iteration from one mesh's pair terms (d, m (P, 3), count (P,))."""
    normal, point = weighted_eq3_plane(d, m, count)
    gain = count * _lever_factor(d, lever)
    tiny = _SCALE_FLOOR * float(np.sqrt(np.mean(np.einsum("ij,ij->i", d, d))))
    it = 0
    for it in range(1, int(max_iter) + 1):  # noqa: B007 (returned)
        r = pair_residuals(d, m, normal, point)
        scale = float(np.median(r))
        if not scale > tiny:
            break
        if rho == "welsch":
            w = gain * np.exp(-(r / (c * scale)) ** 2)
        else:
            u = np.minimum(r / (c * scale), 1.0)
            w = gain * (1.0 - u ** 2) ** 2
        if not w.sum() > 0:
            break
        new, point = weighted_eq3_plane(d, m, w)
        if new @ normal < 0:
            new = -new
        moved = float(np.linalg.norm(new - normal))
        normal = new
        if moved < 1e-12:
            break
    return normal, point, it


def _fit_planes(
    stack: NDArray[np.float64], topology: SymmetricTopology, method: str, what: str = "mesh"
) -> list[SymmetryPlane]:
    """Closed-form planes of a (K, N, 3) stack, vectorised over K (see fit_symmetry_plane).

    The midpoint scatter, the second moment of the pair differences and the side check all
    come from 3 x 3 products of the gathered left, right and midline vertices (no (K, N, 3)
    temporary); the robust fit iterates all meshes together (:func:`robust_planes`).
    """
    if method not in PLANE_METHODS:
        raise MeshInputError(f"plane fitting method '{method}' is unknown; use one of {', '.join(PLANE_METHODS)}")
    if topology.n_vertices < 3:
        raise MeshInputError(
            f"{what} has {topology.n_vertices} vertices; a symmetry plane needs at least 3"
        )
    if topology.n_pairs == 0:
        raise MeshInputError(
            f"{what} has no symmetric vertex pairs (every vertex is on the midline), so the side "
            "of the subject's left is undefined; check the pairs file"
        )
    k, n, _ = stack.shape
    name = (lambda i: what) if k == 1 else (lambda i: f"{what} {i}")
    pairs, sv = _gather_pairs(stack, topology)
    # Moments about a provisional centre (the first vertex) keep the sums well scaled far
    # from the origin: midpoints m_i = (v_i + v_sym(i)) / 2 of all N vertices (a pair's
    # midpoint twice), differences d = v_left - v_right of the pairs.
    shift = stack[:, 0, :].copy()
    add_per_mesh(pairs.reshape(k, 2 * topology.n_pairs, 3), -shift)
    add_per_mesh(sv, -shift)
    lv, rv = pairs[:, :, :3], pairs[:, :, 3:]
    s_lr = np.ones(pairs.shape[1]) @ pairs                   # (K, 6): sums of the left and the right
    s_l, s_r, s_s = s_lr[:, :3], s_lr[:, 3:], np.ones(sv.shape[1]) @ sv
    centroid = (s_l + s_r + s_s) / n                          # mean of the midpoints, shifted
    g = _bmm_t(pairs, pairs)                                  # (K, 6, 6): [[ll, lr], [rl, rr]]
    ll, rr, lr = g[:, :3, :3], g[:, 3:, 3:], g[:, :3, 3:]
    cross = lr + lr.transpose(0, 2, 1)
    mm = 0.5 * (ll + rr + cross) + _bmm_t(sv, sv)           # sum over vertices of m m^T
    cov = mm / n - centroid[:, :, None] * centroid[:, None, :]
    cov = 0.5 * (cov + cov.transpose(0, 2, 1))
    evals, evecs = np.linalg.eigh(cov)  # ascending
    scale = np.maximum(evals[:, 2], np.finfo(float).tiny)
    bad = (evals[:, 1] <= 1e-12 * scale) | (evals[:, 2] <= 0)
    if np.any(bad):
        raise MeshInputError(
            f"{name(int(np.argmax(bad)))}: the midpoints of the vertex pairs lie on a line or a "
            "point, so the symmetry plane is undefined; the mesh is degenerate or the pairs file "
            "does not match the mesh"
        )
    dd = ll + rr - cross                                      # sum over pairs of d d^T
    if method == "eq3":
        # every pair contributes d and -d (both orders of i, sym(i)): 2 sum over pairs
        evals, evecs = np.linalg.eigh(4.0 * cov - 2.0 * dd / n)
    normal = evecs[:, :, 0]
    centroid = centroid + shift
    if method == "robust":
        mp = topology.n_pairs
        c0 = centroid - shift                                     # about the centroid: small moments
        f = np.zeros((k, 6, mp + topology.n_midline))             # rows m, d (see _moment_rows)
        f[:, 0:3, :mp] = (lv + rv).transpose(0, 2, 1)
        f[:, 0:3, :mp] *= 0.5
        f[:, 0:3, mp:] = sv.transpose(0, 2, 1)
        f[:, 0:3] -= c0[:, :, None]
        f[:, 3:6, :mp] = (lv - rv).transpose(0, 2, 1)
        del lv, rv, sv, pairs
        count = np.concatenate([np.full(mp, 2.0), np.ones(topology.n_midline)])
        dn = f[:, 3] ** 2
        dn += f[:, 4] ** 2
        dn += f[:, 5] ** 2
        gain = count * _lever_factor(f[:, 3:6].transpose(0, 2, 1), ROBUST_LEVER, norms=np.sqrt(dn, out=dn))
        normal, point, _, failed = _robust_batch(f, count, gain, _robust_c(ROBUST_RHO, None), ROBUST_MAX_ITER)
        point += c0
        for i in np.flatnonzero(failed):
            normal[i], point[i], _ = robust_plane(stack[i], topology)     # in the input's frame
            point[i] -= shift[i]
        centroid = point + shift
    span = np.sqrt(np.trace(dd, axis1=1, axis2=2) / topology.n_pairs)
    flat = ~(span > 1e-9 * np.sqrt(scale))
    if np.any(flat):
        raise MeshInputError(
            f"{name(int(np.argmax(flat)))}: every vertex coincides with its symmetric partner, so "
            "the symmetry plane is undefined; the pairs file does not match the mesh"
        )
    side = np.einsum("ki,ki->k", s_l - s_r, normal)
    if np.any(side == 0):
        raise MeshInputError(
            f"{name(int(np.argmax(side == 0)))}: the left and right vertices are not separated by "
            "the fitted plane; the pairs file does not match the mesh"
        )
    normal = normal * np.sign(side)[:, None]
    return [
        SymmetryPlane(normal=normal[i], offset=float(normal[i] @ centroid[i]), point=centroid[i])
        for i in range(k)
    ]


def rotation_between(a: ArrayLike, b: ArrayLike) -> NDArray[np.float64]:
    """Rotation of least angle taking direction ``a`` (3,) onto direction ``b`` (3,).

    Axis-angle (Rodrigues) form ``R = cos I + sin [k]x + (1 - cos) k k^T`` with the angle from
    ``atan2(|a x b|, a . b)``: no division by ``1 + cos``, so it is exact and orthonormal near
    ``a = -b``. For ``a = -b`` exactly (rotation by 180 degrees about any perpendicular axis)
    the axis perpendicular to ``a`` closest to the coordinate axis least aligned with ``a`` is used.

    Returns
    -------
    (3, 3) float
        Proper rotation with ``R @ a_hat == b_hat``.
    """
    av = _vec3(a, "direction")
    bv = _vec3(b, "direction")
    av = av / np.linalg.norm(av)
    bv = bv / np.linalg.norm(bv)
    axis = np.cross(av, bv)
    s = np.linalg.norm(axis)
    c = float(av @ bv)
    if s == 0.0:
        if c > 0:
            return np.eye(3)
        e = np.eye(3)[np.argmin(np.abs(av))]
        k = e - (e @ av) * av
        k /= np.linalg.norm(k)
        return 2.0 * np.outer(k, k) - np.eye(3)
    k = axis / s
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    r = c * np.eye(3) + s * kx + (1.0 - c) * np.outer(k, k)
    # re-orthonormalise against rounding (polar factor via SVD)
    u, _, vt = np.linalg.svd(r)
    return u @ vt


def _rotations_to_x(normals: NDArray[np.float64]) -> NDArray[np.float64]:
    """(K, 3, 3) :func:`rotation_between` ``(normals[k], +x)`` for K unit normals, vectorised."""
    a = normals / np.linalg.norm(normals, axis=1)[:, None]
    k = a.shape[0]
    axis = np.zeros((k, 3))
    axis[:, 1] = a[:, 2]                                      # a x (1, 0, 0)
    axis[:, 2] = -a[:, 1]
    s = np.linalg.norm(axis, axis=1)
    c = a[:, 0]
    out = np.empty((k, 3, 3))
    regular = s != 0.0
    if regular.any():
        kk = axis[regular] / s[regular, None]
        kx = np.zeros((kk.shape[0], 3, 3))
        kx[:, 0, 1], kx[:, 0, 2] = -kk[:, 2], kk[:, 1]
        kx[:, 1, 0], kx[:, 1, 2] = kk[:, 2], -kk[:, 0]
        kx[:, 2, 0], kx[:, 2, 1] = -kk[:, 1], kk[:, 0]
        cr, sr = c[regular, None, None], s[regular, None, None]
        r = cr * np.eye(3) + sr * kx + (1.0 - cr) * (kk[:, :, None] * kk[:, None, :])
        u, _, vt = np.linalg.svd(r)
        out[regular] = np.matmul(u, vt)
    for i in np.flatnonzero(~regular):
        out[i] = rotation_between(a[i], [1.0, 0.0, 0.0])
    return out


def plane_to_x0_transform(plane: SymmetryPlane, up: ArrayLike | None = None) -> RigidTransform:
    """Rigid transform mapping ``plane`` onto x = 0, its normal to +x and its point to 0.

    Parameters
    ----------
    plane : SymmetryPlane
    up : (3,) float, optional
        A direction whose projection onto the plane is sent to +y (so the in-plane rotation
        is fixed by it). If omitted, the rotation of least angle taking the normal to +x is
        used: no in-plane twist is added, and the remaining rotation about x is left to
        symmetry-aware GPA (§5.4).

    Returns
    -------
    RigidTransform
        ``y = x @ R.T + t`` with ``R @ normal = [1, 0, 0]`` and ``R @ point + t = 0``.

    Raises
    ------
    MeshInputError
        If ``up`` is (nearly) parallel to the normal.
    """
    n = plane.normal
    if up is None:
        r = rotation_between(n, [1.0, 0.0, 0.0])
    else:
        u = _vec3(up, "up direction")
        u = u - (u @ n) * n
        nu = np.linalg.norm(u)
        if not nu > 1e-9 * max(1.0, float(np.linalg.norm(up))):
            raise MeshInputError("the 'up' direction is parallel to the symmetry-plane normal")
        u /= nu
        w = np.cross(n, u)
        r = np.stack([n, u, w])  # rows: images of x, y, z axes' preimages
    return RigidTransform(r, -(r @ plane.point), 1.0)


def align_to_symmetry_plane(
    vertices: ArrayLike,
    topology: SymmetricTopology,
    upright: bool = False,
    method: str = "midpoints",
) -> tuple[NDArray[np.float64], SymmetryPlane, RigidTransform]:
    """Fit the symmetry plane (§5.2) and move the mesh so that it is x = 0.

    Parameters
    ----------
    vertices : (N, 3) float
        Mesh in any pose, mm. Not modified.
    topology : SymmetricTopology
    upright : bool
        False (default): least-angle rotation of the normal onto +x. True: also turn the
        plane so that the principal axis of the midpoints (largest spread, for a head
        usually the vertical) is +y, signed to stay closest to the input's +y.
    method : {"midpoints", "eq3", "robust"}
        Plane fit, see :func:`fit_symmetry_plane` (default "midpoints", the paper's recipe).

    Returns
    -------
    aligned : (N, 3) float64
        ``transform.apply(vertices)``, symmetry plane at x = 0, left on +x, mm.
    plane : SymmetryPlane
        The fitted plane in the input's frame.
    transform : RigidTransform
        The input-to-aligned transform.
    """
    plane = fit_symmetry_plane(vertices, topology, method=method)
    up = None
    if upright:
        mid = _midpoints(vertices, topology)
        c = mid - mid.mean(axis=0)
        _, evecs = np.linalg.eigh(c.T @ c)
        up = evecs[:, 2]
        base = rotation_between(plane.normal, [1.0, 0.0, 0.0])
        if (base @ up)[1] < 0:
            up = -up
    transform = plane_to_x0_transform(plane, up=up)
    aligned = transform.apply(np.asarray(vertices, dtype=float))
    return aligned, plane, transform


def align_many(
    stack: ArrayLike,
    topology: SymmetricTopology,
    method: str = "midpoints",
    out: NDArray[np.float64] | None = None,
) -> tuple[NDArray[np.float64], list[SymmetryPlane], list[RigidTransform]]:
    """:func:`align_to_symmetry_plane` of every mesh of a stack, vectorised.

    Parameters
    ----------
    stack : (K, N, 3) float
        Meshes in any pose, mm. Not modified.
    topology : SymmetricTopology
    method : {"midpoints", "eq3", "robust"}
    out : (K, N, 3) float64, optional
        Where to write the aligned meshes (a new array by default); not the input, nor an
        array sharing memory with it (refused).

    Returns
    -------
    aligned : (K, N, 3) float64
        Each mesh with its symmetry plane at x = 0 (least-angle rotation of its normal);
        ``out`` if given.
    planes : list of SymmetryPlane
        In each input's frame.
    transforms : list of RigidTransform
        Input-to-aligned, per mesh.

    Raises
    ------
    MeshInputError
        Not a (K, N, 3) stack of the topology's meshes (a list of meshes of different vertex
        counts included), non-finite coordinates, an unknown ``method``, or an ``out`` that
        shares memory with the input.
    """
    x = topology.check_vertices(stack, "meshes")
    if x.ndim != 3:
        raise MeshInputError(f"expected a stack of meshes (K, N, 3), got shape {x.shape}")
    if out is not None and np.shares_memory(out, x):
        raise MeshInputError("out shares memory with the input meshes; give a separate array "
                             "(align_many does not modify its input)")
    x = x.astype(np.float64, copy=False)
    planes = _fit_planes(x, topology, method, what="mesh")
    # plane_to_x0_transform of every plane, vectorised (the same least-angle rotations)
    rot = _rotations_to_x(np.stack([p.normal for p in planes]))
    trans = -np.einsum("kij,kj->ki", rot, np.stack([p.point for p in planes]))
    transforms = [RigidTransform._trusted(rot[i], trans[i]) for i in range(len(planes))]
    return transform_stack(x, rot, trans, out=out), planes, transforms
