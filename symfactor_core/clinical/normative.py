"""The reference population of the assessment: normal ranges, percentiles and z-scores (issue 11).

A :class:`Reference` holds what the assessment compares a patient with, measured on every member
of a population by the same :func:`.measure.measure_head`:

- per region, the members' mean unsigned asymmetry and left-minus-right signed difference, and
  the whole head's mean unsigned asymmetry: the patient's value is given as the **percentile**
  of the members' values (mid-rank, empirical) and a **z-score** against their mean and SD;
- the members' clinical indices, the same way (and their 2.5-97.5 % range as the normal range);
- per vertex, the mean and SD of the signed asymmetry: the **z-map** ``(s - mean) / max(SD,
  0.25 mm)`` (the floor keeps the midline, where the signed asymmetry of every member is near 0,
  from reading noise as significance);
- the **local** statistic: the largest, over the regions, of the 95th percentile of |z| in the
  region; its percentile among the members' values says how unusual the most unusual region is
  (a localised deformity flags here even when the head as a whole is not unusual);
- the asymmetric shape space: the members' asymmetric parts ``(X - X*) / 2`` in their symmetry
  frames, centred, with the k leading principal components that explain 95 % of its variance.
  A patient's squared Mahalanobis distance D^2 in it has, for a new member of a Gaussian
  population with mean and covariance estimated from n members, ``D^2 n (n - k) / ((n + 1)(n - 1)
  k) ~ F(k, n - k)`` (Hotelling's prediction interval); that F gives its percentile. The
  chi-square percentile with k degrees of freedom (known covariance) is given too.

The default reference (:func:`default_reference`) is a seeded population generated from the
shipped ICT-FaceKit head's identity modes (``synthetic.generate_ict_population``), built once and
cached in the user's cache folder (:func:`cache_dir`). Every output names it.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import special  # F and chi-square CDFs (scipy.stats costs 0.45 s to import)

from ..errors import MeshInputError
from ..files import atomic_write
from ..topology import SymmetricTopology
from .measure import HeadMeasures, measure_head
from .regions import Regions
from .signed import symmetry_frame

__all__ = ["Reference", "build_reference", "load_reference", "save_reference", "percentile_of",
           "default_reference", "cache_dir", "DEFAULT_REFERENCE", "Z_FLOOR_MM", "REFERENCE_VERSION"]

#: The default reference population: generated heads of the shipped ict_head identity modes.
DEFAULT_REFERENCE: dict[str, Any] = {"template": "ict_head", "subjects": 300, "seed": 20260, "asym_scale": 1.0}
#: Floor of the per-vertex SD in the z-map, mm.
Z_FLOOR_MM = 0.25
#: Bumped when what a reference file holds, or how it is measured, changes (stale caches rebuild).
REFERENCE_VERSION = 10
_VAR_SHARE = 0.95


@dataclass(frozen=True, eq=False)
class Reference:
    """A reference population, measured.

    Attributes
    ----------
    description : str
        What the population is (every output quotes it).
    n_subjects : int
    region_names : tuple of str
    region_unsigned : (n, R) float, mm
        Each member's area-weighted mean unsigned asymmetry per region.
    region_lr : (n, R) float, mm
        Each member's left-minus-right difference of the signed asymmetry per region.
    whole_unsigned : (n,) float, mm
    index_names : tuple of str
    index_values : (n, I) float
        Each member's clinical indices (NaN where not computable).
    vertex_mean, vertex_sd : (N,) float, mm
        Mean and SD of the members' signed asymmetry at each vertex.
    asym_mean : (3N,) float, mm
        Mean asymmetric part (the directional asymmetry), flattened.
    asym_modes : (k, 3N) float
        Orthonormal principal directions of the asymmetric parts.
    asym_variance : (k,) float, mm^2
        Their variances (divisor n - 1).
    cv_d2 : (n,) float
        Each member's squared Mahalanobis distance in a model of the other folds (5-fold
        cross-validation), for the empirical percentiles of new heads.
    cv_off_model : (n,) float, mm
        Each member's RMS asymmetric part outside that fold model's k modes.
    peak_z : (n,) float
        Each member's local statistic: the largest, over the regions, of the
        95th percentile of |z| of its z-map in the region, the z-map against the other members
        (leave-one-out), as a new head's is against all of them.
    region_label : (N,) int
        The regions the local statistic uses (the reference's own copy).
    """

    description: str
    n_subjects: int
    region_names: tuple[str, ...]
    region_unsigned: NDArray[np.float64]
    region_lr: NDArray[np.float64]
    whole_unsigned: NDArray[np.float64]
    index_names: tuple[str, ...]
    index_values: NDArray[np.float64]
    vertex_mean: NDArray[np.float64]
    vertex_sd: NDArray[np.float64]
    asym_mean: NDArray[np.float64]
    asym_modes: NDArray[np.float64]
    asym_variance: NDArray[np.float64]
    cv_d2: NDArray[np.float64]
    cv_off_model: NDArray[np.float64]
    peak_z: NDArray[np.float64]
    region_label: NDArray[np.float64]

    @property
    def n_modes(self) -> int:
        return int(self.asym_variance.size)

    # ------------------------------------------------------------------ comparisons
    def zmap(self, signed: ArrayLike) -> NDArray[np.float64]:
        """(N,) z-score of a signed asymmetry map at each vertex."""
        s = np.asarray(signed, dtype=float)
        return (s - self.vertex_mean) / np.maximum(self.vertex_sd, Z_FLOOR_MM)

    def local(self, peak: float, region: str | None) -> dict:
        """``peak_z``, its ``region`` and its ``percentile`` (%) among the members' values
        (the local statistic, ``peak_z`` above, found by the caller: an assessment takes it over the
        regions the scan covers, so over fewer regions than the members' maxima, a conservative
        percentile).
        ``region`` None (nothing covered): no percentile."""
        pct = percentile_of(self.peak_z, peak) if region else float("nan")
        return {"peak_z": peak, "region": region or None, "percentile": pct}

    def mahalanobis(self, asymmetric_part: ArrayLike) -> dict:
        """The asymmetric shape's squared Mahalanobis distance and its percentiles.

        Parameters
        ----------
        asymmetric_part : (N, 3) float, mm
            ``(X - X*) / 2`` of the patient in its symmetry frame.

        Returns
        -------
        dict
            ``d2``, ``k`` (modes), ``percentile`` (Hotelling / F, %), ``percentile_chi2`` (%),
            ``off_model_rms_mm`` (RMS per vertex of the part outside the k modes),
            ``off_model_percentile`` (%, among the members' cross-validated values) and
            ``shape_percentile``: the percentile, among the members' cross-validated values, of
            ``D^2 / k + off^2 / mean(off_cv^2)``: how unusual the asymmetric shape is, inside the
            population's modes and outside them together.
        """
        a = np.asarray(asymmetric_part, dtype=float).ravel() - self.asym_mean
        b = self.asym_modes @ a
        d2 = float(np.sum(b ** 2 / self.asym_variance))
        n, k = self.n_subjects, self.n_modes
        f = d2 * n * (n - k) / ((n + 1) * (n - 1) * k)
        resid = a - self.asym_modes.T @ b
        off = float(np.sqrt(np.mean(np.sum(resid.reshape(-1, 3) ** 2, axis=1))))
        p_in = 100.0 * float(special.fdtr(k, n - k, f))
        p_off = percentile_of(self.cv_off_model, off)
        return {"d2": d2, "k": k, "percentile": p_in, "percentile_chi2": 100.0 * float(special.chdtr(k, d2)),
                "off_model_rms_mm": off, "off_model_percentile": p_off,
                "shape_percentile": percentile_of(self._cv_score(), float(self._score(d2, off)))}

    def _score(self, d2: float | NDArray, off: float | NDArray) -> float | NDArray:
        """The whole-shape statistic: D^2 / k plus the off-model energy over its typical value."""
        return d2 / self.n_modes + np.asarray(off) ** 2 / float(np.mean(self.cv_off_model ** 2))

    def _cv_score(self) -> NDArray[np.float64]:
        return np.asarray(self._score(self.cv_d2, self.cv_off_model), dtype=float)

    def compare(self, values: ArrayLike, column: NDArray[np.float64]) -> tuple[float, float]:
        """Percentile (%) and z-score of ``values`` (a scalar) against one column of members' values."""
        col = np.asarray(column, dtype=float)
        col = col[np.isfinite(col)]
        x = float(np.asarray(values))
        if col.size < 2 or not np.isfinite(x):
            return float("nan"), float("nan")
        sd = float(col.std(ddof=1))
        z = (x - float(col.mean())) / sd if sd > 0 else float("nan")
        return percentile_of(col, x), z

    def normal_range(self, column: NDArray[np.float64]) -> tuple[float, float]:
        """The members' 2.5 and 97.5 percentiles of one column."""
        col = np.asarray(column, dtype=float)
        col = col[np.isfinite(col)]
        if col.size < 2:
            return float("nan"), float("nan")
        lo, hi = np.percentile(col, [2.5, 97.5])
        return float(lo), float(hi)


def percentile_of(values: ArrayLike, x: float) -> float:
    """Mid-rank percentile (%) of ``x`` among ``values``: 100 (#below + #equal / 2) / n."""
    v = np.asarray(values, dtype=float)
    return 100.0 * (float(np.sum(v < x)) + 0.5 * float(np.sum(v == x))) / v.size


def build_reference(meshes: ArrayLike, faces: ArrayLike, topology: SymmetricTopology, template: ArrayLike,
                    regions: Regions, landmarks: ArrayLike, landmark_names: tuple[str, ...] | list[str],
                    description: str) -> Reference:
    """Measure a population in the template's correspondence.

    Parameters
    ----------
    meshes : (n, N, 3) float, mm
        The members, any pose.
    faces : (F, 3) int
    topology : SymmetricTopology
    template : (N, 3) float, mm
        The symmetric template (the frame's reference).
    regions : Regions
    landmarks : (68,) int
    landmark_names : sequence of str
    description : str

    Returns
    -------
    Reference
    """
    x = np.asarray(meshes, dtype=float)
    if x.ndim != 3 or x.shape[0] < 10:
        raise MeshInputError(f"a reference population needs at least 10 meshes, got shape {x.shape}")
    rows: list[HeadMeasures] = []
    parts = np.empty((x.shape[0], x.shape[1] * 3))
    for i, m in enumerate(x):
        fr = symmetry_frame(m, topology, template, faces=faces).vertices
        rows.append(measure_head(fr, faces, topology, regions, landmarks, landmark_names))
        parts[i] = topology.asymmetric_part(fr).ravel()
    names = tuple(rows[0].indices)
    region_names = tuple(r["region"] for r in rows[0].regions)
    signed = np.stack([r.signed for r in rows])
    mean = parts.mean(axis=0)
    c = parts - mean
    vt, var, k = _asym_pca(c)
    cv_d2, cv_off = _cross_validated(parts, k)
    vmean, vsd = signed.mean(axis=0), signed.std(axis=0, ddof=1)
    # each member's z-map against the other members (leave-one-out mean and SD, closed form), so
    # that the members' local statistics are distributed as a new head's are
    n = len(signed)
    s1, s2 = signed.sum(axis=0), (signed ** 2).sum(axis=0)
    m_loo = (s1 - signed) / (n - 1)
    v_loo = np.maximum((s2 - signed ** 2 - (n - 1) * m_loo ** 2) / (n - 2), 0.0)
    z = np.abs((signed - m_loo) / np.maximum(np.sqrt(v_loo), Z_FLOOR_MM))
    label = np.asarray(regions.label, dtype=np.int64)
    peak = np.max(np.stack([np.percentile(z[:, label == j], 95, axis=1)
                            for j in range(len(regions.names)) if np.any(label == j)]), axis=0)

    def value(ix: object) -> float:
        v = getattr(ix, "value", None)
        return float("nan") if v is None else float(v)

    return Reference(
        description=description, n_subjects=len(rows), region_names=region_names,
        region_unsigned=np.array([[g["unsigned_mean_mm"] for g in r.regions] for r in rows]),
        region_lr=np.array([[g["left_minus_right_mm"] for g in r.regions] for r in rows]),
        whole_unsigned=np.array([r.whole["unsigned_mean_mm"] for r in rows]),
        index_names=names, index_values=np.array([[value(r.indices[n]) for n in names] for r in rows]),
        vertex_mean=vmean, vertex_sd=vsd,
        asym_mean=mean, asym_modes=vt[:k].copy(), asym_variance=var[:k].copy(), cv_d2=cv_d2, cv_off_model=cv_off,
        peak_z=peak, region_label=label.astype(float),
    )


def _asym_pca(c: NDArray[np.float64], k: int | None = None) -> tuple[NDArray, NDArray, int]:
    """Principal directions (rows, orthonormal) and variances of centred rows ``c`` (n, D), via the
    n x n Gram matrix (n << D: one ``eigh`` of n x n instead of an SVD of n x D)."""
    gram = c @ c.T
    evals, evecs = np.linalg.eigh(gram)
    order = np.argsort(evals)[::-1]
    evals = np.clip(evals[order], 0.0, None)
    evecs = evecs[:, order]
    keep = evals > evals[0] * 1e-12
    s = np.sqrt(evals[keep])
    vt = (evecs[:, keep].T @ c) / s[:, None]
    var = evals[keep] / (len(c) - 1)
    if k is None:
        k = int(np.searchsorted(np.cumsum(var) / var.sum(), _VAR_SHARE) + 1)
        k = max(1, min(k, len(c) // 3))
    return vt, var, k


def _cross_validated(parts: NDArray[np.float64], k: int, folds: int = 5) -> tuple[NDArray, NDArray]:
    """Each member's D^2 and off-model RMS in a k-mode model of the other folds."""
    n = len(parts)
    d2 = np.empty(n)
    off = np.empty(n)
    fold = np.arange(n) % folds
    for g in range(folds):
        test, train = fold == g, fold != g
        mu = parts[train].mean(axis=0)
        vt, var, _ = _asym_pca(parts[train] - mu, k)
        a = parts[test] - mu
        b = a @ vt[:k].T
        d2[test] = np.sum(b ** 2 / var[:k], axis=1)
        r = (a - b @ vt[:k]).reshape(len(a), -1, 3)
        off[test] = np.sqrt(np.mean(np.sum(r ** 2, axis=2), axis=1))
    return d2, off


_ARRAYS = ("region_unsigned", "region_lr", "whole_unsigned", "index_values", "vertex_mean", "vertex_sd",
           "asym_mean", "asym_modes", "asym_variance", "cv_d2", "cv_off_model", "peak_z", "region_label")


def save_reference(path: str | Path, ref: Reference, key: dict | None = None) -> None:
    """Write a reference as ``.npz`` (arrays and a JSON header; no pickles), atomically."""
    meta = {"description": ref.description, "n_subjects": ref.n_subjects, "region_names": list(ref.region_names),
            "index_names": list(ref.index_names), "version": REFERENCE_VERSION, "key": key or {}}

    def write(tmp: str) -> None:
        with open(tmp, "wb") as fh:
            np.savez(fh, meta=np.array(json.dumps(meta)), **{n: getattr(ref, n) for n in _ARRAYS})

    atomic_write(Path(path), write, overwrite=True, what="reference population")


def load_reference(path: str | Path) -> tuple[Reference, dict]:
    """Read a reference written by :func:`save_reference`; returns it and its JSON header."""
    p = Path(path)
    try:
        with np.load(p, allow_pickle=False) as d:
            meta = json.loads(str(d["meta"]))
            arrays = {n: np.asarray(d[n], dtype=float) for n in _ARRAYS}
    except (OSError, KeyError, ValueError) as exc:
        raise MeshInputError(f"cannot read the reference population file ({exc})", p) from exc
    ref = Reference(description=str(meta["description"]), n_subjects=int(meta["n_subjects"]),
                    region_names=tuple(meta["region_names"]), index_names=tuple(meta["index_names"]), **arrays)
    return ref, meta


def cache_dir() -> Path:
    """Where built defaults are cached: ``$SYMFACTOR_CACHE_DIR``, else ``$XDG_CACHE_HOME/symfactor``,
    else ``~/.cache/symfactor``."""
    env = os.environ.get("SYMFACTOR_CACHE_DIR")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "symfactor"


def default_reference(progress: bool = False) -> Reference:
    """The default reference population (built on first use, about 10 s, then read from the cache)."""
    from ..datasets import load_dataset
    from ..synthetic import generate_ict_population
    from .regions import load_regions

    key = {**DEFAULT_REFERENCE, "version": REFERENCE_VERSION}
    path = cache_dir() / f"reference-{DEFAULT_REFERENCE['template']}-{DEFAULT_REFERENCE['seed']}-v{REFERENCE_VERSION}.npz"
    if path.is_file():
        try:
            ref, meta = load_reference(path)
            if meta.get("key") == key:
                return ref
        except MeshInputError:
            pass  # a damaged cache is rebuilt
    if progress:
        print(f"building the default reference population once ({DEFAULT_REFERENCE['subjects']} heads); "
              f"cached in {path}", flush=True)
    head = load_dataset(DEFAULT_REFERENCE["template"])
    pop = generate_ict_population(int(DEFAULT_REFERENCE["subjects"]), seed=int(DEFAULT_REFERENCE["seed"]),
                                  asym_scale=float(DEFAULT_REFERENCE["asym_scale"]))
    desc = (f"{DEFAULT_REFERENCE['subjects']} synthetic adult heads generated from the ICT-FaceKit identity modes "
            f"(ict_head, seed {DEFAULT_REFERENCE['seed']}; 74 symmetric and 25 antisymmetric modes, N(0, 1) "
            "weights): a stand-in for a clinical normative population, not measured people")
    assert head.landmarks is not None and head.landmark_names is not None
    ref = build_reference(pop.vertices, head.faces, head.topology, head.vertices, load_regions("ict_head"),
                          head.landmarks, head.landmark_names, desc)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        save_reference(path, ref, key)
    except OSError:
        pass  # an unwritable cache only costs the rebuild next time
    return ref
