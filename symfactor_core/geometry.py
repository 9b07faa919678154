"""Mesh arrays: the one place where vertices and faces are checked, plus normals and rigid fits.

Every stage that takes a mesh as arrays checks it here, so a mesh accepted by one stage is
accepted by all (faces given as whole-number floats, as MATLAB and many ``.npz`` writers store
them, are accepted everywhere and converted to int64). File readers add their own checks on top
(coordinate range, size limits, degenerate meshes); see :mod:`symfactor_core.io`.

Functions
---------
check_vertices
    (N, 3) finite numbers -> float64.
check_faces
    (F, 3) whole-number triangle indices into N vertices -> int64.
check_mesh
    Both.
as_stack_array
    A (K, N, 3) stack (or a list of meshes) as an array; a ragged list names its odd mesh.
face_normals, vertex_normals
    Unit normals (area-weighted for vertices).
rotations_from_covariances
    Batched Kabsch: the proper rotations that best align point sets, from their cross-covariances.
similarity_fit
    Least-squares similarity or rigid transform between corresponding points (Umeyama 1991).
finite_rows
    Which meshes of a stack are finite, from one summing pass (no boolean temporary).
transform_stack, add_per_mesh
    A linear map and a translation per mesh of a (K, N, 3) stack, at about the speed of two
    passes over the data (numpy's own ``x += t[:, None, :]`` runs its inner loop over 3 values).
"""

from __future__ import annotations

from typing import cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import MeshInputError

__all__ = [
    "check_vertices",
    "check_faces",
    "check_mesh",
    "as_stack_array",
    "face_normals",
    "vertex_normals",
    "outward_normals",
    "points_outward",
    "vertex_areas",
    "rotations_from_covariances",
    "similarity_fit",
    "apply_similarity",
    "transform_stack",
    "add_per_mesh",
    "finite_rows",
]

#: Vertices per row of the tiled translation in :func:`add_per_mesh` (48 values a row).
_TILE = 16
#: Meshes per block of an in-place :func:`transform_stack` (64 x 11k vertices: 17 MB).
_IN_PLACE_MESHES = 64


def _prefix(what: str | None) -> str:
    return f"{what}: " if what else ""


def check_vertices(vertices: ArrayLike, what: str | None = None, min_vertices: int = 1) -> NDArray[np.float64]:
    """Return ``vertices`` as a new-or-shared (N, 3) float64 array, or raise.

    Parameters
    ----------
    vertices : (N, 3) array_like of numbers, mm
    what : str, optional
        Names the mesh in the message ("the template", "scan 3").
    min_vertices : int
        Fewest vertices accepted.

    Returns
    -------
    (N, 3) float64
        Never the caller's array when a conversion was needed; the caller's array otherwise
        (read-only use only: nothing in symfactor writes into it).

    Raises
    ------
    MeshInputError
        Not a regular (N, 3) array of numbers, fewer than ``min_vertices`` rows, or NaN/inf.
    """
    p = _prefix(what)
    try:
        v = np.asarray(vertices)
    except (ValueError, TypeError) as exc:  # ragged lists and the like
        raise MeshInputError(f"{p}the vertex coordinates are not a regular array ({exc})") from exc
    if v.dtype.kind not in "fiu":
        raise MeshInputError(f"{p}vertex coordinates must be numbers, got dtype {v.dtype}")
    if v.ndim != 2 or v.shape[1] != 3:
        raise MeshInputError(f"{p}vertices must be an (N, 3) array of x, y, z in mm, got shape {v.shape}")
    if v.shape[0] < min_vertices:
        raise MeshInputError(
            f"{p}the mesh has no vertices" if v.shape[0] == 0
            else f"{p}the mesh has {v.shape[0]} vertices; at least {min_vertices} are needed"
        )
    v = v.astype(np.float64, copy=False)
    finite = np.isfinite(v).all(axis=1)
    if not finite.all():
        bad = np.flatnonzero(~finite)
        raise MeshInputError(
            f"{p}{bad.size} vertices have non-finite (NaN or infinite) coordinates, the first is vertex {int(bad[0])}"
        )
    return v


def as_stack_array(meshes: ArrayLike, what: str = "the meshes") -> NDArray:
    """``numpy.asarray(meshes)``, with a ragged list (meshes of different vertex counts) refused.

    Only the conversion is checked here (the callers check shape, dtype and finiteness); a list
    whose meshes differ in shape is named by its first odd mesh instead of numpy's
    "inhomogeneous shape" error.

    Parameters
    ----------
    meshes : (K, N, 3) array_like, or a sequence of (N, 3) arrays
    what : str
        Names the meshes in the message ("the meshes to align").

    Returns
    -------
    ndarray
        The caller's array when it is one (no copy).

    Raises
    ------
    MeshInputError
        The meshes cannot form one regular array.
    """
    try:
        return np.asarray(meshes)
    except (ValueError, TypeError) as exc:  # ragged lists and the like
        raise MeshInputError(_irregular(meshes, what)) from exc


def _irregular(meshes: object, what: str) -> str:
    """The message of :func:`as_stack_array` for values numpy cannot stack."""
    if isinstance(meshes, (list, tuple)) and meshes:
        shapes: list[tuple[int, ...] | None] = []
        for m in meshes:
            v = cast(ArrayLike, getattr(m, "vertices", m))  # a list of io.Mesh objects too
            try:
                shapes.append(np.shape(v))
            except (ValueError, TypeError):
                shapes.append(None)
        first = shapes[0]
        for k, sh in enumerate(shapes):
            if sh is None or first is None:
                return f"{what}: mesh {k} is not a regular array of numbers; give each mesh as an (N, 3) array"
            if sh != first and len(first) <= 1:  # one mesh given as rows of coordinates
                return f"{what}: the vertex coordinates are not a regular (N, 3) array (row 0 is {first}, row {k} {sh})"
            if sh != first:
                return (f"{what} differ in shape: mesh 0 is {first}, mesh {k} is {sh}; every mesh needs "
                        "the same N vertices, in correspondence")
    return f"{what} are not a regular (K, N, 3) array of numbers; give one (N, 3) array per mesh, all of one shape"


def check_faces(
    faces: ArrayLike | None, n_vertices: int, what: str | None = None, allow_empty: bool = False
) -> NDArray[np.int64]:
    """Return ``faces`` as an (F, 3) int64 array of triangles, or raise.

    Parameters
    ----------
    faces : (F, 3) array_like of whole numbers, or None
        Vertex indices of each triangle. Whole-number floats are accepted. None (or an empty
        array) is accepted only with ``allow_empty`` and gives a (0, 3) array.
    n_vertices : int
        N; every index must lie in 0..N-1.
    what : str, optional
        Names the mesh in the message.
    allow_empty : bool
        Accept a mesh without faces (a point cloud).

    Returns
    -------
    (F, 3) int64
        A new array (the caller's array is never returned, so it may be changed safely).

    Raises
    ------
    MeshInputError
        Not (F, 3), not whole numbers, empty when not allowed, or an index outside 0..N-1.
    """
    p = _prefix(what)
    if faces is None:
        if allow_empty:
            return np.zeros((0, 3), dtype=np.int64)
        raise MeshInputError(f"{p}the mesh has no faces")
    try:
        f = np.asarray(faces)
    except (ValueError, TypeError) as exc:
        raise MeshInputError(f"{p}the faces are not a regular array ({exc})") from exc
    if f.size == 0:
        if allow_empty:
            return np.zeros((0, 3), dtype=np.int64)
        raise MeshInputError(f"{p}the mesh has no faces")
    if f.ndim != 2 or f.shape[1] != 3:
        raise MeshInputError(
            f"{p}faces must be an (F, 3) array of triangles, got shape {f.shape}"
            + ("; split quads into triangles first" if f.ndim == 2 and f.shape[1] == 4 else "")
        )
    if f.dtype.kind not in "iu":
        if f.dtype.kind == "f" and np.all(np.isfinite(f)) and np.all(np.mod(f, 1) == 0):
            pass
        else:
            raise MeshInputError(f"{p}face indices must be whole numbers, got dtype {f.dtype}")
    lo, hi = f.min(), f.max()
    if lo < 0 or hi >= n_vertices:
        bad = int(hi if hi >= n_vertices else lo)
        raise MeshInputError(f"{p}a face refers to vertex {bad}, outside 0..{int(n_vertices) - 1}")
    return f.astype(np.int64, copy=True)


def check_mesh(
    vertices: ArrayLike, faces: ArrayLike | None, what: str | None = None,
    min_vertices: int = 1, allow_empty_faces: bool = False,
) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """:func:`check_vertices` and :func:`check_faces` together; returns ((N, 3) float64, (F, 3) int64)."""
    v = check_vertices(vertices, what, min_vertices=min_vertices)
    return v, check_faces(faces, v.shape[0], what, allow_empty=allow_empty_faces)


def face_normals(vertices: NDArray[np.float64], faces: NDArray[np.int64], unit: bool = True) -> NDArray[np.float64]:
    """(F, 3) face normals (right-hand rule); unit length, or twice the face area with ``unit=False``.

    Degenerate faces get a zero normal.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    if unit:
        n = np.linalg.norm(fn, axis=1, keepdims=True)
        fn = np.divide(fn, n, out=np.zeros_like(fn), where=n > 0)
    return fn


def vertex_areas(vertices: NDArray[np.float64], faces: NDArray[np.int64]) -> NDArray[np.float64]:
    """(N,) lumped vertex areas, mm^2: one third of the area of each triangle around a vertex
    (the diagonal of the lumped mass matrix). ``vertices`` (N, 3) and ``faces`` (F, 3) as
    :func:`check_mesh` returns them."""
    a = 0.5 * np.linalg.norm(face_normals(vertices, faces, unit=False), axis=1)
    return np.bincount(faces.ravel(), np.repeat(a / 3.0, 3), minlength=len(vertices)).astype(np.float64)


def vertex_normals(vertices: ArrayLike, faces: ArrayLike) -> NDArray[np.float64]:
    """(N, 3) unit area-weighted vertex normals (sum of adjacent face normals times area).

    Parameters
    ----------
    vertices : (N, 3) float, mm
    faces : (F, 3) int

    Returns
    -------
    (N, 3) float64
        Unit vectors; zero for vertices in no face or whose faces cancel out.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    fn = face_normals(v, f, unit=False)
    idx = f.ravel()
    vn = np.empty_like(v)
    for k in range(3):
        vn[:, k] = np.bincount(idx, weights=np.repeat(fn[:, k], 3), minlength=v.shape[0])
    n = np.linalg.norm(vn, axis=1, keepdims=True)
    return np.divide(vn, n, out=np.zeros_like(vn), where=n > 1e-300)


def outward_normals(vertices: ArrayLike, faces: ArrayLike) -> NDArray[np.float64]:
    """Unit area-weighted vertex normals, flipped if needed so that they point out of the head.

    The orientation is decided once for the whole mesh (:func:`points_outward`), so a mesh
    whose faces are wound inward gets the same normals as one wound outward. Arguments and
    result as :func:`vertex_normals`: (N, 3) vertices in mm and (F, 3) faces give (N, 3) unit
    vectors.
    """
    v = check_vertices(vertices)
    n = vertex_normals(v, check_faces(faces, len(v)))
    return n if points_outward(v, n) else -n


def points_outward(vertices: ArrayLike, normals: ArrayLike) -> bool:
    """Whether vertex normals point out of a closed-ish surface such as a head.

    Parameters
    ----------
    vertices : (N, 3) float, mm
    normals : (N, 3) float
        One per vertex.

    Returns
    -------
    bool
        True when at least half of the normals point away from the vertices' centroid.
    """
    v = check_vertices(vertices)
    n = np.asarray(normals, dtype=np.float64)
    if n.shape != v.shape:
        raise MeshInputError(f"got normals of shape {n.shape} for vertices of shape {v.shape}; one per vertex is needed")
    return bool(np.sum(np.einsum("ij,ij->i", n, v - v.mean(axis=0)) > 0) >= 0.5 * len(v))


def rotations_from_covariances(cov: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Batched Kabsch: proper rotations from (..., 3, 3) cross-covariances.

    For ``cov = A.T @ B`` (A, B centred (n, 3) point sets) the rotation ``R`` maximises
    ``trace(R @ cov)``, so ``A @ R.T`` is closest to ``B`` (equivalently ``R @ a`` maps a point
    of A towards B).

    Returns
    -------
    R : (..., 3, 3) float64
        Proper rotations (det +1).
    trace : (...,) float64
        ``trace(R @ cov)``, the sum of the singular values with the last one's sign fixed
        (used for the optimal scale).
    """
    c = np.asarray(cov, dtype=np.float64)
    u, sv, vt = np.linalg.svd(c)
    d = np.sign(np.linalg.det(u) * np.linalg.det(vt))
    d = np.where(d == 0, 1.0, d)
    dd = np.ones_like(sv)
    dd[..., 2] = d
    v = np.swapaxes(vt, -1, -2)
    rot = (v * dd[..., None, :]) @ np.swapaxes(u, -1, -2)
    return rot, np.sum(sv * dd, axis=-1)


def similarity_fit(
    source: ArrayLike, target: ArrayLike, scale: bool = True, weights: ArrayLike | None = None
) -> tuple[float, NDArray[np.float64], NDArray[np.float64]]:
    """Least-squares similarity (Umeyama 1991) or rigid transform mapping ``source`` onto ``target``.

    Parameters
    ----------
    source, target : (K, 3) float, mm
        Corresponding points, K >= 1 (a unique rotation needs 3 not on one line).
    scale : bool
        Estimate an isotropic scale; otherwise rigid (s = 1).
    weights : (K,) float, optional
        Non-negative weight of each pair (not all zero).

    Returns
    -------
    s : float
    R : (3, 3) float64, proper rotation
    t : (3,) float64, mm
        ``target ~= s * source @ R.T + t``.

    Raises
    ------
    MeshInputError
        Shapes differ or are not (K, 3), or the weights are negative or all zero.
    """
    a = np.asarray(source, dtype=np.float64)
    b = np.asarray(target, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 3 or a.shape != b.shape or a.shape[0] == 0:
        raise MeshInputError(f"corresponding points must be two (K, 3) arrays of the same shape, got {a.shape} and {b.shape}")
    w = np.ones(len(a)) if weights is None else np.asarray(weights, dtype=np.float64)
    if w.shape != (len(a),) or np.any(w < 0) or not np.isfinite(w).all() or w.sum() <= 0:
        raise MeshInputError("point weights must be K finite non-negative numbers, not all zero")
    w = w / w.sum()
    ma, mb = w @ a, w @ b
    ac, bc = a - ma, b - mb
    cov = ac.T @ (bc * w[:, None])  # sum_i w_i a_i b_i^T
    r, tr = rotations_from_covariances(cov)
    s = 1.0
    if scale:
        var = float(w @ np.sum(ac * ac, axis=1))
        s = float(tr / var) if var > 0 else 1.0
    t = mb - s * ma @ r.T
    return s, r, t


def apply_similarity(points: ArrayLike, s: float, r: ArrayLike, t: ArrayLike) -> NDArray[np.float64]:
    """``s * points @ R.T + t`` for (..., 3) points; a new array."""
    return s * np.asarray(points, dtype=np.float64) @ np.asarray(r, dtype=np.float64).T + np.asarray(t, dtype=np.float64)


def add_per_mesh(stack: NDArray[np.float64], t: NDArray[np.float64]) -> NDArray[np.float64]:
    """``stack[k, n] += t[k]`` in place, for a (K, N, 3) stack and (K, 3) offsets.

    Equal to ``stack += t[:, None, :]`` bit for bit, about 4x faster: the vertices of each mesh
    are added in rows of :data:`_TILE` vertices against the offset tiled as often, so numpy's
    inner loop runs over 48 values instead of 3.

    Parameters
    ----------
    stack : (K, N, 3) float64
        Modified in place (it is the caller's own output array, never an input).
    t : (K, 3) float64, mm

    Returns
    -------
    (K, N, 3) float64, the same array.
    """
    k, n, _ = stack.shape
    nb = n // _TILE
    if not stack.flags.c_contiguous or nb == 0:
        stack += t[:, None, :]
        return stack
    flat = stack.reshape(k, 3 * n)                       # a view: the stack is contiguous
    head = flat[:, :3 * _TILE * nb].reshape(k, nb, 3 * _TILE)
    head += np.tile(t, _TILE)[:, None, :]
    if n > nb * _TILE:
        stack[:, nb * _TILE:] += t[:, None, :]
    return stack


def transform_stack(x: NDArray[np.float64], linear: NDArray[np.float64], t: NDArray[np.float64],
                    out: NDArray[np.float64] | None = None) -> NDArray[np.float64]:
    """``x[k] @ linear[k].T + t[k]`` of every mesh of a (K, N, 3) stack.

    Parameters
    ----------
    x : (K, N, 3) float64, mm
        Not modified (unless it is ``out``).
    linear : (K, 3, 3) float64
        Rotation times scale of each mesh (any linear map).
    t : (K, 3) float64, mm
    out : (K, N, 3) float64, optional
        Where to write (a new array by default). ``out=x`` transforms the meshes in place,
        through a buffer of :data:`_IN_PLACE_MESHES` meshes (no copy of the stack).

    Returns
    -------
    (K, N, 3) float64, mm
    """
    if out is None:
        out = np.empty(x.shape)
    elif out is x:
        k = x.shape[0]
        buf = np.empty((min(k, _IN_PLACE_MESHES),) + x.shape[1:])
        for i0 in range(0, k, _IN_PLACE_MESHES):
            i1 = min(k, i0 + _IN_PLACE_MESHES)
            b = transform_stack(x[i0:i1], linear[i0:i1], t[i0:i1], out=buf[:i1 - i0])
            x[i0:i1] = b
        return x
    np.matmul(x, linear.transpose(0, 2, 1), out=out)
    return add_per_mesh(out, t)


def finite_rows(x: NDArray[np.floating]) -> NDArray[np.bool_]:
    """Whether each mesh (row) of a stack has only finite coordinates.

    A NaN or an infinity makes the row's sum non-finite, so one summing pass over the data
    finds every bad row; a row whose sum overflowed (finite values near 1e308) is then looked
    at element by element.

    Parameters
    ----------
    x : (K, ...) float array

    Returns
    -------
    (K,) bool
    """
    flat = x.reshape(x.shape[0], -1)
    with np.errstate(over="ignore", invalid="ignore"):
        ok = np.isfinite(np.add.reduce(flat, axis=1))
    for i in np.flatnonzero(~ok):
        ok[i] = bool(np.isfinite(flat[i]).all())
    return ok
