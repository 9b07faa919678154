"""A statistical shape model as a prior of template morphing (§5.1): :class:`ShapePrior`, :func:`fit_prior`.

With a shape prior the model is first fitted to the scan, MAP with its N(0, I) prior on the
coefficients, by Gauss-Newton on the coefficients and a rigid motion with *point-to-plane*
matches, plus a smooth off-model field along the normals for what the model cannot express;
the NICP then starts from, and regularises towards, that fit (see
:mod:`symfactor_core.correspondence.nicp` for the measurements).

Never imports Qt, VTK or pyvista.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, cast

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray
from scipy.linalg import cho_factor, cho_solve

from ..errors import MeshInputError
from ..geometry import similarity_fit, vertex_normals
from ..progress import Cancel, check_cancel
from .solver import PatternFactor, bending_matrix, pcg
from .surface import SurfaceQuery, mesh_edges

if TYPE_CHECKING:
    from ..model import PCAModel, SymmetryFactoredModel

__all__ = ["ShapePrior", "fit_prior", "FIELD_START"]

#: The first iteration of a shape prior's fit with the off-model field (at most a third of the
#: iterations): the model alone places the head in the iterations before.
FIELD_START = 3
#: Weight of the off-model field's floor (relative to one vertex's match): a field height ``h``
#: costs ``FLOOR_WEIGHT * floor^2 * log(1 + (h / floor)^2)``, so heights well below the floor
#: pay as a ridge of this weight and heights well above it are almost free.
FLOOR_WEIGHT = 1.0
#: Iterations with the floor after which its test decides (the floor's fit goes on to the end
#: of the fit if kept; if not, the free field's fit goes on from where the test started).
FLOOR_DECIDE = 3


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
    def from_model(cls, model: PCAModel | SymmetryFactoredModel, n_sym: int | None = None,
                   n_asym: int | None = None) -> ShapePrior:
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
            sf = cast("SymmetryFactoredModel", model)  # only the factored model has n_sym_
            var = np.asarray(sf.variance_, dtype=np.float64)
            ks, ka = int(sf.n_sym_), int(sf.n_asym_)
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


def fit_prior(
    prior: ShapePrior, tvn: NDArray, tf: NDArray, scan_t: SurfaceQuery,
    lm_t: NDArray | None, lm_target: NDArray | None, noise: float, n_iter: int,
    normal_threshold: float, cancel: Cancel | None, scan_scale: float, max_points: int = 4000,
    field_stiffness: float = 0.0, field_bending: float = 1.0, field_start: int | None = None,
    field_floor: float = 0.0, field_test_iterations: int = 0, field_tolerance: float = 0.05,
) -> tuple[NDArray[np.float64], NDArray[np.float64], list[float], float, NDArray[np.float64]]:
    """MAP fit of the prior to the scan in the normalised template frame, with an off-model field.

    Gauss-Newton on the coefficients ``b`` and a rigid motion together: point-to-plane
    matches (nearest scan point, boundary and normal rejection; the scan's normal there)
    and point-to-point landmarks, with the N(0, I) prior on ``b`` weighted by ``noise^2``.
    Point-to-plane matters: a point-to-point match also holds a vertex where it is along
    the surface, so the fit would keep the template's sliding instead of letting the prior
    decide it. ``scan_scale`` is the initial similarity's scale, by which the frame shrinks
    the scan: a model in mm (not ``scale_free``) is shrunk by it too. Without the field the
    matches are taken at ``max_points`` evenly spread vertices (the linear model has far fewer
    unknowns than that); with it, at every vertex.

    With ``field_stiffness > 0`` the shape is ``model(b) + h n``: from iteration
    ``field_start`` on, each iteration solves for the coefficients, the rigid motion and a
    smooth scalar field ``h`` along the model's normals *together* (:class:`_OffModelField`,
    point-to-plane, bending weight ``field_stiffness^2 * field_bending`` as the NICP's). The
    field takes up the shape the model cannot express (a deformity, a head unlike the training
    data), so that shape no longer drags the coefficients, which would slide the vertices along
    the surface; and because it moves vertices only along the normal, where a vertex lies along
    the surface is still the model's decision. Solved jointly, not by alternating between the
    field and the model: on a head 5 mm off the model (``bench/bench_asymmetry.py``) the
    alternation was 1.22 mm median from the truth after 30 iterations (0.93 mm after 150), the
    joint solve 0.81 mm after 30 (BENCHMARKS.md, docs/correspondence.md).

    The free field has a price on a head the model *can* express: smooth shape costs the field
    almost nothing (its regulariser is bending), so it takes over part of the model's job, the
    coefficients shrink, and what they decide, where vertices lie along the surface, is lost.
    With ``field_floor > 0`` the fit therefore tests, per scan, whether the head needs the free
    field (an empirical-Bayes choice between two priors on the field, made by the data alone):
    the last ``field_test_iterations`` iterations start from the free field's fit and add a
    floor, a robust (Cauchy) penalty ``FLOOR_WEIGHT * floor^2 * log(1 + (h / floor)^2)``
    solved by reweighting, under which heights well below ``floor`` are the model's job and
    heights well above it (a deformity) stay almost free. The floor's fit is kept when it
    matches the scan as well (RMS point-to-plane residual at most ``1 + field_tolerance``
    times the free field's), decided after ``FLOOR_DECIDE`` of those iterations; otherwise the
    head is off the model everywhere, the model would slide to explain it, and the free
    field's fit goes on from where the test started (``FLOOR_DECIDE`` iterations more in all).
    On scan 0 of each of the bench's conditions the ratio was 1.007 / 1.021 after 2 floor
    iterations and 1.005 / 1.017 after 6 for a head in the model's range / with a 10 mm
    one-sided flattening, and 1.12-1.26 after 2 and 1.19-1.39 after 6-8 for heads 2, 5 and
    10 mm off the model; on all 15 of the bench's scans the test kept the floor on the 6
    heads of the first kind and not on the 9 of the second (BENCHMARKS.md).

    Parameters
    ----------
    prior : ShapePrior
    tvn : (N, 3) float
        The template in the normalised frame (unit bounding-box diagonal).
    tf : (F, 3) int
        The template's faces.
    scan_t : SurfaceQuery
        The scan in the same frame.
    lm_t : (L,) int or None
        Template landmark vertices.
    lm_target : (L, 3) float or None
        The scan landmarks in the frame.
    noise : float
        SD of the scan's deviation from the model, in frame units.
    n_iter : int
    normal_threshold : float
        Cosine below which a match is rejected.
    cancel : callable() -> bool, optional
    scan_scale : float
        The initial similarity's scale.
    max_points : int
    field_stiffness : float
        Stiffness of the off-model field (as a NICP stiffness, frame units); 0 turns it off.
    field_bending : float
        Bending weight ``c`` of the field's regulariser.
    field_start : int, optional
        First iteration with the field (the model alone places the head first); default
        ``min(FIELD_START, n_iter // 3)``.
    field_floor : float
        The field's floor (frame units); 0 turns the floor's test off.
    field_test_iterations : int
        Iterations of the floor's test, the last of the ``n_iter``; fewer if the free field
        would otherwise have fewer than ``FLOOR_DECIDE`` iterations first (none if no
        iteration is left).
    field_tolerance : float
        Relative increase of the RMS point-to-plane residual that the floor's fit may cost
        and still be kept.

    Returns
    -------
    shape : (N, 3) float64
        The fitted shape in the frame of ``tvn``.
    coefficients : (k,) float64
        In SD.
    median_match_distance : list of float
        After each iteration, frame units (point-to-plane); with a floor's test that was not
        kept, its iterations too.
    scale : float
        The fit's scale (1 unless the prior is ``scale_free``).
    field : (N,) float64
        The off-model field ``h`` along the normals, frame units (zeros with it off).

    Raises
    ------
    Cancelled
        If ``cancel()`` returned True.
    """
    s0, r0, t0 = similarity_fit(prior.mean, tvn)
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
    field = _OffModelField(tf, n, field_stiffness, field_bending) if field_stiffness > 0 else None
    # without a field the linear model has far fewer unknowns than vertices: a sample will do;
    # the field has one unknown per vertex and needs every vertex's match
    sub = np.arange(n) if field is not None else np.unique(
        np.linspace(0, n - 1, min(n, int(max_points))).astype(np.int64))
    # each coordinate of the modes as a contiguous (n_sub, k) block: the point-to-plane columns
    # are then three scaled sums (the same numbers, to 1e-10 mm on a bench scan; 28 ms against an
    # einsum's 65 ms for 357 modes at 11,248 vertices, at load 2)
    basis_xyz = [np.ascontiguousarray(basis[:, sub, c].T) for c in range(3)]
    # the landmarks weigh as much as 1 % of max_points matches (with every vertex matched, for the
    # field, that is less of the matches: 1.5 mm landmark noise then pulls the fit less)
    lw = 0.0 if lm_t is None else 0.01 * min(n, int(max_points)) / len(lm_t)
    reg = np.zeros(k + nx)
    reg[:k] = noise**2
    res = []
    h = np.zeros(n)  # the off-model field: a smooth displacement along the normals (frame units)
    if field_start is None:  # the model alone places the head first
        field_start = min(FIELD_START, n_iter // 3)
    hn = np.zeros((n, 3))
    # the floor's test: the last field_test_iterations iterations hold the field to its floor
    # (heights below it are the model's job); kept only if the scan is matched as well, which is
    # decided after FLOOR_DECIDE of them
    # (the free field has at least FLOOR_DECIDE iterations of its own first: a short fit, such as
    # the viewer's 10 iterations, gets a shorter test)
    test_from = max(n_iter - int(field_test_iterations), field_start + FLOOR_DECIDE)
    if field is None or field_floor <= 0 or field_test_iterations <= 0 or test_from >= n_iter:
        test_from = -1
    decide = test_from + min(FLOOR_DECIDE, n_iter - test_from) if test_from >= 0 else -1
    saved: tuple | None = None
    it, total = 0, n_iter
    while it < total:
        shape = mean + np.tensordot(b, basis, axes=1)
        x0 = sc * shape @ rot.T + tr
        n0 = vertex_normals(x0, tf) if field is not None and it >= field_start else None
        if n0 is not None:
            hn = h[:, None] * n0
        x = x0 + hn
        xn = vertex_normals(x, tf)[sub]
        xs = x[sub]
        u, idx, un = scan_t.projected(xs)
        w = ((~scan_t.boundary[idx]) & (np.sum(xn * un, axis=1) >= normal_threshold)).astype(float)
        nb = sc * un @ rot  # scan normals in the prior's frame (times the scale)
        # point-to-plane rows: n . (sc rot (mean + B b) + tr + omega x x + tau [+ ds x] [+ h n] - u)
        cols_b = basis_xyz[0] * nb[:, :1] + basis_xyz[1] * nb[:, 1:2] + basis_xyz[2] * nb[:, 2:]  # (n_sub, k)
        extra = [np.sum(un * xs, axis=1)[:, None]] if prior.scale_free else []
        rows = np.hstack([cols_b, np.cross(xs, un), un] + extra)  # (n_sub, k + nx)
        # the field's term h n is an unknown of the joint solve (and zero before it starts)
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
            lrhs = (lm_target - (sc * mean[lm_t] @ rot.T + tr + hn[lm_t])).reshape(-1)
            a += lw * lrows.T @ lrows
            g += lw * lrows.T @ lrhs
        a += np.diag(reg) + 1e-12 * np.eye(k + nx)
        if it == test_from:  # the free field's fit, and how well it matches the scan
            saved = (b, rot, tr, sc, h, _rms(un, u, xs, w), it)
        if it == decide and saved is not None and field is not None:
            ratio = _rms(un, u, xs, w) / saved[5]
            saved_now, saved = saved, None
            if not ratio <= 1.0 + field_tolerance:  # off the model: the free field's fit goes on
                b, rot, tr, sc, h = saved_now[:5]
                field.floor(None)
                test_from, total = -1, total + (decide - saved_now[6])
                continue
        if test_from >= 0 and it >= test_from and field is not None:
            field.floor(FLOOR_WEIGHT / (1.0 + (h / field_floor) ** 2))
        if field is not None and n0 is not None:  # the field is on
            sol, h = field.solve_joint(a, g, rows, w, np.sum(un * n0, axis=1), rhs, h)
        else:
            sol = np.linalg.solve(a, g)
        b = sol[:k]
        dr = _rodrigues(sol[k:k + 3])
        ds = 1.0 + sol[k + 6] if prior.scale_free else 1.0
        rot, tr, sc = dr @ rot, ds * (dr @ tr) + sol[k + 3:k + 6], sc * ds
        res.append(float(np.median(np.abs(np.sum(un * (u - xs), axis=1))[w > 0])) if w.any() else float("nan"))
        check_cancel(cancel, "template morphing")
        it += 1
    x0 = _shape(mean, basis, b, rot, tr, sc, h if field is not None and n_iter > field_start else None, tf)
    if saved is not None:  # the floor's test: keep the held field only if it matches the scan as well
        u, idx, un = scan_t.projected(x0)
        xn = vertex_normals(x0, tf)
        w = ((~scan_t.boundary[idx]) & (np.sum(xn * un, axis=1) >= normal_threshold)).astype(float)
        rms_floor, rms_free = _rms(un, u, x0, w), saved[5]
        if not rms_floor <= (1.0 + field_tolerance) * rms_free:
            b, rot, tr, sc, h = saved[:5]
            x0 = _shape(mean, basis, b, rot, tr, sc, h, tf)
    return x0, b, res, float(sc), h


def _rms(un: NDArray, u: NDArray, x: NDArray, w: NDArray) -> float:
    """RMS point-to-plane distance of the kept matches (``w > 0``), frame units."""
    d = np.sum(un * (u - x), axis=1)[w > 0]
    return float(np.sqrt(np.mean(d ** 2))) if d.size else float("inf")


def _shape(mean: NDArray, basis: NDArray, b: NDArray, rot: NDArray, tr: NDArray, sc: float,
           h: NDArray | None, tf: NDArray) -> NDArray[np.float64]:
    """The fitted shape ``sc rot (mean + B b) + tr [+ h n]`` (N, 3) in the frame."""
    x0 = sc * (mean + np.tensordot(b, basis, axes=1)) @ rot.T + tr
    if h is not None:
        x0 = x0 + h[:, None] * vertex_normals(x0, tf)
    return x0


class _OffModelField:
    """A smooth scalar field ``h`` along the normals of the fitted model: what it cannot express.

    Solved *jointly* with the model's coefficients and the rigid motion (see
    :meth:`solve_joint`): ``min sum_i w_i (rows_i y + c_i h_i - r_i)^2 + y^T D_y y +
    alpha^2 c ||L h||^2 + eps ||h||^2`` (``rows_i y`` the point-to-plane residual's model and
    rigid part, ``c_i = n'_i . n_i`` with ``n'_i`` the scan normal at the match and ``n_i`` the
    model's normal, ``L`` the uniform Laplacian of the template's edges): point-to-plane, so the
    field moves the surface only along its normal and where a vertex lies *along* the surface is
    the model's decision.
    """

    def __init__(self, tf: NDArray, n: int, stiffness: float, bending: float) -> None:
        self.smooth = (bending_matrix(mesh_edges(tf), n, stiffness ** 2 * bending) + 1e-6 * sp.identity(n)).tocsr()
        self.reg = self.smooth
        self._factor = PatternFactor()  # the pattern of reg + diag is the same every iteration

    def floor(self, weights: NDArray | None) -> None:
        """Add a ridge of per-vertex ``weights`` (N,) to the smoothness (replacing any before; None: none)."""
        self.reg = self.smooth if weights is None else (self.smooth + sp.diags(weights)).tocsr()

    def solve_joint(self, a: NDArray, g: NDArray, rows: NDArray, w: NDArray, c: NDArray, r: NDArray,
                    h: NDArray) -> tuple[NDArray, NDArray]:
        """The model's and rigid unknowns ``y`` and the field ``h`` (N,), jointly.

        ``a`` (m, m) and ``g`` (m,) are the normal equations of ``y`` alone (matches, landmarks
        and prior), ``rows`` (N, m), ``w``, ``c`` and ``r`` (N,) the point-to-plane rows, weights,
        normal cosines and right-hand sides of every vertex, ``h`` the previous field (the
        starting point). The field's equations are ``D h + B y = C W r`` with
        ``D = C W C + reg`` (sparse, N x N) and ``B = C W rows``; eliminating the m dense unknowns
        leaves the Schur complement ``(D - B a^-1 B^T) h = C W r - B a^-1 g``, solved by conjugate
        gradients preconditioned with a factorisation of ``D``, made again at every iteration:
        keeping the first one (only the diagonal changes) needed 23 CG steps an iteration against
        6, and cost more in all (one 60k-vertex scan 5 mm off the model: 7.3 s against 5.2 s in
        the field's solves, median 0.81 against 0.80 mm). Alternating between the field and the model
        instead (each solved with the other held) converged slowly, because both explain smooth
        shape: after 30 iterations a head 5 mm off the model was still 1.2 mm median from the
        truth, and after 150, 0.93 mm.
        """
        cw = c * w
        bmat = rows * cw[:, None]  # (N, m)
        dmat = (self.reg + sp.diags(cw * c)).tocsr()
        solve = self._factor.factor(dmat)  # every iteration: the weights and cosines change with the shape
        cf = cho_factor(a)
        rhs = cw * r - bmat @ cho_solve(cf, g)

        def schur(v: NDArray) -> NDArray:
            return dmat @ v - bmat @ cho_solve(cf, bmat.T @ v)

        h_new = pcg(schur, rhs[:, None], h[:, None], solve, 1e-3, max_iter=60)[:, 0]
        y = cho_solve(cf, g - bmat.T @ h_new)
        return y, h_new
