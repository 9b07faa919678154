"""The NICP's linear solver (§5.1): the symmetric morph's preconditioned CG solves the true system.

The preconditioner uses left-right averaged match weights; with a hole on one side the weights are
not mirror-symmetric, so CG has to absorb the difference, and the preconditioner is made again with
the current weights when CG becomes slow (``solver.REFACTOR_AFTER``). Checked against a direct
sparse solve of each coordinate block's whole matrix.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.sparse.linalg import spsolve

from symfactor_core.correspondence import solver as solver_mod
from symfactor_core.correspondence.solver import Parameterisation
from symfactor_core.correspondence.surface import mesh_edges
from symfactor_core.datasets import load_dataset


@pytest.fixture(scope="module")
def param():
    head = load_dataset("ict_head")
    v = head.topology.symmetric_part(head.vertices) / 400.0  # about the NICP's unit-diagonal frame
    e = mesh_edges(head.faces)
    e = np.unique(np.sort(np.concatenate([e, head.topology.mirror[e]]), axis=1), axis=0)
    return Parameterisation(v, e, head.topology, "bending", 5.0), head


def _weights(head, rng, hole_side: float) -> np.ndarray:
    """Match weights 0/1 with a hole on one side of the head (x > 0 is the subject's left)."""
    v = head.vertices
    w = (rng.random(len(v)) > 0.05).astype(float)
    centre = v[np.argmax(hole_side * v[:, 0])]
    w[np.linalg.norm(v - centre, axis=1) < 40.0] = 0.0  # a 40 mm hole on that side only
    return w


def _direct(param, blocks, w, target):
    rhs = target - w[:, None] * param.v
    out = np.empty_like(rhs)
    for block in blocks:
        cols, reg = block[0], block[1]
        out[:, cols] = spsolve((reg + sp.diags(w)).tocsc(), rhs[:, cols]).reshape(len(w), -1)
    return out


def test_symmetric_solver_matches_direct_solve_with_one_sided_hole(param):
    par, head = param
    rng = np.random.default_rng(16)
    solver = par.solver(0.2, 5.0, 0.0)
    target_mm = head.vertices + rng.normal(0.0, 2.0, head.vertices.shape)
    p = par.initial()
    counts = []
    for hole in (1.0, -1.0, 1.0):  # the weights change between solves: the hole moves side
        w = _weights(head, rng, hole)
        target = (target_mm / 400.0) * w[:, None]
        p = solver.solve(w, target, p)
        exact = _direct(par, solver.blocks, w, target)
        # CG stops at 1e-4 of the right-hand side's norm. In mm (x 400): 0.012-0.055 mm at worst
        # (inside the hole, where only the regulariser holds the vertices), 0.001 mm at the 99th
        # percentile; the averaged weights' solution alone (the preconditioner) is 200 mm off
        err_mm = 400.0 * np.linalg.norm(p - exact, axis=1)
        assert err_mm.max() < 0.1 and np.percentile(err_mm, 99) < 0.005, (err_mm.max(), np.percentile(err_mm, 99))
        counts.append(list(solver.cg_its))
    # the hole moving side made CG slow (21 and 24 steps against 10 and 14 after the
    # factorisation: more than REFACTOR_AFTER and half again the fresh count), so both blocks were
    # factorised again for the third solve, which then took 12 and 13 steps
    assert counts[1][0] > solver_mod.REFACTOR_AFTER and counts[1][1] > solver_mod.REFACTOR_AFTER, counts
    assert solver.refactorised == [2, 2], solver.refactorised
    assert max(counts[2]) < min(counts[1]), counts


def test_pcg_counts_its_steps_and_solves_a_small_system():
    rng = np.random.default_rng(3)
    m = rng.normal(size=(30, 30))
    a = m @ m.T + 30 * np.eye(30)
    b = rng.normal(size=(30, 2))
    calls = []

    def apply(x):
        calls.append(1)
        return a @ x

    x, n_it = solver_mod.pcg_counted(apply, b, np.zeros_like(b), lambda r: r / np.diag(a)[:, None], 1e-10, 100)
    np.testing.assert_allclose(x, np.linalg.solve(a, b), rtol=1e-8, atol=1e-10)
    assert n_it == len(calls) - 1 > 0  # one product for the first residual, one per step


def test_preconditioner_is_made_again_when_cg_is_slow(param, monkeypatch):
    par, head = param
    rng = np.random.default_rng(17)
    target = head.vertices / 400.0
    made = []
    orig = par.half_factor

    def counting(*args):
        made.append(args[:2])
        return orig(*args)

    monkeypatch.setattr(par, "half_factor", counting)
    solver = par.solver(0.2, 5.0, 0.0)
    w = _weights(head, rng, 1.0)
    solver.solve(w, target * w[:, None], par.initial())
    first = len(made)
    assert first == 4  # x: symmetric and antisymmetric fields; y, z: the same
    # a solve whose CG is fast keeps the factorisation; one that was slow gets a new one
    solver.cg_its = [0, 0]
    solver.solve(w, target * w[:, None], par.initial())
    assert len(made) == first
    solver.cg_its = [solver_mod.REFACTOR_AFTER + 1, 0]
    solver.solve(w, target * w[:, None], par.initial())
    assert made[first:] == [(0, 0), (0, 1)]  # only the slow block (x) was made again
