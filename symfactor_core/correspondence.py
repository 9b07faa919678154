"""Symmetric template construction and template morphing onto raw scans (paper §5.1).

Two steps of the pipeline's stage (i):

* :func:`make_symmetric_template` turns a roughly symmetric mesh into a template whose
  topology is exactly symmetric: find the plane, pair vertices by reflection (mutual nearest
  neighbours within a tolerance), and, where the pairing is not complete, keep the left half,
  mirror it and weld the midline.
* :func:`morph_template` puts such a template onto a raw scan of any topology and resolution:
  a similarity initialisation (Umeyama on landmarks refined by a short ICP that keeps them,
  or area-weighted principal axes and a short ICP without them), then optimal-step non-rigid ICP (Amberg et al. 2007) with a stiffness schedule, a
  landmark term, and rejection of matches on the scan boundary and by normal disagreement.

The non-rigid step solves for one translation ``d_i`` per template vertex,
``alpha^2 c ||L d||^2 + sum_i w_i ||v_i + d_i - u_i||^2 + beta^2 sum_l ||v_l + d_l - p_l||^2``
(``L`` the uniform Laplacian of the template's edge graph, closed under the mirror; ``c`` the
``bending_weight``; ``u_i`` the match of vertex i on the scan, ``p_l`` the scan landmarks),
in the template's frame scaled to a unit bounding-box diagonal, so that the stiffness values
mean what they mean in menpo3d. A bending (Laplacian) rather than membrane (edge difference)
penalty was measured more accurate on ``ict_head`` scans: it leaves smooth stretches free.
Its matrix is ``alpha^2 c L^T L + diag(w) + ...``: the same sparsity at every
iteration, and within one stiffness step only the diagonal changes with the rejections. So
each stiffness step factorises once (scipy ``splu``) and every further iteration is a few
preconditioned conjugate-gradient steps that reuse that factorisation. x, y and z share the
matrix.

With ``symmetric=True`` the displacement is split into its mirror-symmetric and
antisymmetric parts with respect to the template's topology (``d = d_s + d_a``,
``d_s = (d + d*)/2``): the antisymmetric part, which is what moves the symmetry contour off
the plane (the drift of the paper's Fig. 2), gets ``asym_stiffness`` times the stiffness and
a small ridge penalty, so symmetric partners stay mirror-consistent while real asymmetry is
still fitted. The matrix then differs for x (where the reflection flips the sign) and for
y, z. Both are block-diagonal in the reduced symmetric / antisymmetric basis (pairs
``(e_l +- e_r)/sqrt 2``, midline vertices) when the weights are mirror-symmetric, so each step
factorises the four half-size blocks once with left-right averaged weights and conjugate
gradients on the true system absorb the one-sided rejections (holes on one side).

Accuracy, and what limits it (bench/bench_correspondence.py, four 100k-vertex ``ict_head``
scans, defaults, 68 facial landmarks): median correspondence error 0.96 mm (1.32 mm with
landmarks clicked with 1.5 mm SD noise), p95 4.3 mm, median surface distance 0.05 mm,
3.4 s a scan. The fit lies on the scan (the normal component of the error is 0.09 mm
median); the error is sliding along the surface, largest on the smooth cranium and neck
(3.4 mm median there). That part is not in the geometry: the generated subjects' own
cranium correspondence carries 2-3.6 mm of tangential displacement relative to the
template (2 mm even after the best affine map fitted to the truth), and the fit is already
smoother (bending energy 0.009 against 0.023) and less stretched (edge-length strain rms
3-5 % against 5-7 %) than the truth, so no smoothness or as-rigid-as-possible prior moves
it closer. Measured without gain: a point-to-plane data term (at stiffness <= 1 or
throughout), stronger bending away from the landmarks, scan-to-template (bidirectional)
matches, distance rejection, stiffer starts, finer or longer schedules, more iterations.
With 40 extra exact landmarks on the cranium its error falls to 1.3-1.7 mm median: the
optimiser can follow the truth, the geometry does not say where it is.

A statistical shape model can say it. With ``shape_prior`` (a :class:`ShapePrior`, e.g. from
a symfactor model file built from heads already in the template's correspondence) the model
is first fitted to the scan, MAP with its N(0, I) prior on the coefficients, by Gauss-Newton
on the coefficients and a rigid motion with *point-to-plane* matches (a point-to-point match
holds a vertex where it is along the surface, so a point-to-point fit keeps the template's
sliding: with a 200-subject model it left the cranium at 3.4-4 mm median). A model in mm is
held at the scan's own scale, so that its size modes, not the landmark similarity, take up a
head's size. The NICP then starts from, and regularises towards, that fit. On the same four
scans with a model of 200 other generated subjects: median 0.12 mm, p95 0.39 mm (0.42 / 1.32
mm with 1.5 mm landmark noise, 0.15 / 0.45 mm without landmarks); with heads carrying a smooth
residual the model cannot express (300 Laplacian eigenfields continuing the identity spectrum)
0.33 / 1.40 mm; with a model of only 30 subjects 0.64 / 3.08 mm; 4.5 s a scan (BENCHMARKS.md).

Never imports Qt, VTK or pyvista.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray
from scipy.sparse.linalg import splu
from scipy.spatial import cKDTree

from .errors import Cancelled, LandmarkError, MeshInputError, TopologyError
from .topology import REFLECT, SymmetricTopology

__all__ = [
    "MorphResult",
    "SymmetricTemplateReport",
    "make_symmetric_template",
    "morph_template",
    "similarity_from_points",
    "closest_points_on_mesh",
    "surface_distance",
    "mesh_boundary_vertices",
    "DEFAULT_STIFFNESS",
    "DEFAULT_LANDMARK_WEIGHTS",
    "DEFAULT_BENDING_WEIGHT",
    "MAX_SCALE_RATIO",
    "DEFAULT_ASYM_STIFFNESS",
    "ShapePrior",
    "DEFAULT_PRIOR_NOISE_MM",
]

#: Stiffness schedule of the optimal-step NICP (menpo3d / LSFM defaults). Measured and not
#: kept: two stiffer steps in front (200, 100, ...; or 1000, 300, 100, ...) gained 0.25 mm
#: p95 on one of four 100k-vertex ``ict_head`` scans and lost 0.04-0.12 mm on the other three;
#: going on to 0.1, 0.05 or capping at 100 iterations a step did not help either.
DEFAULT_STIFFNESS = (50.0, 20.0, 5.0, 2.0, 0.8, 0.5, 0.35, 0.2)
#: Landmark weight of each stiffness step. Four times menpo3d's / LSFM's (5, 2, 0.5, 0, ...)
#: in the stiff steps: with 68 landmarks on an 11k-vertex template, beta = 5 gives the
#: landmarks 68 * 25 = 1.7k of weight against ~11k of matches, too little to hold the face's
#: features in place while the template is stiff, and what slides then is not undone later.
#: Measured on four 100k-vertex ``ict_head`` scans (bench/bench_correspondence.py, bending
#: weight 10 and antisymmetric stiffness 10 in both): median correspondence error 1.37 -> 1.05 mm,
#: p95 4.65 -> 4.27 mm with exact landmarks, and 1.44 -> 1.30 mm, p95 4.61 -> 4.26 mm with
#: landmarks clicked with 1.5 mm SD noise per axis, so the gain is not bought by trusting
#: the landmarks more than they deserve: the landmark term is off from the fourth step on
#: (stiffness 2), so their noise does not end in the fit. Keeping a weight to the end
#: (20, 10, 5, 2, 1, 0.5, 0.5, 0.5) was better with exact landmarks (median 0.93 mm) and
#: worse with noisy ones (1.41 mm).
DEFAULT_LANDMARK_WEIGHTS = (20.0, 10.0, 2.0, 0.0, 0.0, 0.0, 0.0, 0.0)
#: Weight ``c`` of the bending term (see :func:`morph_template`). On the four scans, median /
#: p95 error 0.93 / 4.33 mm with 3, 0.96 / 4.28 with 5, 1.01 / 4.24 with 10 (the previous
#: default), 1.10 / 4.22 with 30; the surface distance grows with it (0.044 .. 0.063 mm).
#: A scan more than this many times larger or smaller than the template is refused (units).
MAX_SCALE_RATIO = 3.0

DEFAULT_BENDING_WEIGHT = 5.0
#: Stiffness factor of the antisymmetric part of the displacement (``symmetric=True``). 3
#: rather than 10: on the four (asymmetric) subjects the median error is 0.96 against
#: 0.99 mm and the surface distance 0.047 against 0.060 mm, and on a symmetric subject with
#: holes on one side partners stay as mirror-consistent (drift p95 0.25 mm with both; plain
#: NICP 0.76 mm; the ridge ``asym_ridge`` does most of that work, 1 drifts 0.33 mm).
DEFAULT_ASYM_STIFFNESS = 3.0
#: SD of a scan's deviation from a shape prior, mm (:func:`morph_template`'s ``prior_noise_mm``):
#: on two benchmark scans with the 200-subject model, 0.5 fitted closer (p95 0.24 / 0.28 mm
#: against 0.43 / 0.43 mm with 1) and 2 looser (0.93 / 0.83 mm). Those heads lie in the
#: model's span; 1 leaves room for what a model of real heads lacks.
DEFAULT_PRIOR_NOISE_MM = 1.0

ProgressFn = Callable[[float, str], None]
CancelFn = Callable[[], bool]


# ====================================================================== small geometry helpers
def _check_mesh(vertices: ArrayLike, faces: ArrayLike, what: str) -> tuple[NDArray, NDArray]:
    v = np.asarray(vertices)
    f = np.asarray(faces)
    if v.dtype.kind not in "fiu" or v.ndim != 2 or v.shape[1] != 3 or len(v) < 3:
        raise MeshInputError(f"{what}: vertices must be an (N, 3) array of numbers, got shape {v.shape}")
    v = v.astype(np.float64)
    if not np.all(np.isfinite(v)):
        raise MeshInputError(f"{what}: some vertex coordinates are NaN or infinite")
    if f.ndim != 2 or f.shape[1] != 3 or len(f) == 0 or f.dtype.kind not in "iu":
        raise MeshInputError(f"{what}: faces must be a non-empty (F, 3) array of triangle vertex indices")
    f = f.astype(np.int64)
    if f.min() < 0 or f.max() >= len(v):
        raise MeshInputError(f"{what}: a face refers to a vertex outside 0..{len(v) - 1}")
    return v, f


def _vertex_normals(v: NDArray, f: NDArray) -> NDArray:
    """Area-weighted unit vertex normals, (N, 3)."""
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    vn = np.zeros_like(v)
    for k in range(3):
        np.add.at(vn, f[:, k], fn)
    return vn / np.maximum(np.linalg.norm(vn, axis=1, keepdims=True), 1e-12)


def _edges(f: NDArray) -> NDArray:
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


def similarity_from_points(
    source: ArrayLike, target: ArrayLike, scale: bool = True, weights: ArrayLike | None = None
) -> tuple[float, NDArray[np.float64], NDArray[np.float64]]:
    """Least-squares similarity (Umeyama 1991) mapping ``source`` onto ``target``.

    Parameters
    ----------
    source, target : (K, 3) float
        Corresponding points, mm.
    scale : bool
        Estimate a scale; otherwise a rigid transform.
    weights : (K,) float, optional
        Non-negative weight of each pair.

    Returns
    -------
    s : float
    R : (3, 3) float, proper rotation
    t : (3,) float, mm
        ``target ~= s * source @ R.T + t``.
    """
    a = np.asarray(source, dtype=float)
    b = np.asarray(target, dtype=float)
    w = np.ones(len(a)) if weights is None else np.asarray(weights, dtype=float)
    w = w / w.sum()
    ma, mb = w @ a, w @ b
    ac, bc = a - ma, b - mb
    cov = (bc * w[:, None]).T @ ac
    u, sig, vt = np.linalg.svd(cov)
    dfix = np.ones(3)
    if np.linalg.det(u @ vt) < 0:
        dfix[-1] = -1.0
    r = u @ np.diag(dfix) @ vt
    s = 1.0
    if scale:
        var = float(w @ np.sum(ac * ac, axis=1))
        s = float(np.sum(sig * dfix) / var) if var > 0 else 1.0
    t = mb - s * ma @ r.T
    return s, r, t


class _SurfaceQuery:
    """Closest points on a triangle mesh: a KD-tree of its vertices + their incident faces."""

    def __init__(self, vertices: NDArray, faces: NDArray) -> None:
        self.v = vertices
        self.f = faces
        self.tree = cKDTree(vertices)
        self.normals = _vertex_normals(vertices, faces)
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
        el = np.linalg.norm(vertices[faces[:, 0]] - vertices[faces[:, 1]], axis=1)
        self.spacing = float(np.median(el)) if len(el) else 1.0

    def transformed(self, vertices: NDArray) -> "_SurfaceQuery":
        """The same mesh with moved vertices (a similarity of these): reuses the adjacency."""
        out = object.__new__(_SurfaceQuery)
        out.v = vertices
        out.f = self.f
        out.tree = cKDTree(vertices)
        out.normals = _vertex_normals(vertices, self.f)
        out.boundary = self.boundary
        out.incident = self.incident
        el = np.linalg.norm(vertices[self.f[:, 0]] - vertices[self.f[:, 1]], axis=1)
        out.spacing = float(np.median(el)) if len(el) else 1.0
        return out

    def nearest_vertex(self, points: NDArray) -> tuple[NDArray, NDArray]:
        d, i = self.tree.query(points, k=1)
        return d, i

    def projected(self, points: NDArray) -> tuple[NDArray, NDArray, NDArray]:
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

    def closest(self, points: NDArray, k: int = 3) -> tuple[NDArray, NDArray, NDArray]:
        """Exact closest points on the faces incident to the ``k`` nearest vertices.

        Returns (closest points (n,3), distances (n,), face index (n,)).
        """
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
    """
    v, f = _check_mesh(vertices, faces, "mesh")
    q = _SurfaceQuery(v, f)
    cp, d, _ = q.closest(np.asarray(points, dtype=float))
    return cp, d


def surface_distance(points: ArrayLike, vertices: ArrayLike, faces: ArrayLike) -> NDArray[np.float64]:
    """(P,) distance in mm from each point to the surface of a triangle mesh."""
    return closest_points_on_mesh(points, vertices, faces)[1]


# ====================================================================== symmetric template
@dataclass(frozen=True)
class SymmetricTemplateReport:
    """What :func:`make_symmetric_template` changed.

    Attributes
    ----------
    remeshed : bool
        False when every vertex paired with its reflection and the faces map onto faces
        (the input was kept, only moved to x = 0 and symmetrised).
    n_input_vertices, n_output_vertices : int
    n_pairs, n_midline : int
        Of the output topology.
    n_paired_input : int
        Input vertices that found a mutual partner (including self-partners on the plane).
    n_unpaired_input : int
        Input vertices without one.
    plane_normal : (3,) float
        Normal of the fitted plane in the input frame (towards the subject's left).
    plane_offset : float
        ``normal . p = offset`` on the plane, mm.
    rotation, translation : (3, 3), (3,) float
        The rigid transform applied: output ~ input @ rotation.T + translation.
    max_symmetrisation_mm : float
        Largest distance a kept vertex moved when the mesh was made exactly symmetric
        (left-right averaging, or snapping a vertex onto the midline), mm.
    source_index : (N_out,) int
        Input vertex each output vertex comes from (a mirrored vertex: the one it mirrors).
    mirrored : (N_out,) bool
        True for output vertices made by mirroring the other half.
    """

    remeshed: bool
    n_input_vertices: int
    n_output_vertices: int
    n_pairs: int
    n_midline: int
    n_paired_input: int
    n_unpaired_input: int
    plane_normal: NDArray[np.float64] = field(repr=False)
    plane_offset: float = 0.0
    rotation: NDArray[np.float64] = field(default_factory=lambda: np.eye(3), repr=False)
    translation: NDArray[np.float64] = field(default_factory=lambda: np.zeros(3), repr=False)
    max_symmetrisation_mm: float = 0.0
    source_index: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, np.int64), repr=False)
    mirrored: NDArray[np.bool_] = field(default_factory=lambda: np.zeros(0, bool), repr=False)

    def summary(self) -> str:
        """One line for logs and the viewer's status bar."""
        what = "remeshed (left half kept and mirrored)" if self.remeshed else "kept (already symmetric)"
        return (
            f"{what}: {self.n_input_vertices} -> {self.n_output_vertices} vertices, "
            f"{self.n_pairs} pairs + {self.n_midline} midline; {self.n_unpaired_input} input "
            f"vertices had no mirror partner; largest move {self.max_symmetrisation_mm:.3g} mm"
        )


def _mutual_mirror_pairs(v: NDArray, tol: float) -> tuple[NDArray, NDArray]:
    """Mirror candidates of vertices in the x = 0 frame: ``mirror (N,)`` (-1: none), distances."""
    tree = cKDTree(v)
    d, j = tree.query(v * REFLECT, k=1)
    back = j[j]
    ok = (back == np.arange(len(v))) & (d <= tol)
    mirror = np.where(ok, j, -1)
    return mirror, d


def _initial_plane(v: NDArray) -> tuple[NDArray, float]:
    """Plane guess: for each principal axis as normal, score the reflection; keep the best."""
    c = v.mean(axis=0)
    _, _, vt = np.linalg.svd(v - c, full_matrices=False)
    tree = cKDTree(v)
    best = (np.inf, vt[0], float(vt[0] @ c))
    for n in vt:
        refl = v - 2.0 * ((v - c) @ n)[:, None] * n
        d, _ = tree.query(refl, k=1)
        score = float(np.median(d))
        if score < best[0]:
            best = (score, n, float(n @ c))
    return best[1], best[2]


def _plane_transform(normal: NDArray, offset: float, v: NDArray) -> tuple[NDArray, NDArray]:
    """Rotation + translation taking the plane ``normal . p = offset`` onto x = 0, normal to +x."""
    n = normal / np.linalg.norm(normal)
    # complete a frame: keep the input's up (+y) as far as possible
    up = np.array([0.0, 1.0, 0.0])
    if abs(n @ up) > 0.9:
        up = np.array([0.0, 0.0, 1.0])
    y = up - (up @ n) * n
    y /= np.linalg.norm(y)
    z = np.cross(n, y)
    r = np.stack([n, y, z])  # rows: new axes
    c = v.mean(axis=0)
    c_on_plane = c - (n @ c - offset) * n
    t = -r @ c_on_plane
    return r, t


def make_symmetric_template(
    vertices: ArrayLike,
    faces: ArrayLike,
    tol: float | None = None,
    max_iter: int = 10,
) -> tuple[NDArray[np.float64], NDArray[np.int64], SymmetricTopology, SymmetricTemplateReport]:
    """Make a template with an exactly symmetric topology from a roughly symmetric mesh.

    1. Find the symmetry plane: a first guess from the principal axes, then alternate
       pairing vertices with their reflection (mutual nearest neighbours within ``tol``) and
       the closed-form plane of §5.2 (:func:`symfactor_core.alignment.fit_symmetry_plane`) on
       the paired vertices.
    2. Move the mesh so that the plane is x = 0, its normal to +x. Geometry cannot tell the
       subject's left from the right, so the side towards the input's +x is taken as left.
    3. If every vertex pairs and the faces map onto faces under the pairing, keep the mesh and
       make it exactly symmetric by left-right averaging (the faces need not map onto
       faces: the topology of §4 is the vertex pairing). Otherwise keep the faces of the left
       half (centroid x >= 0), snap the vertices they share with the dropped half (and any
       kept vertex on or across the plane) onto x = 0 (they become the midline), mirror the
       half and weld the midline.

    Parameters
    ----------
    vertices : (N, 3) float
        A roughly symmetric mesh, mm.
    faces : (F, 3) int
        Its triangles.
    tol : float, optional
        Pairing and midline tolerance in mm; default half the median edge length.
    max_iter : int
        Plane refinement iterations.

    Returns
    -------
    vertices : (N', 3) float
        The template, exactly symmetric about x = 0, mm.
    faces : (F', 3) int
    topology : SymmetricTopology
        Exactly symmetric: ``topology.reflect(vertices) == vertices``.
    report : SymmetricTemplateReport

    Raises
    ------
    MeshInputError
        If the arrays are not a triangle mesh, or no symmetry plane is found (too few vertices
        pair with their reflection).
    """
    from .alignment import fit_symmetry_plane

    v, f = _check_mesh(vertices, faces, "template mesh")
    n = len(v)
    el = np.linalg.norm(v[f[:, 0]] - v[f[:, 1]], axis=1)
    h = float(np.median(el))
    tol = 0.5 * h if tol is None else float(tol)

    normal, offset = _initial_plane(v)
    mirror = np.full(n, -1)
    pair_tol = max(tol, 4.0 * h)  # wide at first, tightened once the plane is close
    for it in range(max_iter):
        r, t = _plane_transform(normal, offset, v)
        vx = v @ r.T + t
        mirror, _ = _mutual_mirror_pairs(vx, pair_tol)
        sub = np.flatnonzero(mirror >= 0)
        if sub.size < max(10, n // 10):
            raise MeshInputError(
                f"no symmetry plane found: only {sub.size} of {n} vertices pair with their "
                "reflection. Is the mesh a roughly symmetric head, in mm?"
            )
        remap = np.full(n, -1)
        remap[sub] = np.arange(sub.size)
        topo_sub = SymmetricTopology.from_mirror(remap[mirror[sub]])
        plane = fit_symmetry_plane(v[sub], topo_sub)
        new_normal = np.asarray(plane.normal, dtype=float)
        if new_normal @ normal < 0:
            new_normal = -new_normal
        new_offset = float(new_normal @ np.asarray(plane.point, dtype=float))
        moved = abs(new_offset - offset) + np.linalg.norm(new_normal - normal) * 100.0
        normal, offset = new_normal, new_offset
        pair_tol = max(tol, pair_tol * 0.5)
        if moved < 1e-6 and pair_tol <= tol:
            break
    if normal[0] < 0:  # geometry cannot tell left from right: the input's +x side is left
        normal, offset = -normal, -offset
    r, t = _plane_transform(normal, offset, v)
    vx = v @ r.T + t
    mirror, _ = _mutual_mirror_pairs(vx, tol)
    n_paired = int(np.sum(mirror >= 0))

    if n_paired == n:
        topo = SymmetricTopology.from_mirror(mirror, vx)
        out = topo.symmetric_part(vx)
        out[topo.midline, 0] = 0.0
        report = SymmetricTemplateReport(
            remeshed=False, n_input_vertices=n, n_output_vertices=n, n_pairs=topo.n_pairs,
            n_midline=topo.n_midline, n_paired_input=n_paired, n_unpaired_input=n - n_paired,
            plane_normal=normal, plane_offset=offset, rotation=r, translation=t,
            max_symmetrisation_mm=float(np.max(np.linalg.norm(out - vx, axis=1))),
            source_index=np.arange(n), mirrored=np.zeros(n, bool),
        )
        return out, f.copy(), topo, report

    # ---- remesh: keep the left half, snap its plane-side vertices to x = 0, mirror, weld
    cen_x = vx[f].mean(axis=1)[:, 0]
    kept = cen_x >= 0
    keep_f = f[kept]
    if len(keep_f) == 0:
        raise MeshInputError("the mesh has no triangles on the left (+x) side of its symmetry plane")
    used = np.unique(keep_f)
    on_cut = np.zeros(n, dtype=bool)
    on_cut[np.intersect1d(used, np.unique(f[~kept]))] = True
    # the midline: vertices shared with the dropped half, and kept vertices on or across the plane
    is_mid = on_cut[used] | (vx[used, 0] <= 1e-9 * max(h, 1.0))
    half = vx[used].copy()
    snap = np.where(is_mid, np.abs(half[:, 0]), 0.0)
    half[is_mid, 0] = 0.0
    # new numbering: left vertices first, then midline, then mirrored right vertices
    left_src = used[~is_mid]
    mid_src = used[is_mid]
    n_l, n_m = left_src.size, mid_src.size
    new_of_old = np.full(n, -1)
    new_of_old[left_src] = np.arange(n_l)
    new_of_old[mid_src] = n_l + np.arange(n_m)
    left_v = half[~is_mid]
    mid_v = half[is_mid]
    out = np.concatenate([left_v, mid_v, left_v * REFLECT])
    fl = new_of_old[keep_f]
    mirror_new = np.concatenate([np.arange(n_l) + n_l + n_m, n_l + np.arange(n_m), np.arange(n_l)])
    fr = mirror_new[fl][:, ::-1]  # mirrored faces, orientation reversed to keep normals outward
    # drop faces that collapsed (all three on the midline would duplicate themselves)
    fl_mid = np.all((fl >= n_l) & (fl < n_l + n_m), axis=1)
    new_f = np.concatenate([fl, fr[~fl_mid]])
    deg = (new_f[:, 0] == new_f[:, 1]) | (new_f[:, 1] == new_f[:, 2]) | (new_f[:, 0] == new_f[:, 2])
    new_f = new_f[~deg]
    topo = SymmetricTopology.from_pairs(
        np.stack([np.arange(n_l), np.arange(n_l) + n_l + n_m], axis=1), len(out),
        midline=n_l + np.arange(n_m),
    )
    src = np.concatenate([left_src, mid_src, left_src])
    report = SymmetricTemplateReport(
        remeshed=True, n_input_vertices=n, n_output_vertices=len(out), n_pairs=topo.n_pairs,
        n_midline=topo.n_midline, n_paired_input=n_paired, n_unpaired_input=n - n_paired,
        plane_normal=normal, plane_offset=offset, rotation=r, translation=t,
        max_symmetrisation_mm=float(snap.max()) if snap.size else 0.0,
        source_index=src, mirrored=np.concatenate([np.zeros(n_l + n_m, bool), np.ones(n_l, bool)]),
    )
    return out, new_f, topo, report


# ====================================================================== morphing
@dataclass(frozen=True)
class MorphResult:
    """Output of :func:`morph_template`.

    Attributes
    ----------
    vertices : (N, 3) float64
        The morphed template in the scan's frame, mm; same topology as the template.
    residual : (N,) float64
        Distance of each morphed vertex to the scan surface, mm.
    report : dict
        ``initialisation`` ("landmarks" or "axes"), ``similarity`` (s, R (3,3), t (3,)
        mapping the template into the scan frame), ``iterations`` (per stiffness step),
        ``residuals`` (median match distance after each stiffness step, mm),
        ``rejected`` (rejected matches at the last iteration of each step: boundary, normal),
        ``landmark_error_mm`` (rms distance of the template landmarks to the scan landmarks
        at the end, or None), ``seconds``, ``stiffness``, ``symmetric``, ``shape_prior``
        (None without one; else ``coefficients`` (k,) in SD, ``median_match_distance`` per
        prior iteration, mm, point-to-plane, ``scale``, ``n_modes``, ``noise_mm``,
        ``iterations``).
    """

    vertices: NDArray[np.float64] = field(repr=False)
    residual: NDArray[np.float64] = field(repr=False)
    report: dict = field(default_factory=dict, repr=False)

    @property
    def median_residual(self) -> float:
        return float(np.median(self.residual))


def _emit(progress: ProgressFn | None, frac: float, msg: str) -> None:
    if progress is not None:
        progress(float(min(max(frac, 0.0), 1.0)), msg)


def _check_cancel(cancel: CancelFn | None) -> None:
    if cancel is not None and cancel():
        raise Cancelled("template morphing was cancelled")


def _axes_initialisation(
    tv: NDArray, tf: NDArray, scan: _SurfaceQuery, n_icp: int = 15
) -> tuple[float, NDArray, NDArray]:
    """Similarity from principal axes (4 proper sign choices), each refined by a short ICP.

    The axes are those of the surface (area-weighted triangle centroids), so that the
    template's and the scan's different vertex densities do not bias them.
    """

    def axes(v: NDArray, f: NDArray) -> tuple[NDArray, NDArray, float]:
        cen = v[f].mean(axis=1)
        area = 0.5 * np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1)
        w = area / max(area.sum(), 1e-300)
        c = w @ cen
        cov = ((cen - c) * w[:, None]).T @ (cen - c)
        evals, evecs = np.linalg.eigh(cov)
        order = np.argsort(evals)[::-1]
        return c, evecs[:, order].T, float(np.sqrt(evals.sum()))

    tc, tvt, tsize = axes(tv, tf)
    sc, svt, ssize = axes(scan.v, scan.f)
    s0 = ssize / tsize
    tnorm = _vertex_normals(tv, tf)
    best = None
    sub = np.linspace(0, len(tv) - 1, min(len(tv), 3000)).astype(int)
    base = np.array([1.0, 1.0, np.sign(np.linalg.det(svt.T @ tvt))])  # proper rotations only
    for signs in ([1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]):
        r = svt.T @ np.diag(base * signs) @ tvt  # template axes -> scan axes
        s, t = s0, sc - s0 * tc @ r.T
        s, r, t, score = _icp_similarity(tv[sub], tnorm[sub], scan, s, r, t, n_icp)
        if best is None or score < best[3]:
            best = (s, r, t, score)
    return best[0], best[1], best[2]


def _icp_similarity(
    pts: NDArray, normals: NDArray, scan: _SurfaceQuery, s: float, r: NDArray, t: NDArray,
    n_iter: int, fixed: tuple[NDArray, NDArray, float] | None = None,
) -> tuple[float, NDArray, NDArray, float]:
    """Similarity ICP of ``pts`` onto the scan with boundary / normal / distance rejection."""
    score = np.inf
    for _ in range(n_iter):
        x = s * pts @ r.T + t
        xn = normals @ r.T
        _, idx = scan.tree.query(x, k=1)  # point-to-point: pulls along the surface too
        u, un = scan.v[idx], scan.normals[idx]
        d = np.linalg.norm(u - x, axis=1)
        ok = (~scan.boundary[idx]) & (np.sum(xn * un, axis=1) > 0.5)
        if ok.sum() < 10:
            break
        cut = 3.0 * np.median(d[ok]) + 1e-9
        ok &= d <= cut
        score = float(np.mean(d[ok])) + 10.0 * float(np.mean(~ok))
        src, dst, w = pts[ok], u[ok], np.ones(int(ok.sum()))
        if fixed is not None:
            src = np.concatenate([src, fixed[0]])
            dst = np.concatenate([dst, fixed[1]])
            w = np.concatenate([w, np.full(len(fixed[0]), fixed[2])])
        s, r, t = similarity_from_points(src, dst, weights=w)
    return s, r, t, score


def _reflection_permutation(topology: SymmetricTopology) -> sp.csr_matrix:
    n = topology.n_vertices
    return sp.csr_matrix((np.ones(n), (np.arange(n), topology.mirror)), shape=(n, n))


def _pcg(a: Callable, b: NDArray, x0: NDArray, solve: Callable, tol: float, max_iter: int = 50) -> NDArray:
    """Preconditioned conjugate gradients, column-wise vectorised over the RHS columns of b.

    ``a`` is the matrix product ``x -> A x`` on (n, k) blocks.
    """
    x = x0.copy()
    rr = b - a(x)
    z = solve(rr)
    p = z.copy()
    rz = np.sum(rr * z, axis=0)
    bnorm = np.maximum(np.linalg.norm(b, axis=0), 1e-30)
    for _ in range(max_iter):
        if np.all(np.linalg.norm(rr, axis=0) <= tol * bnorm):
            break
        ap = a(p)
        alpha = rz / np.maximum(np.sum(p * ap, axis=0), 1e-300)
        x += p * alpha
        rr -= ap * alpha
        z = solve(rr)
        rz_new = np.sum(rr * z, axis=0)
        p = z + p * (rz_new / np.maximum(rz, 1e-300))
        rz = rz_new
    return x


class _Parameterisation:
    """Unknowns of the NICP and their regulariser.

    One translation per vertex, ``x = v + d``, penalised by ``||E d||^2`` (membrane: edge
    differences) or ``bending_weight * ||L d||^2`` (bending: uniform Laplacian ``L``).
    (A per-vertex affine variant as in Amberg 2007 was measured slower and less accurate on
    ``ict_head`` scans; ``trimesh.registration.nricp_amberg`` is that reference.)
    With a topology, the antisymmetric part of the unknowns (with respect to the mirror)
    gets an extra penalty: see :func:`morph_template`.
    """

    def __init__(
        self, v: NDArray, edges: NDArray, topology: SymmetricTopology | None, kind: str, bending_weight: float
    ) -> None:
        n = len(v)
        ne = len(edges)
        self.v = v
        self.kind = kind
        emat = sp.csr_matrix(
            (np.r_[np.ones(ne), -np.ones(ne)], (np.r_[np.arange(ne), np.arange(ne)], np.r_[edges[:, 0], edges[:, 1]])),
            shape=(ne, n),
        )
        lap = (emat.T @ emat).tocsr()
        if kind == "bending":
            deg = np.asarray(lap.diagonal())
            lu = sp.diags(1.0 / np.maximum(deg, 1.0)) @ lap
            lap = (bending_weight * (lu.T @ lu)).tocsr()
        elif kind != "membrane":
            raise MeshInputError(f"unknown regulariser {kind!r}; use 'bending' or 'membrane'")
        self.reg = lap
        self.topology = topology
        if topology is not None:
            # reflection of a displacement column: d*_i = s_c d_sym(i), s = -1 for x, +1 for y, z;
            # pa = (I - s P) / 2 projects onto the antisymmetric part
            refl = _reflection_permutation(topology)
            self.proj = {}
            self.bases = {}
            l, r, m = topology.left, topology.right, topology.midline
            h = np.sqrt(0.5)
            for sgn in (-1.0, 1.0):
                pa = (0.5 * (sp.identity(n, format="csr") - sgn * refl)).tocsr()
                self.proj[sgn] = (pa, (pa @ lap @ pa).tocsr())
                # orthonormal bases of the symmetric and antisymmetric fields of a column with
                # reflection sign sgn: pairs (e_l +- sgn e_r)/sqrt 2; midline entries are
                # symmetric for y, z (sgn = +1) and antisymmetric for x (sgn = -1)
                bases = []
                for kind in (1.0, -1.0):
                    k = np.arange(l.size)
                    rows = [l, r]
                    cols = [k, k]
                    vals = [np.full(l.size, h), np.full(l.size, kind * sgn * h)]
                    if kind * sgn > 0:
                        rows.append(m)
                        cols.append(l.size + np.arange(m.size))
                        vals.append(np.ones(m.size))
                    width = l.size + (m.size if kind * sgn > 0 else 0)
                    bases.append(sp.csr_matrix(
                        (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n, width)
                    ))
                self.bases[sgn] = bases

    def initial(self) -> NDArray:
        return np.zeros((len(self.v), 3))

    def vertices(self, p: NDArray) -> NDArray:
        return self.v + p

    def solver(self, alpha: float, asym_stiffness: float, asym_ridge: float) -> "_Solver":
        a2 = alpha * alpha
        if self.topology is None:
            blocks = [([0, 1, 2], (a2 * self.reg).tocsr())]
        else:
            blocks = []
            for cols, sgn in (([0], -1.0), ([1, 2], 1.0)):
                pa, pkp = self.proj[sgn]
                reg = a2 * self.reg + (a2 * (asym_stiffness**2 - 1.0)) * pkp + asym_ridge * pa
                blocks.append((cols, reg.tocsr(), self.bases[sgn]))
        return _Solver(blocks, self)


class _Solver:
    """Normal equations ``(reg + W) d = W (u - v)`` per coordinate block.

    Factorised (scipy ``splu``) at the first solve of a stiffness step; later solves, where
    only the match weights W changed, run preconditioned CG with that factorisation. With a
    topology, two half-size factorisations (symmetric and antisymmetric fields) per
    coordinate block precondition CG from the first solve.
    """

    def __init__(self, blocks: list[tuple[list[int], sp.csr_matrix]], param: "_Parameterisation") -> None:
        self.blocks = blocks
        self.param = param
        self.factors: list = [None] * len(blocks)
        #: relative residual of the CG solves; the step's own stopping test (eps) is coarser
        self.cg_tol = 1e-4

    @staticmethod
    def _lu(a: sp.spmatrix):
        return splu(a.tocsc(), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                    options={"SymmetricMode": True})

    def solve(self, w: NDArray, target: NDArray, p0: NDArray) -> NDArray:
        par = self.param
        rhs = target - w[:, None] * par.v
        out = np.empty_like(p0)
        for j, block in enumerate(self.blocks):
            cols, reg = block[0], block[1]

            def a(x: NDArray, reg=reg) -> NDArray:  # (reg + diag(w)) x without forming it
                return reg @ x + w[:, None] * x

            if len(block) == 3:
                # symmetric morphing: the regulariser is block-diagonal in the symmetric /
                # antisymmetric basis, and so is the whole matrix when the weights are
                # mirror-symmetric. Factorise the two half-size blocks once per step with the
                # left-right averaged weights; CG on the true system absorbs the difference.
                if self.factors[j] is None:
                    wbar = 0.5 * (w + w[par.topology.mirror])
                    abar = reg + sp.diags(wbar)
                    self.factors[j] = [(q, self._lu(q.T @ abar @ q)) for q in block[2]]
                parts = self.factors[j]

                def precond(r: NDArray, parts=parts) -> NDArray:
                    return sum(q @ lu.solve(np.ascontiguousarray(q.T @ r)) for q, lu in parts)

                out[:, cols] = _pcg(a, rhs[:, cols], p0[:, cols], precond, self.cg_tol)
                continue
            if self.factors[j] is None:
                self.factors[j] = self._lu(reg + sp.diags(w))
                out[:, cols] = self.factors[j].solve(np.ascontiguousarray(rhs[:, cols]))
            else:
                out[:, cols] = _pcg(a, rhs[:, cols], p0[:, cols], self.factors[j].solve, self.cg_tol)
        return out


# ====================================================================== statistical shape prior
@dataclass(frozen=True)
class ShapePrior:
    """A linear shape model in the template's correspondence, used to start the morph.

    ``x(b) = mean + sum_j b_j basis_j`` with ``b ~ N(0, I)``: each basis row is the displacement
    of +1 SD along one mode.

    Attributes
    ----------
    mean : (N, 3) float64
        Mean shape, mm, any frame (it is aligned to the template by a similarity).
    basis : (k, N, 3) float64
        +1 SD displacement of each mode, mm.
    scale_free : bool
        The model has size removed (built with Procrustes scaling, ``scale=True``): the fit
        then estimates a scale too. Otherwise (the default) the model's sizes are in mm and
        the fit holds the model at the scan's own scale, so that its size modes, not the
        initial similarity, account for a head being larger or smaller than the template.
    """

    mean: NDArray[np.float64] = field(repr=False)
    basis: NDArray[np.float64] = field(repr=False)
    scale_free: bool = False

    def __post_init__(self) -> None:
        m = np.asarray(self.mean, dtype=np.float64)
        b = np.asarray(self.basis, dtype=np.float64)
        if m.ndim != 2 or m.shape[1] != 3:
            raise MeshInputError(f"the shape prior's mean must be (N, 3), got shape {m.shape}")
        if b.ndim != 3 or b.shape[1:] != m.shape:
            raise MeshInputError(
                f"the shape prior's basis must be (k, {m.shape[0]}, 3), got shape {b.shape}"
            )
        if not (np.all(np.isfinite(m)) and np.all(np.isfinite(b))):
            raise MeshInputError("the shape prior contains NaN or infinite values")
        object.__setattr__(self, "mean", m)
        object.__setattr__(self, "basis", b)

    @property
    def n_vertices(self) -> int:
        return int(self.mean.shape[0])

    @property
    def n_modes(self) -> int:
        return int(self.basis.shape[0])

    @classmethod
    def from_model(cls, model, n_sym: int | None = None, n_asym: int | None = None) -> "ShapePrior":
        """The prior of a fitted :class:`~symfactor_core.model.PCAModel` or
        :class:`~symfactor_core.model.SymmetryFactoredModel` (as built or loaded from a model file).

        Parameters
        ----------
        model : PCAModel or SymmetryFactoredModel
        n_sym, n_asym : int, optional
            Keep only the first so many symmetric / asymmetric modes (a PCA model's modes
            count as symmetric here). All by default; more than the model has means all.

        Raises
        ------
        MeshInputError
            If ``model`` is not a fitted model, a count is not a non-negative whole number,
            or no mode is left.
        """
        for what, n in (("n_sym", n_sym), ("n_asym", n_asym)):
            if n is not None and (isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 0):
                raise MeshInputError(f"{what} must be a non-negative whole number of modes, got {n!r}")
        if not (hasattr(model, "mean_") and hasattr(model, "components_")):
            raise MeshInputError("the shape prior needs a fitted PCAModel or SymmetryFactoredModel "
                                 "(e.g. symfactor_core.modelfile.load_model(path))")
        mean = np.asarray(model.mean_, dtype=np.float64).reshape(-1, 3)
        comps = np.asarray(model.components_, dtype=np.float64)
        if hasattr(model, "n_sym_"):
            var = np.asarray(model.variance_, dtype=np.float64)
            ks, ka = int(model.n_sym_), int(model.n_asym_)
        else:
            var = np.asarray(model.explained_variance_, dtype=np.float64)
            ks, ka = len(var), 0
        keep_s = ks if n_sym is None else min(int(n_sym), ks)
        keep_a = ka if n_asym is None else min(int(n_asym), ka)
        rows = np.r_[np.arange(keep_s), ks + np.arange(keep_a)].astype(np.int64)
        if rows.size == 0:
            raise MeshInputError(
                f"no modes left for the shape prior (asked for {n_sym} symmetric and {n_asym} "
                f"asymmetric of the model's {ks} + {ka})"
            )
        basis = comps[rows] * np.sqrt(np.maximum(var[rows], 0.0))[:, None]
        scale_free = bool((getattr(model, "metadata_", None) or {}).get("scale", False))
        return cls(mean=mean, basis=basis.reshape(len(rows), -1, 3), scale_free=scale_free)


def _rodrigues(w: NDArray) -> NDArray:
    """Rotation matrix of the rotation vector ``w`` (3,), radians."""
    th = float(np.linalg.norm(w))
    if th < 1e-12:
        return np.eye(3)
    k = w / th
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(th) * kx + (1.0 - np.cos(th)) * kx @ kx


def _fit_prior(
    prior: ShapePrior, tvn: NDArray, tf: NDArray, scan_t: "_SurfaceQuery",
    lm_t: NDArray | None, lm_target: NDArray | None, noise: float, n_iter: int,
    normal_threshold: float, cancel: CancelFn | None, scan_scale: float, max_points: int = 4000,
) -> tuple[NDArray, dict]:
    """MAP fit of the prior to the scan in the normalised template frame.

    Gauss-Newton on the coefficients ``b`` and a rigid motion together: point-to-plane
    matches (nearest scan point, boundary and normal rejection; the scan's normal there)
    and point-to-point landmarks, with the N(0, I) prior on ``b`` weighted by ``noise^2``.
    Point-to-plane matters: a point-to-point match also holds a vertex where it is along
    the surface, so the fit would keep the template's sliding instead of letting the prior
    decide it. ``scan_scale`` is the initial similarity's scale, by which the frame shrinks
    the scan: a model in mm (not ``scale_free``) is shrunk by it too. The matches are taken at ``max_points`` evenly spread vertices (the linear
    model has far fewer unknowns than that). Returns the fitted shape (N, 3) in the frame of
    ``tvn`` and a report.
    """
    s0, r0, t0 = similarity_from_points(prior.mean, tvn)
    mean = s0 * prior.mean @ r0.T + t0
    basis = s0 * prior.basis @ r0.T  # (k, N, 3)
    if not prior.scale_free:  # the model is in mm: give it the scan's scale in this frame
        c = mean.mean(axis=0)
        mean = c + (mean - c) / scan_scale
        basis = basis / scan_scale
    k, n = prior.n_modes, prior.n_vertices
    nx = 7 if prior.scale_free else 6  # rotation, translation (and scale)
    b = np.zeros(k)
    rot, tr, sc = np.eye(3), np.zeros(3), 1.0
    sub = np.unique(np.linspace(0, n - 1, min(n, int(max_points))).astype(np.int64))
    basis_sub = basis[:, sub, :]
    lw = 0.0 if lm_t is None else 0.01 * len(sub) / len(lm_t)  # landmarks weigh 1 % of the matches
    reg = np.zeros(k + nx)
    reg[:k] = noise**2
    res = []
    for _ in range(n_iter):
        shape = mean + np.tensordot(b, basis, axes=1)
        x = sc * shape @ rot.T + tr
        xn = _vertex_normals(x, tf)[sub]
        xs = x[sub]
        u, idx, un = scan_t.projected(xs)
        w = ((~scan_t.boundary[idx]) & (np.sum(xn * un, axis=1) >= normal_threshold)).astype(float)
        nb = sc * un @ rot  # scan normals in the prior's frame (times the scale)
        # point-to-plane rows: n . (sc rot (mean + B b) + tr + omega x x + tau [+ ds x] - u)
        cols_b = np.einsum("knc,nc->nk", basis_sub, nb)  # (n_sub, k)
        extra = [np.sum(un * xs, axis=1)[:, None]] if prior.scale_free else []
        rows = np.hstack([cols_b, np.cross(xs, un), un] + extra)  # (n_sub, k + nx)
        rhs = -np.sum(un * (sc * mean[sub] @ rot.T + tr - u), axis=1)
        a = (rows * w[:, None]).T @ rows
        g = (rows * w[:, None]).T @ rhs
        if lm_t is not None:
            xl = x[lm_t]
            bl = sc * np.einsum("klc,dc->ldk", basis[:, lm_t, :], rot)  # (L, 3, k)
            skew = np.zeros((len(lm_t), 3, 3))
            skew[:, 0, 1], skew[:, 0, 2], skew[:, 1, 2] = xl[:, 2], -xl[:, 1], xl[:, 0]
            skew[:, 1, 0], skew[:, 2, 0], skew[:, 2, 1] = -xl[:, 2], xl[:, 1], -xl[:, 0]
            parts = [bl, skew, np.broadcast_to(np.eye(3), (len(lm_t), 3, 3))]
            if prior.scale_free:
                parts.append(xl[:, :, None])
            lrows = np.concatenate(parts, axis=2).reshape(-1, k + nx)
            lrhs = (lm_target - (sc * mean[lm_t] @ rot.T + tr)).reshape(-1)
            a += lw * lrows.T @ lrows
            g += lw * lrows.T @ lrhs
        sol = np.linalg.solve(a + np.diag(reg) + 1e-12 * np.eye(k + nx), g)
        b = sol[:k]
        dr = _rodrigues(sol[k:k + 3])
        ds = 1.0 + sol[k + 6] if prior.scale_free else 1.0
        rot, tr, sc = dr @ rot, ds * (dr @ tr) + sol[k + 3:k + 6], sc * ds
        res.append(float(np.median(np.abs(np.sum(un * (u - xs), axis=1))[w > 0])) if w.any() else float("nan"))
        _check_cancel(cancel)
    shape = mean + np.tensordot(b, basis, axes=1)
    return sc * shape @ rot.T + tr, {"coefficients": b, "median_match_distance": res, "scale": sc}


def morph_template(
    template_vertices: ArrayLike,
    template_faces: ArrayLike,
    topology: SymmetricTopology | None,
    scan_vertices: ArrayLike,
    scan_faces: ArrayLike,
    template_landmarks: ArrayLike | None = None,
    scan_landmarks: ArrayLike | None = None,
    symmetric: bool = True,
    stiffness: Sequence[float] = DEFAULT_STIFFNESS,
    landmark_weights: Sequence[float] = DEFAULT_LANDMARK_WEIGHTS,
    progress: ProgressFn | None = None,
    cancel: CancelFn | None = None,
    *,
    max_iter: int = 30,
    eps: float = 1e-4,
    normal_threshold: float = 0.9,
    max_match_distance_mm: float | None = None,
    asym_stiffness: float = DEFAULT_ASYM_STIFFNESS,
    asym_ridge: float = 0.02,
    regulariser: str = "bending",
    bending_weight: float = DEFAULT_BENDING_WEIGHT,
    shape_prior: ShapePrior | None = None,
    prior_iterations: int = 20,
    prior_noise_mm: float = DEFAULT_PRIOR_NOISE_MM,
) -> MorphResult:
    """Morph a template with symmetric topology onto a raw scan (optimal-step NICP).

    Parameters
    ----------
    template_vertices : (N, 3) float
        The template, mm. With ``symmetric=True`` it must be symmetric about x = 0 with
        ``topology`` (as :func:`make_symmetric_template` returns it).
    template_faces : (F, 3) int
    topology : SymmetricTopology or None
        The template's symmetric topology; needed for ``symmetric=True``.
    scan_vertices : (V, 3) float
        The raw scan, mm, any frame, topology and resolution.
    scan_faces : (G, 3) int
    template_landmarks : (L,) int, optional
        Template vertex index of each landmark.
    scan_landmarks : (L, 3) float, optional
        The same landmarks on the scan, mm, in the scan's frame (NaN rows are ignored).
        With at least 3 landmarks the initialisation is a similarity (Umeyama) on them;
        otherwise principal axes plus a short ICP.
    symmetric : bool
        Keep symmetric partners mirror-consistent: the antisymmetric part of the displacement
        gets ``asym_stiffness`` times the stiffness plus a ridge of ``asym_ridge`` (relative to
        the weight of a match), so the symmetry contour does not drift.
    stiffness : sequence of float
        Stiffness ``alpha`` of each step (dimensionless; the template is scaled to a unit
        bounding-box diagonal).
    landmark_weights : sequence of float
        Landmark weight ``beta`` of each step (same length as ``stiffness``). The default,
        :data:`DEFAULT_LANDMARK_WEIGHTS`, is four times menpo3d's in the stiff steps (why:
        see there).
    progress : callable(fraction, message), optional
        Called after every iteration with the fraction done in [0, 1].
    cancel : callable() -> bool, optional
        Polled after every iteration; when it returns True, :class:`Cancelled` is raised.
    max_iter : int
        Iteration cap per stiffness step.
    eps : float
        A step stops when the rms vertex change falls below ``eps`` times the template's
        bounding-box diagonal (menpo3d uses 1e-3 on its affine unknowns; 1e-4 on the
        vertices was measured to be needed here, about 0.04 mm on a head).
    normal_threshold : float
        Reject a match when the dot product of the template and scan normals is below this.
    max_match_distance_mm : float, optional
        Also reject matches farther than this, mm.
    asym_stiffness, asym_ridge : float
        Extra penalty on the antisymmetric part of the displacement (``symmetric=True``).
    regulariser : {"bending", "membrane"}
        ``||L d||^2`` (default) or ``||E d||^2``.
    bending_weight : float
        ``c`` above, for ``regulariser="bending"``.
    shape_prior : ShapePrior, optional
        A statistical shape model in the template's correspondence (for example
        ``ShapePrior.from_model(load_model("model.npz"))``). It is fitted to the scan first
        (after the similarity initialisation) and the NICP then starts from, and regularises
        towards, that fitted shape instead of the bare template: the model says where points
        lie along smooth regions (the cranium) that the geometry leaves free.
    prior_iterations : int
        ICP iterations of the prior fit.
    prior_noise_mm : float
        SD of the scan's deviation from the model, mm: the weight of the N(0, 1) prior on the
        coefficients against the matches.

    Returns
    -------
    MorphResult

    Raises
    ------
    MeshInputError
        If an array is not a mesh.
    LandmarkError
        If the landmark arrays do not match or name vertices outside the template.
    TopologyError
        If ``symmetric=True`` and the topology is missing or does not fit the template.
    Cancelled
        If ``cancel()`` returned True.
    """
    t_start = time.perf_counter()
    tv, tf = _check_mesh(template_vertices, template_faces, "template")
    sv, sf = _check_mesh(scan_vertices, scan_faces, "scan")
    nt = len(tv)
    stiffness = [float(a) for a in stiffness]
    landmark_weights = [float(b) for b in landmark_weights]
    if len(landmark_weights) != len(stiffness):
        raise MeshInputError(
            f"landmark_weights has {len(landmark_weights)} entries but stiffness has {len(stiffness)}"
        )
    if symmetric:
        if topology is None:
            raise TopologyError("symmetric morphing needs the template's symmetric topology")
        if topology.n_vertices != nt:
            raise TopologyError(
                f"the topology is for {topology.n_vertices} vertices but the template has {nt}"
            )
        asym = float(np.max(np.linalg.norm(topology.reflect(tv) - tv, axis=1)))
        size = float(np.linalg.norm(tv.max(axis=0) - tv.min(axis=0)))
        if asym > 0.01 * size:
            raise TopologyError(
                f"symmetric morphing needs a template symmetric about x = 0, but partners are up "
                f"to {asym:.1f} mm from mirror images; build it with make_symmetric_template "
                "(or align it to its symmetry plane and symmetrise it), or pass symmetric=False"
            )

    if shape_prior is not None:
        if not isinstance(shape_prior, ShapePrior):
            raise MeshInputError(
                "shape_prior must be a ShapePrior (e.g. ShapePrior.from_model(load_model(path)))"
            )
        if not (np.isfinite(prior_noise_mm) and prior_noise_mm > 0):
            raise MeshInputError(f"prior_noise_mm must be a positive number of mm, got {prior_noise_mm!r}")
        if int(prior_iterations) < 1:
            raise MeshInputError(f"prior_iterations must be at least 1, got {prior_iterations!r}")
        if shape_prior.n_vertices != nt:
            raise MeshInputError(
                f"the shape prior has {shape_prior.n_vertices} vertices but the template has {nt}; "
                "the model must be in the template's correspondence"
            )

    lm_t = lm_s = None
    if template_landmarks is not None or scan_landmarks is not None:
        if template_landmarks is None or scan_landmarks is None:
            raise LandmarkError("landmarks must be given for both the template and the scan")
        lm_t = np.asarray(template_landmarks).reshape(-1)
        lm_s = np.asarray(scan_landmarks, dtype=float).reshape(-1, 3)
        if lm_t.dtype.kind not in "iu":
            raise LandmarkError("template landmarks must be vertex indices (integers)")
        lm_t = lm_t.astype(np.int64)
        if len(lm_t) != len(lm_s):
            raise LandmarkError(
                f"{len(lm_t)} template landmarks but {len(lm_s)} scan landmarks; they must match one to one"
            )
        if len(lm_t) and (lm_t.min() < 0 or lm_t.max() >= nt):
            raise LandmarkError(f"a template landmark index lies outside 0..{nt - 1}")
        good = np.all(np.isfinite(lm_s), axis=1)
        lm_t, lm_s = lm_t[good], lm_s[good]
        if len(lm_t) == 0:
            lm_t = lm_s = None

    _emit(progress, 0.0, "initialising")
    scan = _SurfaceQuery(sv, sf)
    if lm_t is not None and len(lm_t) >= 3:
        # the landmark similarity, refined by a similarity ICP that keeps the landmarks as
        # weighted pairs (on four ict_head scans: medians equal, p95 lower on three)
        s, r, t = similarity_from_points(tv[lm_t], lm_s)
        sub = np.linspace(0, nt - 1, min(nt, 4000)).astype(int)
        s, r, t, _ = _icp_similarity(
            tv[sub], _vertex_normals(tv, tf)[sub], scan, s, r, t, 10,
            fixed=(tv[lm_t], lm_s, 0.05 * len(sub) / len(lm_t)),
        )
        init = "landmarks"
    else:
        s, r, t = _axes_initialisation(tv, tf, scan)
        init = "axes"
    _check_cancel(cancel)
    if not (MAX_SCALE_RATIO ** -1 <= s <= MAX_SCALE_RATIO):
        raise MeshInputError(
            f"the scan is {1.0 / s:.3g} times the size of the template (the initial alignment "
            f"scales the template by {s:.3g}); is the scan in millimetres, and is it a head? "
            f"Scans must be within a factor {MAX_SCALE_RATIO:g} of the template's size"
        )

    # Work in the template's frame, normalised to a unit bounding-box diagonal about the
    # template's centre on the plane (x stays 0 there): the scan is mapped by the inverse
    # similarity. The stiffness values then mean what they mean in menpo3d.
    diag = float(np.linalg.norm(tv.max(axis=0) - tv.min(axis=0)))
    centre = tv.mean(axis=0) * (np.array([0.0, 1.0, 1.0]) if symmetric else 1.0)
    q = 1.0 / diag
    tvn = (tv - centre) * q
    scan_t = scan.transformed(((sv - t) @ r / s - centre) * q)
    lm_target = None if lm_t is None else ((lm_s - t) @ r / s - centre) * q

    prior_report = None
    base = tvn
    if shape_prior is not None:
        _emit(progress, 0.02, "fitting the shape model")
        base, prior_report = _fit_prior(
            shape_prior, tvn, tf, scan_t, lm_t, lm_target, prior_noise_mm * q / s,
            int(prior_iterations), normal_threshold, cancel, s,
        )
        prior_report["median_match_distance"] = [d * diag * s for d in prior_report["median_match_distance"]]
        prior_report.update(n_modes=shape_prior.n_modes, noise_mm=float(prior_noise_mm),
                            iterations=int(prior_iterations))

    e = _edges(tf)
    if topology is not None and topology.n_vertices == nt:
        e = np.unique(np.sort(np.concatenate([e, topology.mirror[e]]), axis=1), axis=0)
    param = _Parameterisation(base, e, topology if symmetric else None, regulariser, bending_weight)

    p = param.initial()
    x = param.vertices(p)
    report_iters: list[int] = []
    report_res: list[float] = []
    report_rej: list[dict] = []
    total = len(stiffness) * max_iter
    done = 0
    boundary_t = mesh_boundary_vertices(tf, nt)
    lm_w = np.zeros(nt)
    for step, (alpha, beta) in enumerate(zip(stiffness, landmark_weights)):
        solver = param.solver(alpha, asym_stiffness, asym_ridge)
        n_it = 0
        for it in range(max_iter):
            xn = _vertex_normals(x, tf)
            u, idx, un = scan_t.projected(x)
            on_b = scan_t.boundary[idx]
            bad_n = np.sum(xn * un, axis=1) < normal_threshold
            w = (~on_b) & (~bad_n)
            if max_match_distance_mm is not None:
                w &= np.linalg.norm(u - x, axis=1) * diag * s <= max_match_distance_mm
            wf = w.astype(float)
            target = u * wf[:, None]
            if lm_t is not None and beta > 0:
                lm_w[:] = 0.0
                np.add.at(lm_w, lm_t, beta * beta)
                np.add.at(target, lm_t, beta * beta * lm_target)
                wf = wf + lm_w
            p_new = solver.solve(wf, target, p)
            x_new = param.vertices(p_new)
            change = float(np.sqrt(np.mean((x_new - x) ** 2)))
            p, x = p_new, x_new
            n_it += 1
            done += 1
            _emit(progress, 0.05 + 0.9 * done / total, f"stiffness {alpha:g}: iteration {it + 1}")
            _check_cancel(cancel)
            if change < eps:
                break
        done += max_iter - n_it
        dist = np.linalg.norm(u - x, axis=1) * diag * s
        report_iters.append(n_it)
        report_res.append(float(np.median(dist[w])) if w.any() else float("nan"))
        report_rej.append({"boundary": int(on_b.sum()), "normal": int((bad_n & ~on_b).sum())})

    x = x / q + centre
    out = s * x @ r.T + t
    _emit(progress, 0.97, "measuring residuals")
    _, residual, _ = scan.closest(out)
    lm_err = None
    if lm_t is not None:
        lm_err = float(np.sqrt(np.mean(np.sum((out[lm_t] - lm_s) ** 2, axis=1))))
    report = {
        "initialisation": init,
        "similarity": {"scale": s, "rotation": r, "translation": t},
        "iterations": report_iters,
        "residuals": report_res,
        "rejected": report_rej,
        "landmark_error_mm": lm_err,
        "median_residual_mm": float(np.median(residual)),
        "template_boundary_vertices": int(boundary_t.sum()),
        "seconds": time.perf_counter() - t_start,
        "stiffness": list(stiffness),
        "landmark_weights": list(landmark_weights),
        "symmetric": bool(symmetric),
        "shape_prior": prior_report,
    }
    _emit(progress, 1.0, "done")
    return MorphResult(vertices=out, residual=residual, report=report)
