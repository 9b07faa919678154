"""Making a template with an exactly symmetric topology from a roughly symmetric mesh (§5.1, §4).

:func:`make_symmetric_template`: find the plane, pair vertices by reflection (mutual nearest
neighbours within a tolerance), and, where the pairing is not complete, keep the left half,
mirror it and weld the midline. Finding and checking a template for a command is
:mod:`symfactor_core.correspondence.template`.

Never imports Qt, VTK or pyvista.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

from ..alignment import fit_symmetry_plane
from ..errors import MeshInputError
from ..geometry import check_mesh
from ..topology import REFLECT, SymmetricTopology

__all__ = ["SymmetricTemplateReport", "make_symmetric_template"]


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
    v, f = check_mesh(vertices, faces, "template mesh", min_vertices=3)
    n = len(v)
    el = np.linalg.norm(v[f[:, 0]] - v[f[:, 1]], axis=1)
    h = float(np.median(el))
    tol = 0.5 * h if tol is None else float(tol)

    normal, offset = _initial_plane(v)
    mirror = np.full(n, -1)
    pair_tol = max(tol, 4.0 * h)  # wide at first, tightened once the plane is close
    for _ in range(max_iter):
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
        topo_sub = SymmetricTopology.from_mirror(remap[mirror[sub]], provisional=True)  # the fit ignores sides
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
