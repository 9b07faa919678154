"""Symmetric topology of a mesh (paper §4).

A mesh of ``N = 2M + S`` vertices has a symmetric topology when every vertex ``i`` has a
partner ``sym(i)``: ``M`` pairs of proper symmetric vertices (left, right) and ``S``
self-symmetric (midline) vertices with ``sym(i) == i``. Meshes keep their own vertex order;
:attr:`SymmetricTopology.order` is the permutation into the paper's left / self / right order.

The reduced representation of a symmetric mesh (eq. 1) stores the left vertices (x, y, z)
followed by the y, z of the midline vertices, ``3M + 2S`` values::

    x_sym = [x_l1, y_l1, z_l1, ..., x_lM, y_lM, z_lM, y_s1, z_s1, ..., y_sS, z_sS]

:meth:`SymmetricTopology.expand` is ``T x_sym`` and :meth:`SymmetricTopology.expand_adjoint`
is ``T^T x``; neither builds T, G or the selection matrices.

Conventions: +x is the subject's left, the symmetry plane is x = 0, vertices are (N, 3) in mm,
and a flat vector of a mesh is ``vec(X) = [x1, y1, z1, x2, ...]`` (vertex-interleaved).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import MeshInputError, TopologyError
from .geometry import as_stack_array, check_vertices, finite_rows

__all__ = ["SymmetricTopology", "REFLECT", "orient_pairs", "ORIENT_MAX_TILT_DEG"]

#: The reflection ``F = diag(-1, 1, 1)`` about the x = 0 plane, as a broadcastable (3,) vector.
REFLECT = np.array([-1.0, 1.0, 1.0])


def _as_index_array(values: ArrayLike, name: str) -> NDArray[np.int64]:
    arr = np.asarray(values)
    if arr.dtype.kind not in "iu":
        if arr.size and np.issubdtype(arr.dtype, np.floating) and np.all(np.mod(arr, 1) == 0):
            arr = arr.astype(np.int64)
        elif arr.size:
            raise TopologyError(f"{name} must hold whole vertex indices, got dtype {arr.dtype}")
    return arr.astype(np.int64, copy=False)


@dataclass(frozen=True, eq=False)
class SymmetricTopology:
    """Left / midline / right structure of a mesh with symmetric topology.

    Build one with :meth:`from_mirror` or :meth:`from_pairs`; the constructor takes the
    already-validated parts.

    Attributes
    ----------
    left : (M,) int
        Indices of the left (+x) vertex of each pair.
    right : (M,) int
        Indices of the right vertex of each pair: ``right[k] == sym(left[k])``.
    midline : (S,) int
        Indices of the self-symmetric vertices, ascending.
    n_vertices : int
        N = 2M + S.
    """

    left: NDArray[np.int64]
    right: NDArray[np.int64]
    midline: NDArray[np.int64]
    n_vertices: int
    mirror: NDArray[np.int64] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        mirror = np.arange(self.n_vertices, dtype=np.int64)
        mirror[self.left] = self.right
        mirror[self.right] = self.left
        for a in (self.left, self.right, self.midline, mirror):
            a.setflags(write=False)
        object.__setattr__(self, "mirror", mirror)

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_mirror(cls, mirror: ArrayLike, vertices: ArrayLike | None = None, *,
                    provisional: bool = False) -> SymmetricTopology:
        """Build from a mirror array (``mirror[i]`` = index of i's partner), sides by geometry.

        A mirror array says which vertices are partners, not which of the two is the
        subject's left. With ``vertices`` the sides are oriented by geometry (see
        :func:`orient_pairs`): the direction the pairs are spread along is the symmetry plane's
        normal; it is signed to point to +x (+x is the subject's left in the usual frame) and
        each pair's left is the vertex further along it. When that cannot be decided, or
        without vertices, this refuses rather than guess.

        Parameters
        ----------
        mirror : (N,) int
            Must be an involution: ``mirror[mirror[i]] == i`` for every i.
        vertices : (N, 3) float, mm, optional
            The mesh, in the usual frame up to a tilt of less than 45° (the symmetry plane's
            normal within 45° of the x axis).
        provisional : bool
            Without vertices, keep the index order (the smaller index in ``left``) for a caller
            that orients the sides itself later (e.g. ``correspondence.orient_topology``, or a
            plane fit that ignores sides); ``left`` is then NOT the subject's left.

        Raises
        ------
        TopologyError
            If ``mirror`` is not an involution on ``0..N-1``; without ``vertices`` (unless
            ``provisional``); if the vertices cannot orient the sides (see :func:`orient_pairs`).
        """
        m = _as_index_array(mirror, "mirror").ravel()
        n = m.size
        if n == 0:
            raise TopologyError("the mirror array is empty")
        if m.min() < 0 or m.max() >= n:
            bad = int(np.flatnonzero((m < 0) | (m >= n))[0])
            raise TopologyError(
                f"mirror[{bad}] = {int(m[bad])} is not a vertex index (0..{n - 1})"
            )
        ar = np.arange(n)
        not_inv = np.flatnonzero(m[m] != ar)
        if not_inv.size:
            i = int(not_inv[0])
            raise TopologyError(
                f"the mirror table is not an involution: vertex {i} -> {int(m[i])} -> "
                f"{int(m[m[i]])}; {not_inv.size} vertices are affected. Each vertex must be "
                "the partner of its partner."
            )
        a = ar[m > ar]
        b = m[a]
        if vertices is not None:
            v = check_vertices(vertices, "the vertices that orient the mirror table")
            if v.shape != (n, 3):
                raise TopologyError(f"vertices have shape {v.shape}, expected ({n}, 3)")
            swap = ~orient_pairs(v, a, b)
            a, b = np.where(swap, b, a), np.where(swap, a, b)
        elif not provisional:
            raise TopologyError(
                "a mirror array says which vertices are partners but not which one is the subject's "
                "left; pass the mesh's vertices (vertices=..., in the usual frame: +x = subject's left) "
                "to orient the sides, or build it with from_pairs((left, right) pairs)"
            )
        return cls(left=a, right=b, midline=ar[m == ar], n_vertices=n)

    @classmethod
    def from_pairs(
        cls,
        pairs: ArrayLike,
        n_vertices: int,
        midline: ArrayLike | None = None,
    ) -> SymmetricTopology:
        """Build from a list of (left, right) pairs.

        Parameters
        ----------
        pairs : (M, 2) int
            ``(left, right)`` vertex indices, left = +x (the subject's left).
        n_vertices : int
            N, the number of vertices of the mesh.
        midline : (S,) int, optional
            Self-symmetric vertices. If omitted, every vertex in no pair is midline. If given,
            pairs and midline must cover every vertex exactly once.

        Raises
        ------
        TopologyError
            If an index is out of range, a vertex appears twice, or (with ``midline``) a
            vertex is in neither list.
        """
        p = _as_index_array(pairs, "pairs")
        if p.size == 0:
            p = p.reshape(0, 2)
        if p.ndim != 2 or p.shape[1] != 2:
            raise TopologyError(f"pairs must be an (M, 2) array of (left, right), got shape {p.shape}")
        n = int(n_vertices)
        if p.size and (p.min() < 0 or p.max() >= n):
            raise TopologyError(f"a pair names a vertex outside 0..{n - 1}")
        if np.any(p[:, 0] == p[:, 1]):
            k = int(np.flatnonzero(p[:, 0] == p[:, 1])[0])
            raise TopologyError(f"pair {k} joins vertex {int(p[k, 0])} to itself; put it in the midline")
        counts = np.bincount(p.ravel(), minlength=n)
        if np.any(counts > 1):
            i = int(np.flatnonzero(counts > 1)[0])
            raise TopologyError(
                f"vertex {i} appears in {int(counts[i])} pairs; the pairing is not an involution"
            )
        if midline is None:
            mid = np.flatnonzero(counts == 0)
        else:
            mid = np.unique(_as_index_array(midline, "midline").ravel())
            if mid.size and (mid.min() < 0 or mid.max() >= n):
                raise TopologyError(f"a midline index lies outside 0..{n - 1}")
            if np.any(counts[mid] > 0):
                i = int(mid[counts[mid] > 0][0])
                raise TopologyError(f"vertex {i} is both in a pair and on the midline")
            covered = counts.copy()
            covered[mid] += 1
            if np.any(covered == 0):
                i = int(np.flatnonzero(covered == 0)[0])
                raise TopologyError(
                    f"vertex {i} is neither in a pair nor on the midline "
                    f"({int(np.sum(covered == 0))} such vertices)"
                )
        return cls(left=p[:, 0].copy(), right=p[:, 1].copy(), midline=mid, n_vertices=n)

    # ------------------------------------------------------------------ sizes and order
    @property
    def n_pairs(self) -> int:
        """M, the number of proper symmetric pairs."""
        return int(self.left.size)

    @property
    def n_midline(self) -> int:
        """S, the number of self-symmetric vertices."""
        return int(self.midline.size)

    @property
    def n_reduced(self) -> int:
        """3M + 2S, the length of the reduced representation ``x_sym``."""
        return 3 * self.n_pairs + 2 * self.n_midline

    @property
    def order(self) -> NDArray[np.int64]:
        """(N,) permutation into the paper's order: left pairs, midline, right pairs.

        ``X[order]`` is the mesh in left / self / right order, with ``sym`` of §4.
        """
        return np.concatenate([self.left, self.midline, self.right])

    @property
    def pairs(self) -> NDArray[np.int64]:
        """(M, 2) the (left, right) pairs."""
        return np.stack([self.left, self.right], axis=1)

    def sym(self, i: ArrayLike) -> NDArray[np.int64] | int:
        """Index of the symmetric partner of vertex (or vertices) ``i``."""
        out = self.mirror[np.asarray(i)]
        return int(out) if np.ndim(out) == 0 else out

    def side(self) -> NDArray[np.int8]:
        """(N,) +1 for left vertices, -1 for right, 0 for midline."""
        s = np.zeros(self.n_vertices, dtype=np.int8)
        s[self.left] = 1
        s[self.right] = -1
        return s

    def __repr__(self) -> str:
        return (
            f"SymmetricTopology(n_vertices={self.n_vertices}, n_pairs={self.n_pairs}, "
            f"n_midline={self.n_midline})"
        )

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, SymmetricTopology):
            return NotImplemented
        return (
            self.n_vertices == other.n_vertices
            and np.array_equal(self.mirror, other.mirror)
            and np.array_equal(self.side(), other.side())
        )

    __hash__ = None  # type: ignore[assignment]

    # ------------------------------------------------------------------ flat index tables
    # The operators below gather columns of (..., 3N) flat stacks with np.take, which is
    # several times faster on a paper-scale stack (1212 x 33,744) than fancy indexing along
    # the vertex axis of (..., N, 3).
    @cached_property
    def _left3(self) -> NDArray[np.int64]:
        return (3 * self.left[:, None] + np.arange(3)).ravel()

    @cached_property
    def _right3(self) -> NDArray[np.int64]:
        return (3 * self.right[:, None] + np.arange(3)).ravel()

    @cached_property
    def _mid2(self) -> NDArray[np.int64]:
        return (3 * self.midline[:, None] + np.arange(1, 3)).ravel()

    @cached_property
    def _mirror3(self) -> NDArray[np.int64]:
        return (3 * self.mirror[:, None] + np.arange(3)).ravel()

    @cached_property
    def _sign3(self) -> NDArray[np.float64]:
        return np.tile(REFLECT, self.n_vertices)

    @cached_property
    def _gather(self) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
        """Index into ``[x_sym, 0]`` and sign of each entry of ``vec(T x_sym)``."""
        m3 = 3 * self.n_pairs
        g = np.empty(3 * self.n_vertices, dtype=np.int64)
        sign = np.ones(3 * self.n_vertices)
        g[self._left3] = np.arange(m3)
        g[self._right3] = np.arange(m3)
        sign[self._right3] = np.tile(REFLECT, self.n_pairs)
        g[self._mid2] = m3 + np.arange(2 * self.n_midline)
        g[3 * self.midline] = self.n_reduced  # the appended zero
        sign[3 * self.midline] = 0.0
        return g, sign

    def _flat(self, vertices: ArrayLike) -> tuple[NDArray[np.float64], tuple[int, ...]]:
        v = np.asarray(vertices, dtype=float)
        if v.ndim < 2 or v.shape[-2:] != (self.n_vertices, 3):
            raise MeshInputError(
                f"vertex array of shape {v.shape} does not match the topology's "
                f"{self.n_vertices} vertices; (..., {self.n_vertices}, 3) is needed"
            )
        lead = v.shape[:-2]
        return v.reshape(*lead, 3 * self.n_vertices), lead

    # ------------------------------------------------------------------ checks
    def check_vertices(self, vertices: ArrayLike, what: str = "mesh") -> NDArray[np.float64]:
        """Return ``vertices`` as an array of shape (..., N, 3) with N this topology's vertex count, or raise.

        One mesh (N, 3) is checked by :func:`symfactor_core.geometry.check_vertices` (and returned
        as float64); a stack keeps its float dtype (float32 stacks stay float32 for memory).

        Raises
        ------
        MeshInputError
            If the meshes are not one regular array (a list of meshes of different vertex
            counts), the last two axes are not (N, 3) or a coordinate is not finite.
        """
        vertices = as_stack_array(vertices, what)
        if vertices.ndim == 2:
            v = check_vertices(vertices, what)
            if v.shape[0] != self.n_vertices:
                raise MeshInputError(
                    f"{what} has vertex array of shape {v.shape}; the template has "
                    f"{self.n_vertices} vertices, so ({self.n_vertices}, 3) is needed"
                )
            return v
        v = np.asarray(vertices)
        if v.dtype.kind not in "fiu":
            raise MeshInputError(f"{what}: vertex coordinates must be numbers, got dtype {v.dtype}")
        if v.ndim < 2 or v.shape[-2:] != (self.n_vertices, 3):
            raise MeshInputError(
                f"{what} has vertex array of shape {v.shape}; the template has "
                f"{self.n_vertices} vertices, so (..., {self.n_vertices}, 3) is needed"
            )
        if v.dtype.kind == "f" and v.size and not finite_rows(v.reshape(-1, 3 * self.n_vertices)).all():
            raise MeshInputError(f"{what} has non-finite (NaN or infinite) coordinates")
        return v

    def is_symmetric(self, vertices: ArrayLike, atol: float = 1e-9) -> bool:
        """True when the mesh is exactly symmetric about x = 0 to ``atol`` mm."""
        v = np.asarray(vertices, dtype=float)
        return bool(
            np.all(np.abs(self.reflect(v) - v) <= atol)
        )

    # ------------------------------------------------------------------ symmetry operators
    def reflect(self, vertices: ArrayLike) -> NDArray[np.float64]:
        """Mirror image with partners swapped: ``X*[i] = F X[sym(i)]``.

        Parameters
        ----------
        vertices : (..., N, 3) float

        Returns
        -------
        (..., N, 3) float
            The mesh reflected about x = 0 and relabelled, so that it is in correspondence
            with the input. A mesh is symmetric iff ``reflect(X) == X``.
        """
        flat, lead = self._flat(vertices)
        out = np.take(flat, self._mirror3, axis=-1)
        out *= self._sign3
        return out.reshape(*lead, self.n_vertices, 3)

    def swap(self, vertices: ArrayLike) -> NDArray[np.float64]:
        """Partners swapped without reflecting: ``out[i] = X[sym(i)]``, (..., N, 3)."""
        flat, lead = self._flat(vertices)
        return np.take(flat, self._mirror3, axis=-1).reshape(*lead, self.n_vertices, 3)

    def pair_difference(self, vertices: ArrayLike) -> NDArray[np.float64]:
        """Left minus right vertex of each pair, ``X[left] - X[right]``, (..., M, 3)."""
        flat, lead = self._flat(vertices)
        d = np.take(flat, self._left3, axis=-1)
        d -= np.take(flat, self._right3, axis=-1)
        return d.reshape(*lead, self.n_pairs, 3)

    def symmetric_part(self, vertices: ArrayLike) -> NDArray[np.float64]:
        """Left-right average ``(X + X*) / 2``, (..., N, 3): Euclidean symmetrisation."""
        v = np.asarray(vertices, dtype=float)
        return 0.5 * (v + self.reflect(v))

    def asymmetric_part(self, vertices: ArrayLike) -> NDArray[np.float64]:
        """``(X - X*) / 2``, (..., N, 3), antisymmetric; adds to :meth:`symmetric_part` to X."""
        v = np.asarray(vertices, dtype=float)
        return 0.5 * (v - self.reflect(v))

    # ------------------------------------------------------------------ reduced representation
    def reduce(self, vertices: ArrayLike) -> NDArray[np.float64]:
        """Reduced representation ``x_sym`` of a mesh, (..., 3M + 2S).

        For a symmetric mesh this is lossless (``expand(reduce(X)) == X``). For any other mesh
        it is the selection of §4 (left vertices, midline y, z); use :meth:`reduce_symmetric`
        for the reduced form of its Euclidean symmetrisation.

        Parameters
        ----------
        vertices : (..., N, 3) float, mm
        """
        flat, _ = self._flat(vertices)
        return np.concatenate([np.take(flat, self._left3, axis=-1), np.take(flat, self._mid2, axis=-1)], axis=-1)

    def reduce_symmetric(self, vertices: ArrayLike) -> NDArray[np.float64]:
        """``reduce(symmetric_part(X))`` in one pass, (..., 3M + 2S).

        The left entries are ``(v_l + F v_r) / 2``; the midline entries are y, z (the
        midline x of the symmetric part is 0).
        """
        out = self.expand_adjoint(vertices)
        out[..., : 3 * self.n_pairs] *= 0.5
        return out

    def expand(self, x_sym: ArrayLike) -> NDArray[np.float64]:
        """Full symmetric mesh ``T x_sym`` (eq. 1) as (..., N, 3).

        Parameters
        ----------
        x_sym : (..., 3M + 2S) float
        """
        xs = np.asarray(x_sym, dtype=float)
        if xs.shape[-1] != self.n_reduced:
            raise MeshInputError(
                f"reduced vector has length {xs.shape[-1]}, expected 3M + 2S = {self.n_reduced}"
            )
        lead = xs.shape[:-1]
        gather, sign = self._gather
        ext = np.concatenate([xs, np.zeros((*lead, 1))], axis=-1)
        out = np.take(ext, gather, axis=-1)
        out *= sign
        out[..., 3 * self.midline] = 0.0  # exact zeros (no -0.0)
        return out.reshape(*lead, self.n_vertices, 3)

    def expand_adjoint(self, vertices: ArrayLike) -> NDArray[np.float64]:
        """``T^T vec(X)``, (..., 3M + 2S): the adjoint of :meth:`expand`.

        ``expand_adjoint(X) . x_sym == vec(X) . vec(expand(x_sym))`` for all X, x_sym.
        """
        flat, lead = self._flat(vertices)
        m3 = 3 * self.n_pairs
        out = np.empty((*lead, self.n_reduced))
        left = out[..., :m3]
        np.take(flat, self._left3, axis=-1, out=left)
        right = np.take(flat, self._right3, axis=-1)
        right *= self._sign3[: m3]
        left += right
        del right
        np.take(flat, self._mid2, axis=-1, out=out[..., m3:])
        return out

    def reduced_weights(self) -> NDArray[np.float64]:
        """(3M + 2S,) diagonal of ``T^T T``: 2 for left entries, 1 for midline y, z.

        ``||T x_sym||^2 == sum(reduced_weights() * x_sym**2)``.
        """
        return np.concatenate([np.full(3 * self.n_pairs, 2.0), np.ones(2 * self.n_midline)])

    def expand_basis(self, basis: ArrayLike) -> NDArray[np.float64]:
        """Expand reduced basis vectors to full flat vectors.

        Parameters
        ----------
        basis : (k, 3M + 2S) float
            One reduced vector per row.

        Returns
        -------
        (k, 3N) float
            ``(T @ basis.T).T``, each row a vertex-interleaved full vector.
        """
        b = np.asarray(basis, dtype=float)
        return self.expand(b).reshape(b.shape[0], 3 * self.n_vertices)

    def reduced_vertex_index(self) -> NDArray[np.int64]:
        """(3M + 2S,) index of the vertex each reduced entry belongs to."""
        return np.concatenate([np.repeat(self.left, 3), np.repeat(self.midline, 2)])

    # ------------------------------------------------------------------ serialisation
    def to_arrays(self) -> dict[str, NDArray[np.int64]]:
        """Arrays that :meth:`from_arrays` turns back into this topology."""
        return {"pairs": self.pairs, "midline": self.midline.copy(), "n_vertices": np.array(self.n_vertices)}

    @classmethod
    def from_arrays(cls, arrays: dict) -> SymmetricTopology:
        """Inverse of :meth:`to_arrays`."""
        return cls.from_pairs(arrays["pairs"], int(arrays["n_vertices"]), arrays["midline"])


#: the symmetry plane's normal (the pairs' spread) may be at most this far from the x axis, degrees
ORIENT_MAX_TILT_DEG = 45.0


def orient_pairs(vertices: ArrayLike, a: ArrayLike, b: ArrayLike) -> NDArray[np.bool_]:
    """Which vertex of each pair is the subject's left, by geometry: True where ``a`` is.

    The differences ``d_i = v[a_i] - v[b_i]`` of a bilaterally symmetric mesh are all
    along the symmetry plane's normal, up to sign; the normal ``u`` is their principal
    direction (the top eigenvector of ``sum d d^T``, which the signs do not change), signed so
    that ``u_x > 0`` (+x is the subject's left). Pair i's left is ``a_i`` if ``d_i . u > 0``.

    Parameters
    ----------
    vertices : (N, 3) float, mm
    a, b : (M,) int
        The two vertices of each pair, in any order.

    Returns
    -------
    (M,) bool

    Raises
    ------
    TopologyError
        No pairs to orient by; the normal more than ``ORIENT_MAX_TILT_DEG`` from the x axis (the
        mesh is not in the usual frame, so +x does not say which side is the subject's left);
        or a pair whose two vertices are equally far along the normal (it could be either way).
    """
    v = np.asarray(vertices, dtype=np.float64)
    ia, ib = np.asarray(a, dtype=np.intp), np.asarray(b, dtype=np.intp)
    if ia.size == 0:
        return np.zeros(0, dtype=bool)
    d = v[ia] - v[ib]
    w, vec = np.linalg.eigh(d.T @ d)
    u = vec[:, -1]
    if u[0] < 0:
        u = -u
    tilt = float(np.degrees(np.arccos(min(1.0, abs(u[0])))))
    if tilt > ORIENT_MAX_TILT_DEG:
        raise TopologyError(
            f"cannot tell the subject's left from right: the pairs are spread along a direction "
            f"{tilt:.0f} degrees from the x axis, so the mesh is not in the usual frame (+x = subject's "
            "left). Rotate the mesh into that frame first, or give (left, right) pairs with from_pairs"
        )
    along = d @ u
    scale = float(np.sqrt(w[-1] / ia.size))
    flat = np.flatnonzero(np.abs(along) <= 1e-9 * max(scale, 1e-300))
    if flat.size:
        i = int(flat[0])
        raise TopologyError(
            f"pair ({int(ia[i])}, {int(ib[i])}) and {flat.size - 1} more have both vertices at the same "
            "distance from the symmetry plane, so their sides cannot be told apart; make such vertices "
            "midline (their own mirror) or give (left, right) pairs with from_pairs"
        )
    return along > 0
