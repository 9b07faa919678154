"""Template morphing onto raw scans (paper §5.1): :func:`morph_template`.

:func:`morph_template` puts a template with symmetric topology (as
:func:`~symfactor_core.correspondence.make_symmetric_template` makes it) onto a raw scan of any
topology and resolution: a similarity initialisation (Umeyama on landmarks refined by a short
ICP that keeps them, or area-weighted principal axes and a short ICP without them), then
optimal-step non-rigid ICP (Amberg et al. 2007) with a stiffness schedule, a landmark term, and
rejection of matches on the scan boundary and by normal disagreement. Its settings are a
:class:`~symfactor_core.correspondence.MorphSettings`, its result a typed
:class:`~symfactor_core.correspondence.MorphResult`; the solver is
:mod:`~symfactor_core.correspondence.solver`, the shape prior
:mod:`~symfactor_core.correspondence.shape_prior`.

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

With ``symmetric=True`` the displacement is split into its mirror-symmetric and antisymmetric
parts with respect to the template's topology (``d = d_s + d_a``, ``d_s = (d + d*)/2``): the
antisymmetric part, which is what moves the symmetry contour off the plane (the drift of the
paper's Fig. 2), gets ``asym_stiffness`` times the stiffness and an optional ridge penalty (off
by default: it shrank real asymmetry too), so symmetric partners stay mirror-consistent while
real asymmetry is still fitted. The matrix then differs for x (where the reflection flips the
sign) and for y, z. Both are block-diagonal in the reduced symmetric / antisymmetric basis
(pairs ``(e_l +- e_r)/sqrt 2``, midline vertices) when the weights are mirror-symmetric, so
each step factorises the four half-size blocks once with left-right averaged weights and
conjugate gradients on the true system absorb the one-sided rejections (holes on one side).

Accuracy, and what limits it (bench/bench_correspondence.py, four 100k-vertex ``ict_head``
scans, the defaults before issue 16, 68 facial landmarks; the asymmetry a morph reads, with the
present defaults, is in docs/correspondence.md and bench/bench_asymmetry.py): median
correspondence error 0.96 mm (1.32 mm with landmarks clicked with 1.5 mm SD noise), p95 4.3 mm,
median surface distance 0.05 mm, 3.4 s a scan. The fit lies on the scan (the normal component
of the error is 0.09 mm median); the error is sliding along the surface, largest on the smooth
cranium and neck (3.4 mm median there). That part is not in the geometry: the generated
subjects' own cranium correspondence carries 2-3.6 mm of tangential displacement relative to
the template (2 mm even after the best affine map fitted to the truth), and the fit is already
smoother (bending energy 0.009 against 0.023) and less stretched (edge-length strain rms 3-5 %
against 5-7 %) than the truth, so no smoothness or as-rigid-as-possible prior moves it closer.
Measured without gain: a point-to-plane data term (at stiffness <= 1 or throughout), stronger
bending away from the landmarks, scan-to-template (bidirectional) matches, distance rejection,
stiffer starts, finer or longer schedules, more iterations. With 40 extra exact landmarks on
the cranium its error falls to 1.3-1.7 mm median: the optimiser can follow the truth, the
geometry does not say where it is.

A statistical shape model can say it. With ``shape_prior`` (a :class:`ShapePrior`, e.g. from a
symfactor model file built from heads already in the template's correspondence) the model is
first fitted to the scan, MAP with its N(0, I) prior on the coefficients, by Gauss-Newton on
the coefficients and a rigid motion with *point-to-plane* matches (a point-to-point match holds
a vertex where it is along the surface, so a point-to-point fit keeps the template's sliding:
with a 200-subject model it left the cranium at 3.4-4 mm median). A model in mm is held at the
scan's own scale, so that its size modes, not the landmark similarity, take up a head's size.
The NICP then starts from, and regularises towards, that fit. On the same four scans with a
model of 200 other generated subjects (the defaults before issue 16): median 0.12 mm, p95 0.39
mm (0.42 / 1.32 mm with 1.5 mm landmark noise, 0.15 / 0.45 mm without landmarks); with heads
carrying a smooth residual the model cannot express (300 Laplacian eigenfields continuing the
identity spectrum) 0.33 / 1.40 mm; with a model of only 30 subjects 0.64 / 3.08 mm; 4.5 s a
scan (BENCHMARKS.md).

Never imports Qt, VTK or pyvista.
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ParamSpec, TypeVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._linalg import one_blas_thread
from ..errors import LandmarkError, MeshInputError, TopologyError
from ..geometry import check_mesh, similarity_fit, vertex_normals
from ..progress import Cancel, Progress, check_cancel, fraction_progress
from ..topology import SymmetricTopology
from .result import MorphReport, MorphResult, PriorFitReport, RejectedMatches, Similarity
from .settings import MAX_SCALE_RATIO, MorphSettings
from .shape_prior import ShapePrior, fit_prior
from .solver import Parameterisation
from .surface import SurfaceQuery, mesh_boundary_vertices, mesh_edges

__all__ = ["morph_template"]

#: Names the work in :class:`~symfactor_core.errors.Cancelled` messages.
_WHAT = "template morphing"


# ====================================================================== initial similarity
def _axes_initialisation(
    tv: NDArray, tf: NDArray, scan: SurfaceQuery, n_icp: int = 15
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
    tnorm = vertex_normals(tv, tf)
    best: tuple[float, NDArray, NDArray, float] | None = None
    sub = np.linspace(0, len(tv) - 1, min(len(tv), 3000)).astype(int)
    base = np.array([1.0, 1.0, np.sign(np.linalg.det(svt.T @ tvt))])  # proper rotations only
    for signs in ([1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]):
        r = svt.T @ np.diag(base * signs) @ tvt  # template axes -> scan axes
        s, t = s0, sc - s0 * tc @ r.T
        s, r, t, score = _icp_similarity(tv[sub], tnorm[sub], scan, s, r, t, n_icp)
        if best is None or score < best[3]:
            best = (s, r, t, score)
    assert best is not None  # four candidates were scored
    return best[0], best[1], best[2]


def _icp_similarity(
    pts: NDArray, normals: NDArray, scan: SurfaceQuery, s: float, r: NDArray, t: NDArray,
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
        s, r, t = similarity_fit(src, dst, weights=w)
    return s, r, t, score


def _initial_similarity(
    tv: NDArray, tf: NDArray, scan: SurfaceQuery, lm_t: NDArray | None, lm_s: NDArray | None
) -> tuple[Similarity, str]:
    """The template -> scan similarity and how it was found ("landmarks" or "axes")."""
    if lm_t is not None and lm_s is not None and len(lm_t) >= 3:
        # the landmark similarity, refined by a similarity ICP that keeps the landmarks as
        # weighted pairs (on four ict_head scans: medians equal, p95 lower on three)
        s, r, t = similarity_fit(tv[lm_t], lm_s)
        nt = len(tv)
        sub = np.linspace(0, nt - 1, min(nt, 4000)).astype(int)
        s, r, t, _ = _icp_similarity(
            tv[sub], vertex_normals(tv, tf)[sub], scan, s, r, t, 10,
            fixed=(tv[lm_t], lm_s, 0.05 * len(sub) / len(lm_t)),
        )
        return Similarity(s, r, t), "landmarks"
    s, r, t = _axes_initialisation(tv, tf, scan)
    return Similarity(s, r, t), "axes"


# ====================================================================== input checks
def _resolve_settings(settings: MorphSettings | None, overrides: dict[str, Any]) -> MorphSettings:
    base = MorphSettings() if settings is None else settings
    if not isinstance(base, MorphSettings):
        raise TypeError(f"settings must be a MorphSettings, got {type(base).__name__}")
    return base.replace(**overrides) if overrides else base


def _check_topology(tv: NDArray, topology: SymmetricTopology | None, symmetric: bool) -> None:
    """Symmetric morphing needs the template's topology, and a template symmetric about x = 0."""
    if not symmetric:
        return
    nt = len(tv)
    if topology is None:
        raise TopologyError("symmetric morphing needs the template's symmetric topology")
    if topology.n_vertices != nt:
        raise TopologyError(f"the topology is for {topology.n_vertices} vertices but the template has {nt}")
    asym = float(np.max(np.linalg.norm(topology.reflect(tv) - tv, axis=1)))
    size = float(np.linalg.norm(tv.max(axis=0) - tv.min(axis=0)))
    if asym > 0.01 * size:
        raise TopologyError(
            f"symmetric morphing needs a template symmetric about x = 0, but partners are up "
            f"to {asym:.1f} mm from mirror images; build it with make_symmetric_template "
            "(or align it to its symmetry plane and symmetrise it), or pass symmetric=False"
        )


def _check_prior(shape_prior: Any, n_template: int) -> None:
    if shape_prior is None:
        return
    if not isinstance(shape_prior, ShapePrior):
        raise MeshInputError("shape_prior must be a ShapePrior (e.g. ShapePrior.from_model(load_model(path)))")
    if shape_prior.n_vertices != n_template:
        raise MeshInputError(
            f"the shape prior has {shape_prior.n_vertices} vertices but the template has {n_template}; "
            "the model must be in the template's correspondence"
        )


def _check_landmarks(
    template_landmarks: ArrayLike | None, scan_landmarks: ArrayLike | None, n_template: int
) -> tuple[NDArray[np.int64] | None, NDArray[np.float64] | None]:
    """(template vertex indices (L,), scan points (L, 3)) without NaN rows, or (None, None)."""
    if template_landmarks is None and scan_landmarks is None:
        return None, None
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
    if len(lm_t) and (lm_t.min() < 0 or lm_t.max() >= n_template):
        raise LandmarkError(f"a template landmark index lies outside 0..{n_template - 1}")
    good = np.all(np.isfinite(lm_s), axis=1)
    lm_t, lm_s = lm_t[good], lm_s[good]
    if len(lm_t) == 0:
        return None, None
    return lm_t, lm_s


def _check_scale(s: float) -> None:
    if not (MAX_SCALE_RATIO ** -1 <= s <= MAX_SCALE_RATIO):
        raise MeshInputError(
            f"the scan is {s:.3g} times the size of the template (a head in metres reads about 0.001, "
            f"in centimetres about 0.1); is the scan in millimetres, and is it a head? "
            f"Scans must be within a factor {MAX_SCALE_RATIO:g} of the template's size"
        )


# ====================================================================== the working frame
@dataclass(frozen=True)
class _Frame:
    """The template's frame normalised to a unit bounding-box diagonal about its centre.

    The centre is on the plane (x stays 0 there) for symmetric morphing; the scan is mapped
    into the frame by the inverse of the initial similarity, so the stiffness values mean
    what they mean in menpo3d. ``mm`` converts a frame distance to mm on the scan.
    """

    sim: Similarity
    centre: NDArray[np.float64]
    diag: float

    @classmethod
    def of(cls, tv: NDArray, sim: Similarity, symmetric: bool) -> _Frame:
        diag = float(np.linalg.norm(tv.max(axis=0) - tv.min(axis=0)))
        centre = tv.mean(axis=0) * (np.array([0.0, 1.0, 1.0]) if symmetric else 1.0)
        return cls(sim, centre, diag)

    @property
    def q(self) -> float:
        return 1.0 / self.diag

    def template_in(self, tv: NDArray) -> NDArray:
        return (tv - self.centre) * self.q

    def scan_in(self, points: NDArray) -> NDArray:
        s, r, t = self.sim.scale, self.sim.rotation, self.sim.translation
        return ((points - t) @ r / s - self.centre) * self.q

    def to_scan(self, x: NDArray) -> NDArray:
        s, r, t = self.sim.scale, self.sim.rotation, self.sim.translation
        return s * (x / self.q + self.centre) @ r.T + t

    def mm(self, d: NDArray) -> NDArray:
        return d * self.diag * self.sim.scale


# ====================================================================== the steps
def _prior_start(
    prior: ShapePrior, tvn: NDArray, tf: NDArray, scan_t: SurfaceQuery, lm_t: NDArray | None,
    lm_target: NDArray | None, frame: _Frame, cfg: MorphSettings, cancel: Cancel | None,
) -> tuple[NDArray, PriorFitReport]:
    """The shape prior fitted to the scan (in the frame): the NICP's starting shape."""
    s = frame.sim.scale
    shape, coef, dist, scale, field = fit_prior(
        prior, tvn, tf, scan_t, lm_t, lm_target, cfg.prior_noise_mm * frame.q / s,
        cfg.prior_iterations, cfg.normal_threshold, cancel, s,
        field_stiffness=cfg.prior_field_stiffness, field_bending=cfg.bending_weight,
        field_floor=cfg.prior_field_floor_mm * frame.q / s, field_test_iterations=cfg.prior_field_test_iterations,
        field_tolerance=cfg.prior_field_tolerance,
    )
    field_mm = frame.mm(field)
    report = PriorFitReport(
        coefficients=coef, median_match_distance=tuple(d * frame.diag * s for d in dist), scale=scale,
        n_modes=prior.n_modes, noise_mm=float(cfg.prior_noise_mm), iterations=int(cfg.prior_iterations),
        off_model_rms_mm=float(np.sqrt(np.mean(field_mm ** 2))),
        off_model_max_mm=float(np.max(np.abs(field_mm))),
    )
    return shape, report


def _matches(
    x: NDArray, tf: NDArray, scan_t: SurfaceQuery, cfg: MorphSettings, frame: _Frame
) -> tuple[NDArray, NDArray[np.bool_], NDArray[np.bool_], NDArray[np.bool_]]:
    """Matches of the vertices ``x`` on the scan and which are kept.

    Returns (matches (N, 3), kept (N,) bool, on the scan boundary (N,) bool, normals disagree (N,) bool).
    """
    xn = vertex_normals(x, tf)
    u, idx, un = scan_t.projected(x)
    on_b = scan_t.boundary[idx]
    bad_n = np.sum(xn * un, axis=1) < cfg.normal_threshold
    w = (~on_b) & (~bad_n)
    if cfg.max_match_distance_mm is not None:
        w &= frame.mm(np.linalg.norm(u - x, axis=1)) <= cfg.max_match_distance_mm
    return u, w, on_b, bad_n


def _nicp(
    base: NDArray, tf: NDArray, topology: SymmetricTopology | None, scan_t: SurfaceQuery,
    lm_t: NDArray | None, lm_target: NDArray | None, frame: _Frame, cfg: MorphSettings,
    progress: Progress | None, cancel: Cancel | None, prior: bool = False,
) -> tuple[NDArray, list[int], list[float], list[RejectedMatches]]:
    """Optimal-step NICP from ``base`` (frame): (vertices (N, 3) in the frame, iterations,
    median match distance in mm, and rejections, per stiffness step). ``prior``: ``base`` is
    a shape prior's fit, and ``cfg.prior_stiffness`` is run without landmarks."""
    nt = len(base)
    e = mesh_edges(tf)
    if topology is not None and topology.n_vertices == nt:
        e = np.unique(np.sort(np.concatenate([e, topology.mirror[e]]), axis=1), axis=0)
    param = Parameterisation(base, e, topology if cfg.symmetric else None, cfg.regulariser, cfg.bending_weight)
    p = param.initial()
    x = param.vertices(p)
    iters: list[int] = []
    residuals: list[float] = []
    rejected: list[RejectedMatches] = []
    done = 0
    lm_w = np.zeros(nt)
    schedule = list(zip(cfg.stiffness, cfg.landmark_weights))
    if prior and cfg.prior_stiffness is not None:  # after a prior's fit, which holds the landmarks
        schedule = [(a, 0.0) for a in cfg.prior_stiffness]
    total = max(1, len(schedule) * cfg.max_iter)
    for alpha, beta in schedule:
        solver = param.solver(alpha, cfg.asym_stiffness, cfg.asym_ridge)
        n_it = 0
        for it in range(cfg.max_iter):
            u, w, on_b, bad_n = _matches(x, tf, scan_t, cfg, frame)
            wf = w.astype(float)
            target = u * wf[:, None]
            if lm_t is not None and lm_target is not None and beta > 0:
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
            fraction_progress(progress, 0.05 + 0.9 * done / total, f"stiffness {alpha:g}: iteration {it + 1}")
            check_cancel(cancel, _WHAT)
            if change < cfg.eps:
                break
        done += cfg.max_iter - n_it
        dist = frame.mm(np.linalg.norm(u - x, axis=1))
        iters.append(n_it)
        residuals.append(float(np.median(dist[w])) if w.any() else float("nan"))
        rejected.append(RejectedMatches(boundary=int(on_b.sum()), normal=int((bad_n & ~on_b).sum())))
    return x, iters, residuals, rejected


_P = ParamSpec("_P")
_R = TypeVar("_R")


def _on_one_blas_thread(fn: Callable[_P, _R]) -> Callable[_P, _R]:
    """Run ``fn`` with BLAS limited to one thread: the fit's dense products are small against
    its sparse solves, and two OpenBLAS threads made a prior morph of a 60k-vertex scan 36.7 s
    instead of 19.2 s while the other core was busy (load 4; the same result to the last digit)."""
    @functools.wraps(fn)
    def run(*args: _P.args, **kwargs: _P.kwargs) -> _R:
        with one_blas_thread():
            return fn(*args, **kwargs)
    return run


# ====================================================================== the stage
@_on_one_blas_thread
def morph_template(
    template_vertices: ArrayLike,
    template_faces: ArrayLike,
    topology: SymmetricTopology | None,
    scan_vertices: ArrayLike,
    scan_faces: ArrayLike,
    template_landmarks: ArrayLike | None = None,
    scan_landmarks: ArrayLike | None = None,
    *,
    settings: MorphSettings | None = None,
    shape_prior: ShapePrior | None = None,
    progress: Progress | None = None,
    cancel: Cancel | None = None,
    **overrides: Any,
) -> MorphResult:
    """Morph a template with symmetric topology onto a raw scan (optimal-step NICP).

    Parameters
    ----------
    template_vertices : (N, 3) float
        The template, mm. With ``settings.symmetric`` it must be symmetric about x = 0 with
        ``topology`` (as :func:`make_symmetric_template` returns it).
    template_faces : (F, 3) int
    topology : SymmetricTopology or None
        The template's symmetric topology; needed for symmetric morphing.
    scan_vertices : (V, 3) float
        The raw scan, mm, any frame, topology and resolution.
    scan_faces : (G, 3) int
    template_landmarks : (L,) int, optional
        Template vertex index of each landmark.
    scan_landmarks : (L, 3) float, optional
        The same landmarks on the scan, mm, in the scan's frame (NaN rows are ignored).
        With at least 3 landmarks the initialisation is a similarity (Umeyama) on them;
        otherwise principal axes plus a short ICP.
    settings : MorphSettings, optional
        Schedule, rejection and regularisation settings (units and meaning there); default
        ``MorphSettings()``, the measured defaults.
    shape_prior : ShapePrior, optional
        A statistical shape model in the template's correspondence (for example
        ``ShapePrior.from_model(load_model("model.npz"))``). It is fitted to the scan first
        (after the similarity initialisation) and the NICP then starts from, and regularises
        towards, that fitted shape instead of the bare template: the model says where points
        lie along smooth regions (the cranium) that the geometry leaves free. The fit includes a
        smooth off-model field along the normals (``prior_field_stiffness``) for the shape the
        model cannot express, and the NICP after it runs ``prior_stiffness`` without the
        landmark term.
    progress : callable(done, total, text), optional
        :mod:`symfactor_core.progress` protocol, in :data:`~symfactor_core.progress.STEPS`
        units; called after every iteration.
    cancel : callable() -> bool, optional
        Polled after every iteration; when it returns True, :class:`Cancelled` is raised.
    **overrides
        Individual :class:`MorphSettings` fields (``stiffness=...``, ``max_iter=...``) applied
        on top of ``settings``, as in ``settings.replace(**overrides)``.

    Returns
    -------
    MorphResult
        The morphed template (scan frame, mm), its distance to the scan (mm) and a
        :class:`MorphReport`.

    Raises
    ------
    MeshInputError
        If an array is not a mesh, a setting is out of range, or the scan is not within
        :data:`MAX_SCALE_RATIO` of the template's size.
    LandmarkError
        If the landmark arrays do not match or name vertices outside the template.
    TopologyError
        If symmetric morphing is asked for and the topology is missing or does not fit the template.
    TypeError
        For an override that is not a setting.
    Cancelled
        If ``cancel()`` returned True.
    """
    t_start = time.perf_counter()
    cfg = _resolve_settings(settings, overrides)
    tv, tf = check_mesh(template_vertices, template_faces, "template", min_vertices=3)
    sv, sf = check_mesh(scan_vertices, scan_faces, "scan", min_vertices=3)
    _check_topology(tv, topology, cfg.symmetric)
    _check_prior(shape_prior, len(tv))
    lm_t, lm_s = _check_landmarks(template_landmarks, scan_landmarks, len(tv))

    fraction_progress(progress, 0.0, "initialising")
    scan = SurfaceQuery(sv, sf)
    sim, init = _initial_similarity(tv, tf, scan, lm_t, lm_s)
    check_cancel(cancel, _WHAT)
    _check_scale(sim.scale)

    frame = _Frame.of(tv, sim, cfg.symmetric)
    tvn = frame.template_in(tv)
    scan_t = scan.transformed(frame.scan_in(sv))
    lm_target = None if lm_s is None else frame.scan_in(lm_s)
    base, prior_report = tvn, None
    if shape_prior is not None:
        fraction_progress(progress, 0.02, "fitting the shape model")
        base, prior_report = _prior_start(shape_prior, tvn, tf, scan_t, lm_t, lm_target, frame, cfg, cancel)

    x, iters, residuals, rejected = _nicp(base, tf, topology, scan_t, lm_t, lm_target, frame, cfg, progress, cancel,
                                          prior=shape_prior is not None)
    out = frame.to_scan(x)
    fraction_progress(progress, 0.97, "measuring residuals")
    _, residual, _ = scan.closest(out)
    lm_err = None
    if lm_t is not None:
        lm_err = float(np.sqrt(np.mean(np.sum((out[lm_t] - lm_s) ** 2, axis=1))))
    report = MorphReport(
        initialisation=init, similarity=sim, iterations=tuple(iters), residuals=tuple(residuals),
        rejected=tuple(rejected), landmark_error_mm=lm_err, median_residual_mm=float(np.median(residual)),
        template_boundary_vertices=int(mesh_boundary_vertices(tf, len(tv)).sum()),
        seconds=time.perf_counter() - t_start, settings=cfg, shape_prior=prior_report,
    )
    fraction_progress(progress, 1.0, "done")
    return MorphResult(vertices=out, residual=residual, report=report)
