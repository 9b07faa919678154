"""The Procrustes ANOVA of object symmetry as one table, with replicates, in three conventions.

What ``symfactor anova`` prints and writes, and what a dataset store with a ``replicate``
column can call: :func:`replicate_design` turns per-mesh individual and replicate ids (or a
``subject,individual,replicate`` table) into the design, :func:`anova_table` runs
:func:`symfactor_core.asymmetry.object_symmetry` and
:func:`~symfactor_core.asymmetry.procrustes_anova` once and reports every row (SS, df, MS, F,
parametric p and, with ``permutations``, the residual-randomisation p) under our ``exact``
degrees of freedom and in Morpho's (``procAOVsym``) and geomorph's (``bilat.symmetry``)
conventions. ``docs/anova.md`` maps the names.

Units: ``exact`` rows are in mm^2. ``morpho`` and ``geomorph`` rows are in the peers' units:
Procrustes (unit centroid size, dimensionless) with a scaled GPA, mm^2 without; geomorph's SS
and MS are twice Morpho's (its rows are the 2n configurations). The permutation p-values do
not depend on the convention (the df only scale F by a constant), so they are computed once.
"""

from __future__ import annotations

import csv
from collections.abc import Hashable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

from .asymmetry import ProcrustesAnova, Scaling, Tangent, object_symmetry, permutation_count, procrustes_anova
from .errors import FittingError, MeshInputError
from .files import read_input_bytes
from .topology import SymmetricTopology

__all__ = ["ReplicateDesign", "read_replicate_table", "replicate_design", "AnovaTable", "anova_table",
           "CONVENTIONS", "COLUMNS"]

#: The conventions of :func:`anova_table`, in table order.
CONVENTIONS = ("exact", "morpho", "geomorph")

#: Columns of a row of :meth:`AnovaTable.rows`.
COLUMNS = ("convention", "effect", "SS", "df", "MS", "F", "p", "p_perm", "permutations", "units")


@dataclass(frozen=True)
class ReplicateDesign:
    """Which individual each mesh is of, and which replicate.

    Attributes
    ----------
    individuals : tuple of str
        One id per mesh; meshes sharing an id are replicates of one individual.
    replicates : tuple of str
        One replicate id per mesh (unique within an individual).
    """

    individuals: tuple[str, ...]
    replicates: tuple[str, ...]

    @property
    def n_replicates(self) -> int:
        return len(self.individuals) // len(set(self.individuals))


def _text(v: Hashable) -> str:
    return str(v).strip()


def replicate_design(individuals: Sequence[Hashable], replicates: Sequence[Hashable] | None = None
                     ) -> ReplicateDesign:
    """Check a replicate design: one individual (and replicate) id per mesh, balanced, no repeats.

    Parameters
    ----------
    individuals : sequence of ids, one per mesh
    replicates : sequence of ids, one per mesh, optional
        Default: the order of appearance within each individual (1, 2, ...).

    Raises
    ------
    FittingError
        A bare string for ``individuals`` or ``replicates`` (read as one id per character
        before), counts that differ, an unbalanced design, a replicate id given twice for one individual,
        or fewer than two individuals; the message says which.
    """
    if isinstance(individuals, (str, bytes)) or isinstance(replicates, (str, bytes)):
        raise FittingError("individuals and replicates must be sequences of ids, one per mesh (e.g. "
                           "['a', 'a', 'b', 'b']), not one string")
    ind = tuple(_text(i) for i in individuals)
    if any(not i for i in ind):
        raise FittingError("an individual id is empty; give every mesh the id of the person it shows")
    if replicates is None:
        seen: dict[str, int] = {}
        reps = []
        for i in ind:
            seen[i] = seen.get(i, 0) + 1
            reps.append(str(seen[i]))
        rep = tuple(reps)
    else:
        rep = tuple(_text(r) for r in replicates)
        if len(rep) != len(ind):
            raise FittingError(f"{len(rep)} replicate ids were given for {len(ind)} meshes; give one per mesh")
    pairs: dict[tuple[str, str], int] = {}
    for k, key in enumerate(zip(ind, rep)):
        if key in pairs:
            raise FittingError(f"individual {key[0]!r} has replicate {key[1]!r} twice (meshes {pairs[key] + 1} "
                               f"and {k + 1}); each scan of a person needs its own replicate id")
        pairs[key] = k
    counts: dict[str, int] = {}
    for i in ind:
        counts[i] = counts.get(i, 0) + 1
    if len(counts) < 2:
        raise FittingError("the ANOVA needs at least two individuals")
    if min(counts.values()) != max(counts.values()):
        few = min(counts, key=counts.__getitem__)
        many = max(counts, key=counts.__getitem__)
        raise FittingError(f"every individual needs the same number of replicates: {few!r} has {counts[few]}, "
                           f"{many!r} has {counts[many]}; drop the extra scans or add the missing ones")
    return ReplicateDesign(ind, rep)


def read_replicate_table(path: str | Path) -> dict[str, tuple[str, str]]:
    """Read a ``subject,individual,replicate`` CSV (a header line with those names, any column order).

    ``subject`` names a mesh: its file name or its file name without the extension. The
    ``replicate`` column may be left out (replicates are then numbered in the order of the
    meshes).

    Returns
    -------
    dict subject -> (individual, replicate or "")

    Raises
    ------
    MeshInputError
        Unreadable file, missing columns, a subject listed twice, empty cells.
    """
    p = Path(path)
    raw = read_input_bytes(p, "replicate table")
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise MeshInputError("is not a UTF-8 text file; save the replicate table as CSV", p) from None
    rows = list(csv.reader(line for line in text.splitlines() if line.strip() and not line.lstrip().startswith("#")))
    if not rows:
        raise MeshInputError("is empty; it needs a header 'subject,individual,replicate' and one line per mesh", p)
    head = [h.strip().lower() for h in rows[0]]
    if "subject" not in head or "individual" not in head:
        raise MeshInputError(f"needs a header line with the columns subject, individual (and replicate); "
                             f"the first line is {','.join(rows[0])!r}", p)
    cs, ci = head.index("subject"), head.index("individual")
    cr = head.index("replicate") if "replicate" in head else None
    out: dict[str, tuple[str, str]] = {}
    for n, row in enumerate(rows[1:], start=2):
        need = max(cs, ci, cr if cr is not None else 0)
        if len(row) <= need:
            raise MeshInputError(f"line {n} has {len(row)} columns, the header {len(head)}", p)
        subj, ind = row[cs].strip(), row[ci].strip()
        rep = row[cr].strip() if cr is not None else ""
        if not subj or not ind or (cr is not None and not rep):
            raise MeshInputError(f"line {n} has an empty cell; every mesh needs a subject, an individual"
                                 + (" and a replicate" if cr is not None else ""), p)
        if subj in out:
            raise MeshInputError(f"lists subject {subj!r} twice (line {n})", p)
        out[subj] = (ind, rep)
    return out


def design_for_meshes(table: Mapping[str, tuple[str, str]], names: Sequence[str], source: str | Path = ""
                      ) -> ReplicateDesign:
    """The design of meshes named ``names`` (file names) from a table of :func:`read_replicate_table`.

    A mesh matches a row by its file name or its stem. Every mesh must have a row; rows for
    meshes not given are an error too (a typo would otherwise drop a scan silently).
    """
    ind, rep, used, missing = [], [], set(), []
    for name in names:
        stem = Path(name).stem
        key = name if name in table else stem if stem in table else None
        if key is None:
            missing.append(name)
            continue
        used.add(key)
        ind.append(table[key][0])
        rep.append(table[key][1])
    where = f"{source}: " if source else ""
    if missing:
        raise MeshInputError(f"{where}no line for {len(missing)} mesh(es): {', '.join(missing[:5])}"
                             + (" ..." if len(missing) > 5 else "") + "; add a line 'subject,individual,replicate' "
                             "for each")
    extra = sorted(set(table) - used)
    if extra:
        raise MeshInputError(f"{where}lists {len(extra)} subject(s) that are not among the meshes: "
                             f"{', '.join(extra[:5])}" + (" ..." if len(extra) > 5 else ""))
    return replicate_design(ind, None if all(r == "" for r in rep) else rep)


@dataclass(frozen=True)
class AnovaTable:
    """The ANOVA in the three conventions, with how it was made.

    Attributes
    ----------
    tables : dict convention -> ProcrustesAnova
        ``exact`` in mm^2, ``morpho`` and ``geomorph`` under their degrees of freedom.
    scale : bool
    tangent, scaling : str
    n_meshes : int
    settings : dict
    """

    tables: dict[str, ProcrustesAnova]
    scale: bool
    tangent: str
    scaling: str
    n_meshes: int
    settings: dict = field(default_factory=dict)

    def rows(self) -> list[dict]:
        """One dict per convention and effect, keys :data:`COLUMNS`."""
        out = []
        for conv in CONVENTIONS:
            t = self.tables[conv]
            for r in t.rows:
                if conv == "exact":
                    ss, ms, units = r.ss, r.ms, "mm^2"
                else:
                    factor = 2.0 if conv == "geomorph" else 1.0
                    ss, ms = (r.ss_shape, r.ms_shape) if self.scale else (r.ss, r.ms)
                    ss, ms = factor * ss, factor * ms
                    units = "Procrustes (unit centroid size)" if self.scale else "mm^2"
                out.append({"convention": conv, "effect": r.effect, "SS": ss, "df": r.df, "MS": ms, "F": r.f,
                            "p": r.p, "p_perm": r.p_perm, "permutations": t.n_permutations, "units": units})
        return out


def anova_table(shapes: ArrayLike, topology: SymmetricTopology, design: ReplicateDesign | None = None, *,
                scale: bool = False, tangent: Tangent = "none", scaling: Scaling = "full",
                permutations: int = 999, seed: int | None = 0) -> AnovaTable:
    """Object-symmetry Procrustes ANOVA of meshes, every row in the three conventions.

    Parameters
    ----------
    shapes : (n, N, 3) float, mm, any pose
        One row per mesh (replicates are separate rows).
    topology : SymmetricTopology
    design : ReplicateDesign, optional
        Individuals and replicates (:func:`replicate_design`); None: every mesh its own
        individual (no measurement-error row, and no F for individual x side).
    scale, tangent, scaling
        As :func:`symfactor_core.asymmetry.object_symmetry` (Morpho's defaults: ``scale=True,
        tangent="orp"``; geomorph's: ``scaling="partial"`` too).
    permutations : int
        Residual-randomisation permutations (geomorph's default 999); 0 for parametric p only.
    seed : int or None

    Returns
    -------
    AnovaTable

    Raises
    ------
    MeshInputError
        Meshes that are not a (n, N, 3) stack of the topology (a list of meshes of different
        vertex counts included) or not finite.
    FittingError
        ``permutations`` not a whole number >= 0, a design of another mesh count, or the
        errors of :func:`~symfactor_core.asymmetry.object_symmetry` and
        :func:`~symfactor_core.asymmetry.procrustes_anova`.
    """
    permutations = permutation_count(permutations)  # before the GPA, not after it
    x = np.asarray(topology.check_vertices(shapes, "meshes"), dtype=float)
    if x.ndim != 3:
        raise MeshInputError(f"the ANOVA needs a stack of meshes (n, N, 3), got shape {x.shape}")
    if design is not None and len(design.individuals) != x.shape[0]:
        raise FittingError(f"the design has {len(design.individuals)} meshes, the data {x.shape[0]}")
    osym = object_symmetry(x, topology, scale=scale, individuals=None if design is None else design.individuals,
                           tangent=tangent, scaling=scaling)
    exact = procrustes_anova(osym, topology, df_convention="exact", permutations=permutations, seed=seed)
    tables = {"exact": exact}
    perm = {r.effect: r.p_perm for r in exact.rows}
    for conv in ("morpho", "geomorph"):
        t = procrustes_anova(osym, topology, df_convention=conv)
        rows = tuple(type(r)(**{**r.__dict__, "p_perm": perm[r.effect]}) for r in t.rows)
        tables[conv] = ProcrustesAnova(rows, t.df_convention, t.n_individuals, t.n_replicates, exact.n_permutations,
                                       exact.seed, t.centroid_size)
    settings = {"scale": bool(scale), "tangent": tangent, "scaling": scaling, "n_meshes": int(x.shape[0]),
                **exact.settings(), "df_convention": list(CONVENTIONS), "n_pairs": topology.n_pairs,
                "n_midline": topology.n_midline}
    return AnovaTable(tables, bool(scale), str(tangent), str(scaling), int(x.shape[0]), settings)
