"""Symmetric topology (§4): validation, sym(i), the paper's order, reduce / expand."""

from __future__ import annotations

import numpy as np
import pytest

from symfactor_core.errors import MeshInputError, TopologyError
from symfactor_core.topology import SymmetricTopology


def test_ict_topology_sizes(ict_topology, ict_npz):
    t = ict_topology
    assert (t.n_vertices, t.n_pairs, t.n_midline) == (11248, 5524, 200)
    assert t.n_reduced == 3 * 5524 + 2 * 200
    np.testing.assert_array_equal(t.mirror, ict_npz["mirror"])
    # left = +x (the subject's left) on the neutral head
    assert np.all(ict_npz["vertices"][t.left, 0] > 0)


def test_from_mirror_equals_from_pairs(ict_topology, ict_npz):
    t = SymmetricTopology.from_mirror(ict_npz["mirror"], ict_npz["vertices"])
    assert t == ict_topology


def test_sym_is_involution_and_paper_order(ict_topology):
    t = ict_topology
    i = np.arange(t.n_vertices)
    np.testing.assert_array_equal(t.sym(t.sym(i)), i)
    order = t.order
    assert sorted(order.tolist()) == i.tolist()
    # in the paper's order, sym(i) = i + M + S for the first M entries (§4)
    m, s = t.n_pairs, t.n_midline
    pos = np.empty_like(order)
    pos[order] = i
    np.testing.assert_array_equal(pos[t.sym(order[:m])], np.arange(m) + m + s)
    np.testing.assert_array_equal(pos[t.sym(order[m:m + s])], np.arange(m, m + s))
    assert t.sym(int(t.left[0])) == int(t.right[0])


def test_reduced_representation_round_trip(ict_topology, rng):
    t = ict_topology
    xs = rng.normal(size=(4, t.n_reduced))
    full = t.expand(xs)
    assert full.shape == (4, t.n_vertices, 3)
    assert all(t.is_symmetric(f, atol=0.0) for f in full)
    np.testing.assert_array_equal(t.reduce(full), xs)
    assert np.all(full[:, t.midline, 0] == 0.0)


def test_expand_adjoint_and_weights(ict_topology, rng):
    t = ict_topology
    xs = rng.normal(size=t.n_reduced)
    x = rng.normal(size=(t.n_vertices, 3))
    lhs = np.dot(t.expand_adjoint(x), xs)
    rhs = np.dot(x.ravel(), t.expand(xs).ravel())
    assert abs(lhs - rhs) < 1e-9 * abs(rhs)
    np.testing.assert_allclose(np.sum(t.expand(xs) ** 2), np.sum(t.reduced_weights() * xs**2))
    basis = rng.normal(size=(3, t.n_reduced))
    np.testing.assert_allclose(t.expand_basis(basis), t.expand(basis).reshape(3, -1))


def test_symmetric_and_asymmetric_parts(ict_topology, rng):
    t = ict_topology
    x = rng.normal(size=(2, t.n_vertices, 3))
    s, a = t.symmetric_part(x), t.asymmetric_part(x)
    np.testing.assert_allclose(s + a, x, atol=1e-12)
    np.testing.assert_allclose(t.reflect(s), s, atol=1e-12)
    np.testing.assert_allclose(t.reflect(a), -a, atol=1e-12)
    assert not t.is_symmetric(x[0])
    assert x.flags.writeable and np.all(np.isfinite(x))  # inputs untouched


def test_small_explicit_topology():
    # 5 vertices: pairs (0, 3), (1, 4), midline 2
    t = SymmetricTopology.from_pairs([[0, 3], [1, 4]], 5)
    np.testing.assert_array_equal(t.mirror, [3, 4, 2, 0, 1])
    np.testing.assert_array_equal(t.midline, [2])
    np.testing.assert_array_equal(t.order, [0, 1, 2, 3, 4])
    np.testing.assert_array_equal(t.side(), [1, 1, 0, -1, -1])
    v = np.array([[1.0, 2, 3], [4, 5, 6], [0, 7, 8], [-1, 2, 3], [-4, 5, 6]])
    np.testing.assert_array_equal(t.reduce(v), [1, 2, 3, 4, 5, 6, 7, 8])
    np.testing.assert_array_equal(t.expand(t.reduce(v)), v)


@pytest.mark.parametrize(
    "mirror, match",
    [
        ([1, 2, 0], "not an involution"),
        ([0, 5, 2], "not a vertex index"),
        ([], "empty"),
        ([0.5, 1, 2], "whole vertex indices"),
    ],
)
def test_bad_mirror(mirror, match):
    with pytest.raises(TopologyError, match=match):
        SymmetricTopology.from_mirror(mirror)


@pytest.mark.parametrize(
    "pairs, n, midline, match",
    [
        ([[0, 1], [1, 2]], 4, None, "appears in 2 pairs"),
        ([[0, 0]], 2, None, "to itself"),
        ([[0, 9]], 4, None, "outside"),
        ([[0, 1]], 4, [2], "neither in a pair nor on the midline"),
        ([[0, 1]], 3, [1, 2], "both in a pair and on the midline"),
        ([[0, 1, 2]], 3, None, r"\(M, 2\)"),
    ],
)
def test_bad_pairs(pairs, n, midline, match):
    with pytest.raises(TopologyError, match=match):
        SymmetricTopology.from_pairs(pairs, n, midline)


def test_check_vertices_errors(ict_topology):
    with pytest.raises(MeshInputError, match="11248"):
        ict_topology.check_vertices(np.zeros((10, 3)), "scan.ply")
    bad = np.zeros((11248, 3))
    bad[5, 1] = np.nan
    with pytest.raises(MeshInputError, match="non-finite"):
        ict_topology.check_vertices(bad, "scan.ply")
    with pytest.raises(MeshInputError, match="expected 3M"):
        ict_topology.expand(np.zeros(7))


def test_serialisation_round_trip(ict_topology):
    assert SymmetricTopology.from_arrays(ict_topology.to_arrays()) == ict_topology


def test_one_pass_reduce_symmetric_is_bit_identical(ict_topology, rng):
    t = ict_topology
    x = rng.normal(0, 50.0, size=(3, t.n_vertices, 3))
    assert np.array_equal(t.reduce_symmetric(x), t.reduce(t.symmetric_part(x)))
    assert np.array_equal(t.reduce_symmetric(x[0]), t.reduce(t.symmetric_part(x[0])))


def test_swap_and_pair_difference(ict_topology, rng):
    t = ict_topology
    x = rng.normal(size=(2, t.n_vertices, 3))
    np.testing.assert_array_equal(t.swap(x), x[:, t.mirror])
    np.testing.assert_array_equal(t.pair_difference(x), x[:, t.left] - x[:, t.right])


# ---------------------------------------------------------------------- from_mirror: sides by geometry (issue 13, item 4)
def _scrambled_mirror(topo, rng):
    """The topology's mirror array with the vertices renumbered at random (so index order says nothing)."""
    perm = rng.permutation(topo.n_vertices)           # new index of old vertex i is perm[i]
    mirror = np.empty(topo.n_vertices, dtype=np.int64)
    mirror[perm] = perm[topo.mirror]
    return perm, mirror


def test_from_mirror_without_vertices_refuses(ict_npz):
    with pytest.raises(TopologyError, match="pass the mesh's vertices"):
        SymmetricTopology.from_mirror(ict_npz["mirror"])
    # the explicit provisional form keeps the index order, which on ICT puts the subject's RIGHT
    # in `left` for 82 % of the pairs (and the left for the rest): index order means nothing
    prov = SymmetricTopology.from_mirror(ict_npz["mirror"], provisional=True)
    assert np.all(prov.left < prov.right)
    assert 0.8 < np.mean(ict_npz["vertices"][prov.left, 0] < 0) < 0.85


@pytest.mark.parametrize("tilt_deg", [0.0, 30.0])
def test_from_mirror_orients_by_geometry_in_a_tilted_pose(ict_topology, ict_npz, rng, tilt_deg):
    """Renumbered vertices, head tilted about y and z and moved: left is still the subject's left."""
    from scipy.spatial.transform import Rotation

    perm, mirror = _scrambled_mirror(ict_topology, rng)
    v = np.empty_like(ict_npz["vertices"], dtype=np.float64)
    r = Rotation.from_euler("yz", [tilt_deg, -tilt_deg / 2], degrees=True).as_matrix()
    v[perm] = ict_npz["vertices"].astype(np.float64) @ r.T + [40.0, -15.0, 7.0]
    t = SymmetricTopology.from_mirror(mirror, v)
    np.testing.assert_array_equal(np.sort(t.left), np.sort(perm[ict_topology.left]))
    np.testing.assert_array_equal(np.sort(t.midline), np.sort(perm[ict_topology.midline]))


def test_from_mirror_refuses_when_geometry_cannot_decide(ict_topology, ict_npz):
    v = ict_npz["vertices"].astype(np.float64)
    quarter = v @ np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]]).T     # 90° about z: the plane normal is y
    with pytest.raises(TopologyError, match="cannot tell the subject's left"):
        SymmetricTopology.from_mirror(ict_npz["mirror"], quarter)
    # one pair whose two vertices are equally far from the plane
    flat = v.copy()
    i, j = int(ict_topology.left[0]), int(ict_topology.right[0])
    flat[i, 0] = flat[j, 0] = 0.0
    with pytest.raises(TopologyError, match=rf"pair \({min(i, j)}, {max(i, j)}\)"):
        SymmetricTopology.from_mirror(ict_npz["mirror"], flat)
