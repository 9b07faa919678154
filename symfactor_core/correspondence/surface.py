"""Surface queries on triangle meshes: closest points, distances, boundary and edges (§5.1).

:class:`SurfaceQuery` is the one structure the morph asks "where is the scan near this
point?": a KD-tree of the mesh's vertices, their area-weighted normals, the open-boundary
vertices and each vertex's incident faces, so that the fast projected matches of every NICP
iteration and the exact closest points of the final residual share one index.

Never imports Qt, VTK or pyvista.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

from ..geometry import check_mesh, vertex_normals

__all__ = [
    "SurfaceQuery",
    "closest_points_on_mesh",
    "surface_distance",
    "mesh_boundary_vertices",
    "mesh_edges",
]


def mesh_edges(faces: ArrayLike) -> NDArray[np.int64]:
    """(E, 2) int64 unique undirected edges of (F, 3) triangles, each row sorted (i < j)."""
    f = np.asarray(faces, dtype=np.int64)
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    return np.unique(np.sort(e, axis=1), axis=0)


def mesh_boundary_vertices(faces: ArrayLike, n_vertices: int) -> NDArray[np.bool_]:
    """(N,) bool, True on vertices of edges used by exactly one triangle (open boundaries)."""
    f = np.asarray(faces, dtype=np.int64)
    e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    n = int(n_vertices)
    key = e[:, 0] * n + e[:, 1]
    uniq, counts = np.unique(key, return_counts=True)
    once = uniq[counts == 1]
    out = np.zeros(n, dtype=bool)
    out[once // n] = True
    out[once % n] = True
    return out


def _median_edge(vertices: NDArray[np.float64], faces: NDArray[np.int64]) -> float:
    el = np.linalg.norm(vertices[faces[:, 0]] - vertices[faces[:, 1]], axis=1)
    return float(np.median(el)) if len(el) else 1.0


class SurfaceQuery:
    """Closest points on a triangle mesh: a KD-tree of its vertices + their incident faces.

    Parameters
    ----------
    vertices : (V, 3) float64, mm
    faces : (G, 3) int64
        Checked arrays (see :func:`symfactor_core.geometry.check_mesh`); not copied, not modified.

    Attributes
    ----------
    v, f : the mesh
    tree : scipy.spatial.cKDTree of ``v``
    normals : (V, 3) float64, unit area-weighted vertex normals
    boundary : (V,) bool, vertices on an open boundary
    incident : (V, w) int64, faces around each vertex, padded with -1
    spacing : float, median edge length, mm
    """

    def __init__(self, vertices: NDArray[np.float64], faces: NDArray[np.int64]) -> None:
        self.v = vertices
        self.f = faces
        self.tree = cKDTree(vertices)
        self.normals = vertex_normals(vertices, faces)
        self.boundary = mesh_boundary_vertices(faces, len(vertices))
        # vertex -> incident faces, padded with -1
        nf = len(faces)
        vid = faces.ravel()
        fid = np.repeat(np.arange(nf), 3)
        order = np.argsort(vid, kind="stable")
        vid, fid = vid[order], fid[order]
        counts = np.bincount(vid, minlength=len(vertices))
        start = np.concatenate([[0], np.cumsum(counts)[:-1]])
        width = max(int(counts.max()), 1)
        pos = np.arange(len(vid)) - start[vid]
        inc = np.full((len(vertices), width), -1, dtype=np.int64)
        inc[vid, pos] = fid
        self.incident = inc
        self.spacing = _median_edge(vertices, faces)

    def transformed(self, vertices: NDArray[np.float64]) -> SurfaceQuery:
        """The same mesh with moved vertices (a similarity of these): reuses the adjacency."""
        out = object.__new__(SurfaceQuery)
        out.v = vertices
        out.f = self.f
        out.tree = cKDTree(vertices)
        out.normals = vertex_normals(vertices, self.f)
        out.boundary = self.boundary
        out.incident = self.incident
        out.spacing = _median_edge(vertices, self.f)
        return out

    def nearest_vertex(self, points: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
        """(distances (n,), index (n,)) of the nearest mesh vertex of each point."""
        d, i = self.tree.query(points, k=1)
        return d, i

    def projected(self, points: NDArray[np.float64]) -> tuple[NDArray, NDArray, NDArray]:
        """Fast matches: nearest vertex, then onto its tangent plane (clipped to 1 spacing).

        Returns (matches (n,3), index of the nearest scan vertex (n,), its normal (n,3)).
        """
        _, idx = self.tree.query(points, k=1)
        p = self.v[idx]
        n = self.normals[idx]
        diff = points - p
        normal_part = np.sum(diff * n, axis=1, keepdims=True)
        tang = diff - normal_part * n
        tl = np.linalg.norm(tang, axis=1, keepdims=True)
        tang *= np.minimum(1.0, self.spacing / np.maximum(tl, 1e-12))
        return p + tang, idx, n

    def closest(self, points: NDArray[np.float64], k: int = 3) -> tuple[NDArray, NDArray, NDArray]:
        """Exact closest points on the faces incident to the ``k`` nearest vertices.

        Returns (closest points (n,3), distances (n,), face index (n,)).
        """
        # lazy: importing trimesh costs 0.6 s (measured, `python -X importtime`), paid only here
        from trimesh.triangles import closest_point

        k = min(k, len(self.v))
        _, idx = self.tree.query(points, k=k)
        idx = np.asarray(idx).reshape(len(points), k)
        cand = self.incident[idx].reshape(len(points), -1)
        cand = np.sort(cand, axis=1)
        rows, cols = np.nonzero(cand >= 0)
        fids = cand[rows, cols]
        # drop duplicates of (row, face)
        key = rows.astype(np.int64) * (len(self.f) + 1) + fids
        _, first = np.unique(key, return_index=True)
        rows, fids = rows[first], fids[first]
        cp = closest_point(self.v[self.f[fids]], points[rows])
        dist = np.linalg.norm(cp - points[rows], axis=1)
        best = np.full(len(points), np.inf)
        np.minimum.at(best, rows, dist)
        is_best = dist <= best[rows]
        sel_rows = rows[is_best]
        out = np.empty_like(points)
        out_face = np.empty(len(points), dtype=np.int64)
        out[sel_rows] = cp[is_best]
        out_face[sel_rows] = fids[is_best]
        return out, best, out_face


def closest_points_on_mesh(
    points: ArrayLike, vertices: ArrayLike, faces: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Closest points of a triangle mesh to query points.

    Parameters
    ----------
    points : (P, 3) float, mm
    vertices : (V, 3) float, mm
    faces : (F, 3) int

    Returns
    -------
    closest : (P, 3) float, mm
    distance : (P,) float, mm
        Searched among the triangles around the 3 nearest mesh vertices, which is exact on
        meshes with reasonably shaped triangles.

    Raises
    ------
    MeshInputError
        If the arrays are not a triangle mesh.
    """
    v, f = check_mesh(vertices, faces, "mesh", min_vertices=3)
    q = SurfaceQuery(v, f)
    cp, d, _ = q.closest(np.asarray(points, dtype=float))
    return cp, d


def surface_distance(points: ArrayLike, vertices: ArrayLike, faces: ArrayLike) -> NDArray[np.float64]:
    """(P,) distance in mm from each point to the surface of a triangle mesh."""
    return closest_points_on_mesh(points, vertices, faces)[1]
