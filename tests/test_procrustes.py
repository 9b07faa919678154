"""Ground-truth tests of GPA and symmetry-aware GPA (paper §5.4)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import expm

from symfactor_core.errors import FittingError, MeshInputError
from symfactor_core.procrustes import (
    generalized_procrustes,
    rotation_about_x,
    symmetric_procrustes,
)


def random_rotations(n: int, rng: np.random.Generator) -> np.ndarray:
    """Uniformly random proper rotations (QR of Gaussian matrices)."""
    q, r = np.linalg.qr(rng.normal(size=(n, 3, 3)))
    q = q * np.sign(np.diagonal(r, axis1=1, axis2=2))[:, None, :]
    q[np.linalg.det(q) < 0, :, 0] *= -1
    return q


def rotation_angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle of the rotation a @ b.T, degrees (0 when a == b)."""
    m = a @ np.swapaxes(b, -1, -2)
    # ||M - I||_F = 2 sqrt(2) sin(angle / 2): accurate near 0, unlike arccos of the trace
    d = np.linalg.norm(m - np.eye(3), axis=(-2, -1))
    return np.degrees(2 * np.arcsin(np.clip(d / (2 * np.sqrt(2)), 0, 1)))


@pytest.fixture(scope="module")
def base(ict_npz) -> np.ndarray:
    """ICT neutral head centred at the origin in y, z (x = 0 stays the symmetry plane), mm."""
    v = ict_npz["vertices"].astype(np.float64)
    v[:, 1:] -= v[:, 1:].mean(axis=0)
    return v


@pytest.fixture(scope="module")
def sym_heads(ict_npz, ict_topology) -> np.ndarray:
    """Six exactly symmetric heads (neutral + symmetric identity modes), mm."""
    rng = np.random.default_rng(7)
    sym = np.flatnonzero(ict_npz["identity_mode_asym_energy"] < 1e-3)[:20]
    modes = ict_npz["identity_modes"][sym].astype(np.float64)
    w = rng.normal(size=(6, sym.size))
    heads = ict_npz["vertices"].astype(np.float64) + np.einsum("kj,jnd->knd", w, modes)
    return ict_topology.symmetric_part(heads)


def test_gpa_recovers_random_rotations_and_translations(base, rng):
    k = 8
    rot = random_rotations(k, rng)
    t = rng.uniform(-100, 100, size=(k, 3))
    shapes = base @ rot.transpose(0, 2, 1) + t[:, None]
    centred = base - base.mean(axis=0)
    res = generalized_procrustes(shapes, reference=centred)
    assert res.converged and res.angles is None
    # every mesh is rotated back exactly: R_k = rot_k^T, to 1e-6 degrees
    assert rotation_angle_deg(res.rotations, rot.transpose(0, 2, 1)).max() < 1e-6
    np.testing.assert_allclose(res.aligned, np.broadcast_to(centred, shapes.shape), atol=1e-8)
    np.testing.assert_allclose(res.mean, centred, atol=1e-8)
    np.testing.assert_allclose(res.scales, 1.0)


def test_gpa_without_reference_aligns_all_to_one_frame(base, rng):
    rot = random_rotations(6, rng)
    shapes = base @ rot.transpose(0, 2, 1) + rng.uniform(-50, 50, size=(6, 1, 3))
    res = generalized_procrustes(shapes)
    # all aligned meshes coincide (mm) and the total rotation R_k rot_k is the same for all k
    assert np.abs(res.aligned - res.aligned[0]).max() < 1e-8
    total = res.rotations @ rot
    assert rotation_angle_deg(total, total[0]).max() < 1e-6


def test_gpa_with_scale_recovers_relative_scales_and_stays_in_mm(base, rng):
    k = 6
    s_true = rng.uniform(0.7, 1.4, size=k)
    rot = random_rotations(k, rng)
    shapes = s_true[:, None, None] * base @ rot.transpose(0, 2, 1) + rng.normal(0, 30, (k, 1, 3))
    res = generalized_procrustes(shapes, scale=True)
    prod = res.scales * s_true
    assert np.ptp(prod) / prod.mean() < 1e-9  # s_k * s_true_k is one common factor
    cs = lambda x: np.sqrt(np.sum((x - x.mean(axis=-2, keepdims=True)) ** 2, axis=(-2, -1)))  # noqa: E731
    # mm: the mean has the average centroid size of the inputs
    assert cs(res.mean) == pytest.approx(cs(shapes).mean(), rel=1e-12)
    np.testing.assert_allclose(res.aligned, np.broadcast_to(res.aligned[0], shapes.shape), atol=1e-8)


@pytest.mark.parametrize("func", [generalized_procrustes, symmetric_procrustes])
@pytest.mark.parametrize("scale", [False, True])
def test_result_reproduces_aligned_exactly(func, scale, sym_heads, rng):
    shapes = sym_heads + rng.normal(0, 2.0, size=sym_heads.shape)
    shapes = shapes @ rotation_about_x(0.2).T + np.array([0.0, 5.0, -3.0])
    before = shapes.copy()
    res = func(shapes, scale=scale)
    recon = res.scales[:, None, None] * shapes @ res.rotations.transpose(0, 2, 1) + res.translations[:, None]
    np.testing.assert_allclose(res.aligned, recon, rtol=0, atol=1e-9)
    np.testing.assert_allclose(res.mean, res.aligned.mean(axis=0), atol=1e-9)
    np.testing.assert_allclose(np.linalg.det(res.rotations), 1.0, atol=1e-12)
    np.testing.assert_allclose(
        res.rotations @ res.rotations.transpose(0, 2, 1), np.broadcast_to(np.eye(3), (6, 3, 3)), atol=1e-12
    )
    assert np.array_equal(shapes, before)  # inputs untouched


def test_gpa_never_returns_a_reflection(base):
    mirrored = base * np.array([-1.0, 1.0, 1.0])  # mirror image, not a rotation of base
    res = generalized_procrustes(np.stack([base, mirrored]))
    np.testing.assert_allclose(np.linalg.det(res.rotations), 1.0, atol=1e-12)


def test_gpa_optimal_against_perturbation(sym_heads, rng):
    """With a fixed reference, the Kabsch rotation beats every small perturbation."""
    shapes = sym_heads[:2] + rng.normal(0, 3.0, size=(2,) + sym_heads.shape[1:])
    ref = sym_heads[2] - sym_heads[2].mean(axis=0)
    res = generalized_procrustes(shapes, reference=ref, max_iter=1)

    def cost(r):
        y = (shapes[0] - shapes[0].mean(axis=0)) @ r.T
        return np.sum((y - ref) ** 2)

    base_cost = cost(res.rotations[0])
    for axis in np.eye(3):
        for d in (-1e-3, 1e-3):
            kx = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
            assert cost(expm(d * kx) @ res.rotations[0]) > base_cost


def test_sgpa_recovers_angles_shifts_and_scales(base, rng):
    k = 10
    theta = np.radians(rng.uniform(-40, 40, size=k))
    s_true = rng.uniform(0.8, 1.25, size=k)
    t = np.zeros((k, 3))
    t[:, 1:] = rng.uniform(-80, 80, size=(k, 2))
    shapes = s_true[:, None, None] * base @ rotation_about_x(theta).transpose(0, 2, 1) + t[:, None]

    res = symmetric_procrustes(shapes, reference=base)
    # no scale: the angle about x and the y, z shift are recovered exactly
    assert np.abs(np.degrees(res.angles + theta)).max() < 1e-9
    np.testing.assert_allclose(res.rotations, rotation_about_x(res.angles), atol=0)
    assert np.all(res.translations[:, 0] == 0)
    np.testing.assert_allclose(res.aligned[:, :, 0], shapes[:, :, 0], atol=0)  # x untouched
    np.testing.assert_allclose(res.aligned[:, :, 1:].mean(axis=1), 0.0, atol=1e-9)  # eqs. 7-8
    # the y, z shifts are undone: translations = -R_k t_k, mm
    np.testing.assert_allclose(res.translations, -np.einsum("kij,kj->ki", res.rotations, t), atol=1e-9)

    res = symmetric_procrustes(shapes, scale=True, reference=base)
    assert np.abs(np.degrees(res.angles + theta)).max() < 1e-9
    prod = res.scales * s_true
    assert np.ptp(prod) / prod.mean() < 1e-10
    # a common scale maps every aligned mesh onto the reference, mm
    c = prod.mean()
    np.testing.assert_allclose(res.aligned, np.broadcast_to(c * base, shapes.shape), atol=1e-8)
    np.testing.assert_allclose(res.aligned[:, :, 0], res.scales[:, None] * shapes[:, :, 0], atol=1e-12)


def test_sgpa_angle_is_the_least_squares_optimum(sym_heads, rng):
    """The closed form atan2(F1, F2) minimises ||R_x(theta) X - M||, checked numerically."""
    x = sym_heads[0] + rng.normal(0, 2.0, size=sym_heads[0].shape)
    m = sym_heads[1] @ rotation_about_x(0.3).T
    m[:, 1:] -= m[:, 1:].mean(axis=0)
    res = symmetric_procrustes(np.stack([x, x]), reference=m, max_iter=1)
    xc = x.copy()
    xc[:, 1:] -= xc[:, 1:].mean(axis=0)
    grid = np.linspace(-np.pi, np.pi, 20001)
    cost = [np.sum((xc @ rotation_about_x(g).T - m) ** 2) for g in grid[::100]]
    coarse = grid[::100][int(np.argmin(cost))]
    assert abs(res.angles[0] - coarse) < np.radians(2.0)
    best = np.sum((xc @ rotation_about_x(res.angles[0]).T - m) ** 2)
    for d in (-1e-4, 1e-4):
        assert np.sum((xc @ rotation_about_x(res.angles[0] + d).T - m) ** 2) > best


def test_sgpa_keeps_symmetric_meshes_symmetric(sym_heads, ict_topology, rng):
    k = sym_heads.shape[0]
    theta = np.radians(rng.uniform(-25, 25, size=k))
    t = np.zeros((k, 3))
    t[:, 1:] = rng.uniform(-40, 40, size=(k, 2))
    shapes = sym_heads @ rotation_about_x(theta).transpose(0, 2, 1) + t[:, None]
    assert ict_topology.is_symmetric(shapes, atol=1e-9)
    for scale in (False, True):
        res = symmetric_procrustes(shapes, scale=scale)
        assert ict_topology.is_symmetric(res.aligned, atol=1e-9)
        assert ict_topology.is_symmetric(res.mean, atol=1e-9)
        assert res.converged


def test_not_converged_is_reported(sym_heads, rng):
    shapes = sym_heads + rng.normal(0, 5.0, size=sym_heads.shape)
    shapes = shapes @ random_rotations(len(shapes), rng).transpose(0, 2, 1)
    res = generalized_procrustes(shapes, max_iter=1, tol=1e-12)
    assert res.n_iter == 1 and not res.converged


@pytest.mark.parametrize("func", [generalized_procrustes, symmetric_procrustes])
def test_bad_input_raises_our_errors(func, base):
    with pytest.raises(FittingError, match="at least 2"):
        func(base[None])
    with pytest.raises(MeshInputError, match=r"\(K, N, 3\)"):
        func(base)
    with pytest.raises(MeshInputError, match=r"\(K, N, 3\)"):
        func(np.zeros((3, 10, 2)))
    bad = np.stack([base, base, base])
    bad[1, 5, 2] = np.nan
    with pytest.raises(MeshInputError, match="mesh 1"):
        func(bad)
    with pytest.raises(MeshInputError, match="reference"):
        func(np.stack([base, base]), reference=base[:10])
    with pytest.raises(FittingError, match="one point|extent"):
        func(np.stack([base, np.zeros_like(base)]))
    with pytest.raises(FittingError, match="tol"):
        func(np.stack([base, base]), tol=0)


@pytest.mark.parametrize("func", [generalized_procrustes, symmetric_procrustes])
def test_collapsed_mesh_far_from_origin_is_refused(func, base):
    point = np.broadcast_to(np.array([0.0, 300.0, -200.0]), base.shape)
    with pytest.raises(FittingError, match="mesh 1"):
        func(np.stack([base, point]))


def _register(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The rigid transform (Kabsch) of the stack b that best maps b's mean onto a's mean."""
    res = generalized_procrustes(np.stack([a.mean(axis=0), b.mean(axis=0)]), reference=a.mean(axis=0), max_iter=1)
    r, t = res.rotations[1], res.translations[1]
    shift = a.mean(axis=(0, 1)) - (b.mean(axis=(0, 1)) @ r.T + t)
    return b @ r.T + t + shift


@pytest.mark.parametrize("func", [generalized_procrustes, symmetric_procrustes])
def test_result_does_not_depend_on_the_input_poses(func, ict_npz, ict_topology, rng):
    """A realistic population (symmetric + antisymmetric modes, 0.2 mm noise): GPA / SGPA of
    the posed meshes equals GPA / SGPA of the unposed meshes up to one common rigid motion.
    (The true poses themselves are not recoverable: the identity modes contain rotation-like
    shape changes, which Procrustes removes.)"""
    modes = ict_npz["identity_modes"].astype(np.float64)
    k = 10
    heads = ict_npz["vertices"] + np.einsum("kj,jnd->knd", rng.normal(size=(k, 100)), modes)
    heads = heads + rng.normal(0, 0.2, size=heads.shape)
    if func is generalized_procrustes:
        rot = random_rotations(k, rng)
        shift = rng.uniform(-50, 50, size=(k, 1, 3))
    else:
        rot = rotation_about_x(np.radians(rng.uniform(-30, 30, size=k)))
        shift = np.zeros((k, 1, 3))
        shift[:, 0, 1:] = rng.uniform(-50, 50, size=(k, 2))
    posed = heads @ rot.transpose(0, 2, 1) + shift
    a = func(heads, tol=1e-10)
    b = func(posed, tol=1e-10)
    assert a.converged and b.converged
    assert np.abs(_register(a.aligned, b.aligned) - a.aligned).max() < 1e-6  # mm


# ---------------------------------------------------------------------- one mesh with a reference
#: Tolerance of a single head brought back into the model frame by a known pose, mm.
SINGLE_TOL_MM = 1e-6


@pytest.fixture(scope="module")
def built():
    """A small euclidean build (its SGPA converged tightly): subjects and mean in the model frame."""
    from symfactor_core.pipeline import build_model
    from symfactor_core.synthetic import generate_ict_population

    pop = generate_ict_population(8, seed=8)
    return build_model(pop.vertices, pop.topology, faces=pop.faces, symmetrisation="euclidean",
                       baselines=False, tol=1e-10)


def test_sgpa_aligns_one_head_to_a_reference_with_the_known_pose(built):
    """A head in the model frame moved by 7 degrees about x and (12, -5) mm in y, z comes back
    alone against the model mean: angle -7 degrees, vertices within SINGLE_TOL_MM."""
    head = built.aligned[0]
    mean = built.model.mean_.reshape(-1, 3)
    moved = head @ rotation_about_x(np.radians(7.0)).T + np.array([0.0, 12.0, -5.0])
    before = moved.copy()
    res = symmetric_procrustes(moved[None], reference=mean)
    np.testing.assert_array_equal(moved, before)                 # the input is not modified
    assert res.aligned.shape == (1,) + head.shape and res.n_iter == 1 and res.converged
    assert abs(np.degrees(res.angles[0]) + 7.0) < 1e-6
    assert res.translations[0, 0] == 0.0 and res.scales[0] == 1.0
    assert np.abs(res.aligned[0] - head).max() < SINGLE_TOL_MM
    np.testing.assert_allclose(res.mean, res.aligned[0])
    # the transform reproduces the aligned mesh
    np.testing.assert_allclose(res.scales[0] * moved @ res.rotations[0].T + res.translations[0], res.aligned[0],
                               atol=1e-9)


def test_sgpa_one_head_scale_is_the_least_squares_scale_onto_the_reference(built):
    """With scale=True the reference is not rescaled to the head: a head 1.1 times the
    symmetrised mean gets scale 1 / 1.1 and lands on the mean."""
    mean = built.model.mean_.reshape(-1, 3)
    moved = 1.1 * mean @ rotation_about_x(np.radians(-4.0)).T + np.array([0.0, -3.0, 8.0])
    res = symmetric_procrustes(moved[None], reference=mean, scale=True)
    assert abs(res.scales[0] - 1 / 1.1) < 1e-9
    assert np.abs(res.aligned[0] - (mean - [0.0, *mean[:, 1:].mean(axis=0)])).max() < SINGLE_TOL_MM


def test_gpa_aligns_one_mesh_to_a_reference(base, rng):
    """GPA with one mesh and a reference: the reference under a random rigid motion comes back onto
    the centred reference."""
    rot = random_rotations(1, rng)[0]
    moved = base @ rot.T + rng.uniform(-50, 50, 3)
    res = generalized_procrustes(moved[None], reference=base)
    assert res.n_iter == 1 and res.converged
    assert rotation_angle_deg(res.rotations[0], rot.T) < 1e-9
    assert np.abs(res.aligned[0] - (base - base.mean(axis=0))).max() < SINGLE_TOL_MM


@pytest.mark.parametrize("func", [generalized_procrustes, symmetric_procrustes])
def test_one_mesh_without_reference_and_ragged_lists_are_refused(func, base):
    with pytest.raises(FittingError, match="give a reference"):
        func(base[None])
    with pytest.raises(FittingError, match="at least 2"):
        func(np.zeros((0, 10, 3)), reference=np.zeros((10, 3)))
    with pytest.raises(MeshInputError, match="mesh 1 is"):
        func([base, base[:-1]])
