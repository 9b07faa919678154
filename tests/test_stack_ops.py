"""The stack helpers of issue 15's build: per-mesh transforms, the finiteness check, threaded eigh.

Each replaces a plain numpy expression for speed; each is checked against that expression.
"""

from __future__ import annotations

import numpy as np
import pytest

from symfactor_core import _linalg
from symfactor_core.geometry import add_per_mesh, finite_rows, transform_stack
from symfactor_core.procrustes import symmetric_procrustes
from symfactor_core.synthetic import generate_ict_population


@pytest.mark.parametrize("n", [1, 15, 16, 17, 1000, 1013])   # below, at and off multiples of the tile
def test_add_per_mesh_equals_broadcasting(n):
    rng = np.random.default_rng(n)
    x = rng.normal(size=(5, n, 3)) * 100
    t = rng.normal(size=(5, 3))
    expected = x + t[:, None, :]
    out = x.copy()
    assert add_per_mesh(out, t) is out
    np.testing.assert_array_equal(out, expected)                         # bit for bit


def test_add_per_mesh_on_a_strided_stack():
    rng = np.random.default_rng(0)
    base = rng.normal(size=(4, 40, 6))
    view = base[:, :, ::2]                                                # not contiguous
    t = rng.normal(size=(4, 3))
    expected = view + t[:, None, :]
    add_per_mesh(view, t)
    np.testing.assert_array_equal(view, expected)


def test_transform_stack_new_and_in_place():
    rng = np.random.default_rng(1)
    x = rng.normal(size=(150, 37, 3)) * 50                                # 150 > one in-place block of 64
    lin = rng.normal(size=(150, 3, 3))
    t = rng.normal(size=(150, 3))
    expected = np.einsum("knj,kij->kni", x, lin) + t[:, None, :]
    before = x.copy()
    y = transform_stack(x, lin, t)
    np.testing.assert_allclose(y, expected, rtol=0, atol=1e-12)           # mm
    np.testing.assert_array_equal(x, before)                              # input untouched
    z = transform_stack(x, lin, t, out=x)
    assert z is x
    np.testing.assert_array_equal(x, y)                                   # in place: the same values


def test_finite_rows_finds_nan_inf_and_survives_overflow():
    x = np.ones((6, 10, 3))
    x[1, 3, 2] = np.nan
    x[2, 0, 0] = np.inf
    x[3, 5, 1] = -np.inf
    x[4] = 1e308                                                          # finite, but its sum overflows
    assert finite_rows(x).tolist() == [True, False, False, False, True, True]
    with np.errstate(over="ignore"):
        x32 = x.astype(np.float32)                                        # 1e308 -> inf
    assert finite_rows(x32).tolist() == [True, False, False, False, False, True]


def test_eigh_many_equals_eigh_and_restores_the_thread_limit():
    rng = np.random.default_rng(2)
    mats = [(lambda a: a @ a.T)(rng.normal(size=(60, 80))) for _ in range(3)]
    before = _linalg._controller().info()
    got = _linalg.eigh_many(mats)
    for (w, u), a in zip(got, mats):
        w0, u0 = _linalg.eigh(a)
        np.testing.assert_array_equal(w, w0)
        np.testing.assert_array_equal(u, u0)
    assert [m["num_threads"] for m in _linalg._controller().info()] == [m["num_threads"] for m in before]


def test_symmetric_procrustes_overwrite_input():
    pop = generate_ict_population(6, seed=3)
    x = pop.vertices - pop.vertices.mean(axis=1, keepdims=True)
    keep = x.copy()
    ref = symmetric_procrustes(x)
    np.testing.assert_array_equal(x, keep)                                # default: input untouched
    res = symmetric_procrustes(x, overwrite_input=True)
    assert res.aligned is x
    np.testing.assert_array_equal(res.aligned, ref.aligned)
