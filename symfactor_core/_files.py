"""Writing files safely: through a temporary file in the same folder, never clobbering by accident."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path

from .errors import MeshInputError

__all__ = ["atomic_write"]


def atomic_write(
    path: str | os.PathLike,
    write: Callable[[str], None],
    overwrite: bool = False,
    error: type[MeshInputError] = MeshInputError,
    what: str = "file",
) -> Path:
    """Write ``path`` by ``write(tmp_name)`` on a temporary file, then move it into place.

    A failed write leaves no half-written file. Without ``overwrite`` an existing file is never
    replaced, even one that appears while writing (the move is a hard link, which fails if the
    name exists).

    Parameters
    ----------
    path : str or Path
    write : callable
        Writes the whole content to the file name it is given.
    overwrite : bool
    error : MeshInputError subclass
        Raised (with the path in its message) when the file exists or cannot be written.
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
        raise error(f"cannot be written: the folder {parent} does not exist", p)
    exists_msg = "already exists and was not overwritten; choose another name or pass overwrite=True"
    if p.exists() and not overwrite:
        raise error(exists_msg, p)
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=parent)
    os.close(fd)
    try:
        write(tmp)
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
    except OSError as exc:
        raise error(f"cannot write the {what} ({exc.strerror or exc})", p) from exc
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return p
