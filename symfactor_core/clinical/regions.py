"""Anatomical regions of the ``ict_head`` template, paired left / right (for the clinical assessment).

The regions ship in ``resources/data/ict_head_regions.npz`` (``label (N,) int8``, ``names``) and
are derived from the template by :func:`derive_ict_regions`, which ``scripts/make_regions.py``
runs; ``tests/test_clinical_regions.py`` checks that the shipped file equals the derivation, so
how they were made is never lost. The derivation (see ``resources/data/ict_head_regions.md``):

1. **Ears** by geometry: on each side, a quadratic surface ``|x| = f(y, z)`` is fitted to the skin
   in a ring around the ear; vertices within the ear box more than 2 mm off that surface (helix,
   antihelix, lobe, concha) are the ear, closed morphologically (3 rings out, 2 back).
2. **Every other region** is a geodesic Voronoi cell (shortest paths along mesh edges, the ears cut
   out) of anatomical seeds on the subject's left half: the 68 facial landmarks for orbit, nose,
   lips, chin and mandible, and points pushed out from the head's centre to the surface for
   forehead, cheek, temporal, parietal, occiput and neck.
3. **Mirrored**: the right half is the left half's labels through ``sym(i)``, so every region is
   exactly paired; a region's side is the sign of x (midline vertices, x = 0, are in both halves'
   totals, in neither side's).

Axes of the template: +x = the subject's left, +y up, +z forward.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray
from scipy.sparse.csgraph import dijkstra

from ..errors import MeshInputError
from ..topology import SymmetricTopology

__all__ = ["REGION_NAMES", "Regions", "derive_ict_regions", "load_regions", "region_sides"]

#: Region names, in label order (label k is ``REGION_NAMES[k]``).
REGION_NAMES = (
    "forehead", "orbit", "nose", "cheek", "upper lip", "lower lip", "chin", "mandible",
    "ear", "temporal", "parietal", "occiput", "neck",
)
_ID = {n: k for k, n in enumerate(REGION_NAMES)}


@dataclass(frozen=True, eq=False)
class Regions:
    """Region labels of a template.

    Attributes
    ----------
    label : (N,) int
        Region id of each vertex, an index into ``names``.
    names : tuple of str
    side : (N,) int8
        +1 on the subject's left (x > 0), -1 on the right, 0 on the midline.
    """

    label: NDArray[np.int64]
    names: tuple[str, ...]
    side: NDArray[np.int8]

    @property
    def n_vertices(self) -> int:
        return int(self.label.size)

    def mask(self, name: str, side: int | None = None) -> NDArray[np.bool_]:
        """(N,) bool: the vertices of region ``name`` (on ``side`` +1 left / -1 right, or both)."""
        if name not in self.names:
            raise MeshInputError(f"unknown region {name!r}; the regions are {', '.join(self.names)}")
        m = self.label == self.names.index(name)
        return m if side is None else m & (self.side == side)


def region_sides(topology: SymmetricTopology, vertices: ArrayLike) -> NDArray[np.int8]:
    """(N,) +1 on the subject's left (the partner with x > 0 in ``vertices``), -1 on the right, 0 midline.

    Decided by geometry, not by which column of the pairs a vertex is in.
    """
    v = np.asarray(vertices, dtype=float)
    a, b = topology.left, topology.right
    s = np.zeros(topology.n_vertices, dtype=np.int8)
    pa = np.where(v[a, 0] > 0, 1, -1).astype(np.int8)
    s[a] = pa
    s[b] = -pa
    return s


def _adjacency(n: int, faces: NDArray[np.int64], vertices: NDArray[np.float64]) -> sp.csr_matrix:
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    e = np.unique(np.sort(e, axis=1), axis=0)
    w = np.linalg.norm(vertices[e[:, 0]] - vertices[e[:, 1]], axis=1)
    a = sp.coo_matrix((w, (e[:, 0], e[:, 1])), shape=(n, n)).tocsr()
    return (a + a.T).tocsr()


def _ears(v: NDArray[np.float64], adj: sp.csr_matrix) -> NDArray[np.bool_]:
    x, y, z = np.abs(v[:, 0]), v[:, 1], v[:, 2]
    inner = (x > 55) & (y > -20) & (y < 50) & (z > -32) & (z < 28)
    ring = (x > 55) & (y > -35) & (y < 65) & (z > -47) & (z < 43) & ~inner

    def basis(yy: NDArray, zz: NDArray) -> NDArray:
        return np.c_[np.ones_like(yy), yy, zz, yy * yy, yy * zz, zz * zz]

    ear = np.zeros(len(v), dtype=bool)
    hop = (adj > 0).astype(float)
    for side in (1.0, -1.0):
        m = ring & (v[:, 0] * side > 0)
        coef, *_ = np.linalg.lstsq(basis(y[m], z[m]), x[m], rcond=None)
        box = inner & (v[:, 0] * side > 0)
        cand = box & (np.abs(x - basis(y, z) @ coef) > 2.0)
        for _ in range(3):
            cand = cand | (hop @ cand.astype(float) > 0)
        for _ in range(2):
            cand = cand & ~(hop @ (~cand).astype(float) > 0)
        ear |= cand & box
    return ear


def _seeds(v: NDArray[np.float64], lm: NDArray[np.int64], allowed: NDArray[np.bool_]) -> dict[str, list[int]]:
    """Seed vertices of each Voronoi region on the subject's left half (x >= 0)."""
    p = v[lm]  # (68, 3) landmark positions on the template
    centre = np.array([0.0, 20.0, 0.0])
    cand = np.flatnonzero(allowed & (v[:, 0] >= 0))

    def snap(point: ArrayLike, push: float = 0.0) -> int:
        q: NDArray[np.float64] = np.asarray(point, dtype=float)
        if push:
            d = q - centre
            q = q + push * d / np.linalg.norm(d)
        return int(cand[np.argmin(np.linalg.norm(v[cand] - q, axis=1))])

    def lms(*ids: int) -> list[int]:
        return [snap(p[i]) for i in ids]

    return {
        "orbit": lms(42, 43, 44, 45, 46, 47) + [snap((p[24] + p[44]) / 2)],
        "nose": lms(27, 28, 29, 30, 31, 32, 33, 34, 35),
        "upper lip": lms(50, 51, 52, 53, 62, 63) + [snap((p[33] + p[51]) / 2)],
        "lower lip": lms(55, 56, 57, 58, 65, 66),
        "chin": lms(8, 9) + [snap((p[57] + p[8]) / 2), snap((p[56] + p[9]) / 2)],
        "mandible": lms(10, 11, 12) + [snap((60.0, -40.0, 50.0), 30)],
        "cheek": [snap(q, 30) for q in ((40.0, 10.0, 100.0), (55.0, 0.0, 85.0), (65.0, 15.0, 65.0),
                                        (50.0, -20.0, 90.0))],
        "forehead": [snap(q) for q in ((15.0, 72.0, 104.0), (40.0, 70.0, 95.0), (15.0, 95.0, 100.0),
                                       (45.0, 92.0, 85.0), (0.0, 82.0, 106.0))],
        "temporal": [snap(q, 20) for q in ((70.0, 50.0, 30.0), (76.0, 45.0, 0.0))],
        "parietal": [snap(q, 30) for q in ((45.0, 125.0, 10.0), (20.0, 140.0, 0.0), (60.0, 100.0, -20.0))],
        "occiput": [snap(q, 20) for q in ((35.0, 45.0, -85.0), (0.0, 65.0, -88.0), (30.0, 5.0, -75.0),
                                          (0.0, 20.0, -80.0))],
        "neck": [snap(q, 30) for q in ((0.0, -110.0, 60.0), (40.0, -130.0, 0.0), (30.0, -100.0, -55.0),
                                       (0.0, -170.0, -40.0), (50.0, -110.0, 30.0))],
    }


def derive_ict_regions(vertices: ArrayLike, faces: ArrayLike, topology: SymmetricTopology,
                       landmarks: ArrayLike) -> NDArray[np.int8]:
    """Region label of each vertex of the ``ict_head`` template (see the module docstring).

    Parameters
    ----------
    vertices : (N, 3) float, mm
        The template in its own frame (+x left, +y up, +z forward).
    faces : (F, 3) int
    topology : SymmetricTopology
    landmarks : (68,) int
        Vertex indices of the Multi-PIE 68 landmarks.

    Returns
    -------
    (N,) int8
        Index into :data:`REGION_NAMES`; ``label[sym(i)] == label[i]``.
    """
    v = np.asarray(vertices, dtype=float)
    f = np.asarray(faces, dtype=np.int64)
    lm = np.asarray(landmarks, dtype=np.int64)
    n = len(v)
    adj = _adjacency(n, f, v)
    ear = _ears(v, adj)
    keep = (~ear).astype(float)
    cut = sp.diags(keep) @ adj @ sp.diags(keep)  # no path crosses an ear
    seeds = _seeds(v, lm, ~ear)
    order = [name for name in REGION_NAMES if name in seeds]
    idx = np.concatenate([seeds[name] for name in order])
    owner = np.concatenate([[_ID[name]] * len(seeds[name]) for name in order])
    _, _, src = dijkstra(cut, directed=False, indices=idx, min_only=True, return_predecessors=True)
    label = np.full(n, -1, dtype=np.int64)
    reached = src >= 0
    pos = {int(s): k for k, s in enumerate(idx)}
    label[reached] = owner[[pos[int(s)] for s in src[reached]]]
    label[ear] = _ID["ear"]
    if np.any(label < 0):  # vertices cut off (none on ict_head); give them their nearest label
        bad = np.flatnonzero(label < 0)
        good = np.flatnonzero(label >= 0)
        for i in bad:
            label[i] = label[good[np.argmin(np.linalg.norm(v[good] - v[i], axis=1))]]
    # the left half (x > 0) decides; the right half is its mirror image
    a, b = topology.left, topology.right
    src = np.where(v[a, 0] > 0, a, b)
    label[a] = label[src]
    label[b] = label[src]
    return label.astype(np.int8)


def load_regions(name: str = "ict_head") -> Regions:
    """The shipped regions of template ``name`` (only ``ict_head`` has them).

    Raises
    ------
    MeshInputError
        For a template without shipped regions.
    """
    from ..datasets import data_dir, load_dataset

    if name != "ict_head":
        raise MeshInputError(f"anatomical regions ship for the ict_head template only, not {name!r}")
    path = data_dir() / "ict_head_regions.npz"
    if not path.is_file():
        raise MeshInputError("the shipped regions file is missing; reinstall symfactor", path)
    with np.load(path, allow_pickle=False) as d:
        label = np.asarray(d["label"], dtype=np.int64)
        names = tuple(str(s) for s in d["names"])
    ds = load_dataset(name)
    if label.size != ds.n_vertices:
        raise MeshInputError(f"the regions file has {label.size} labels, the template {ds.n_vertices} vertices", path)
    label.setflags(write=False)
    side = region_sides(ds.topology, ds.vertices)
    side.setflags(write=False)
    return Regions(label=label, names=names, side=side)
