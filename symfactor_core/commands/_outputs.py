"""What the commands may write, and how a killed run is resumed.

Every command calls :func:`prepare_outputs` before any work: it refuses an output that is one
of the command's inputs (whatever ``--overwrite`` says), removes temporaries left by killed runs
in the output folders, and refuses, naming them all, outputs that exist already unless
``--overwrite`` is given or they were left by a killed run of the same command.

A run that writes several files records them first in a small *run marker*,
``.<key>.sf-run.json`` beside them (:func:`run_marker`), and removes it when the last one is in
place. A re-run that finds the marker of a run that is no longer alive may replace the files it
lists (they are that run's own, complete or not yet written) -- never any other file. Each file
itself is written atomically (:func:`symfactor_core._files.atomic_write`), so a killed run never
leaves a partial file under a final name.
"""

from __future__ import annotations

import json
import os
import socket
import time
from collections.abc import Iterable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path

from .._files import (
    HOST,
    atomic_write,
    pid_alive,
    refuse_inputs,
    remove_stale_temporaries,
)
from ..errors import MeshInputError

__all__ = ["prepare_outputs", "run_marker", "marker_path", "claimed_outputs", "list_names",
           "prepare_output_folder"]

#: A marker of another host is taken as abandoned after this long (s).
_FOREIGN_MARKER_S = 3600.0
#: At most this many file names are spelled out in one message.
_MAX_NAMES = 8


def list_names(paths: Sequence[Path | str], limit: int = _MAX_NAMES) -> str:
    """``"a.png, b.png and 3 more"``: a short list of file names for a one-line message."""
    names = [Path(p).name for p in paths]
    if len(names) <= limit:
        return ", ".join(names)
    return ", ".join(names[:limit]) + f" and {len(names) - limit} more"


def marker_path(folder: Path, key: str) -> Path:
    """The run marker of ``key`` (a main output's name) in ``folder``."""
    return Path(folder) / f".{key}.sf-run.json"


def _process_start(pid: int) -> str | None:
    """The start time of process ``pid`` (Linux ``/proc``), to tell a reused pid; else None."""
    try:
        with open(f"/proc/{pid}/stat", encoding="ascii", errors="replace") as fh:
            text = fh.read()
        return text.rsplit(")", 1)[1].split()[19]
    except (OSError, IndexError):
        return None


def _marker_alive(data: dict, mtime: float) -> bool:
    """True when the run that wrote a marker may still be running."""
    if data.get("host") != HOST:
        return time.time() - mtime < _FOREIGN_MARKER_S
    pid = int(data.get("pid", -1))
    if not pid_alive(pid):
        return False
    start = data.get("start")
    return start is None or _process_start(pid) in (None, start)


def claimed_outputs(folder: Path, key: str, error: type[MeshInputError] = MeshInputError) -> set[Path]:
    """Outputs a killed earlier run recorded in its marker (may be replaced by a re-run).

    Raises
    ------
    error
        The run that wrote the marker is still running (two runs must not write the same files).
    """
    mp = marker_path(folder, key)
    try:
        data = json.loads(mp.read_text(encoding="utf-8"))
        mtime = mp.stat().st_mtime
        outputs = {Path(folder) / str(n) for n in data["outputs"]}
    except (OSError, ValueError, KeyError, TypeError):
        return set()
    if os.getpid() == data.get("pid") and data.get("host") == HOST:
        return outputs  # our own marker (a library caller running two commands in one process)
    if _marker_alive(data, mtime):
        raise error(
            f"another symfactor run (process {data.get('pid')} on {data.get('host')}) is writing "
            "these outputs now; wait for it to finish or choose another output", Path(folder) / key,
        )
    return outputs


def prepare_output_folder(folder: Path, error: type[MeshInputError] = MeshInputError) -> None:
    """Check that ``folder`` can hold outputs (a folder, or not there yet: it is created later)."""
    for parent in [folder, *folder.parents]:
        if parent.exists():
            if not parent.is_dir():
                raise error(f"cannot be used as an output folder: {parent} is a file", folder)
            return


def prepare_outputs(
    outputs: Iterable[str | os.PathLike],
    inputs: Iterable[str | os.PathLike],
    overwrite: bool,
    marker: tuple[Path, str] | None = None,
    error: type[MeshInputError] = MeshInputError,
) -> set[Path]:
    """Check every output before any work; return those a killed earlier run left.

    Parameters
    ----------
    outputs : paths
        Every file the run would write.
    inputs : paths
        Every file the run reads: no output may be one of them, even with ``overwrite``.
    overwrite : bool
        Existing outputs may be replaced.
    marker : (folder, key), optional
        The run marker of this set of outputs (see :func:`run_marker`); the files a killed run
        listed there may be replaced without ``overwrite``.
    error : MeshInputError subclass

    Returns
    -------
    set of Path
        Existing outputs that belong to a killed run of this command.

    Raises
    ------
    error
        An output is an input, a folder, or exists (and neither ``overwrite`` nor a marker
        allows replacing it); the message names every such file.
    """
    outs = [Path(p) for p in outputs]
    refuse_inputs(outs, list(inputs), error)
    for folder in sorted({p.parent for p in outs}):
        prepare_output_folder(folder, error)
        if folder.is_dir():
            remove_stale_temporaries(folder)
    folders = [p for p in outs if p.is_dir()]
    if folders:
        raise error("is a folder, but a file of that name is to be written; move it or choose "
                    "another output", folders[0])
    claimed = claimed_outputs(*marker, error=error) if marker is not None else set()
    existing = [p for p in outs if p.exists() and p not in claimed]
    if existing and not overwrite:
        where = existing[0] if len(existing) == 1 else existing[0].parent
        what = ("exists already" if len(existing) == 1 else
                f"holds {len(existing)} of the files this run writes ({list_names(existing)})")
        raise error(f"{what}; pass --overwrite to replace "
                    f"{'it' if len(existing) == 1 else 'them'}, or choose another output", where)
    return {p for p in claimed if p.exists()}


@contextmanager
def run_marker(folder: Path, key: str, outputs: Sequence[Path],
               error: type[MeshInputError] = MeshInputError) -> Iterator[Path]:
    """Record ``outputs`` as this run's while the block writes them; remove the record after.

    When the block fails the marker stays if any listed output exists (a re-run may then
    replace them without ``--overwrite``) and is removed otherwise.
    """
    folder = Path(folder)
    mp = marker_path(folder, key)
    data = {"pid": os.getpid(), "host": HOST, "start": _process_start(os.getpid()),
            "hostname": socket.gethostname(), "outputs": [Path(p).name for p in outputs]}
    text = json.dumps(data)
    atomic_write(mp, lambda tmp: Path(tmp).write_text(text, encoding="utf-8"), overwrite=True,
                 error=error, what="run record")
    ok = False
    try:
        yield mp
        ok = True
    finally:
        if ok or not any(Path(p).exists() for p in outputs):
            try:
                os.unlink(mp)
            except OSError:
                pass


def unique_inputs(paths: Sequence[Path]) -> list[Path]:
    """``paths`` without repeats of the same file (by inode or path), in the order given."""
    seen: set[tuple[int, int] | str] = set()
    out: list[Path] = []
    for p in paths:
        try:
            st = os.stat(p)
            key: tuple[int, int] | str = (st.st_dev, st.st_ino)
        except OSError:
            key = os.path.abspath(p)
        if key not in seen:
            seen.add(key)
            out.append(p)
    return out


def unique_names(paths: Sequence[Path], keep_suffix: bool = False,
                 error: type[MeshInputError] = MeshInputError) -> list[str]:
    """A distinct output name (stem) per input file, the same on every run with these inputs.

    Each input is named by its stem; inputs that share a stem (``a/scan.ply``, ``b/scan.ply``)
    are named with their parent folders in front (``a_scan``, ``b_scan``), as many folder
    levels as it takes, or with their extension (``scan_ply``, ``scan_obj``) when they are in
    the same folder.

    Parameters
    ----------
    paths : sequence of Path
        Distinct input files.
    keep_suffix : bool
        The outputs keep their input's extension, so ``scan.ply`` and ``scan.obj`` do not clash.

    Raises
    ------
    error
        Two inputs would still get the same name (the message names both).
    """
    def key(p: Path) -> str:
        return p.stem + (p.suffix.lower() if keep_suffix else "")

    names = [p.stem for p in paths]
    groups: dict[str, list[int]] = {}
    for i, p in enumerate(paths):
        groups.setdefault(key(p), []).append(i)
    for idx in (g for g in groups.values() if len(g) > 1):
        for i, name in zip(idx, _distinct([paths[i] for i in idx])):
            names[i] = name
    seen: dict[str, int] = {}
    for i, p in enumerate(paths):
        k = names[i] + (p.suffix.lower() if keep_suffix else "")
        if k in seen:
            raise error(f"would get the same output name ({names[i]}) as {paths[seen[k]]}; rename "
                        "one of them or give them separate output folders", p)
        seen[k] = i
    return names


def _distinct(paths: Sequence[Path]) -> list[str]:
    """Names for inputs of one stem: parent folders in front, else the extension appended."""
    full = [Path(os.path.abspath(p)) for p in paths]
    depth = max(len(p.parent.parts) for p in full)
    for d in range(1, depth + 1):
        cand = ["_".join([*p.parent.parts[-d:], p.stem]).lstrip("/\\") for p in full]
        if len(set(cand)) == len(cand):
            return cand
    return [f"{p.stem}_{p.suffix.lstrip('.').lower() or 'file'}" for p in full]
