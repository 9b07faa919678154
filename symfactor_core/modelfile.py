"""Model files: save and load fitted models; export to statismo / Scalismo HDF5.

A symfactor model file is an uncompressed ``.npz`` archive read with
``np.load(..., allow_pickle=False)``; it holds only numeric and string arrays:

================  =============================================================
``format``        0-d str, ``"symfactor-model"``
``format_version``  0-d int, :data:`FORMAT_VERSION` (files of a newer version are refused)
``model_kind``    0-d str, ``"pca"`` or ``"symmetry_factored"``
``settings``      0-d str, JSON: software, software_version, created (UTC, ISO 8601),
                  n_samples, n_vertices, the model's hyperparameters and the caller's
                  ``metadata`` (e.g. symmetrisation method, scale)
``faces``         (F, 3) int64 triangles (F = 0 when the model has none)
PCA               ``mean (3N,)``, ``components (k, 3N)``, ``explained_variance (k,)``,
                  ``total_variance ()``
factored          ``topology_pairs (M, 2)``, ``topology_midline (S,)``,
                  ``topology_n_vertices ()``, ``mean_sym (R,)``, ``components_sym (ks, R)``,
                  ``variance_sym (ks,)``, ``components_asym (ka, 3N)``,
                  ``variance_asym (ka,)``, ``total_variance ()``
================  =============================================================

The combined mean and basis of a factored model are recomputed on load (they are exact
functions of the stored arrays), so a round trip reproduces every fitted array bit for bit.
"""

from __future__ import annotations

import json
import os
import zipfile
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np

from . import __version__
from ._files import atomic_write
from .errors import ModelFileError
from .model import PCAModel, SymmetryFactoredModel, model_arrays
from .topology import SymmetricTopology

__all__ = ["save_model", "load_model", "export_statismo_h5", "FORMAT_NAME", "FORMAT_VERSION"]

FORMAT_NAME = "symfactor-model"
FORMAT_VERSION = 1

_KINDS = {"pca": PCAModel, "symmetry_factored": SymmetryFactoredModel}


def _kind_of(model: Any) -> str:
    for kind, cls in _KINDS.items():
        if isinstance(model, cls):
            return kind
    raise ModelFileError(f"cannot save a {type(model).__name__}; only PCAModel and SymmetryFactoredModel")


def _check_target(path: Path, overwrite: bool) -> None:
    if path.exists() and not overwrite:
        raise ModelFileError("the file already exists; pass overwrite=True to replace it", path)
    if path.is_dir():
        raise ModelFileError("is a directory, not a model file name", path)
    if not path.parent.is_dir():
        raise ModelFileError(f"the folder {path.parent} does not exist", path)


def _atomic_write(path: Path, writer) -> None:
    atomic_write(path, writer, overwrite=True, error=ModelFileError, what="model file")


def save_model(
    path: str | os.PathLike,
    model: PCAModel | SymmetryFactoredModel,
    overwrite: bool = False,
    metadata: dict | None = None,
) -> Path:
    """Write a fitted model to a versioned ``.npz`` model file.

    Parameters
    ----------
    path : str or Path
        File to write (used as given; ``.npz`` is the customary suffix). Written atomically.
    model : fitted PCAModel or SymmetryFactoredModel
    overwrite : bool
        Replace an existing file.
    metadata : dict, optional
        JSON-serialisable build settings stored with the model, e.g.
        ``{"symmetrisation": "euclidean", "scale": False}``; read back as ``model.metadata_``.

    Returns
    -------
    Path of the written file.

    Raises
    ------
    ModelFileError
        The file exists (and not ``overwrite``), the folder is missing, the model is not
        fitted or of an unknown type, or ``metadata`` is not JSON-serialisable.
    """
    path = Path(path)
    kind = _kind_of(model)
    if not hasattr(model, "n_samples_"):
        raise ModelFileError("the model is not fitted; call fit before saving it", path)
    _check_target(path, overwrite)
    settings = {
        "software": "symfactor",
        "software_version": __version__,
        "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "n_samples": int(model.n_samples_),
        "n_vertices": int(model.n_vertices_),
    }
    if kind == "pca":
        settings["n_components"] = model.n_components
    else:
        settings["n_sym"] = model.n_sym
        settings["n_asym"] = model.n_asym
    settings["metadata"] = dict(getattr(model, "metadata_", {}) or {})
    if metadata:
        settings["metadata"].update(metadata)
    try:
        settings_json = json.dumps(settings)
    except (TypeError, ValueError) as exc:
        raise ModelFileError(f"the metadata cannot be stored as JSON ({exc})", path) from exc
    arrays = {
        "format": np.array(FORMAT_NAME),
        "format_version": np.array(FORMAT_VERSION, dtype=np.int64),
        "model_kind": np.array(kind),
        "settings": np.array(settings_json),
        "faces": (np.zeros((0, 3), np.int64) if model.faces_ is None else np.asarray(model.faces_, np.int64)),
    }
    arrays.update({k: np.asarray(v) for k, v in model_arrays(model).items()})
    if kind == "symmetry_factored":
        t = model.topology
        arrays["topology_pairs"] = t.pairs.astype(np.int64)
        arrays["topology_midline"] = t.midline.astype(np.int64)
        arrays["topology_n_vertices"] = np.array(t.n_vertices, dtype=np.int64)
    def writer(tmp: str) -> None:
        with open(tmp, "wb") as fh:
            np.savez(fh, **arrays)

    _atomic_write(path, writer)
    return path


# ---------------------------------------------------------------------- loading
class _Reader:
    def __init__(self, path: Path, npz) -> None:
        self.path = path
        self.npz = npz
        self.files = set(npz.files)

    def get(self, name: str, shape: tuple | None = None, kind: str = "f") -> np.ndarray:
        """Array ``name`` with ``shape`` (None entries = any size) and dtype kind."""
        if name not in self.files:
            raise ModelFileError(f"the model file has no '{name}' array; it is incomplete or damaged", self.path)
        try:
            a = self.npz[name]
        except ValueError as exc:
            if "allow_pickle" in str(exc):
                raise ModelFileError(
                    f"the '{name}' array holds Python objects (pickled data), which symfactor never "
                    "loads; this is not a model file written by symfactor", self.path,
                ) from exc
            raise ModelFileError(f"the '{name}' array cannot be read; the file is damaged or truncated ({exc})", self.path) from exc
        except Exception as exc:  # truncated or corrupt member
            raise ModelFileError(f"the '{name}' array cannot be read; the file is damaged or truncated ({exc})", self.path) from exc
        if kind == "f" and a.dtype.kind not in "f":
            raise ModelFileError(f"the '{name}' array holds {a.dtype}, expected floating-point numbers", self.path)
        if kind == "i" and a.dtype.kind not in "iu":
            raise ModelFileError(f"the '{name}' array holds {a.dtype}, expected integers", self.path)
        if kind == "U" and a.dtype.kind != "U":
            raise ModelFileError(f"the '{name}' entry holds {a.dtype}, expected text", self.path)
        if shape is not None:
            ok = a.ndim == len(shape) and all(s is None or s == d for s, d in zip(shape, a.shape))
            if not ok:
                parts = ["any" if s is None else str(s) for s in shape]
                want = "(" + ", ".join(parts) + ("," if len(parts) == 1 else "") + ")"
                raise ModelFileError(f"the '{name}' array has shape {a.shape}, expected {want}", self.path)
        if kind == "f" and not np.all(np.isfinite(a)):
            raise ModelFileError(f"the '{name}' array holds non-finite values (NaN or infinite)", self.path)
        return a

    def text(self, name: str) -> str:
        return str(self.get(name, (), "U")[()])

    def integer(self, name: str) -> int:
        return int(self.get(name, (), "i")[()])


def load_model(path: str | os.PathLike) -> PCAModel | SymmetryFactoredModel:
    """Read a model written by :func:`save_model`.

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    PCAModel or SymmetryFactoredModel
        Fitted, with ``metadata_`` (dict, the caller's build settings) and ``settings_``
        (dict, everything in the file's settings).

    Raises
    ------
    ModelFileError
        The file is missing, not an npz archive, of another format, of a newer format
        version, truncated, or has a missing or mis-shaped array. The message names the file.
    """
    path = Path(path)
    if not path.exists():
        raise ModelFileError("the model file does not exist", path)
    if path.is_dir():
        raise ModelFileError("is a directory, not a model file", path)
    if not zipfile.is_zipfile(path):
        raise ModelFileError(
            "is not a symfactor model file (not an .npz archive, or it is truncated)", path
        )
    try:
        npz = np.load(path, allow_pickle=False)
    except Exception as exc:
        raise ModelFileError(f"cannot be opened as a model file ({exc})", path) from exc
    with npz:
        r = _Reader(path, npz)
        if "format" not in r.files:
            raise ModelFileError("is an .npz archive but not a symfactor model file (no 'format' entry)", path)
        name = r.text("format")
        if name != FORMAT_NAME:
            raise ModelFileError(f"is a '{name}' file, not a '{FORMAT_NAME}' file", path)
        version = r.integer("format_version")
        if version > FORMAT_VERSION:
            raise ModelFileError(
                f"was written in model format version {version}, newer than this symfactor "
                f"({__version__}) reads (up to {FORMAT_VERSION}); upgrade symfactor", path,
            )
        if version < 1:
            raise ModelFileError(f"has an invalid format version {version}", path)
        kind = r.text("model_kind")
        if kind not in _KINDS:
            raise ModelFileError(f"holds an unknown model kind '{kind}' (expected one of {', '.join(_KINDS)})", path)
        try:
            settings = json.loads(r.text("settings"))
            if not isinstance(settings, dict):
                raise ValueError("not a JSON object")
        except ValueError as exc:
            raise ModelFileError(f"has unreadable settings ({exc})", path) from exc
        faces = r.get("faces", (None, 3), "i").astype(np.int64)
        total = float(r.get("total_variance", (), "f"))
        if kind == "pca":
            mean = r.get("mean", (None,))
            if mean.size % 3:
                raise ModelFileError(f"the 'mean' array has length {mean.size}, not 3 per vertex", path)
            n3 = mean.size
            comps = r.get("components", (None, n3))
            var = r.get("explained_variance", (comps.shape[0],))
            model: PCAModel | SymmetryFactoredModel = PCAModel(settings.get("n_components"))
            nv = n3 // 3
            _check_faces_range(faces, nv, path)
            model._set_fitted(mean, comps, var, total, int(settings.get("n_samples", 0)), faces if faces.size else None)
        else:
            nv = r.integer("topology_n_vertices")
            pairs = r.get("topology_pairs", (None, 2), "i")
            midline = r.get("topology_midline", (None,), "i")
            try:
                topo = SymmetricTopology.from_arrays({"pairs": pairs, "midline": midline, "n_vertices": nv})
            except Exception as exc:
                raise ModelFileError(f"has an inconsistent symmetric topology ({exc})", path) from exc
            rdim, n3 = topo.n_reduced, 3 * nv
            mean_sym = r.get("mean_sym", (rdim,))
            cs = r.get("components_sym", (None, rdim))
            vs = r.get("variance_sym", (cs.shape[0],))
            ca = r.get("components_asym", (None, n3))
            va = r.get("variance_asym", (ca.shape[0],))
            _check_faces_range(faces, nv, path)
            model = SymmetryFactoredModel(topo, settings.get("n_sym"), settings.get("n_asym"))
            model._set_fitted(mean_sym, cs, vs, ca, va, total, int(settings.get("n_samples", 0)), faces if faces.size else None)
    model.metadata_ = dict(settings.get("metadata", {}) or {})
    model.settings_ = settings
    return model


def _check_faces_range(faces: np.ndarray, n_vertices: int, path: Path) -> None:
    if faces.size and (faces.min() < 0 or faces.max() >= n_vertices):
        raise ModelFileError(f"the 'faces' array names a vertex outside 0..{n_vertices - 1}", path)


# ---------------------------------------------------------------------- statismo export
def _statismo_basis(model: PCAModel | SymmetryFactoredModel) -> tuple[np.ndarray, np.ndarray]:
    """Orthonormal columns (3N, k) and eigenvalues (k,) with the model's covariance.

    For the factored model the symmetric block ``T P_sym diag(lambda) P_sym^T T^T`` is
    re-diagonalised in full space (k x k eigenproblem), so its columns are exactly
    orthonormal, still purely symmetric and ordered by full-space variance; the asymmetric
    columns are copied. Sym and asym columns are orthogonal when the symmetrisation was the
    left-right average; otherwise only nearly so.
    """
    if isinstance(model, PCAModel):
        return model.components_.T.copy(), model.explained_variance_.copy()
    bs = model.components_[: model.n_sym_] * np.sqrt(model.variance_sym_)[:, None]  # (ks, 3N)
    g = bs @ bs.T
    w, v = np.linalg.eigh(g)
    w, v = w[::-1], v[:, ::-1]
    keep = w > 0
    w, v = w[keep], v[:, keep]
    us = (v.T @ bs) / np.sqrt(w)[:, None]
    basis = np.concatenate([us, model.components_asym_], axis=0).T
    return basis, np.concatenate([w, model.variance_asym_])


def export_statismo_h5(
    path: str | os.PathLike, model: PCAModel | SymmetryFactoredModel, overwrite: bool = False
) -> Path:
    """Write a model in the statismo / Scalismo HDF5 layout (version 0.9).

    ``/model/mean (3N,)``, ``/model/pcaBasis (3N, k)`` with orthonormal columns,
    ``/model/pcaVariance (k,)``, ``/model/noiseVariance``, ``/representer/points (3, N)``
    (the mean shape), ``/representer/cells (3, F)`` and ``/modelinfo``. For a factored model
    the first ``/modelinfo/symfactor_n_sym`` columns are its symmetric modes, re-diagonalised
    in full space (see :func:`_statismo_basis`); samples ``mean + pcaBasis @ (sqrt(pcaVariance)
    * alpha)`` have exactly the model's distribution. Needs h5py.

    Raises
    ------
    ModelFileError
        File exists (without ``overwrite``), the model has no faces, or h5py is missing.
    """
    path = Path(path)
    _kind_of(model)
    if not hasattr(model, "n_samples_"):
        raise ModelFileError("the model is not fitted; call fit before exporting it", path)
    if model.faces_ is None:
        raise ModelFileError("statismo files need the mesh triangles; fit the model with faces=...", path)
    _check_target(path, overwrite)
    try:
        import h5py
    except ImportError as exc:  # pragma: no cover - h5py is a dependency
        raise ModelFileError("exporting to statismo needs the h5py package (pip install h5py)", path) from exc
    basis, var = _statismo_basis(model)
    nv = model.n_vertices_
    now = datetime.now(timezone.utc).isoformat(timespec="seconds")

    def writer(tmp: str) -> None:
        with h5py.File(tmp, "w") as f:
            f.create_dataset("version/majorVersion", data=np.int32(0))
            f.create_dataset("version/minorVersion", data=np.int32(9))
            f.create_dataset("model/mean", data=model.mean_.astype(np.float32))
            f.create_dataset("model/pcaBasis", data=basis.astype(np.float32))
            f.create_dataset("model/pcaVariance", data=var.astype(np.float32))
            f.create_dataset("model/noiseVariance", data=np.float32(0.0))
            rep = f.create_group("representer")
            rep.attrs["name"] = "itkStandardMeshRepresenter"
            rep.attrs["datasetType"] = "POLYGON_MESH"
            rep.create_dataset("points", data=model.mean_.reshape(nv, 3).T.astype(np.float32))
            rep.create_dataset("cells", data=np.asarray(model.faces_).T.astype(np.uint32))
            info = f.create_group("modelinfo")
            info.create_dataset("build-time", data=now)
            info.create_dataset("symfactor_model_kind", data=_kind_of(model))
            info.create_dataset("symfactor_n_sym", data=np.int32(getattr(model, "n_sym_", 0)))
            b = info.create_group("modelBuilder-0")
            b.create_dataset("builderName", data=f"symfactor {__version__} {_kind_of(model)}")
            b.create_dataset("buildTime", data=now)
            b.create_group("dataInfo")
            params = b.create_group("parameters")
            params.create_dataset("n_samples", data=np.int32(model.n_samples_))

    _atomic_write(path, writer)
    return path
