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

Populations generated from them with known ground truth (symmetric part, asymmetric part,
pose) live in :mod:`symfactor_core.synthetic`.

Examples
--------
>>> from symfactor_core.datasets import load_dataset
>>> head = load_dataset("ict_head")
>>> head.vertices.shape, head.topology.n_pairs
((11248, 3), 5524)
"""

from __future__ import annotations

import importlib.resources
import os
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .errors import MeshInputError
from .topology import SymmetricTopology

__all__ = [
    "DATASETS",
    "data_dir",
    "HeadDataset",
    "load_dataset",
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


#: Deprecated names that moved to :mod:`symfactor_core.synthetic`; kept importable from here only
#: until the files that still use them (commands/demo.py, app/demo.py, tests and benches of other
#: slices) import them from synthetic. Resolved on first use: synthetic imports this module, so an
#: import at the top would be an import loop.
_MOVED_TO_SYNTHETIC = ("Population", "generate_ict_population", "generate_makehuman_population", "random_rotations")


def __getattr__(name: str) -> Any:
    if name in _MOVED_TO_SYNTHETIC:
        from . import synthetic  # deferred: import loop (see _MOVED_TO_SYNTHETIC)

        return getattr(synthetic, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
