"""The demo data of the viewer, built only from the shipped ``ict_head.npz`` (no Qt, no VTK).

The demo model is the ICT-FaceKit identity model split into its symmetric and antisymmetric
modes (``identity_mode_asym_energy`` 0 / 1; the one mixed mode is split into both), so it is
deterministic and needs no model building. The demo subject is a seeded head drawn from it with
its asymmetry exaggerated and a known pose, so the symmetry and compare views show something.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from symfactor_core.errors import MeshInputError
from symfactor_core.topology import SymmetricTopology

from .state import Subject, ViewModel

__all__ = ["DATA_DIR", "demo_arrays", "demo_model", "demo_subject", "demo_pose"]

DATA_DIR = Path(__file__).resolve().parents[1] / "resources" / "data"


@lru_cache(maxsize=1)
def demo_arrays() -> dict[str, np.ndarray]:
    """Read-only arrays of ``resources/data/ict_head.npz``."""
    path = DATA_DIR / "ict_head.npz"
    if not path.exists():
        raise MeshInputError("the demo data file is missing; reinstall symfactor", path)
    with np.load(path, allow_pickle=False) as d:
        out = {k: d[k] for k in ("vertices", "triangles", "pairs", "midline", "identity_modes",
                                  "identity_mode_asym_energy")}
    for a in out.values():
        a.setflags(write=False)
    return out


@lru_cache(maxsize=1)
def _demo_topology() -> SymmetricTopology:
    d = demo_arrays()
    return SymmetricTopology.from_pairs(d["pairs"], len(d["vertices"]), d["midline"])


def demo_model(n_sym: int | None = None, n_asym: int | None = None) -> ViewModel:
    """The demo symmetry-factored model (ICT identity modes split by symmetry).

    Returns
    -------
    ViewModel
        Mean = the neutral ICT head (11,248 vertices); 75 symmetric modes in the reduced space
        and 26 antisymmetric modes, each with its SD in mm, ordered by SD. Built once and shared
        (treat it as read-only).
    """
    if n_sym is None and n_asym is None:
        return _demo_model_cached()
    return _build_demo_model(n_sym, n_asym)


@lru_cache(maxsize=1)
def _demo_model_cached() -> ViewModel:
    return _build_demo_model(None, None)


def _build_demo_model(n_sym: int | None, n_asym: int | None) -> ViewModel:
    d = demo_arrays()
    topo = _demo_topology()
    mean = topo.symmetric_part(d["vertices"].astype(np.float64))
    modes = d["identity_modes"].astype(np.float64)
    sym = topo.symmetric_part(modes)
    asym = topo.asymmetric_part(modes)
    energy = d["identity_mode_asym_energy"]
    keep_s = energy < 0.99  # 74 symmetric modes + the symmetric part of the mixed one
    keep_a = energy > 0.01  # 25 antisymmetric modes + the antisymmetric part of the mixed one
    red = topo.reduce(sym[keep_s])  # (ks, R); T red == sym exactly, so +1 SD is the ICT mode
    flat_a = asym[keep_a].reshape(int(keep_a.sum()), -1)
    vm = ViewModel.from_arrays(
        mean, d["triangles"].astype(np.int64),
        {"sym": (red, np.ones(red.shape[0])), "asym": (flat_a, np.ones(flat_a.shape[0]))},
        topology=topo, mean_reduced=topo.reduce(mean), name="demo (ICT identity modes)",
    )
    if n_sym is not None or n_asym is not None:
        from .state import ModeGroup

        for g, n in (("sym", n_sym), ("asym", n_asym)):
            if n is not None:
                m = vm.groups[g]
                vm.groups[g] = ModeGroup(g, m.basis[:n], m.std[:n], m.ratio[:n], m.reduced)
    return vm


def demo_pose() -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Known pose of the demo subject: (R (3, 3), t (3,) mm), posed = canonical @ R.T + t."""
    ay, az = np.radians(12.0), np.radians(6.0)
    ry = np.array([[np.cos(ay), 0, np.sin(ay)], [0, 1, 0], [-np.sin(ay), 0, np.cos(ay)]])
    rz = np.array([[np.cos(az), -np.sin(az), 0], [np.sin(az), np.cos(az), 0], [0, 0, 1]])
    return rz @ ry, np.array([8.0, -4.0, 3.0])


def demo_subject(seed: int = 0, asym_gain: float = 4.0, posed: bool = True) -> Subject:
    """A seeded demo head: neutral + identity modes with N(0, 1) weights (asymmetric ones x gain).

    Parameters
    ----------
    seed : int
    asym_gain : float
        Factor on the antisymmetric modes' weights, to make the asymmetry visible.
    posed : bool
        Apply :func:`demo_pose` (rotation 12 deg about y then 6 deg about z, translation).
    """
    d = demo_arrays()
    topo = _demo_topology()
    rng = np.random.default_rng(seed)
    c = rng.standard_normal(d["identity_modes"].shape[0])
    c = np.where(d["identity_mode_asym_energy"] > 0.5, asym_gain * c, c)
    v = d["vertices"].astype(np.float64) + np.tensordot(c, d["identity_modes"].astype(np.float64), axes=1)
    if posed:
        r, t = demo_pose()
        v = v @ r.T + t
    return Subject(name=f"demo subject {seed}", vertices=v, faces=d["triangles"].astype(np.int64),
                   path=None, topology=topo)
