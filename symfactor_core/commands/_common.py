"""Pieces shared by the command modules: progress bars, reading scans, the template."""

from __future__ import annotations

import argparse
import sys
from collections import Counter
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from tqdm import tqdm

from ..correspondence.template import Template, check_mesh_against_template, resolve_template
from ..errors import MeshInputError, SymfactorError
from ..io import MESH_EXTENSIONS, Mesh, mesh_files_in, read_mesh
from ..progress import Progress, report
from ..store import DatasetStore, is_store, member_path, split_member
from ..symmetrise import DEFAULT_METHOD, DEFAULT_WEIGHT, METHOD_LABELS, METHODS

__all__ = ["StageBars", "read_inputs", "expand_inputs", "Template", "resolve_template", "load_scans",
           "add_template_arguments", "add_skip_bad_argument", "report_skipped", "bad_inputs_error",
           "store_template", "single_store"]


class StageBars:
    """A progress callback (:mod:`symfactor_core.progress`) that draws a tqdm bar on stderr.

    Called as ``bars(done, total, text)``: one bar per computation, its label the current
    ``text`` (the stage name, e.g. "symmetrise"); a new bar starts when ``total`` changes or
    the count goes back (the next computation given the same callback). Bars are off with
    ``quiet`` and when stderr is not a terminal.
    """

    def __init__(self, quiet: bool = False) -> None:
        self.quiet = quiet
        self._bar: tqdm | None = None

    def __call__(self, done: int, total: int, text: str = "") -> None:
        if self.quiet:
            return
        done, total = int(done), int(total)
        bar = self._bar
        if bar is None or bar.total != total or done < bar.n:
            if bar is not None:
                bar.close()
            bar = self._bar = self._new(total, str(text))
        if text:
            bar.set_description_str(f"{text:<10}", refresh=False)
        bar.n = done
        bar.refresh()
        if done >= total:
            bar.close()
            self._bar = None

    @staticmethod
    def _new(total: int, text: str) -> tqdm:
        return tqdm(total=total, desc=f"{text:<10}", unit="step", file=sys.stderr, leave=True,
                    dynamic_ncols=True, disable=None)  # None: off when not a terminal

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None


def expand_inputs(paths: Sequence[str | Path]) -> list[Path]:
    """The mesh files named by ``paths``: files as given, folders expanded.

    A folder gives every file in it with a mesh extension (not recursive, hidden files
    skipped, sorted by name), as :func:`symfactor_core.io.read_meshes` does. A dataset store
    (:mod:`symfactor_core.store`) gives one :func:`~symfactor_core.store.member_path` per
    committed subject, in row order (:func:`read_inputs` reads them from the store).

    Raises
    ------
    MeshInputError
        A folder holds no mesh files, or nothing at all was given.
    """
    files: list[Path] = []
    for p in map(Path, paths):
        if not p.is_dir():
            files.append(p)
            continue
        if is_store(p):
            ids = DatasetStore.open(p).subject_ids()
            if not ids:
                raise MeshInputError("the dataset store holds no subjects yet (add some with 'symfactor dataset append')", p)
            files.extend(member_path(p, s) for s in ids)
            continue
        found = mesh_files_in(p)
        if not found:
            raise MeshInputError(
                "the folder contains no mesh files (" + ", ".join(MESH_EXTENSIONS) + ")", p)
        files.extend(found)
    if not files:
        raise MeshInputError("no mesh files were given")
    return files


def bad_inputs_error(bad: Sequence[str], total: int, skip_flag: bool = True) -> MeshInputError:
    """One error naming every unusable input (at most ten spelled out)."""
    shown = "; ".join(m.rstrip().rstrip(".") for m in bad[:10]) + (f"; and {len(bad) - 10} more" if len(bad) > 10 else "")
    advice = "fix or remove them" + (", or pass --skip-bad to go on without them" if skip_flag else "")
    return MeshInputError(f"{len(bad)} of {total} inputs cannot be used: {shown}; {advice}")


def read_inputs(paths: Sequence[str], progress: Progress | None = None, skip_bad: bool = False,
                bad: list[str] | None = None) -> list:
    """Read mesh files and folders of mesh files, in the order given (folders sorted by name).

    Every file is read before anything is reported, so that all bad files are named at once.

    Parameters
    ----------
    paths : sequence of str
    progress : callable, optional
        ``progress(done, total, "read")``, after each file.
    skip_bad : bool
        Leave unreadable files out (their messages are appended to ``bad``) instead of failing.
    bad : list of str, optional
        Receives one message per file left out.

    Returns
    -------
    list of io.Mesh

    Raises
    ------
    MeshInputError
        Naming every unreadable file (without ``skip_bad``), or when no file can be read.
    """
    files = expand_inputs(paths)
    meshes, errors = [], []
    stored = _read_store_members(files)
    for k, path in enumerate(files):
        try:
            meshes.append(stored[path] if path in stored else read_mesh(path))
        except SymfactorError as exc:
            if len(files) == 1:
                raise  # one input: its own message says it all
            errors.append(str(exc))
        report(progress, k + 1, len(files), "read")
    _settle_bad(errors, len(files), skip_bad, bad, bool(meshes))
    return meshes


def _read_store_members(files: Sequence[Path]) -> dict[Path, Mesh]:
    """The meshes of every store member among ``files``, read one store at a time (rows in bulk)."""
    by_store: dict[Path, list[tuple[Path, str]]] = {}
    for f in files:
        if (hit := split_member(f)) is not None:
            by_store.setdefault(hit[0], []).append((f, hit[1]))
    out: dict[Path, Mesh] = {}
    for store_path, members in by_store.items():
        store = DatasetStore.open(store_path)
        row = {s: i for i, s in enumerate(store.subject_ids())}
        missing = [s for _, s in members if s not in row]
        if missing:
            raise MeshInputError(f"holds no subject {missing[0]!r}", store_path)
        verts = store.vertices()
        faces = store.faces()
        for f, s in members:
            out[f] = Mesh(verts[row[s]].astype(np.float64), faces, path=f)
    return out


def single_store(paths: Sequence[str | Path]) -> Path | None:
    """The store when ``paths`` is exactly one dataset store, else None."""
    return Path(paths[0]) if len(paths) == 1 and is_store(paths[0]) else None


def store_template(store: str | Path) -> Template:
    """The template of a dataset store: its own topology and triangles, its recorded name; the
    shipped template's vertices (and landmarks) when the name is a shipped template of that size."""
    st = DatasetStore.open(store)
    topo, faces = st.topology(), st.faces()
    try:
        shipped = resolve_template(st.template, None, n_vertices=st.n_vertices)
    except SymfactorError:
        shipped = None
    if shipped is not None and np.array_equal(shipped.topology.mirror, topo.mirror):
        return Template(name=shipped.name, topology=topo, faces=faces, vertices=shipped.vertices,
                        landmark_names=shipped.landmark_names, landmarks=shipped.landmarks, source=str(store))
    return Template(name=st.template or Path(store).stem, topology=topo, faces=faces, vertices=None, source=str(store))


def _settle_bad(errors: list[str], total: int, skip_bad: bool, bad: list[str] | None,
                any_good: bool) -> None:
    """Raise for bad inputs, or record them when they are to be skipped."""
    if not errors:
        return
    if total == 1:
        raise MeshInputError(errors[0])
    if not skip_bad or not any_good:
        raise bad_inputs_error(errors, total, skip_flag=not skip_bad)
    if bad is not None:
        bad.extend(errors)


#: ``-q``'s help: what it turns off (the commands that take it draw progress bars on stderr; what
#: they print on stdout, the results asked for, is printed either way).
QUIET_HELP = "no progress bars (the results are still printed)"


def add_template_arguments(parser: argparse.ArgumentParser, symmetrisation: bool = True,
                           quiet_help: str = QUIET_HELP) -> None:
    """``--template``, ``--pairs``, ``-q`` and, with ``symmetrisation`` (for the commands that
    symmetrise: not ``anova``, whose analysis takes the meshes as they are), ``--symmetrisation``
    and ``--weight``."""
    parser.add_argument(
        "--template", metavar="NAME|FILE",
        help="shipped template (ict_head, makehuman_head, meshmonk_faces) or a mesh file with "
        "the template's triangles; default: the shipped template with the same vertex count",
    )
    parser.add_argument(
        "--pairs", metavar="FILE",
        help="symmetric pairs of the template: CSV lines 'left,right' (+x = subject's left), "
        "single indices for midline vertices, or an .npz/.npy with a mirror array",
    )
    if symmetrisation:
        parser.add_argument(
            "--symmetrisation", choices=METHODS, default=DEFAULT_METHOD,
            help="§5.3 operator: " + "; ".join(METHOD_LABELS[m] for m in METHODS),
        )
        parser.add_argument("--weight", type=float, default=None,
                            help="identity weight w of the regularised operator [L; sqrt(w) I] "
                            f"(default {DEFAULT_WEIGHT:g}; the model file records the value used)")
    parser.add_argument("-q", "--quiet", action="store_true", help=quiet_help)


def load_scans(paths: Sequence[str], template: str | None, pairs: str | None,
               skip_bad: bool = False, bad: list[str] | None = None) -> tuple[list, Template]:
    """Read the input meshes and the template, and check every mesh against the template.

    Each mesh must have the template's vertex count and, where it has faces, the template's
    triangles; STL meshes are put back into the template's vertex order. Every input is
    checked before anything is reported, so all bad ones are named in one message.

    Parameters
    ----------
    paths : sequence of str
        Mesh files and folders of mesh files.
    template, pairs : str or None
        See :func:`symfactor_core.correspondence.resolve_template`.
    skip_bad : bool
        Leave out the inputs that cannot be read or do not fit the template (their messages
        are appended to ``bad``) instead of failing.
    bad : list of str, optional
        Receives one message per input left out.

    Returns
    -------
    (list of io.Mesh, Template)
    """
    errors: list[str] = []
    files = expand_inputs(paths)
    total = len(files)
    meshes = read_inputs(paths, skip_bad=True, bad=errors)
    stores = {hit[0] for f in files if (hit := split_member(f)) is not None}
    if template is None and pairs is None and len(stores) == 1 and all(split_member(f) for f in files):
        tmpl = store_template(next(iter(stores)))  # a store carries its own template
        return _checked(meshes, tmpl, errors, total, skip_bad, bad), tmpl
    counted = [m for m in meshes if m.path is None or m.path.suffix.lower() != ".stl"] or meshes
    n_common = Counter(m.vertices.shape[0] for m in counted).most_common(1)[0][0]
    first = next(m for m in counted if m.vertices.shape[0] == n_common)
    tmpl = resolve_template(template, pairs, n_vertices=n_common, first_mesh=first)
    return _checked(meshes, tmpl, errors, total, skip_bad, bad), tmpl


def _checked(meshes: list, tmpl: Template, errors: list[str], total: int, skip_bad: bool,
             bad: list[str] | None) -> list:
    """The meshes that fit the template (the others' messages appended to ``errors``, then settled)."""
    n = tmpl.topology.n_vertices
    tf = np.asarray(tmpl.faces)
    checked = []
    for m in meshes:
        if _same_triangles(m, n, tf):
            checked.append(m)       # what check_mesh_against_template returns, without sorting 2 x F triangles
            continue
        try:
            checked.append(check_mesh_against_template(m, n, tmpl.faces))
        except SymfactorError as exc:
            errors.append(str(exc))
    _settle_bad(errors, total, skip_bad, bad, bool(checked))
    return checked


def _same_triangles(mesh: Mesh, n: int, faces: np.ndarray) -> bool:
    """Whether a (non-STL) mesh has the template's vertex count and exactly its triangle array.

    Every member of a dataset store does (issue 15: the canonical comparison of check_mesh_against_template
    took 8 ms a mesh, 10 s of a 1212-head build); anything else gets the full check.
    """
    f = getattr(mesh, "faces", None)
    path = getattr(mesh, "path", None)
    return (f is not None and (path is None or Path(path).suffix.lower() != ".stl")
            and mesh.vertices.shape[0] == n and f.shape == faces.shape and np.array_equal(f, faces))


def add_skip_bad_argument(parser: argparse.ArgumentParser) -> None:
    """``--skip-bad``: go on without the inputs that cannot be used (they are listed)."""
    parser.add_argument(
        "--skip-bad", action="store_true",
        help="go on without inputs that cannot be read or do not fit the template (they are "
        "listed, and the exit status is 1); default: name them all and stop before any work",
    )


def report_skipped(bad: Sequence[str]) -> None:
    """Print one ``skipped: <file>: <reason>`` line per input left out, on stderr."""
    for msg in bad:
        print(f"skipped: {msg}", file=sys.stderr)
