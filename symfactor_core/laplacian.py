"""The cotangent Laplacian of a triangle mesh (paper §5.3), with a sparsity pattern fixed per face array.

:func:`cotangent_laplacian` is the operator of the Laplacian symmetrisation
(:mod:`symfactor_core.symmetrise`) and of the smooth fields of :mod:`symfactor_core.synthetic`.
:class:`LaplacianPattern` builds L of any mesh with given faces on one fixed CSR pattern (entries
are never dropped), so sparse factorisation analyses can be reused from mesh to mesh;
:func:`cotangent_weights` gives the per-mesh values.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray

from .errors import MeshInputError
from .geometry import check_faces, check_vertices

__all__ = ["cotangent_laplacian", "cotangent_weights", "LaplacianPattern"]


class LaplacianPattern:
    """Fixed CSR sparsity pattern of the cotangent Laplacian of one face array.

    Parameters
    ----------
    faces : (F, 3) int64
        Checked triangles.
    n_vertices : int

    Every mesh with these faces gets its L with exactly the same ``indptr`` / ``indices``
    (entries are never dropped), so factorisation analyses can be reused.
    """

    def __init__(self, faces: NDArray[np.int64], n_vertices: int) -> None:
        f = faces
        # edge (j, k) opposite corner i, for the three corners of each face
        i_ = np.concatenate([f[:, 1], f[:, 2], f[:, 0]])
        j_ = np.concatenate([f[:, 2], f[:, 0], f[:, 1]])
        ar = np.arange(n_vertices)
        rows = np.concatenate([i_, j_, i_, j_, ar])
        cols = np.concatenate([j_, i_, i_, j_, ar])
        key = rows * n_vertices + cols
        uniq, slot = np.unique(key, return_inverse=True)
        self.n = n_vertices
        self.n_faces = f.shape[0]
        self.slot = slot
        self.nnz = uniq.size
        r = uniq // n_vertices
        self.indices = (uniq % n_vertices).astype(np.int32)
        self.indptr = np.searchsorted(r, np.arange(n_vertices + 1)).astype(np.int32)

    def matrix(self, w: NDArray[np.float64]) -> sp.csr_matrix:
        """L = D - W from the (3F,) half-cotangent weights of edges (j, k)."""
        vals = np.concatenate([-w, -w, w, w, np.zeros(self.n)])
        data = np.bincount(self.slot, weights=vals, minlength=self.nnz)
        return sp.csr_matrix((data, self.indices.copy(), self.indptr.copy()), shape=(self.n, self.n))


def cotangent_weights(v: NDArray[np.float64], f: NDArray[np.int64], what: str = "mesh") -> NDArray[np.float64]:
    """(3F,) half-cotangent weights of a mesh: 0.5 * cot of the angle at corner 0, 1, 2 of each face.

    Parameters
    ----------
    v : (N, 3) float64, mm
        Checked vertices (see :func:`symfactor_core.geometry.check_vertices`).
    f : (F, 3) int64
        Checked faces.
    what : str
        Names the mesh in the message.

    Returns
    -------
    (3F,) float64
        The weight of the edge opposite each corner, the input of :meth:`LaplacianPattern.matrix`.

    Raises
    ------
    MeshInputError
        A degenerate (zero-area) triangle.
    """
    p0, p1, p2 = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    e01, e02, e12 = p1 - p0, p2 - p0, p2 - p1
    cr = np.cross(e01, e02)
    dbl_area = np.sqrt(np.einsum("ij,ij->i", cr, cr))
    scale = np.max(
        [np.einsum("ij,ij->i", e, e) for e in (e01, e02, e12)], axis=0
    )  # squared longest edge
    bad = ~(dbl_area > 1e-12 * scale)
    if np.any(bad):
        k = np.flatnonzero(bad)
        raise MeshInputError(
            f"{what} has {k.size} degenerate triangle(s) with zero area (first: face {int(k[0])}, "
            f"vertices {f[k[0]].tolist()}); the cotangent Laplacian is undefined there. Repair "
            "or remove the collapsed faces, or use method='euclidean'."
        )
    c0 = np.einsum("ij,ij->i", e01, e02) / dbl_area
    c1 = np.einsum("ij,ij->i", -e01, e12) / dbl_area
    c2 = np.einsum("ij,ij->i", e02, e12) / dbl_area
    return 0.5 * np.concatenate([c0, c1, c2])


def cotangent_laplacian(vertices: ArrayLike, faces: ArrayLike) -> sp.csr_matrix:
    """Cotangent Laplacian ``L = D - W`` of a triangle mesh.

    ``W_jk = (cot a + cot b) / 2`` summed over the (one or two) triangles that share the edge
    (j, k), ``a, b`` the angles opposite it, and ``D = diag(W 1)``. With this sign L is
    symmetric positive semi-definite and ``L 1 = 0`` (libigl's ``cotmatrix`` is ``-L``). It is
    not normalised by vertex areas, so it is dimensionless: ``L X`` is in mm when X is.

    Parameters
    ----------
    vertices : (N, 3) float
        Vertex positions, mm.
    faces : (F, 3) int
        Triangles (0-based vertex indices).

    Returns
    -------
    scipy.sparse.csr_matrix (N, N)

    Raises
    ------
    MeshInputError
        Wrong shapes, indices out of range, non-finite coordinates, or a degenerate
        (zero-area) triangle.

    Examples
    --------
    >>> import numpy as np
    >>> v = np.array([[0., 0, 0], [1, 0, 0], [0, 1, 0]])
    >>> L = cotangent_laplacian(v, [[0, 1, 2]])
    >>> np.allclose(L @ np.ones(3), 0)
    True
    """
    v = check_vertices(vertices, "mesh")
    f = check_faces(faces, v.shape[0], "mesh")
    pattern = LaplacianPattern(f, v.shape[0])
    return pattern.matrix(cotangent_weights(v, f, "mesh"))
