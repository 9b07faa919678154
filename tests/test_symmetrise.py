"""Ground-truth tests of symmetrisation (§5.3, eq. 4-5) and the cotangent Laplacian."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from symfactor_core import symmetrise as symmod
from symfactor_core.errors import Cancelled, MeshInputError
from symfactor_core.laplacian import cotangent_laplacian
from symfactor_core.symmetrise import Symmetriser, symmetrise
from symfactor_core.topology import SymmetricTopology

EXACT_MM = 1e-9  # output symmetry
UNCHANGED_MM = 1e-5  # a symmetric input comes back unchanged (normal equations, cond ~1e9)


# ------------------------------------------------------------------ small synthetic meshes
def _grid(nx: int = 3, ny: int = 6, gap: float | None = None):
    """Symmetric bent grid, columns x = -nx..nx (or two mirrored patches if ``gap``).

    Quads are split with mirrored diagonals, so the triangulation is symmetric too.
    Returns vertices (N, 3), faces (F, 3), topology.
    """
    xs = np.arange(-nx, nx + 1) if gap is None else np.r_[-np.arange(nx, 0, -1) - gap, np.arange(1, nx + 1) + gap]
    cols = len(xs)
    idx = np.arange(cols * ny).reshape(ny, cols)
    X, Y = np.meshgrid(xs.astype(float), np.arange(ny, dtype=float))
    Z = 0.15 * X**2 + 0.1 * (Y - 2) ** 2 + 0.05 * X**2 * Y
    v = np.c_[X.ravel(), Y.ravel(), Z.ravel()] * 10.0  # mm
    faces = []
    for j in range(ny - 1):
        for i in range(cols - 1):
            if gap is not None and xs[i] < 0 < xs[i + 1]:
                continue  # two separate components
            a, b, c, d = idx[j, i], idx[j, i + 1], idx[j + 1, i], idx[j + 1, i + 1]
            if xs[i] < 0:
                faces += [[a, b, d], [a, d, c]]
            else:
                faces += [[a, b, c], [b, d, c]]
    f = np.array(faces, dtype=np.int64)
    mirror = idx[:, ::-1].ravel()
    top = SymmetricTopology.from_mirror(mirror, v)
    return v, f, top


@pytest.fixture(scope="module")
def grid():
    return _grid()


@pytest.fixture(scope="module")
def ict_subject(ict_npz, ict_topology):
    """(symmetric S, asymmetric subject X = S + antisymmetric A), both aligned to x = 0."""
    rng = np.random.default_rng(11)
    modes = ict_npz["identity_modes"].astype(np.float64)
    raw = ict_npz["vertices"] + np.tensordot(rng.standard_normal(100), modes, 1)
    S = ict_topology.symmetric_part(raw)
    return S, S + ict_topology.asymmetric_part(raw)


def _noisy(v, top, rng, scale=2.0):
    """Add a random (asymmetric) displacement of ``scale`` mm per coordinate."""
    d = rng.normal(scale=scale, size=v.shape)
    return v + d


def _objective(top, L, out, v, w=0.0):
    d = out - v
    return float(np.sum((L @ d) ** 2) + w * np.sum(d**2))


# ------------------------------------------------------------------ cotangent Laplacian
def test_cotangent_laplacian_right_triangle_values():
    v = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    L = cotangent_laplacian(v, [[0, 1, 2]]).toarray()
    # angle 90 deg at v0 (cot 0) opposite edge (1,2); 45 deg at v1 and v2 (cot 1)
    expected = np.array([[1.0, -0.5, -0.5], [-0.5, 0.5, 0.0], [-0.5, 0.0, 0.5]])
    assert np.allclose(L, expected, atol=1e-15)


def test_cotangent_laplacian_properties(grid, ict_npz, ict_faces):
    v, f, _ = grid
    L = cotangent_laplacian(v, f)
    assert isinstance(L, sp.csr_matrix) and L.shape == (len(v), len(v))
    assert np.abs(L @ np.ones(len(v))).max() < 1e-12
    assert abs(L - L.T).max() < 1e-12
    assert np.linalg.eigvalsh(L.toarray()).min() > -1e-10  # PSD with L = D - W
    # linear precision: on a planar mesh L annihilates linear functions at interior vertices
    flat = v.copy()
    flat[:, 2] = 0.0
    Lf = cotangent_laplacian(flat, f)
    interior = np.flatnonzero((np.abs(flat[:, 0]) < 25) & (flat[:, 1] > 5) & (flat[:, 1] < 45))
    assert interior.size > 0
    lin = 0.3 * flat[:, 0] - 1.7 * flat[:, 1] + 4.0
    assert np.abs((Lf @ lin)[interior]).max() < 1e-10
    Li = cotangent_laplacian(ict_npz["vertices"], ict_faces)
    assert np.abs(Li @ np.ones(Li.shape[0])).max() < 1e-9


def test_cotangent_laplacian_rejects_bad_meshes(grid):
    v, f, _ = grid
    bad = v.copy()
    bad[f[4, 2]] = 0.5 * (bad[f[4, 0]] + bad[f[4, 1]])  # collapse a triangle onto an edge
    with pytest.raises(MeshInputError, match="degenerate"):
        cotangent_laplacian(bad, f)
    with pytest.raises(MeshInputError, match="quads"):
        cotangent_laplacian(v, np.c_[f, f[:, :1]])
    with pytest.raises(MeshInputError, match="outside"):
        cotangent_laplacian(v, f + len(v))
    with pytest.raises(MeshInputError):
        cotangent_laplacian(v[:, :2], f)


# ------------------------------------------------------------------ Euclidean
def test_euclidean_is_exact_left_right_average(ict_subject, ict_topology, rng):
    S, X = ict_subject
    out = symmetrise(X, ict_topology)
    assert np.abs(out - S).max() < 1e-9
    stack = np.stack([X, X + rng.normal(size=X.shape)])
    many = Symmetriser(ict_topology).symmetrise_many(stack)
    assert np.abs(many - ict_topology.symmetric_part(stack)).max() < 1e-12
    assert np.all(many[:, ict_topology.midline, 0] == 0.0)
    assert ict_topology.is_symmetric(many[1], EXACT_MM)
    assert np.allclose(many[1].mean(0)[1:], stack[1].mean(0)[1:])  # same y, z centroid


# ------------------------------------------------------------------ Laplacian / regularised, ict
@pytest.mark.parametrize("method", ["laplacian", "regularised"])
def test_symmetric_mesh_is_unchanged(method, ict_subject, ict_topology, ict_faces):
    S, _ = ict_subject
    moved = S + [0.0, 12.0, -7.0]  # any y, z position
    out = symmetrise(moved, ict_topology, method, faces=ict_faces)
    assert np.abs(out - moved).max() < UNCHANGED_MM
    assert np.all(out[ict_topology.midline, 0] == 0.0)


@pytest.mark.parametrize("method", ["laplacian", "regularised"])
def test_output_exactly_symmetric_and_optimal(method, ict_subject, ict_topology, ict_faces):
    S, X = ict_subject
    top = ict_topology
    s = Symmetriser(top, method, faces=ict_faces)
    out = s.symmetrise(X)
    assert top.is_symmetric(out, EXACT_MM)
    assert np.all(out[top.midline, 0] == 0.0)
    assert np.abs(out.mean(0)[1:] - X.mean(0)[1:]).max() < 1e-9  # y, z centroid convention
    L = cotangent_laplacian(X, ict_faces)
    w = s.weight if method == "regularised" else 0.0
    f_out = _objective(top, L, out, X, w)
    # no symmetric mesh does better: the Euclidean average and random symmetric perturbations
    assert f_out < _objective(top, L, S, X, w)
    rng = np.random.default_rng(0)
    for _ in range(3):
        pert = top.symmetric_part(rng.normal(scale=0.05, size=X.shape))
        assert _objective(top, L, out + pert, X, w) > f_out


def test_regularised_drift_between_euclidean_and_laplacian(ict_subject, ict_topology, ict_faces):
    S, X = ict_subject
    rms = lambda d: float(np.sqrt(np.mean(np.sum(d**2, axis=1))))  # noqa: E731
    lap = symmetrise(X, ict_topology, "laplacian", faces=ict_faces)
    reg = symmetrise(X, ict_topology, "regularised", faces=ict_faces)
    e, r, l_ = rms(S - X), rms(reg - X), rms(lap - X)
    assert e <= r < l_
    assert r < 1.1 * e  # the default weight keeps the result within 10% of the average's drift


def test_per_mesh_equals_template_on_the_template(ict_subject, ict_topology, ict_faces):
    _, X = ict_subject
    for method in ("laplacian", "regularised"):
        a = Symmetriser(ict_topology, method, faces=ict_faces).symmetrise(X)
        t = Symmetriser(ict_topology, method, faces=ict_faces, laplacian="template", template=X)
        b = t.symmetrise(X)
        assert np.abs(a - b).max() < 1e-6
        # batch solve of the template path equals one-by-one
        Y = X + np.random.default_rng(1).normal(scale=0.5, size=X.shape)
        many = t.symmetrise_many(np.stack([X, Y]))
        assert np.abs(many[0] - b).max() < 1e-9
        assert np.abs(many[1] - t.symmetrise(Y)).max() < 1e-9


@pytest.mark.skipif(not symmod.HAVE_CHOLMOD, reason="scikit-sparse not installed")
def test_cholmod_and_scipy_backends_agree(ict_subject, ict_topology, ict_faces):
    _, X = ict_subject
    a = Symmetriser(ict_topology, "laplacian", faces=ict_faces, backend="cholmod").symmetrise(X)
    b = Symmetriser(ict_topology, "laplacian", faces=ict_faces, backend="scipy").symmetrise(X)
    assert np.abs(a - b).max() < 1e-5


# ------------------------------------------------------------------ literal eq. (4)-(5)
def test_literal_eq4_lsqr_matches_fast_solver(grid):
    v, f, top = grid
    X = _noisy(v, top, np.random.default_rng(2), scale=1.5)
    ours = symmetrise(X, top, "laplacian", faces=f)
    lit, _ = symmod._symmetrise_literal(X, top, f)
    assert top.is_symmetric(lit, 1e-9)
    # paper convention: sum of reduced y, z = 0; ours: y, z centroid of the input
    shift = (ours - lit).mean(0)
    assert abs(shift[0]) < 1e-9
    assert np.abs(ours - (lit + shift)).max() < 1e-6


def test_printed_index_formula_is_not_vec_LX(grid):
    """M_ij = L_{ceil(i/3), (j-1 mod N)+1} as printed does not give vec(LX) = M vec(X);
    kron(L, I3) does (for the vertex-interleaved vec of §4)."""
    v, f, _ = grid
    L = cotangent_laplacian(v, f)
    X = np.random.default_rng(3).normal(size=v.shape)
    good = symmod._paper_M(L)
    printed = symmod._paper_M(L, literal_index_formula=True)
    assert np.allclose(good @ X.ravel(), (L @ X).ravel())
    assert not np.allclose(printed @ X.ravel(), (L @ X).ravel())


def test_two_mirrored_components_null_space(ict_topology):
    """Left and right patches not joined (no midline): L T has an x null vector (the patches
    moving apart) and a y, z one; both resolved by closeness to the input."""
    v, f, top = _grid(nx=3, ny=5, gap=0.5)
    assert top.n_midline == 0
    s = Symmetriser(top, "laplacian", faces=f)
    assert s.n_components_ == 2 and len(s._null_x) == 1
    sym = v + [0.0, 3.0, 4.0]
    assert np.abs(s.symmetrise(sym) - sym).max() < UNCHANGED_MM
    X = v + np.random.default_rng(4).normal(scale=1.0, size=v.shape)
    out = s.symmetrise(X)
    assert top.is_symmetric(out, EXACT_MM) and np.all(np.isfinite(out))
    _, _, image = s._null_x[0]
    assert abs(image @ (X[:, 0] - out[:, 0])) < 1e-9  # no x shift of the pair brings it closer
    assert np.abs((X - out).mean(0)[1:]).max() < 1e-9


# ------------------------------------------------------------------ API behaviour
def test_progress_and_cancel(grid):
    v, f, top = grid
    stack = np.stack([v + [0.0, i, -i] for i in range(5)])  # symmetric meshes
    calls = []
    s = Symmetriser(top, "regularised", faces=f)
    out = s.symmetrise_many(stack, progress=lambda i, n: calls.append((i, n)))
    assert calls == [(i, 5) for i in range(1, 6)]
    assert np.abs(out - stack).max() < UNCHANGED_MM
    polls = []

    def cancel():
        polls.append(1)
        return len(polls) > 2

    with pytest.raises(Cancelled, match="2 of 5"):
        s.symmetrise_many(stack, cancel=cancel)
    with pytest.raises(Cancelled):
        Symmetriser(top).symmetrise_many(stack, cancel=lambda: True)
    # the shared protocol's three-argument callback works too
    calls.clear()
    s.symmetrise_many(stack, progress=lambda d, t, text="": calls.append((d, t, text)))
    assert calls == [(i, 5, "") for i in range(1, 6)]


def test_faces_as_whole_number_floats_are_accepted(grid):
    """One mesh check (symfactor_core.geometry): float faces of whole numbers work as int faces."""
    v, f, top = grid
    X = _noisy(v, top, np.random.default_rng(8))
    np.testing.assert_array_equal(symmetrise(X, top, "laplacian", faces=f.astype(float)),
                                  symmetrise(X, top, "laplacian", faces=f))
    with pytest.raises(MeshInputError, match="whole numbers"):
        Symmetriser(top, "laplacian", faces=f + 0.5)


def test_bad_input_raises_mesh_input_error(grid, ict_topology):
    v, f, top = grid
    s = Symmetriser(top, "laplacian", faces=f)
    with pytest.raises(MeshInputError, match="vertices"):
        s.symmetrise(v[:-1])
    with pytest.raises(MeshInputError):
        s.symmetrise(v[:, :2])
    with pytest.raises(MeshInputError, match="symmetrise_many"):
        s.symmetrise(np.stack([v, v]))
    with pytest.raises(MeshInputError):
        s.symmetrise_many(v)
    with pytest.raises(MeshInputError, match="non-finite"):
        s.symmetrise(np.where(np.arange(len(v))[:, None] == 3, np.inf, v))
    with pytest.raises(MeshInputError, match="faces"):
        Symmetriser(top, "laplacian")
    with pytest.raises(MeshInputError, match="unknown"):
        Symmetriser(top, "bending", faces=f)
    with pytest.raises(MeshInputError, match="positive"):
        Symmetriser(top, "regularised", faces=f, weight=-1)
    with pytest.raises(MeshInputError, match="template"):
        Symmetriser(top, "laplacian", faces=f, laplacian="template")
    bad = v.copy()
    bad[f[0, 1]] = bad[f[0, 0]]
    with pytest.raises(MeshInputError, match="degenerate"):
        s.symmetrise(bad)


def test_inputs_not_mutated(grid):
    v, f, top = grid
    X = _noisy(v, top, np.random.default_rng(5))
    X.setflags(write=False)
    for method in ("euclidean", "laplacian", "regularised"):
        out = symmetrise(X, top, method, faces=f)
        assert out.dtype == np.float64 and out is not X
    stack = np.stack([X, X]).astype(np.float32)
    stack.setflags(write=False)
    assert symmetrise(stack, top, "laplacian", faces=f).shape == stack.shape


@pytest.mark.parametrize("method", ["laplacian", "regularised"])
def test_unreferenced_vertices_get_the_left_right_average(method, grid):
    """A pair in no face is its own component: the null-space step makes it the average."""
    v, f, top = grid
    pair = {0, int(top.mirror[0])}
    f2 = f[[not (set(tri) & pair) for tri in f.tolist()]]
    X = v + np.random.default_rng(6).normal(size=v.shape)
    out = symmetrise(X, top, method, faces=f2)
    assert top.is_symmetric(out, EXACT_MM)
    assert np.allclose(out[0], top.symmetric_part(X)[0], atol=1e-9)


# ------------------------------------------------------------------ worker processes (n_jobs)
@pytest.fixture()
def small_pool(monkeypatch):
    """Pool from 2 meshes a worker, 2 meshes a task, so a few ict_head meshes use the pool."""
    monkeypatch.setattr(symmod, "POOL_MIN_MESHES", 2)
    monkeypatch.setattr(symmod, "POOL_CHUNK", 2)


def _posed_stack(ict_subject, ict_topology, k: int) -> np.ndarray:
    rng = np.random.default_rng(5)
    return np.stack([_noisy(ict_subject[1], ict_topology, rng, scale=0.5) for _ in range(k)])


@pytest.mark.parametrize("method", ["laplacian", "regularised"])
def test_worker_processes_give_the_same_meshes_bit_for_bit(method, small_pool, ict_subject, ict_topology,
                                                           ict_faces):
    stack = _posed_stack(ict_subject, ict_topology, 7)
    s = Symmetriser(ict_topology, method, faces=ict_faces)
    calls: list[int] = []
    pooled = s.symmetrise_many(stack, n_jobs=2, progress=lambda d, n: calls.append(d))
    serial = s.symmetrise_many(stack)
    assert np.array_equal(pooled, serial)
    assert np.all(ict_topology.is_symmetric(pooled))
    # progress after every task (one mesh here: at least 4 tasks a worker), monotone, ending at K
    assert calls == list(range(1, 8))


def test_worker_pool_cancel_and_death(small_pool, ict_subject, ict_topology, ict_faces):
    import multiprocessing as mp
    import os
    import signal

    from symfactor_core.errors import FittingError

    stack = _posed_stack(ict_subject, ict_topology, 8)
    s = Symmetriser(ict_topology, "laplacian", faces=ict_faces)
    flag = {"stop": False}

    def stop_after_first(done: int, n: int) -> None:
        flag["stop"] = True

    with pytest.raises(Cancelled, match="symmetrisation"):
        s.symmetrise_many(stack, n_jobs=2, progress=stop_after_first, cancel=lambda: flag["stop"])

    def kill_workers(done: int, n: int) -> None:
        for child in mp.active_children():
            os.kill(child.pid, signal.SIGKILL)

    with pytest.raises(FittingError, match="worker process died"):
        s.symmetrise_many(stack, n_jobs=2, progress=kill_workers)


def test_n_jobs_is_checked(grid):
    v, faces, top = grid
    s = Symmetriser(top, "laplacian", faces=faces)
    for bad in (0, -2, 1.5, True, "2"):
        with pytest.raises(MeshInputError, match="n_jobs"):
            s.symmetrise_many(v[None], n_jobs=bad)
    assert symmod.resolved_jobs(None) == 1 and symmod.resolved_jobs(3) == 3 and symmod.resolved_jobs(-1) >= 1


def test_pool_workers_are_born_ignoring_ctrl_c():
    """Inside the block SIGINT is ignored (inherited by spawned workers, which printed a
    KeyboardInterrupt traceback each when a Ctrl-C came while they started); restored after; a
    no-op outside the main thread (where signal handlers cannot be set)."""
    import signal
    import threading

    from symfactor_core._workers import children_ignore_ctrl_c

    before = signal.getsignal(signal.SIGINT)
    with children_ignore_ctrl_c():
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
    assert signal.getsignal(signal.SIGINT) is before
    seen = []

    def in_thread() -> None:
        with children_ignore_ctrl_c():
            seen.append(signal.getsignal(signal.SIGINT))

    t = threading.Thread(target=in_thread)
    t.start()
    t.join()
    assert seen == [before]
