"""The whole symmetry-factored modelling flow, written out in one place.

::

    meshes (K, N, 3) in any pose, one symmetric topology
      -> §5.2  symmetry plane of each mesh, rigid transform onto x = 0   (alignment.py)
      -> §5.3  symmetrise each aligned mesh (euclidean | laplacian | regularised)  (symmetrise.py)
      -> §5.4  symmetry-aware GPA of the symmetrised meshes; the same per-subject transforms
               are applied to the aligned originals                       (procrustes.py)
      -> §5.5  symmetric PCA of the reduced symmetrised meshes, uncentred PCA of the
               asymmetric displacements (eq. 10)                           (model.py)
      -> baselines from the same data: GPA + PCA of the raw meshes, SGPA + PCA of the
               SGPA-aligned originals
      -> §6    evaluation (evaluation.py) takes a :class:`PipelineResult`

Rotations about x, translations in y and z and scaling commute with reflection about
x = 0, and the cotangent Laplacian is invariant under them, so applying the SGPA transforms of
the symmetrised meshes to the originals keeps every subject's original and symmetrised version
in one frame, and the symmetrised ones stay exactly symmetric.
"""

from __future__ import annotations

import difflib
import math
import time
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any, cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .alignment import RigidTransform, SymmetryPlane, align_many, align_to_symmetry_plane
from .errors import FittingError, MeshInputError, whole_count
from .geometry import check_faces, transform_stack
from .io import read_meshes
from .model import PCAModel, SymmetryFactoredModel, fit_baselines
from .procrustes import ProcrustesResult, generalized_procrustes, symmetric_procrustes
from .progress import Cancel, Progress, check_cancel, sub_progress
from .symmetrise import DEFAULT_METHOD, DEFAULT_WEIGHT, METHODS, LaplacianKind, Method, Symmetriser, resolved_weight
from .topology import SymmetricTopology

__all__ = ["PipelineConfig", "PipelineResult", "build_model", "align_to_model", "LAPLACIANS",
           "PLANE_METHODS", "STAGES"]


#: Accepted values of ``laplacian``.
LAPLACIANS = ("per_mesh", "template")

#: Accepted values of ``plane_method`` (:func:`symfactor_core.alignment.align_many`).
PLANE_METHODS = ("midpoints", "eq3", "robust")

#: The stages of :func:`build_model`, in order: the ``text`` of its progress reports.
STAGES = ("align", "symmetrise", "sgpa", "model", "baselines")

#: Meshes aligned per vectorised block (the robust fit iterates a block together: fewer, larger
#: blocks cost less per iteration; 128 meshes hold about 0.25 GB of pair terms).
_BLOCK = 128


def _mode_count(value: Any, name: str) -> int | None:
    if value is None:
        return None
    return whole_count(value, f"{name} must be None (all modes) or a whole number >= 0")


@dataclass(frozen=True)
class PipelineConfig:
    """Build settings of :func:`build_model`, every default resolved on construction.

    The config holds the values the build actually uses (none is left to a later default), so
    :meth:`as_dict`, which the commands store in model files, records them all.

    Attributes
    ----------
    symmetrisation : {"euclidean", "laplacian", "regularised"}
        §5.3 operator: left-right average, the cotangent Laplacian of each input, or the
        Laplacian stacked with ``sqrt(weight) I``. None asks for
        :data:`~symfactor_core.symmetrise.DEFAULT_METHOD`.
    laplacian : {"per_mesh", "template"}
        Laplacian of each input mesh (exact, the paper) or of the template once (faster).
    weight : float or None
        Weight of the identity term of the regularised operator. None asks for the default;
        it is resolved on construction (:func:`~symfactor_core.symmetrise.resolved_weight`):
        ``DEFAULT_WEIGHT`` for ``regularised``, None for the two operators that have no
        identity term (a weight given for them is refused).
    scale : bool
        Allow scaling in (S)GPA.
    n_sym, n_asym, n_components : int or None
        Most modes kept by the symmetric, asymmetric and baseline PCA models; None keeps all
        (the counts kept are in the model itself, ``n_sym_``, ``n_asym_``, ``n_components_``).
    tol : float
        Procrustes convergence tolerance, mm rms change of the mean (> 0).
    max_iter : int
        Most Procrustes iterations (>= 1), SGPA and GPA alike.
    plane_method : {"midpoints", "eq3", "robust"}
        How each symmetry plane is fitted (§5.2, :func:`~symfactor_core.alignment.align_many`).
        The API keeps ``"midpoints"`` (the paper's); the ``build`` command defaults to
        ``"robust"`` (:data:`symfactor_core.commands.arguments.DEFAULT_PLANE`).
    baselines : bool
        Also fit GPA + PCA and SGPA + PCA.

    Raises
    ------
    MeshInputError
        An unknown method, or a weight that does not fit the method.
    FittingError
        A bad mode count, tolerance or iteration count.
    """

    symmetrisation: Method = DEFAULT_METHOD
    laplacian: LaplacianKind = "per_mesh"
    weight: float | None = None
    scale: bool = False
    n_sym: int | None = None
    n_asym: int | None = None
    n_components: int | None = None
    tol: float = 1e-6
    max_iter: int = 100
    plane_method: str = "midpoints"
    baselines: bool = True

    def __post_init__(self) -> None:
        method = DEFAULT_METHOD if self.symmetrisation is None else self.symmetrisation
        if method not in METHODS:
            raise MeshInputError(
                f"unknown symmetrisation {method!r}; choose one of {', '.join(METHODS)}"
            )
        if self.laplacian not in LAPLACIANS:
            raise MeshInputError(f"unknown laplacian {self.laplacian!r}; choose {' or '.join(LAPLACIANS)}")
        if self.plane_method not in PLANE_METHODS:
            raise MeshInputError(f"unknown plane_method {self.plane_method!r}; choose {' or '.join(PLANE_METHODS)}")
        tol = float(self.tol)
        if not (math.isfinite(tol) and tol > 0):
            raise FittingError(f"the Procrustes tolerance must be a positive number of mm, got {self.tol!r}")
        if isinstance(self.max_iter, bool) or int(self.max_iter) != self.max_iter or self.max_iter < 1:
            raise FittingError(f"max_iter must be a whole number >= 1, got {self.max_iter!r}")
        resolved = {
            "symmetrisation": method,
            "weight": resolved_weight(method, self.weight),
            "scale": bool(self.scale),
            "n_sym": _mode_count(self.n_sym, "n_sym"),
            "n_asym": _mode_count(self.n_asym, "n_asym"),
            "n_components": _mode_count(self.n_components, "n_components"),
            "tol": tol,
            "max_iter": int(self.max_iter),
            "baselines": bool(self.baselines),
        }
        for name, value in resolved.items():
            object.__setattr__(self, name, value)

    def as_dict(self) -> dict[str, Any]:
        """Every setting by name (JSON-serialisable), as model files record them."""
        return asdict(self)


@dataclass(eq=False)
class PipelineResult:
    """Everything :func:`build_model` computed, stage by stage.

    Attributes
    ----------
    config : PipelineConfig
    topology : SymmetricTopology
    faces : (F, 3) int64 or None
    names : list of str
        One per subject (file names when read from files).
    planes : list of SymmetryPlane
        Each input's symmetry plane in its own frame (§5.2).
    plane_transforms : list of RigidTransform
        Input frame -> x = 0 frame, per subject.
    symmetrised : (K, N, 3) float64
        SGPA-aligned symmetrised meshes (exactly symmetric), mm.
    aligned : (K, N, 3) float64
        SGPA-aligned originals, in the same frame as ``symmetrised``, mm.
    sgpa : ProcrustesResult
        Symmetry-aware GPA of the plane-aligned symmetrised meshes.
    model : SymmetryFactoredModel
    gpa : ProcrustesResult or None
        Standard GPA of the raw inputs (baseline).
    gpa_pca, sgpa_pca : PCAModel or None
        Baseline models: PCA of ``gpa.aligned``, PCA of ``aligned``.
    timings : dict of str -> float
        Seconds per stage.
    """

    config: PipelineConfig
    topology: SymmetricTopology
    faces: NDArray[np.int64] | None
    names: list[str]
    planes: list[SymmetryPlane]
    plane_transforms: list[RigidTransform]
    symmetrised: NDArray[np.float64]
    aligned: NDArray[np.float64]
    sgpa: ProcrustesResult
    model: SymmetryFactoredModel
    gpa: ProcrustesResult | None = None
    gpa_pca: PCAModel | None = None
    sgpa_pca: PCAModel | None = None
    timings: dict[str, float] = field(default_factory=dict)

    @property
    def n_subjects(self) -> int:
        return int(self.aligned.shape[0])

    def subject_transform(self, k: int) -> RigidTransform:
        """Input frame of subject ``k`` -> the model frame (plane alignment, then SGPA)."""
        s = self.sgpa
        sgpa_k = RigidTransform(s.rotations[k], s.translations[k], float(s.scales[k]))
        return sgpa_k.compose(self.plane_transforms[k])


def _stack(meshes: ArrayLike | Sequence | str | Path, topology: SymmetricTopology) -> tuple[NDArray, list[str]]:
    """Meshes as a (K, N, 3) float64 array plus names.

    Accepts a (K, N, 3) array, a sequence of (N, 3) arrays or ``io.Mesh`` objects, or a
    folder of mesh files.
    """
    if isinstance(meshes, (str, Path)):
        meshes = read_meshes(meshes)
    if isinstance(meshes, np.ndarray):
        arr = topology.check_vertices(meshes, "input meshes")
        if arr.ndim != 3:
            raise MeshInputError(f"expected a stack of meshes (K, N, 3), got shape {arr.shape}")
        return np.asarray(arr, dtype=np.float64), [f"subject_{k:04d}" for k in range(arr.shape[0])]
    items = list(cast(Iterable[Any], meshes))  # a sequence of meshes by now (folders read, arrays returned)
    names: list[str] = []
    out = np.empty((len(items), topology.n_vertices, 3))
    for k, m in enumerate(items):
        path = getattr(m, "path", None)
        name = Path(path).stem if path is not None else f"subject_{k:04d}"
        v = getattr(m, "vertices", m)
        out[k] = topology.check_vertices(v, f"{path}" if path is not None else f"mesh {k}")
        names.append(name)
    return out, names


def _symmetriser(config: PipelineConfig, topology: SymmetricTopology, faces: NDArray[np.int64] | None,
                 template: ArrayLike) -> Symmetriser:
    """The §5.3 symmetriser of a build with ``config``."""
    return Symmetriser(
        topology,
        method=config.symmetrisation,
        faces=faces,
        laplacian=config.laplacian,
        template=template,
        weight=DEFAULT_WEIGHT if config.weight is None else config.weight,  # resolved in the config
    )


def _config(config: PipelineConfig | None, settings: dict[str, Any]) -> PipelineConfig:
    """The build's config: ``config`` with the keyword ``settings`` over it; an unknown setting is refused."""
    if config is not None and not isinstance(config, PipelineConfig):
        raise FittingError(f"config must be a PipelineConfig, got {type(config).__name__}")
    known = [f.name for f in fields(PipelineConfig)]
    unknown = [k for k in settings if k not in known]
    if unknown:
        near = difflib.get_close_matches(unknown[0], known, n=1)
        hint = f" (did you mean {near[0]!r}?)" if near else ""
        raise FittingError(f"unknown build setting {unknown[0]!r}{hint}; the settings are {', '.join(known)}")
    if config is None:
        return PipelineConfig(**settings)
    return PipelineConfig(**{**config.as_dict(), **settings}) if settings else config


def _stage(progress: Progress | None, index: int, k: int, total: int) -> Progress | None:
    """Progress of stage ``STAGES[index]``: its ``(done, n)`` fill units ``index*k .. (index+1)*k`` of
    ``total``, with the stage name as the text (whatever text the stage itself reports)."""
    parent = sub_progress(progress, index * k, (index + 1) * k, total, STAGES[index])
    if parent is None:
        return None

    def stage(done: int, total: int, text: str = "") -> None:
        parent(done, total)

    return stage


def _cancel_check(cancel: Cancel | None) -> None:
    check_cancel(cancel, "model building")


def build_model(
    meshes: ArrayLike | Sequence | str | Path,
    topology: SymmetricTopology,
    faces: ArrayLike | None = None,
    config: PipelineConfig | None = None,
    progress: Progress | None = None,
    cancel: Cancel | None = None,
    template: ArrayLike | None = None,
    names: Sequence[str] | None = None,
    n_jobs: int | None = None,
    **settings: Any,
) -> PipelineResult:
    """Run align -> symmetrise -> SGPA -> symmetry-factored model (+ baselines).

    Parameters
    ----------
    meshes : (K, N, 3) float array, a sequence of (N, 3) arrays or ``io.Mesh``, or a folder
        Meshes in correspondence with ``topology``, any pose, mm (a folder: every mesh file
        in it, sorted by name). Not modified.
    topology : SymmetricTopology
    faces : (F, 3) int, optional
        Triangles; needed by the Laplacian methods (and stored in the models).
    config : PipelineConfig, optional
        Build settings; keyword ``settings`` (e.g. ``symmetrisation="laplacian"``,
        ``scale=True``) override or replace it.
    progress : callable, optional
        ``progress(done, total, text)`` (:mod:`symfactor_core.progress`), called as work is
        done: one count over all stages, monotone, each stage filling K units of
        ``total = K * stages`` (stages: :data:`STAGES`, without "baselines" when they are
        off), ``text`` the stage's name.
    cancel : callable, optional
        ``cancel() -> bool``, polled between blocks of subjects and between stages; True
        raises :class:`~symfactor_core.errors.Cancelled`.
    template : (N, 3) float, optional
        Mesh whose Laplacian is used with ``laplacian="template"`` (default: the left-right
        average of the first plane-aligned input).
    names : sequence of str, optional
        Subject names (default: file stems or ``subject_0000``...).
    n_jobs : int, optional
        Worker processes for the exact per-mesh Laplacian symmetrisation (each mesh factorises
        its own operator): None or 1 none, -1 every core
        (:meth:`~symfactor_core.symmetrise.Symmetriser.symmetrise_many`). The result does not
        depend on it; the other stages use the BLAS threads instead. Not a build setting: it is
        not stored in the config or the model file.

    Returns
    -------
    PipelineResult

    Raises
    ------
    MeshInputError
        For meshes that do not match the topology or are not finite, no meshes, or a
        ``topology`` that is not a :class:`SymmetricTopology`.
    FittingError
        For fewer than two meshes, or a keyword setting that is not a
        :class:`PipelineConfig` field (the message lists them).
    Cancelled
        When ``cancel()`` returned True.
    """
    if not isinstance(topology, SymmetricTopology):
        raise MeshInputError(f"topology must be a SymmetricTopology (the template's pairs and midline), "
                             f"got {type(topology).__name__}")
    if meshes is None:
        raise MeshInputError("no meshes given; pass a (K, N, 3) array, a list of meshes or a folder of mesh files")
    config = _config(config, settings)
    raw, default_names = _stack(meshes, topology)
    k_subjects = raw.shape[0]
    if k_subjects < 2:
        raise FittingError(f"a model needs at least two meshes, got {k_subjects}")
    names = list(names) if names is not None else default_names
    if len(names) != k_subjects:
        raise MeshInputError(f"{len(names)} names given for {k_subjects} meshes")
    face_arr = None if faces is None else check_faces(faces, topology.n_vertices, "the template's faces", allow_empty=True)
    timings: dict[str, float] = {}
    total = k_subjects * (len(STAGES) if config.baselines else len(STAGES) - 1)

    # §5.2: symmetry plane of each mesh, transform onto x = 0 (vectorised, in blocks so that
    # progress and cancel stay responsive).
    t0 = time.perf_counter()
    report = _stage(progress, 0, k_subjects, total)
    plane_aligned = np.empty_like(raw)
    planes: list[SymmetryPlane] = []
    transforms: list[RigidTransform] = []
    for start in range(0, k_subjects, _BLOCK):
        _cancel_check(cancel)
        stop = min(start + _BLOCK, k_subjects)
        _, p, t = align_many(raw[start:stop], topology, method=config.plane_method, out=plane_aligned[start:stop])
        planes += p
        transforms += t
        if report is not None:
            report(stop, k_subjects)
    timings["align"] = time.perf_counter() - t0

    # §5.3: symmetrise each aligned mesh (exactly symmetric output).
    t0 = time.perf_counter()
    _cancel_check(cancel)
    symmetriser = _symmetriser(config, topology, face_arr,
                               topology.symmetric_part(plane_aligned[0]) if template is None else template)
    # symmetrise_many reports (done, n) or (done, n, text); the stage callback takes both.
    symmetrised = symmetriser.symmetrise_many(plane_aligned, progress=_stage(progress, 1, k_subjects, total),
                                              cancel=cancel, n_jobs=n_jobs)
    timings["symmetrise"] = time.perf_counter() - t0

    # §5.4: symmetry-aware GPA of the symmetrised meshes; same transforms for the originals.
    t0 = time.perf_counter()
    _cancel_check(cancel)
    sgpa = symmetric_procrustes(symmetrised, scale=config.scale, tol=config.tol, max_iter=config.max_iter,
                                overwrite_input=True)      # the symmetrised meshes are this function's own
    symmetrised = sgpa.aligned
    # plane transform, then SGPA: y = s R_s (R_p x + t_p) + t_s, composed per subject
    r_p = np.stack([t.rotation for t in transforms])
    t_p = np.stack([t.translation for t in transforms])
    rot = np.matmul(sgpa.rotations, r_p) * sgpa.scales[:, None, None]
    # the originals posed from the inputs in one product, into the plane-aligned meshes' array
    aligned = transform_stack(
        raw, rot, np.einsum("kij,kj->ki", sgpa.rotations, t_p) * sgpa.scales[:, None] + sgpa.translations,
        out=plane_aligned)
    del plane_aligned
    _done(progress, 2, k_subjects, total)
    timings["sgpa"] = time.perf_counter() - t0

    # §5.5: the symmetry-factored model.
    t0 = time.perf_counter()
    _cancel_check(cancel)
    model = SymmetryFactoredModel(topology, n_sym=config.n_sym, n_asym=config.n_asym)
    # the split of the meshes (and its Gram matrices) is kept for the SGPA + PCA baseline
    # The Euclidean symmetrisation is the left-right average, which the model's split of the
    # aligned meshes computes itself (equal to rounding); the others are passed in.
    blocks = model._fit(aligned, None if config.symmetrisation == "euclidean" else symmetrised, face_arr,
                        keep_blocks=config.baselines)
    _done(progress, 3, k_subjects, total)
    timings["model"] = time.perf_counter() - t0

    result = PipelineResult(
        config=config, topology=topology, faces=face_arr, names=names, planes=planes,
        plane_transforms=transforms, symmetrised=symmetrised, aligned=aligned, sgpa=sgpa,
        model=model, timings=timings,
    )
    if config.baselines:
        t0 = time.perf_counter()
        _cancel_check(cancel)
        assert blocks is not None
        result.gpa = generalized_procrustes(raw, scale=config.scale, tol=config.tol, max_iter=config.max_iter)
        _cancel_check(cancel)
        result.sgpa_pca, result.gpa_pca = fit_baselines(blocks, topology, aligned, result.gpa.aligned, face_arr,
                                                        config.n_components)
        del blocks
        _done(progress, 4, k_subjects, total)
        timings["baselines"] = time.perf_counter() - t0
    return result


def _done(progress: Progress | None, index: int, k: int, total: int) -> None:
    """Report stage ``STAGES[index]`` (a single step) as complete."""
    stage = _stage(progress, index, k, total)
    if stage is not None:
        stage(1, 1)


def align_to_model(vertices: ArrayLike, result: PipelineResult) -> tuple[NDArray[np.float64], RigidTransform]:
    """Bring one new head into the frame of a built model, as :func:`build_model` posed its subjects.

    The head's symmetry plane is fitted with the build's ``plane_method`` and the head moved
    onto x = 0 (§5.2), it is symmetrised with the build's operator (§5.3), and the symmetrised
    head is aligned to the model's mean by SGPA's update (§5.4: rotation about x, translation
    in y and z, the build's ``scale``;
    :func:`~symfactor_core.procrustes.symmetric_procrustes` with one mesh and the mean as
    ``reference``); the head itself is posed by the composed transform. The mean is not
    changed (the head is not added to the model). With ``laplacian="template"`` the template
    is the symmetric part of the first training subject (the build's default; a build given its
    own ``template`` may differ slightly).

    For a model read from a file (no :class:`PipelineResult`), do the same by hand:
    ``alignment.align_to_symmetry_plane`` then ``symmetric_procrustes(aligned[None],
    reference=model.mean_.reshape(-1, 3))``.

    Parameters
    ----------
    vertices : (N, 3) float, mm
        The head in correspondence with ``result.topology``, any pose. Not modified.
    result : PipelineResult
        A build of :func:`build_model`.

    Returns
    -------
    aligned : (N, 3) float64
        The head in the model frame, mm (``transform.apply(vertices)``).
    transform : RigidTransform
        Input frame -> model frame (plane alignment, then the SGPA pose), like
        :meth:`PipelineResult.subject_transform`.

    Raises
    ------
    MeshInputError
        Not one (N, 3) finite mesh of the model's topology, or ``result`` not a build.
    FittingError
        A head with no extent in y and z.
    """
    if not isinstance(result, PipelineResult):
        raise MeshInputError(f"result must be the PipelineResult of build_model, got {type(result).__name__}")
    topology, config = result.topology, result.config
    v = topology.check_vertices(vertices, "the new head")
    if v.ndim != 2:
        raise MeshInputError(f"the new head has vertex array of shape {v.shape}; align_to_model takes one (N, 3) mesh")
    plane_aligned, _, to_plane = align_to_symmetry_plane(v, topology, method=config.plane_method)
    template = topology.symmetric_part(result.aligned[0])
    symmetrised = _symmetriser(config, topology, result.faces, template).symmetrise(plane_aligned)
    sgpa = symmetric_procrustes(symmetrised[None], scale=config.scale,
                                reference=result.model.mean_.reshape(-1, 3))
    to_model = RigidTransform(sgpa.rotations[0], sgpa.translations[0], float(sgpa.scales[0])).compose(to_plane)
    return to_model.apply(v), to_model
