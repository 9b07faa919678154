"""What the commands may write, and how a killed run is resumed.

Every command calls :func:`prepare_outputs` before any work: it refuses an output that is one
of the command's inputs (whatever ``--overwrite`` says), removes temporaries left by killed runs
in the output folders, and refuses, naming them all, outputs that exist already unless
``--overwrite`` is given or they were completed by a killed run of the same command.

A run that writes several files keeps a small *run record*, ``.<key>.sf-run.json`` beside
them (:func:`run_marker`), while it writes them, and removes it when the last one is in place.
The record lists the outputs the run intends to write and, for each output it *completed*, the
file's identity (device, inode, size, ``mtime_ns``). Each output is first written completely
into a hidden staging folder beside it (``.<key>.sf-<host>-<pid>.stage``, same file system),
its identity is recorded (the record is replaced atomically), and only then is it moved into
place (a rename keeps the identity). A re-run that finds the record of a run that is no longer
alive may replace only the outputs recorded as completed whose identity still matches -- a
file the killed run never wrote, or one changed since, is refused like any other existing file
(unless ``--overwrite``). Staging folders of runs that are gone are removed.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import socket
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path

from ..errors import MeshInputError
from ..files import (
    HOST,
    atomic_write,
    fsync_folder,
    os_error_text,
    pid_alive,
    refuse_inputs,
    remove_stale_temporaries,
)

__all__ = ["prepare_outputs", "run_marker", "marker_path", "claimed_outputs", "list_names",
           "prepare_output_folder", "file_identity", "RunRecord", "remove_stale_stages",
           "probe_writable", "fatal_write_reason", "FATAL_WRITE_REASONS"]

#: Reasons (``os_error_text``) a write fails for every file of a folder alike: a batch stops.
FATAL_WRITE_REASONS = ("no space left on device", "disk quota exceeded", "the file system is read-only",
                       "permission denied")

#: A marker of another host is taken as abandoned after this long (s).
_FOREIGN_MARKER_S = 3600.0
#: At most this many file names are spelled out in one message.
_MAX_NAMES = 8
#: ``.<key>.sf-<host>-<pid>.stage``: where a run writes an output before moving it into place.
_STAGE_RE = re.compile(r"^\..+\.sf-(?P<host>[A-Za-z0-9]*)-(?P<pid>\d+)\.stage$")


def file_identity(path: Path | str) -> list[int] | None:
    """``[device, inode, size, mtime_ns]`` of a file (not following a final symlink); None if absent."""
    try:
        st = os.lstat(path)
    except OSError:
        return None
    return [int(st.st_dev), int(st.st_ino), int(st.st_size), int(st.st_mtime_ns)]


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


def _read_record(folder: Path, key: str) -> tuple[dict, float] | None:
    """The run record of ``key`` in ``folder`` and its mtime; None when absent or unreadable."""
    mp = marker_path(folder, key)
    try:
        data = json.loads(mp.read_text(encoding="utf-8"))
        mtime = mp.stat().st_mtime
    except (OSError, ValueError):
        return None
    return (data, mtime) if isinstance(data, dict) else None


def _completed(data: dict) -> dict[str, list[list[int]]]:
    """The record's completed outputs: name -> identities it accepts (old records: none)."""
    done = data.get("done")
    if not isinstance(done, dict):
        return {}
    out: dict[str, list[list[int]]] = {}
    for name, idents in done.items():
        if isinstance(name, str) and isinstance(idents, list):
            out[name] = [list(i) for i in idents if isinstance(i, list) and len(i) == 4]
    return out


def _matching(folder: Path, data: dict) -> dict[str, list[int]]:
    """Completed outputs of a record whose file is still the one the run wrote."""
    found: dict[str, list[int]] = {}
    for name, idents in _completed(data).items():
        if os.path.basename(name) != name:
            continue  # a record names files of its own folder only
        ident = file_identity(Path(folder) / name)
        if ident is not None and ident in idents:
            found[name] = ident
    return found


def claimed_outputs(folder: Path, key: str, error: type[MeshInputError] = MeshInputError) -> set[Path]:
    """Outputs a killed earlier run completed and that are unchanged since (a re-run may replace them).

    Only files the record lists as completed, with the device, inode, size and mtime they had
    when they were moved into place, are returned; a file the run never wrote is not.

    Raises
    ------
    error
        The run that wrote the record is still running (two runs must not write the same files).
    """
    got = _read_record(Path(folder), key)
    if got is None:
        return set()
    data, mtime = got
    own = os.getpid() == data.get("pid") and data.get("host") == HOST
    if not own and _marker_alive(data, mtime):
        raise error(
            f"another symfactor run (process {data.get('pid')} on {data.get('host')}) is writing "
            "these outputs now; wait for it to finish or choose another output", Path(folder) / key,
        )
    return {Path(folder) / n for n in _matching(Path(folder), data)}


def remove_stale_stages(folder: Path) -> None:
    """Remove the staging folders of runs that are gone (this host), or unowned for an hour."""
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return
    for e in entries:
        m = _STAGE_RE.match(e.name)
        if m is None or not e.is_dir(follow_symlinks=False):
            continue
        try:
            if m.group("host") == HOST:
                stale = not pid_alive(int(m.group("pid")))
            else:
                stale = time.time() - e.stat(follow_symlinks=False).st_mtime > _FOREIGN_MARKER_S
        except (OSError, ValueError):
            continue
        if stale:
            shutil.rmtree(e.path, ignore_errors=True)


def probe_writable(folder: Path, error: type[MeshInputError] = MeshInputError) -> None:
    """Create, write, fsync and remove a small temporary file in ``folder``, before any work.

    Raises
    ------
    error
        The folder cannot be written ("no space left on device", "the file system is
        read-only", "permission denied", ...), naming the folder.
    """
    import tempfile

    folder = Path(folder)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".write-test.sf-{HOST}-{os.getpid()}.", suffix=".tmp", dir=folder)
    except OSError as exc:
        raise error(f"cannot write into this output folder ({os_error_text(exc)})", folder) from None
    try:
        os.write(fd, b"\0" * 4096)
        os.fsync(fd)
    except OSError as exc:
        raise error(f"cannot write into this output folder ({os_error_text(exc)})", folder) from None
    finally:
        os.close(fd)
        try:
            os.unlink(tmp)
        except OSError:
            pass


def fatal_write_reason(message: str) -> str | None:
    """The reason in a write error's message when it will fail for every file alike, else None."""
    return next((r for r in FATAL_WRITE_REASONS if f"({r})" in message), None)


def prepare_output_folder(folder: Path, error: type[MeshInputError] = MeshInputError) -> None:
    """Check that ``folder`` can hold outputs (a folder, or not there yet: it is created later)."""
    for parent in [folder, *folder.parents]:
        if parent.exists():
            if not parent.is_dir():
                raise error(f"cannot be used as an output folder: {parent} is a file", folder)
            return


def prepare_outputs(
    outputs: Iterable[str | os.PathLike[str]],
    inputs: Iterable[str | os.PathLike[str]],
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
        Existing outputs that a killed run of this command completed (unchanged since).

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
            remove_stale_stages(folder)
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


class RunRecord:
    """The run record of one set of outputs, kept while they are written (see :func:`run_marker`).

    Parameters
    ----------
    folder : Path
        Where the outputs and the record are.
    key : str
        The main output's name (the record is ``.<key>.sf-run.json``).
    outputs : sequence of Path
        Every file the run intends to write.
    overwrite : bool
        An existing output may be replaced even when no killed run completed it.
    error : MeshInputError subclass
    """

    def __init__(self, folder: Path, key: str, outputs: Sequence[Path], overwrite: bool = False,
                 error: type[MeshInputError] = MeshInputError) -> None:
        self.folder = Path(folder)
        self.key = key
        self.path = marker_path(self.folder, key)
        self.overwrite = overwrite
        self.error = error
        self.stage_dir = self.folder / f".{key}.sf-{HOST}-{os.getpid()}.stage"
        previous = _read_record(self.folder, key)
        carried = _matching(self.folder, previous[0]) if previous is not None else {}
        self.done: dict[str, list[list[int]]] = {n: [i] for n, i in carried.items()}
        self.data = {"pid": os.getpid(), "host": HOST, "start": _process_start(os.getpid()),
                     "hostname": socket.gethostname(), "outputs": [Path(p).name for p in outputs]}

    def save(self) -> None:
        """Replace the record on disk (atomically) with the current state."""
        text = json.dumps({**self.data, "done": self.done})
        atomic_write(self.path, lambda tmp: Path(tmp).write_text(text, encoding="utf-8"),
                     overwrite=True, error=self.error, what="run record")

    def write(self, final: Path | str, write: Callable[[Path], object]) -> Path:
        """Write one output: ``write(staged_path)`` in the staging folder, then :meth:`commit`."""
        final = Path(final)
        try:
            self.stage_dir.mkdir(exist_ok=True)
        except OSError as exc:
            raise self.error(f"cannot be written ({os_error_text(exc)})", final) from None
        staged = self.stage_dir / final.name
        write(staged)
        return self.commit(staged, final)

    def write_folder(self, write: Callable[[Path], Sequence[Path]]) -> list[Path]:
        """Write several outputs at once: ``write(staging_folder)`` returns the files it wrote
        there; each is then committed to this record's folder under its name, in that order."""
        try:
            self.stage_dir.mkdir(exist_ok=True)
        except OSError as exc:
            raise self.error(f"cannot be written ({os_error_text(exc)})", self.folder) from None
        staged = [Path(p) for p in write(self.stage_dir)]
        return [self.commit(p, self.folder / p.name) for p in staged]

    def _replaceable(self, final: Path) -> bool:
        """``final`` may be replaced: it is absent, --overwrite, or a killed run completed it."""
        ident = file_identity(final)
        return ident is None or self.overwrite or ident in self.done.get(final.name, [])

    def commit(self, staged: Path, final: Path) -> Path:
        """Record the identity of the complete ``staged`` file, then move it to ``final``.

        A rename keeps the identity, so a run killed at any moment leaves ``final`` either
        untouched or recorded as completed. Without the right to replace, an existing
        ``final`` is refused (also one that appears while writing: a hard link never replaces).
        """
        if not self._replaceable(final):
            raise self.error("exists already; pass --overwrite to replace it, or choose another output", final)
        ident = file_identity(staged)
        if ident is None:  # the staged file vanished: the move below would fail the same way
            raise self.error("cannot be written (its temporary file disappeared)", final)
        self.done.setdefault(final.name, []).append(ident)
        self.save()
        try:
            self._move(staged, final)
        except FileExistsError:
            raise self.error("exists already (it appeared while this run wrote it); pass --overwrite "
                             "to replace it, or choose another output", final) from None
        except OSError as exc:
            raise self.error(f"cannot be written ({os_error_text(exc)})", final) from None
        self.done[final.name] = [file_identity(final) or ident]
        self.save()
        return final

    def _move(self, staged: Path, final: Path) -> None:
        """Rename ``staged`` to ``final``; a hard link when ``final`` must not be replaced."""
        if final.exists():
            os.replace(staged, final)
        else:
            try:
                os.link(staged, final)  # fails if the file appeared meanwhile
            except FileExistsError:
                raise
            except OSError:  # file systems without hard links
                os.replace(staged, final)
            else:
                os.unlink(staged)
        fsync_folder(final.parent)

    def close(self, ok: bool) -> None:
        """Remove the staging folder, and the record when the run is done or left nothing."""
        shutil.rmtree(self.stage_dir, ignore_errors=True)
        if ok or not _matching(self.folder, {"done": self.done}):
            try:
                os.unlink(self.path)
            except OSError:
                pass




@contextmanager
def run_marker(folder: Path, key: str, outputs: Sequence[Path],
               error: type[MeshInputError] = MeshInputError, overwrite: bool = False) -> Iterator[RunRecord]:
    """Keep the run record of ``outputs`` while the block writes them (with ``record.write``).

    The record carries over the completed, unchanged outputs of a killed earlier run, so a
    run killed again still leaves them replaceable. When the block fails the record stays if
    any completed output is in place, and is removed otherwise; the staging folder always goes.
    """
    record = RunRecord(folder, key, outputs, overwrite=overwrite, error=error)
    record.save()
    ok = False
    try:
        yield record
        ok = True
    finally:
        record.close(ok)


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
