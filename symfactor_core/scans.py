"""Ground-truth raw scans: a subject remeshed to another topology, with noise, holes and pose.

Raw scans of real heads are not openly licensed, so the correspondence stage (§5.1) is tested
and benchmarked on scans made from generated subjects: the subject's surface is refined to
another, irregular topology (``trimesh.remesh.subdivide_to_size``) and every vertex is moved
to a random point of one of its own triangles, so that no scan vertex coincides with a subject
vertex. Then noise along the normals, a few holes and a random rigid pose are added. The true
position of every template vertex on the scan (``RawScan.true_vertices``) is kept, so the
per-vertex correspondence error of a morphed template can be measured in mm.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import MeshInputError

__all__ = ["RawScan", "make_raw_scan", "generate_raw_scans", "random_rotation"]


@dataclass(frozen=True)
class RawScan:
    """A raw scan with its ground truth.

    Attributes
    ----------
    vertices : (V, 3) float64
        Scan vertices in the scan's (posed) frame, mm.
    faces : (F, 3) int64
        Scan triangles.
    true_vertices : (N, 3) float64
        Where each vertex of the subject (= of the template, which shares the subject's
        topology) lies in the scan frame, without noise, mm. Points inside a hole are kept:
        they are where the surface would be.
    rotation : (3, 3) float64
        Pose: ``scan = subject @ rotation.T + translation``.
    translation : (3,) float64
        mm.
    landmarks : (L, 3) float64 or None
        Landmark positions on the scan (``true_vertices[landmark_indices]`` plus the landmark
        noise), mm.
    hole_centres : (H, 3) float64
        Centres of the holes cut into the scan, in the scan frame, mm.
    """

    vertices: NDArray[np.float64] = field(repr=False)
    faces: NDArray[np.int64] = field(repr=False)
    true_vertices: NDArray[np.float64] = field(repr=False)
    rotation: NDArray[np.float64] = field(repr=False)
    translation: NDArray[np.float64] = field(repr=False)
    landmarks: NDArray[np.float64] | None = field(default=None, repr=False)
    hole_centres: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 3)), repr=False)

    @property
    def n_vertices(self) -> int:
        return int(self.vertices.shape[0])


def random_rotation(rng: np.random.Generator, max_deg: float) -> NDArray[np.float64]:
    """A rotation about a uniformly random axis by an angle uniform in [0, ``max_deg``] degrees.

    Returns
    -------
    (3, 3) float64 proper rotation.
    """
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    ang = np.deg2rad(rng.uniform(0.0, max_deg))
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(ang) * k + (1 - np.cos(ang)) * (k @ k)


def _vertex_normals(v: NDArray, f: NDArray) -> NDArray:
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    vn = np.zeros_like(v)
    for k in range(3):
        np.add.at(vn, f[:, k], fn)
    norm = np.linalg.norm(vn, axis=1, keepdims=True)
    return vn / np.maximum(norm, 1e-12)


def make_raw_scan(
    vertices: ArrayLike,
    faces: ArrayLike,
    seed: int | np.random.Generator = 0,
    max_edge_mm: float = 2.5,
    jitter: float = 0.8,
    noise_mm: float = 0.1,
    n_holes: int = 3,
    hole_radius_mm: tuple[float, float] = (4.0, 8.0),
    hole_vertices: ArrayLike | None = None,
    pose: bool = True,
    max_rotation_deg: float = 30.0,
    max_translation_mm: float = 50.0,
    landmarks: ArrayLike | None = None,
    landmark_noise_mm: float = 0.0,
) -> RawScan:
    """Remesh a subject to an irregular topology and add noise, holes and a random pose.

    Parameters
    ----------
    vertices : (N, 3) float
        The subject, mm (any frame; the ground truth is reported in the scan's frame).
    faces : (F, 3) int
        The subject's triangles.
    seed : int or numpy Generator
    max_edge_mm : float
        Triangles are split until no edge is longer than this (2.5 mm gives about 85k, 2.3 mm about 100k
        vertices on ``ict_head``, 3.0 mm about 64k, 6 mm about 20k).
    jitter : float in [0, 1]
        How far each scan vertex moves towards a random point of one of its triangles
        (0: none). Keeps the vertices on the subject's surface.
    noise_mm : float
        SD of Gaussian noise along the vertex normals, mm.
    n_holes : int
        Number of holes; each removes the triangles whose centroid lies within a radius drawn
        uniformly from ``hole_radius_mm`` of a random subject vertex.
    hole_vertices : (H,) int, optional
        Subject vertices to centre the holes on, instead of random ones.
    pose : bool
        Apply a random rigid pose (rotation up to ``max_rotation_deg`` degrees about a random
        axis, translation up to ``max_translation_mm`` mm along each axis).
    landmarks : (L,) int, optional
        Subject vertex indices of landmarks; their scan positions are returned.
    landmark_noise_mm : float
        SD of isotropic noise on the returned landmark positions, mm.

    Returns
    -------
    RawScan

    Raises
    ------
    MeshInputError
        If the arrays have the wrong shape.
    """
    import trimesh

    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    if v.ndim != 2 or v.shape[1] != 3:
        raise MeshInputError(f"subject vertices must be (N, 3), got shape {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3 or f.size == 0 or f.min() < 0 or f.max() >= len(v):
        raise MeshInputError("subject faces must be (F, 3) triangles indexing the vertices")

    sv, sf = trimesh.remesh.subdivide_to_size(v, f, max_edge=float(max_edge_mm))
    sv = np.asarray(sv, dtype=np.float64)
    sf = np.asarray(sf, dtype=np.int64)

    # move every vertex towards a random point of one of its triangles (stays on the surface)
    if jitter > 0:
        order = rng.permutation(len(sf))
        inc = np.empty(len(sv), dtype=np.int64)
        for k in range(3):
            inc[sf[order, k]] = order
        bary = rng.dirichlet(np.ones(3), size=len(sv))
        target = np.einsum("vk,vkd->vd", bary, sv[sf[inc]])
        moved = sv + float(jitter) * (target - sv)
        # a vertex moved across the far edge of a neighbouring triangle folds it over (8 % of
        # the triangles at jitter 0.8); such vertices stay where they were, until none is folded
        n0 = np.cross(sv[sf[:, 1]] - sv[sf[:, 0]], sv[sf[:, 2]] - sv[sf[:, 0]])
        for _ in range(20):
            n1 = np.cross(moved[sf[:, 1]] - moved[sf[:, 0]], moved[sf[:, 2]] - moved[sf[:, 0]])
            folded = np.sum(n0 * n1, axis=1) <= 0.0
            if not folded.any():
                break
            back = np.unique(sf[folded].ravel())
            moved[back] = sv[back]
        sv = moved

    # holes
    centres = np.zeros((0, 3))
    if hole_vertices is not None:
        centres = v[np.asarray(hole_vertices, dtype=np.int64)]
    elif n_holes > 0:
        centres = v[rng.choice(len(v), size=int(n_holes), replace=False)]
    if len(centres):
        radii = rng.uniform(hole_radius_mm[0], hole_radius_mm[1], size=len(centres))
        cen = sv[sf].mean(axis=1)
        keep = np.ones(len(sf), dtype=bool)
        for c, r in zip(centres, radii):
            keep &= np.sum((cen - c) ** 2, axis=1) > r * r
        sf = sf[keep]
        used = np.zeros(len(sv), dtype=bool)
        used[sf.ravel()] = True
        remap = np.cumsum(used) - 1
        sv = sv[used]
        sf = remap[sf]

    if noise_mm > 0:
        sv = sv + _vertex_normals(sv, sf) * rng.normal(0.0, noise_mm, size=(len(sv), 1))

    if pose:
        rot = random_rotation(rng, max_rotation_deg)
        trans = rng.uniform(-max_translation_mm, max_translation_mm, size=3)
    else:
        rot, trans = np.eye(3), np.zeros(3)
    scan_v = sv @ rot.T + trans
    true_v = v @ rot.T + trans
    lm = None
    if landmarks is not None:
        lm = true_v[np.asarray(landmarks, dtype=np.int64)]
        if landmark_noise_mm > 0:
            lm = lm + rng.normal(0.0, landmark_noise_mm, size=lm.shape)
    return RawScan(
        vertices=scan_v, faces=sf, true_vertices=true_v, rotation=rot, translation=trans,
        landmarks=lm, hole_centres=centres @ rot.T + trans,
    )


def generate_raw_scans(
    n: int,
    seed: int = 0,
    asym_scale: float = 1.0,
    **scan_kw,
) -> list[RawScan]:
    """Raw scans of ``n`` subjects of :func:`symfactor_core.datasets.generate_ict_population`.

    The subjects are generated unposed (the pose is the scan's own); the 68 landmarks of
    ``ict_head`` are returned on each scan. ``scan_kw`` go to :func:`make_raw_scan`.

    Returns
    -------
    list of RawScan
        ``true_vertices`` are in correspondence with ``load_dataset("ict_head")``.
    """
    from .datasets import generate_ict_population, load_dataset

    head = load_dataset("ict_head")
    pop = generate_ict_population(n, seed=seed, asym_scale=asym_scale, pose=False)
    rng = np.random.default_rng(seed + 7919)
    scan_kw.setdefault("landmarks", head.landmarks)
    return [make_raw_scan(pop.vertices[k], head.faces, rng, **scan_kw) for k in range(n)]
