"""The shipped head datasets and seeded populations with ground truth.

Three openly licensed meshes with exactly symmetric topology ship in ``resources/data``
(licences in ``resources/data/licenses``; see ``resources/data/README.md``):

``ict_head``
    ICT-FaceKit (MIT): full head, 11,248 vertices, 100 identity PCA modes (1 SD each, mm).
``makehuman_head``
    MakeHuman hm08 head (CC0): 4,069 vertices with artist-made morph targets, including
    age macro targets and explicit asymmetry targets.
``meshmonk_faces``
    MeshMonk (Apache-2.0): a 7,160-vertex face template and 45 simulated faces.

The generators make populations whose symmetric part, asymmetric part and pose are known,
which is what the ground-truth tests and the benchmarks use.

Examples
--------
>>> from symfactor_core.datasets import load_dataset, generate_ict_population
>>> head = load_dataset("ict_head")
>>> head.vertices.shape, head.topology.n_pairs
((11248, 3), 5524)
>>> pop = generate_ict_population(3, seed=1)
>>> pop.vertices.shape
(3, 11248, 3)
"""

from __future__ import annotations

import importlib.resources
import os
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from .errors import MeshInputError
from .topology import SymmetricTopology

__all__ = [
    "DATASETS",
    "data_dir",
    "HeadDataset",
    "Population",
    "load_dataset",
    "generate_ict_population",
    "generate_makehuman_population",
    "random_rotations",
    "AGE_GROUPS",
]

#: Names accepted by :func:`load_dataset`.
DATASETS = ("ict_head", "makehuman_head", "meshmonk_faces")

#: The paper's four age groups (§6.5), years, as (name, lowest age, highest age).
AGE_GROUPS = (("0-11", 1.0, 11.0), ("12-21", 12.0, 21.0), ("22-60", 22.0, 60.0), (">60", 61.0, 90.0))


def data_dir() -> Path:
    """Folder holding the shipped ``.npz`` files (``$SYMFACTOR_DATA_DIR`` overrides it).

    Installed from a wheel, the top-level ``resources/`` folder is package data of this package
    (``symfactor_core/_resources``, found with :mod:`importlib.resources`); in a checkout (editable
    install, or the source tree on the path) it is read where it lives, next to this package.
    """
    env = os.environ.get("SYMFACTOR_DATA_DIR")
    if env:
        return Path(env)
    shipped = importlib.resources.files(__package__) / "_resources" / "data"
    if isinstance(shipped, Path) and shipped.is_dir():
        return shipped
    return Path(__file__).resolve().parents[1] / "resources" / "data"


@dataclass(frozen=True, eq=False)
class HeadDataset:
    """A shipped mesh with symmetric topology.

    Attributes
    ----------
    name : str
    vertices : (N, 3) float64
        The template (neutral) mesh, mm; +x = subject's left, +y up, +z forward.
    faces : (F, 3) int64
        Triangles.
    topology : SymmetricTopology
    landmarks : (L,) int or None
        Vertex indices of named landmarks.
    landmark_names : (L,) str or None
    region : (N,) int or None
        Region label of each vertex; names in ``region_names``.
    region_names : tuple of str
    extra : dict of str -> ndarray
        Every other array of the file (modes, morph targets, metadata).
    """

    name: str
    vertices: NDArray[np.float64] = field(repr=False)
    faces: NDArray[np.int64] = field(repr=False)
    topology: SymmetricTopology
    landmarks: NDArray[np.int64] | None = field(default=None, repr=False)
    landmark_names: tuple[str, ...] | None = field(default=None, repr=False)
    region: NDArray[np.int64] | None = field(default=None, repr=False)
    region_names: tuple[str, ...] = ()
    extra: dict = field(default_factory=dict, repr=False)

    @property
    def n_vertices(self) -> int:
        return int(self.vertices.shape[0])


@dataclass(frozen=True, eq=False)
class Population:
    """A generated population with its ground truth.

    Attributes
    ----------
    vertices : (n, N, 3) float
        The observed meshes, mm, posed: ``vertices[k] = canonical[k] @ rotations[k].T +
        translations[k]`` plus noise, where ``canonical = symmetric + asymmetric``.
    rotations : (n, 3, 3) float64
    translations : (n, 3) float64, mm
    symmetric : (n, N, 3) float
        True symmetric shape of each subject in the canonical x = 0 frame, mm.
    asymmetric : (n, N, 3) float
        True asymmetric displacement in the canonical frame, mm (antisymmetric:
        ``topology.reflect(a) == -a``). Antisymmetric displacements with a sideways
        component move the midpoints of the pairs in x, so the best-fit symmetry plane of a
        subject (§5.2) is not exactly the canonical x = 0 plane: the asymmetry the pipeline
        recovers is the one relative to the best-fit plane (for ``ict_head`` at unit scale,
        within about 0.5 mm mean, several mm at most where a head-neck tilt is absorbed by
        the plane).
    faces : (F, 3) int64
    topology : SymmetricTopology
    labels : (n,) int or None
        Class labels (age group for :func:`generate_makehuman_population`).
    label_names : tuple of str
    ages : (n,) float or None, years
    sym_weights, asym_weights : (n, k) float64
        The weights drawn for the symmetric and asymmetric generators.
    noise_mm : float
    """

    vertices: NDArray = field(repr=False)
    rotations: NDArray[np.float64] = field(repr=False)
    translations: NDArray[np.float64] = field(repr=False)
    symmetric: NDArray = field(repr=False)
    asymmetric: NDArray = field(repr=False)
    faces: NDArray[np.int64] = field(repr=False)
    topology: SymmetricTopology
    labels: NDArray[np.int64] | None = field(default=None, repr=False)
    label_names: tuple[str, ...] = ()
    ages: NDArray[np.float64] | None = field(default=None, repr=False)
    sym_weights: NDArray[np.float64] | None = field(default=None, repr=False)
    asym_weights: NDArray[np.float64] | None = field(default=None, repr=False)
    noise_mm: float = 0.0

    @property
    def canonical(self) -> NDArray:
        """(n, N, 3) unposed subjects without noise, ``symmetric + asymmetric``."""
        return self.symmetric + self.asymmetric

    def __len__(self) -> int:
        return int(self.vertices.shape[0])


@lru_cache(maxsize=4)
def _read_npz(name: str) -> dict:
    if name not in DATASETS:
        raise MeshInputError(f"unknown dataset {name!r}; choose one of {', '.join(DATASETS)}")
    path = data_dir() / f"{name}.npz"
    if not path.is_file():
        raise MeshInputError(
            "the shipped dataset is missing; reinstall symfactor from its repository "
            "(the data lives in resources/data)",
            path,
        )
    try:
        with np.load(path, allow_pickle=False) as d:
            arrays = {k: d[k] for k in d.files}
    except Exception as exc:  # damaged file
        raise MeshInputError(f"cannot read the dataset file ({exc})", path) from exc
    for a in arrays.values():
        a.setflags(write=False)
    return arrays


def load_dataset(name: str) -> HeadDataset:
    """Load a shipped dataset.

    Parameters
    ----------
    name : {"ict_head", "makehuman_head", "meshmonk_faces"}

    Returns
    -------
    HeadDataset

    Raises
    ------
    MeshInputError
        For an unknown name or a missing or damaged file.
    """
    a = _read_npz(name)
    verts_key = "template" if name == "meshmonk_faces" else "vertices"
    vertices = np.asarray(a[verts_key], dtype=np.float64)
    faces = np.asarray(a["triangles"], dtype=np.int64)
    topology = SymmetricTopology.from_pairs(a["pairs"], vertices.shape[0], a["midline"])
    known = {verts_key, "triangles", "pairs", "midline", "mirror", "landmarks_68", "landmark_names",
             "region", "region_names"}
    extra = {k: v for k, v in a.items() if k not in known}
    landmarks = np.asarray(a["landmarks_68"], dtype=np.int64) if "landmarks_68" in a else None
    names = tuple(str(s) for s in a["landmark_names"]) if "landmark_names" in a else None
    region = np.asarray(a["region"], dtype=np.int64) if "region" in a else None
    region_names = tuple(str(s) for s in a["region_names"]) if "region_names" in a else ()
    if region is None and "outer_mask" in a:
        region = np.where(a["outer_mask"], 0, 1).astype(np.int64)
        region_names = ("outer", "inner")
    return HeadDataset(
        name=name, vertices=vertices, faces=faces, topology=topology, landmarks=landmarks,
        landmark_names=names, region=region, region_names=region_names, extra=extra,
    )


def random_rotations(
    n: int, rng: np.random.Generator, max_deg: float = 30.0
) -> NDArray[np.float64]:
    """Rotations ``Rz(c) Ry(b) Rx(a)`` with each angle uniform in ±``max_deg`` degrees.

    Returns
    -------
    (n, 3, 3) float64 proper rotation matrices.
    """
    ang = np.deg2rad(rng.uniform(-max_deg, max_deg, size=(n, 3)))
    c, s = np.cos(ang), np.sin(ang)
    one, zero = np.ones(n), np.zeros(n)
    rx = np.stack([one, zero, zero, zero, c[:, 0], -s[:, 0], zero, s[:, 0], c[:, 0]], 1).reshape(n, 3, 3)
    ry = np.stack([c[:, 1], zero, s[:, 1], zero, one, zero, -s[:, 1], zero, c[:, 1]], 1).reshape(n, 3, 3)
    rz = np.stack([c[:, 2], -s[:, 2], zero, s[:, 2], c[:, 2], zero, zero, zero, one], 1).reshape(n, 3, 3)
    return rz @ ry @ rx


def _pose_and_noise(
    canonical: NDArray, rng: np.random.Generator, pose: bool, max_rotation_deg: float,
    max_translation_mm: float, noise_mm: float, dtype,
) -> tuple[NDArray, NDArray[np.float64], NDArray[np.float64]]:
    n = canonical.shape[0]
    if pose:
        rot = random_rotations(n, rng, max_rotation_deg)
        trans = rng.uniform(-max_translation_mm, max_translation_mm, size=(n, 3))
    else:
        rot = np.broadcast_to(np.eye(3), (n, 3, 3)).copy()
        trans = np.zeros((n, 3))
    out = np.empty(canonical.shape, dtype=dtype)
    for k in range(n):  # per subject keeps the peak memory at one extra mesh
        v = canonical[k] @ rot[k].T + trans[k]
        if noise_mm > 0:
            v = v + rng.normal(0.0, noise_mm, size=v.shape)
        out[k] = v
    return out, rot, trans


def generate_ict_population(
    n: int,
    seed: int = 0,
    asym_scale: float = 1.0,
    pose: bool = True,
    max_rotation_deg: float = 30.0,
    max_translation_mm: float = 50.0,
    noise_mm: float = 0.0,
    n_sym_modes: int | None = None,
    n_asym_modes: int | None = None,
    sym_scale: float = 1.0,
    dtype=np.float64,
) -> Population:
    """Seeded population on ``ict_head``: neutral + identity modes with N(0, 1) weights.

    The identity modes are split by their antisymmetric energy (``extra
    ["identity_mode_asym_energy"]``): the 75 modes with energy < 0.5 drive the symmetric shape
    (weights N(0, ``sym_scale``^2)), the 25 others the asymmetry (weights N(0,
    ``asym_scale``^2)). Each mode is projected exactly onto its subspace (and the neutral head
    is symmetrised), so the ground truth is exact: ``symmetric`` is exactly symmetric,
    ``asymmetric`` exactly antisymmetric, both in the canonical x = 0 frame.

    Parameters
    ----------
    n : int
        Number of subjects (1212 is paper scale: 1212 x 11,248 x 3 float64 is 327 MB per
        array; use ``dtype=np.float32`` to halve it).
    seed : int
    asym_scale, sym_scale : float
        SD of the weights of the antisymmetric and symmetric modes (0 switches them off).
    pose : bool
        Apply a random rigid pose: rotations up to ±``max_rotation_deg`` about each axis and
        translations up to ±``max_translation_mm`` along each axis.
    noise_mm : float
        SD of isotropic Gaussian noise added to each observed coordinate, mm.
    n_sym_modes, n_asym_modes : int, optional
        Use only the first so many symmetric / antisymmetric modes.
    dtype : numpy dtype
        Of ``vertices``, ``symmetric`` and ``asymmetric``.

    Returns
    -------
    Population
    """
    if n < 1:
        raise MeshInputError(f"a population needs at least one subject, got n={n}")
    head = load_dataset("ict_head")
    rng = np.random.default_rng(seed)
    modes = head.extra["identity_modes"]
    energy = head.extra["identity_mode_asym_energy"]
    sym_idx = np.flatnonzero(energy < 0.5)[: n_sym_modes]
    asym_idx = np.flatnonzero(energy >= 0.5)[: n_asym_modes]
    nv = head.n_vertices
    top = head.topology
    # Exact split: symmetric modes (and the neutral head, symmetric to 0.05 mm in the float32
    # file) are projected onto the symmetric subspace, antisymmetric modes onto the
    # antisymmetric one; this moves the one mixed mode by 2.8 % of its energy.
    sym_modes = top.symmetric_part(modes[sym_idx].astype(np.float64)).reshape(sym_idx.size, 3 * nv)
    asym_modes = top.asymmetric_part(modes[asym_idx].astype(np.float64)).reshape(asym_idx.size, 3 * nv)
    w_sym = rng.normal(0.0, 1.0, size=(n, sym_idx.size)) * sym_scale
    w_asym = rng.normal(0.0, 1.0, size=(n, asym_idx.size)) * asym_scale
    neutral = top.symmetric_part(head.vertices).reshape(1, -1)
    symmetric = (neutral + w_sym @ sym_modes).reshape(n, nv, 3)
    asymmetric = (w_asym @ asym_modes).reshape(n, nv, 3)
    observed, rot, trans = _pose_and_noise(
        symmetric + asymmetric, rng, pose, max_rotation_deg, max_translation_mm, noise_mm, dtype
    )
    return Population(
        vertices=observed, rotations=rot, translations=trans,
        symmetric=symmetric.astype(dtype, copy=False), asymmetric=asymmetric.astype(dtype, copy=False),
        faces=head.faces, topology=head.topology, sym_weights=w_sym, asym_weights=w_asym,
        noise_mm=float(noise_mm),
    )


def _age_weights(age: NDArray[np.float64]) -> NDArray[np.float64]:
    """MakeHuman's age macro weights (baby, child, young, old) for ages in years.

    MakeHuman maps age 1 -> baby, 11 -> child, 25 -> young, 90 -> old and interpolates
    linearly between neighbours.
    """
    knots = np.array([1.0, 11.0, 25.0, 90.0])
    a = np.clip(age, knots[0], knots[-1])
    w = np.zeros((a.size, 4))
    for j in range(3):
        inside = (a >= knots[j]) & (a <= knots[j + 1])
        t = (a[inside] - knots[j]) / (knots[j + 1] - knots[j])
        w[inside, j] = 1.0 - t
        w[inside, j + 1] = t
    return w


def _three_way(v: NDArray[np.float64]) -> NDArray[np.float64]:
    """Weights (min, average, max) of a MakeHuman slider value in [0, 1] (0.5 = average)."""
    w = np.zeros((v.size, 3))
    lo = v < 0.5
    w[lo, 0] = 1 - 2 * v[lo]
    w[lo, 1] = 2 * v[lo]
    w[~lo, 1] = 2 - 2 * v[~lo]
    w[~lo, 2] = 2 * v[~lo] - 1
    return w


def generate_makehuman_population(
    n: int,
    seed: int = 0,
    sym_strength: float = 0.35,
    asym_strength: float = 0.5,
    pose: bool = True,
    max_rotation_deg: float = 10.0,
    max_translation_mm: float = 20.0,
    noise_mm: float = 0.0,
    dtype=np.float64,
) -> Population:
    """Seeded age-labelled population on ``makehuman_head`` (§6.5).

    Each subject gets an age drawn uniformly inside one of the paper's four age groups
    (0-11, 12-21, 22-60, >60; the groups are filled in turn, so they are balanced), an
    ethnicity mix, a gender, muscle and weight, which set MakeHuman's macro targets as
    MakeHuman blends them. On top come random symmetric shape targets (``sym`` and
    ``bilateral``, weights ``|N(0, sym_strength^2)|``) and asymmetry targets (``asym``,
    ``lateral`` and a tenth of ``antisym``) whose weights have an SD that grows linearly with
    age, from ``0.2 * asym_strength`` at 1 year to ``asym_strength`` at 90.

    Returns
    -------
    Population
        With ``labels`` (n,) in 0..3, ``label_names`` the group names and ``ages`` in years.
        ``symmetric`` / ``asymmetric`` are the left-right split of the unposed subject.
    """
    if n < 1:
        raise MeshInputError(f"a population needs at least one subject, got n={n}")
    head = load_dataset("makehuman_head")
    ex = head.extra
    rng = np.random.default_rng(seed)
    nv = head.n_vertices
    labels = np.arange(n) % len(AGE_GROUPS)
    rng.shuffle(labels)
    lo = np.array([g[1] for g in AGE_GROUPS])[labels]
    hi = np.array([g[2] for g in AGE_GROUPS])[labels]
    ages = rng.uniform(lo, hi)

    names = [str(s).split("/")[-1] for s in ex["macro_names"]]
    macro = ex["macro_disp"].reshape(len(names), 3 * nv).astype(np.float64)
    ages_w = _age_weights(ages)
    age_names = ("baby", "child", "young", "old")
    eth = rng.dirichlet(np.ones(3), size=n)
    eth_names = ("african", "asian", "caucasian")
    male = rng.uniform(0, 1, size=n)
    gender = np.stack([1 - male, male], 1)
    gender_names = ("female", "male")
    muscle = _three_way(rng.uniform(0.2, 0.8, size=n))
    weight = _three_way(rng.uniform(0.2, 0.8, size=n))
    levels = ("min", "average", "max")
    coef = np.zeros((n, len(names)))
    for j, nm in enumerate(names):
        parts = nm.split("-")
        if parts[0] in eth_names:
            e, g, a = parts
            coef[:, j] = eth[:, eth_names.index(e)] * gender[:, gender_names.index(g)] * ages_w[:, age_names.index(a)]
        elif parts[0] == "universal":
            _, g, a, m, w = parts
            coef[:, j] = (gender[:, gender_names.index(g)] * ages_w[:, age_names.index(a)]
                          * muscle[:, levels.index(m.replace("muscle", ""))]
                          * weight[:, levels.index(w.replace("weight", ""))])
    shape = head.vertices.reshape(1, -1) + coef @ macro

    sym_t = np.concatenate([ex["sym_disp"], ex["bilateral_disp"]]).reshape(-1, 3 * nv).astype(np.float64)
    w_sym = np.abs(rng.normal(0.0, sym_strength, size=(n, sym_t.shape[0])))
    w_sym *= rng.uniform(size=w_sym.shape) < 0.3  # each subject uses about 30 % of the targets
    asym_t = np.concatenate([ex["asym_disp"], ex["lateral_disp"], 0.1 * ex["antisym_disp"]])
    asym_t = asym_t.reshape(-1, 3 * nv).astype(np.float64)
    sd = asym_strength * (0.2 + 0.8 * (ages - 1.0) / 89.0)
    w_asym = np.abs(rng.normal(0.0, 1.0, size=(n, asym_t.shape[0]))) * sd[:, None]
    w_asym *= rng.uniform(size=w_asym.shape) < 0.3
    canonical = (shape + w_sym @ sym_t + w_asym @ asym_t).reshape(n, nv, 3)
    symmetric = head.topology.symmetric_part(canonical)
    asymmetric = canonical - symmetric
    observed, rot, trans = _pose_and_noise(
        canonical, rng, pose, max_rotation_deg, max_translation_mm, noise_mm, dtype
    )
    return Population(
        vertices=observed, rotations=rot, translations=trans,
        symmetric=symmetric.astype(dtype, copy=False), asymmetric=asymmetric.astype(dtype, copy=False),
        faces=head.faces, topology=head.topology, labels=labels.astype(np.int64),
        label_names=tuple(g[0] for g in AGE_GROUPS), ages=ages, sym_weights=w_sym,
        asym_weights=w_asym, noise_mm=float(noise_mm),
    )
