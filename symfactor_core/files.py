"""Files in and out, safely.

Reading: :func:`read_input_bytes` (and :func:`check_input_file`) refuse anything that is not a
regular file (a named pipe would block for ever, ``/dev/zero`` never ends) and read at most the
file's own size, so a reader's memory is bounded by what is on disk.

Writing: :func:`atomic_write` writes through a temporary file in the same folder, flushed to
disk, then moved into place, so a killed run or a full disk never leaves a partial file under
the final name. Temporary files are named ``.<name>.sf-<host>-<pid>.<random>.tmp``; the next
write into the same folder removes those whose process is gone
(:func:`remove_stale_temporaries`). :func:`refuse_inputs` stops a command from writing over
one of its own inputs, whatever ``--overwrite`` says.
"""

from __future__ import annotations

import errno
import os
import re
import socket
import stat
import tempfile
import time
from collections.abc import Callable, Iterable
from pathlib import Path

from .errors import MeshInputError
from .limits import limit

__all__ = [
    "atomic_write",
    "check_input_file",
    "read_input_bytes",
    "refuse_inputs",
    "remove_stale_temporaries",
    "os_error_text",
    "pid_alive",
    "fsync_folder",
    "HOST",
]

#: This machine's name as it appears in temporary-file names and run records.
HOST = re.sub(r"[^A-Za-z0-9]", "", socket.gethostname())[:24] or "host"
#: ``.<name>.sf-<host>-<pid>.<random>.tmp``
_TMP_RE = re.compile(r"^\..+\.sf-(?P<host>[A-Za-z0-9]*)-(?P<pid>\d+)\.[^.]+\.tmp$")
#: temporaries of symfactor before 0.2 (``.<name>.<random>.tmp``, no owner recorded)
_OLD_TMP_RE = re.compile(r"^\..+\.[a-z0-9_]{8}\.tmp$")
#: an unowned temporary (another host, or an old version) older than this is stale
_UNOWNED_STALE_S = 3600.0


def os_error_text(exc: OSError) -> str:
    """A short, user-facing reason for an OSError ("no space left on device", ...)."""
    if exc.errno == errno.ENOSPC:
        return "no space left on device"
    if exc.errno == errno.EDQUOT:
        return "disk quota exceeded"
    if exc.errno in (errno.EACCES, errno.EPERM):
        return "permission denied"
    if exc.errno == errno.EROFS:
        return "the file system is read-only"
    return (exc.strerror or str(exc)).lower()


# ---------------------------------------------------------------------- reading
def check_input_file(
    path: str | os.PathLike[str],
    what: str = "file",
    error: type[MeshInputError] = MeshInputError,
    allow_empty: bool = False,
) -> int:
    """Check that ``path`` is a readable regular file; return its size in bytes.

    Symbolic links are followed; what they point to must be a regular file.

    Raises
    ------
    error
        Not found, a folder, a named pipe, socket or device, empty (unless ``allow_empty``) or
        larger than ``MAX_FILE_BYTES`` (:mod:`symfactor_core.limits`). The message names the file.
    """
    p = Path(path)
    try:
        st = os.stat(p)
    except FileNotFoundError:
        raise error(f"{what} not found", p) from None
    except OSError as exc:
        raise error(f"cannot be read ({os_error_text(exc)})", p) from None
    return _check_stat(st, p, what, error, allow_empty)


def _check_stat(st: os.stat_result, p: Path, what: str, error: type[MeshInputError], allow_empty: bool) -> int:
    if stat.S_ISDIR(st.st_mode):
        raise error(f"is a folder; a {what} is needed here", p)
    if not stat.S_ISREG(st.st_mode):
        kind = ("a named pipe (FIFO)" if stat.S_ISFIFO(st.st_mode) else
                "a socket" if stat.S_ISSOCK(st.st_mode) else
                "a device" if stat.S_ISCHR(st.st_mode) or stat.S_ISBLK(st.st_mode) else "not a regular file")
        raise error(f"is {kind}, not a regular file; give the {what} itself", p)
    if st.st_size == 0 and not allow_empty:
        raise error(f"is an empty file (0 bytes); expected a {what}", p)
    cap = int(limit("MAX_FILE_BYTES"))
    if st.st_size > cap:
        raise error(
            f"is {st.st_size / 2**30:.1f} GiB, more than the {cap / 2**30:.1f} GiB symfactor reads "
            "from one file (raise SYMFACTOR_MAX_FILE_BYTES if this is really intended)", p,
        )
    return int(st.st_size)


def read_input_bytes(
    path: str | os.PathLike[str],
    what: str = "file",
    error: type[MeshInputError] = MeshInputError,
    allow_empty: bool = False,
) -> bytes:
    """The whole content of a regular file, read without blocking and capped at its size.

    The file is opened non-blocking and checked on the open descriptor (so a FIFO swapped in
    after a check cannot block), and at most its ``st_size`` bytes are read.

    Parameters
    ----------
    path : str or Path
    what : str
        What the file is, for messages ("mesh file", "model file", ...).
    error : MeshInputError subclass
        Raised, with the path first in its message, for anything that is not a usable file.
    allow_empty : bool

    Returns
    -------
    bytes
    """
    p = Path(path)
    try:
        fd = os.open(p, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0))
    except FileNotFoundError:
        raise error(f"{what} not found", p) from None
    except IsADirectoryError:
        raise error(f"is a folder; a {what} is needed here", p) from None
    except OSError as exc:
        raise error(f"cannot be read ({os_error_text(exc)})", p) from None
    try:
        size = _check_stat(os.fstat(fd), p, what, error, allow_empty)
        # one read into one buffer in the usual case (no copies); loop only on short reads
        data = os.read(fd, min(size, 0x7FFFF000))
        if len(data) >= size or not data:
            return data
        chunks, left = [data], size - len(data)
        while left > 0:
            chunk = os.read(fd, min(left, 0x7FFFF000))
            if not chunk:
                break  # the file shrank while reading: take what is there
            chunks.append(chunk)
            left -= len(chunk)
        return b"".join(chunks)
    except OSError as exc:
        raise error(f"cannot be read ({os_error_text(exc)})", p) from None
    except MemoryError:
        raise error("is too large to read into the memory available", p) from None
    finally:
        os.close(fd)


# ---------------------------------------------------------------------- inputs vs outputs
def _same_file(a: Path, b: Path) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:
        return os.path.abspath(a) == os.path.abspath(b)


def refuse_inputs(
    outputs: Iterable[str | os.PathLike[str]],
    inputs: Iterable[str | os.PathLike[str]],
    error: type[MeshInputError] = MeshInputError,
) -> None:
    """Raise if any output is one of the inputs (same file, by inode, or same path).

    Called by every command before it writes anything: no command writes over one of its own
    inputs, with or without ``--overwrite``.
    """
    ins = [Path(q) for q in inputs]
    for out in map(Path, outputs):
        for src in ins:
            if _same_file(out, src):
                raise error(
                    f"is one of this command's inputs ({src}); symfactor never writes over its "
                    "inputs, even with --overwrite: choose another output name or folder", out,
                )


# ---------------------------------------------------------------------- writing
def pid_alive(pid: int) -> bool:
    """True if a process ``pid`` runs on this machine (also when it is another user's)."""
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def remove_stale_temporaries(folder: str | os.PathLike[str], name: str | None = None) -> list[Path]:
    """Remove symfactor's temporary files left in ``folder`` by runs that were killed.

    A temporary of this host whose process no longer runs is stale; one of another host, or of
    an older symfactor (which did not record its process), is stale after an hour.

    Parameters
    ----------
    folder : path
    name : str, optional
        Only temporaries of this final file name.

    Returns
    -------
    list of Path
        The files removed.
    """
    removed: list[Path] = []
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return removed
    now = time.time()
    for e in entries:
        if not (e.name.startswith(".") and e.name.endswith(".tmp")):
            continue
        if name is not None and not e.name.startswith(f".{name}."):
            continue
        m = _TMP_RE.match(e.name)
        try:
            if not e.is_file(follow_symlinks=False):
                continue
            if m is not None and m.group("host") == HOST:
                stale = not pid_alive(int(m.group("pid")))
            elif m is not None or _OLD_TMP_RE.match(e.name):
                stale = now - e.stat(follow_symlinks=False).st_mtime > _UNOWNED_STALE_S
            else:
                continue
            if stale:
                os.unlink(e.path)
                removed.append(Path(e.path))
        except OSError:
            continue
    return removed


def fsync_folder(folder: Path) -> None:
    """Flush a folder's entries to disk (best effort: file systems that cannot are skipped)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def atomic_write(
    path: str | os.PathLike[str],
    write: Callable[[str], object],
    overwrite: bool = False,
    error: type[MeshInputError] = MeshInputError,
    what: str = "file",
) -> Path:
    """Write ``path`` by ``write(tmp_name)`` on a temporary file, then move it into place.

    A failed or killed write leaves no file under the final name. Without ``overwrite`` an
    existing file is never replaced, even one that appears while writing (the move is a hard
    link, which fails if the name exists). The temporary is flushed to disk before the move.
    Stale temporaries of the same name left by killed runs are removed first.

    Parameters
    ----------
    path : str or Path
    write : callable
        Writes the whole content to the file name it is given.
    overwrite : bool
    error : MeshInputError subclass
        Raised (with the path in its message) when the file exists or cannot be written; a
        full disk reads "no space left on device".
    what : str
        What the file is, for messages ("model file", "landmark file"...).

    Returns
    -------
    Path
    """
    p = Path(path)
    if p.is_dir():
        raise error(f"is a folder; give a {what} name to write to", p)
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        if parent.exists():
            raise error(f"cannot be written: {parent} is a file, not a folder", p)
        raise error(f"cannot be written: the folder {parent} does not exist", p)
    exists_msg = "already exists and was not overwritten; choose another name or pass overwrite=True"
    if p.exists() and not overwrite:
        raise error(exists_msg, p)
    remove_stale_temporaries(parent, p.name)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.sf-{HOST}-{os.getpid()}.", suffix=".tmp", dir=parent)
    except OSError as exc:
        raise error(f"cannot write the {what} ({os_error_text(exc)})", p) from None
    os.close(fd)
    try:
        write(tmp)
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; give the usual permissions
        if overwrite:
            os.replace(tmp, p)
        else:
            try:
                os.link(tmp, p)  # atomic: fails if the file appeared meanwhile
            except FileExistsError as exc:
                raise error(exists_msg, p) from exc
            except OSError:  # file systems without hard links
                if p.exists():
                    raise error(exists_msg, p) from None
                os.replace(tmp, p)
        fsync_folder(parent)
    except OSError as exc:
        raise error(f"cannot write the {what} ({os_error_text(exc)})", p) from None
    finally:
        if os.path.lexists(tmp):
            os.unlink(tmp)
    return p
