"""Ground-truth tests of symmetry-plane alignment (§5.2).

Subjects are built from ict_head: a symmetric shape S (left-right average of neutral + a few
symmetric identity modes, so exactly symmetric about x = 0), optionally an antisymmetric
displacement A (asymmetric_part of an antisymmetric identity mode), then a known random pose
``posed = (S + A) @ R.T + t`` with rotations up to 30 degrees about each axis and translations
up to 50 mm.
"""

from __future__ import annotations

import numpy as np
import pytest

from symfactor_core.alignment import (
    RigidTransform,
    SymmetryPlane,
    align_many,
    align_to_symmetry_plane,
    fit_symmetry_plane,
    plane_to_x0_transform,
    robust_plane,
    rotation_between,
)
from symfactor_core.errors import MeshInputError
from symfactor_core.symmetrise import symmetrise
from symfactor_core.synthetic import generate_ict_population
from symfactor_core.topology import SymmetricTopology

ANGLE_TOL_DEG = 0.01
OFFSET_TOL_MM = 0.01


def _rot(axis_angles_deg: np.ndarray) -> np.ndarray:
    """R = Rz @ Ry @ Rx from angles in degrees."""
    ax, ay, az = np.radians(axis_angles_deg)
    rx = np.array([[1, 0, 0], [0, np.cos(ax), -np.sin(ax)], [0, np.sin(ax), np.cos(ax)]])
    ry = np.array([[np.cos(ay), 0, np.sin(ay)], [0, 1, 0], [-np.sin(ay), 0, np.cos(ay)]])
    rz = np.array([[np.cos(az), -np.sin(az), 0], [np.sin(az), np.cos(az), 0], [0, 0, 1]])
    return rz @ ry @ rx


def _random_pose(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    return _rot(rng.uniform(-30, 30, 3)), rng.uniform(-50, 50, 3)


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    c = np.clip(a @ b / (np.linalg.norm(a) * np.linalg.norm(b)), -1, 1)
    return float(np.degrees(np.arccos(c)))


@pytest.fixture(scope="module")
def subject(ict_npz, ict_topology):
    """S (symmetric), A (antisymmetric), A0 (A with its x part decorrelated from S_y, S_z)."""
    top = ict_topology
    rng = np.random.default_rng(7)
    modes = ict_npz["identity_modes"].astype(np.float64)
    energy = ict_npz["identity_mode_asym_energy"]
    sym_idx = np.flatnonzero(energy < 0.01)[:8]
    asym_idx = np.flatnonzero(energy > 0.99)[:3]
    raw = ict_npz["vertices"].astype(np.float64) + np.tensordot(rng.standard_normal(8), modes[sym_idx], 1)
    S = top.symmetric_part(raw)
    A = top.asymmetric_part(np.tensordot([3.0, -2.0, 2.0], modes[asym_idx], 1))
    # remove the part of A_x that is affine in (S_y, S_z): mean and linear terms, which are
    # a translation in x and infinitesimal rotations about z and y (pose, not shape)
    design = np.c_[np.ones(top.n_vertices), S[:, 1], S[:, 2]]
    coef, *_ = np.linalg.lstsq(design, A[:, 0], rcond=None)
    A0 = A.copy()
    A0[:, 0] -= design @ coef
    assert top.is_symmetric(S, 1e-12)
    assert np.allclose(top.asymmetric_part(A0), A0, atol=1e-12)  # still antisymmetric
    return S, A, A0


def test_plane_of_symmetric_mesh_recovered_under_random_pose(subject, ict_topology):
    S, _, _ = subject
    rng = np.random.default_rng(1)
    for _ in range(5):
        R, t = _random_pose(rng)
        posed = S @ R.T + t
        plane = fit_symmetry_plane(posed, ict_topology)
        true_n = R[:, 0]  # image of +x (the subject's left)
        assert _angle_deg(plane.normal, true_n) < ANGLE_TOL_DEG
        assert abs(plane.offset - true_n @ t) < OFFSET_TOL_MM
        assert abs(plane.signed_distance(t)) < OFFSET_TOL_MM  # the origin of x = 0 lies on it


def test_aligned_mesh_has_plane_x0_and_left_on_plus_x(subject, ict_topology):
    S, _, A0 = subject
    R, t = _random_pose(np.random.default_rng(2))
    posed = (S + A0) @ R.T + t
    aligned, plane, tr = align_to_symmetry_plane(posed, ict_topology)
    p2 = fit_symmetry_plane(aligned, ict_topology)
    assert _angle_deg(p2.normal, np.array([1.0, 0, 0])) < ANGLE_TOL_DEG
    assert abs(p2.offset) < OFFSET_TOL_MM
    assert np.allclose(tr.apply(posed), aligned)
    assert np.all(aligned[ict_topology.left, 0] > aligned[ict_topology.right, 0] - 1.0)
    assert aligned[ict_topology.left, 0].mean() > 10.0  # left on +x by head-width margin


def test_asymmetric_subject_plane_and_euclidean_symmetrisation_recover_truth(subject, ict_topology):
    """With A_x decorrelated from (S_y, S_z) the canonical plane is exactly x = 0, so
    alignment returns S + A0 up to a rotation about x and a y, z translation, and the
    Euclidean symmetrisation of the aligned mesh is S moved by that same residual motion."""
    S, _, A0 = subject
    top = ict_topology
    rng = np.random.default_rng(3)
    for _ in range(3):
        R, t = _random_pose(rng)
        posed = (S + A0) @ R.T + t
        aligned, plane, tr = align_to_symmetry_plane(posed, top)
        assert _angle_deg(plane.normal, R[:, 0]) < ANGLE_TOL_DEG
        residual = tr.compose(RigidTransform(R, t))  # canonical -> aligned
        # the residual is in the plane: rotation about x, no x translation
        assert _angle_deg(residual.rotation @ [1.0, 0, 0], np.array([1.0, 0, 0])) < ANGLE_TOL_DEG
        assert abs(residual.translation[0]) < OFFSET_TOL_MM
        sym = symmetrise(aligned, top, "euclidean")
        assert np.abs(sym - residual.apply(S)).max() < 1e-6  # mm
        assert np.abs(aligned - sym - A0 @ residual.rotation.T).max() < 1e-6


def test_general_asymmetric_plane_is_the_pca_plane_of_canonical_midpoints(subject, ict_topology):
    """Midpoints of S + A are (A_x, S_y, S_z): the recovered plane is their PCA plane, moved by
    the pose, and is *not* x = 0 when A_x correlates with S_y, S_z."""
    S, A, _ = subject
    top = ict_topology
    canon = S + A
    mid = 0.5 * (canon + canon[top.mirror])
    assert np.allclose(mid[:, 0], A[:, 0]) and np.allclose(mid[:, 1:], S[:, 1:])
    c = mid - mid.mean(0)
    n0 = np.linalg.svd(c, full_matrices=False)[2][-1]
    n0 = n0 if n0[0] > 0 else -n0
    d0 = n0 @ mid.mean(0)
    assert _angle_deg(n0, np.array([1.0, 0, 0])) > 0.05  # this A does tilt the plane
    R, t = _random_pose(np.random.default_rng(4))
    plane = fit_symmetry_plane(canon @ R.T + t, top)
    assert _angle_deg(plane.normal, R @ n0) < ANGLE_TOL_DEG
    assert abs(plane.offset - (d0 + (R @ n0) @ t)) < OFFSET_TOL_MM


def _eq3_objective(v: np.ndarray, top: SymmetricTopology, plane: SymmetryPlane) -> float:
    return float(np.sum((plane.reflect(v) - v[top.mirror]) ** 2))


def test_eq3_method_minimises_eq3_and_midpoints_is_close(subject, ict_topology):
    S, A, _ = subject
    top = ict_topology
    v = S + 2 * A
    exact = fit_symmetry_plane(v, top, method="eq3")
    approx = fit_symmetry_plane(v, top)
    f_exact = _eq3_objective(v, top, exact)
    assert f_exact <= _eq3_objective(v, top, approx) + 1e-9 * f_exact
    rng = np.random.default_rng(5)
    for _ in range(10):  # any perturbed plane is worse
        n = exact.normal + rng.normal(scale=1e-3, size=3)
        p = SymmetryPlane.from_point_normal(exact.point + rng.normal(scale=0.05, size=3), n)
        assert _eq3_objective(v, top, p) > f_exact
    # on a symmetric mesh both fits are x = 0
    for m in ("midpoints", "eq3"):
        p = fit_symmetry_plane(S, top, method=m)
        assert _angle_deg(p.normal, np.array([1.0, 0, 0])) < 1e-6 and abs(p.offset) < 1e-6


def test_normal_near_minus_x_has_no_singularity(subject, ict_topology):
    """Subject turned ~180 degrees: the normal points to -x; alignment is still exact."""
    S, _, _ = subject
    for extra in (0.0, 1e-9, 1e-4, 0.3):
        R = _rot(np.array([extra, 180.0, extra]))
        posed = S @ R.T + [10.0, -20.0, 30.0]
        aligned, plane, tr = align_to_symmetry_plane(posed, ict_topology)
        assert plane.normal[0] < -0.99
        assert np.allclose(tr.rotation @ tr.rotation.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(tr.rotation) == pytest.approx(1.0, abs=1e-12)
        assert np.abs(aligned[ict_topology.midline, 0]).max() < 1e-6
        assert ict_topology.is_symmetric(aligned, atol=1e-6)


def test_rotation_between_least_angle_and_antiparallel():
    rng = np.random.default_rng(6)
    for _ in range(20):
        a, b = rng.normal(size=3), rng.normal(size=3)
        r = rotation_between(a, b)
        assert np.allclose(r @ (a / np.linalg.norm(a)), b / np.linalg.norm(b), atol=1e-12)
        angle = np.degrees(np.arccos(np.clip((np.trace(r) - 1) / 2, -1, 1)))
        assert angle == pytest.approx(_angle_deg(a, b), abs=1e-6)  # least angle
    for a in ([1.0, 0, 0], [0, 1.0, 0], [-1.0, 1e-14, 0], [0.3, -0.2, 0.9]):
        a = np.asarray(a)
        r = rotation_between(a, -a)
        assert np.allclose(r @ a, -a, atol=1e-12) and np.isclose(np.linalg.det(r), 1.0)


def test_upright_option_sends_principal_axis_to_y(subject, ict_topology):
    S, _, _ = subject
    R, t = _random_pose(np.random.default_rng(8))
    aligned, _, tr = align_to_symmetry_plane(S @ R.T + t, ict_topology, upright=True)
    mid = 0.5 * (aligned + aligned[ict_topology.mirror])
    evecs = np.linalg.eigh(np.cov(mid.T))[1]
    assert abs(evecs[1, 2]) > 1 - 1e-9  # largest spread along y
    assert _angle_deg(tr.rotation @ R[:, 0], np.array([1.0, 0, 0])) < ANGLE_TOL_DEG


def test_plane_to_x0_transform_maps_plane_point_and_up():
    plane = SymmetryPlane.from_point_normal([3.0, -2.0, 7.0], [0.2, 0.1, -0.97])
    tr = plane_to_x0_transform(plane)
    assert np.allclose(tr.apply(plane.point), 0.0, atol=1e-12)
    assert np.allclose(tr.rotation @ plane.normal, [1, 0, 0], atol=1e-12)
    on_plane = plane.point + np.cross(plane.normal, [0.0, 1, 0]) * 5
    assert abs(tr.apply(on_plane)[0]) < 1e-12
    up = np.array([0.0, 1.0, 0.3])
    tr2 = plane_to_x0_transform(plane, up=up)
    img = tr2.rotation @ (up - (up @ plane.normal) * plane.normal)
    assert img[0] == pytest.approx(0, abs=1e-12) and img[2] == pytest.approx(0, abs=1e-12) and img[1] > 0
    with pytest.raises(MeshInputError):
        plane_to_x0_transform(plane, up=plane.normal)


def test_rigid_transform_algebra():
    rng = np.random.default_rng(9)
    a = RigidTransform(_rot(rng.uniform(-90, 90, 3)), rng.normal(size=3) * 10, 1.3)
    b = RigidTransform(_rot(rng.uniform(-90, 90, 3)), rng.normal(size=3) * 10)
    x = rng.normal(size=(7, 3)) * 50
    assert np.allclose(a.apply(x), 1.3 * x @ a.rotation.T + a.translation)
    assert np.allclose(a.inverse().apply(a.apply(x)), x, atol=1e-10)
    assert np.allclose(a.compose(b).apply(x), a.apply(b.apply(x)), atol=1e-10)
    h = np.c_[x, np.ones(7)] @ a.as_matrix().T
    assert np.allclose(h[:, :3], a.apply(x)) and np.allclose(h[:, 3], 1)
    c = RigidTransform.from_matrix(a.as_matrix())
    assert np.allclose(c.rotation, a.rotation) and c.scale == pytest.approx(1.3)
    x_copy = x.copy()
    a.apply(x)
    assert np.array_equal(x, x_copy)  # inputs untouched
    with pytest.raises(MeshInputError):
        RigidTransform(np.diag([1.0, 1, -1]), np.zeros(3))  # a reflection


def test_bad_inputs_raise_mesh_input_error(subject, ict_topology):
    S, _, _ = subject
    with pytest.raises(MeshInputError, match="11248"):
        fit_symmetry_plane(S[:-1], ict_topology)
    with pytest.raises(MeshInputError):
        fit_symmetry_plane(np.where(np.arange(len(S))[:, None] == 5, np.nan, S), ict_topology)
    with pytest.raises(MeshInputError, match="partner"):
        # every pair coincident: the mirror image of the mesh is itself -> no plane
        mid = 0.5 * (S + S[ict_topology.mirror])
        fit_symmetry_plane(mid, ict_topology)
    two = SymmetricTopology.from_pairs([[0, 1]], 2)
    with pytest.raises(MeshInputError, match="at least 3"):
        fit_symmetry_plane([[1.0, 0, 0], [-1.0, 0, 0]], two)
    line = SymmetricTopology.from_pairs([[0, 1], [2, 3]], 4)
    with pytest.raises(MeshInputError, match="line"):
        fit_symmetry_plane([[1.0, 0, 0], [-1, 0, 0], [2, 0, 0], [-2, 0, 0]], line)
    with pytest.raises(MeshInputError):
        fit_symmetry_plane(S, ict_topology, method="nope")


def test_inputs_not_mutated(subject, ict_topology):
    S, _, A0 = subject
    v = (S + A0).astype(np.float32)
    v.setflags(write=False)
    aligned, _, _ = align_to_symmetry_plane(v, ict_topology)
    assert aligned.dtype == np.float64


def test_align_many_equals_one_by_one(ict_topology):
    pop = generate_ict_population(5, seed=21)
    aligned, planes, transforms = align_many(pop.vertices, ict_topology)
    for k in range(5):
        a, p, t = align_to_symmetry_plane(pop.vertices[k], ict_topology)
        np.testing.assert_allclose(aligned[k], a, atol=1e-9)  # mm
        np.testing.assert_allclose(planes[k].normal, p.normal, atol=1e-12)
        np.testing.assert_allclose(transforms[k].as_matrix(), t.as_matrix(), atol=1e-12)
    bad = pop.vertices.copy()
    bad[3] = bad[3].mean(axis=0)  # every vertex at one point
    with pytest.raises(MeshInputError, match="mesh 3"):
        align_many(bad, ict_topology)


# ---------------------------------------------------------------------- robust plane (issue 13, item 2)
def _heads_with_asymmetry(n, seeds, deform_mm=10.0, da=True, fa=True):
    """ICT heads S + DA + FA_k (+ a one-sided occipital flattening), posed; and the true normals.

    FA: the generator's antisymmetric weights N(0, 1) per head (seed ``seeds[0]``); DA: one more
    such draw shared by all (``seeds[1]``); pose: rotations up to 30 degrees about each axis,
    translations up to 50 mm (``seeds[2]``). The true plane is x = 0 of the canonical frame.
    """
    from symfactor_core.datasets import load_dataset
    from symfactor_core.perturb import occipital_flattening
    from symfactor_core.synthetic import random_rotations

    head = load_dataset("ict_head")
    pop = generate_ict_population(n, seed=seeds[0], pose=False, asym_scale=1.0 if fa else 0.0)
    shared = generate_ict_population(1, seed=seeds[1], sym_scale=0.0, pose=False).asymmetric[0] if da else 0.0
    rng = np.random.default_rng(seeds[2])
    rots = random_rotations(n, rng, 30.0)
    out = []
    for k in range(n):
        c = pop.symmetric[k] + pop.asymmetric[k] + shared
        if deform_mm:
            c = c + occipital_flattening(c, head.faces, deform_mm, side="right")
        out.append(c @ rots[k].T + rng.uniform(-50, 50, 3))
    return np.array(out), rots[:, :, 0]


def _plane_errors(heads, normals, topo, method):
    return np.array([_angle_deg(fit_symmetry_plane(h, topo, method=method).normal, t) for h, t in zip(heads, normals)])


def test_robust_plane_is_exact_on_a_symmetric_mesh_and_eq3_is_its_start(subject, ict_topology, rng):
    from symfactor_core.alignment import pair_terms, weighted_eq3_plane

    S, A, _ = subject
    r, t = _random_pose(rng)
    plane = fit_symmetry_plane(S @ r.T + t, ict_topology, method="robust")
    assert _angle_deg(plane.normal, r[:, 0]) < 1e-6
    assert abs(plane.signed_distance(t)) < 1e-6                      # the origin of the canonical frame is on it
    # with the vertex counts as weights the weighted closed form is the eq. (3) minimiser
    v = (S + A) @ r.T + t
    d, m, count = pair_terms(v, ict_topology)
    n0, _ = weighted_eq3_plane(d, m, count)
    assert abs(abs(n0 @ fit_symmetry_plane(v, ict_topology, method="eq3").normal) - 1) < 1e-12


@pytest.mark.parametrize("depth_mm", [10.0, 20.0])
def test_robust_plane_ignores_a_one_sided_deformity(ict_topology, depth_mm):
    """A symmetric head with a one-sided occipital flattening: the robust plane is the true one.

    Measured on 30 such heads: robust 0.000 degrees at most; eq3 0.10 (10 mm) and 0.21 (20 mm),
    midpoints 0.14 and 0.29 at most.
    """
    heads, normals = _heads_with_asymmetry(12, (303, 404, 9), deform_mm=depth_mm, da=False, fa=False)
    robust = _plane_errors(heads, normals, ict_topology, "robust")
    mid = _plane_errors(heads, normals, ict_topology, "midpoints")
    assert robust.max() < 1e-3
    assert mid.max() > 0.05 * depth_mm / 10.0          # the default is tilted by it


def test_robust_plane_on_heads_with_da_fa_and_a_deformity(ict_topology):
    """Issue 13's target: <= 0.3 degrees median on heads with DA + FA and a 10 mm one-sided deformity.

    30 heads (seeds not used to choose the cut-off c = 3). Measured, median / max degrees:
    robust 0.237 / 0.734, eq3 0.414 / 0.913, midpoints 0.569 / 1.308. Over 100 other heads
    (5 DA draws x 20, bench/bench_symmetry_plane.py): robust 0.30 / 0.69, eq3 0.58 / 1.87,
    midpoints 0.80 / 2.36; so the median target is met on average, not on every population.
    """
    heads, normals = _heads_with_asymmetry(30, (303, 404, 9))
    robust = _plane_errors(heads, normals, ict_topology, "robust")
    eq3 = _plane_errors(heads, normals, ict_topology, "eq3")
    mid = _plane_errors(heads, normals, ict_topology, "midpoints")
    print(f"median/max deg: robust {np.median(robust):.3f}/{robust.max():.3f} eq3 {np.median(eq3):.3f}/"
          f"{eq3.max():.3f} midpoints {np.median(mid):.3f}/{mid.max():.3f}")
    assert np.median(robust) <= 0.30
    assert np.median(robust) < 0.7 * np.median(eq3) and np.median(eq3) < np.median(mid)
    assert robust.max() < eq3.max() < mid.max()
    # align_to_symmetry_plane and align_many take it too, and agree
    a1, p1, _ = align_to_symmetry_plane(heads[0], ict_topology, method="robust")
    a2, p2, _ = align_many(heads[:2], ict_topology, method="robust")
    np.testing.assert_allclose(a1, a2[0], atol=1e-9)
    assert p1.angle_to(p2[0]) < 1e-9


def test_robust_plane_and_align_many_refuse_bad_meshes_with_our_errors(subject, ict_topology):
    """NaN coordinates, a truncated mesh and a ragged list gave LinAlgError, IndexError and numpy's
    "inhomogeneous shape" ValueError; out=input was accepted though the input is not to change."""
    S, _, A0 = subject
    v = S + A0
    with_nan = v.copy()
    with_nan[3] = np.nan
    with pytest.raises(MeshInputError, match="non-finite"):
        robust_plane(with_nan, ict_topology)
    with pytest.raises(MeshInputError, match="11248"):
        robust_plane(v[:50], ict_topology)
    with pytest.raises(MeshInputError, match=r"mesh 1 is \(11247, 3\)"):
        align_many([v, v[:-1]], ict_topology)
    stack = np.stack([v, S])
    before = stack.copy()
    with pytest.raises(MeshInputError, match="shares memory"):
        align_many(stack, ict_topology, out=stack)
    with pytest.raises(MeshInputError, match="shares memory"):
        align_many(stack, ict_topology, out=stack[::-1])
    np.testing.assert_array_equal(stack, before)
    out = np.empty_like(stack)
    assert align_many(stack, ict_topology, out=out)[0] is out
