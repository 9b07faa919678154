"""Symmetric-pairs files: text/CSV, ``.npy`` (mirror or pairs) and ``.npz``, reading and
writing. See :func:`read_pairs`.
"""

from __future__ import annotations

import io as _stdio
import re
import zipfile
import zlib
from pathlib import Path
from typing import IO

import numpy as np
from numpy.typing import NDArray

from .._npy import read_npy_header
from ..errors import MeshInputError, TopologyError
from ..files import read_input_bytes
from ..topology import SymmetricTopology
from ._common import (
    INT_TEXT,
    MAX_COMPRESSION_RATIO,
    PathLike,
    write_bytes_safely,
)


class PairsFileError(MeshInputError, TopologyError):
    """A symmetric-pairs file is missing, unreadable or describes no valid symmetric topology.

    It is a :class:`~symfactor_core.errors.TopologyError` and a
    :class:`~symfactor_core.errors.MeshInputError`; the message starts with the file's path.
    """


# ============================================================================ pairs files
def read_pairs(path: PathLike, n_vertices: int) -> SymmetricTopology:
    """Read the symmetric pairs of a template.

    Parameters
    ----------
    path : str or Path
        Either a text/CSV file with one ``left,right`` pair of 0-based vertex indices per line
        (comma, semicolon, tab or space separated; left = the subject's left, +x), an optional
        header line, ``#`` comments, and a line with a single index (or ``i,i``) for each
        midline vertex
        (if there are no such lines, every vertex in no pair is midline; if there are, pairs
        and midline must cover every vertex); or a ``.npy`` holding a mirror array (N,) or
        pairs (M, 2); or a ``.npz`` with ``mirror``, or ``pairs`` (+ optional ``midline``).
    n_vertices : int
        N, the template's number of vertices.

    Returns
    -------
    SymmetricTopology

    Raises
    ------
    PairsFileError
        (a TopologyError and a MeshInputError) naming the file: missing or unreadable file,
        a line that is not one or two indices, an index out of range, a vertex in two pairs.
    """
    p = Path(path)
    n = int(n_vertices)
    raw = read_input_bytes(p, "pairs file", PairsFileError)
    try:
        if p.suffix.lower() in (".npy", ".npz"):
            return _pairs_from_numpy(raw, p, n)
        return _pairs_from_text(raw, p, n)
    except PairsFileError:
        raise
    except (TopologyError, MeshInputError) as exc:
        raise PairsFileError(" ".join(str(exc).split()), p) from exc
    except OSError as exc:
        raise PairsFileError(f"cannot be read ({exc.strerror or exc})", p) from exc
    except Exception as exc:
        text = " ".join(str(exc).split())[:200]
        raise PairsFileError(f"could not be read ({type(exc).__name__}: {text})", p) from exc


def _npy_from_stream(fh: IO[bytes], size: int, cap: int, what: str, p: Path) -> NDArray:
    """One ``.npy`` array from a stream, its declared shape checked before reading.

    The header is read by :func:`symfactor_core._npy.read_npy_header` (the reader model
    files use too): formats 1.0 and 2.0, no pickles, no negative dimensions.

    Parameters
    ----------
    fh : binary file-like
        Positioned at the start of the ``.npy`` data.
    size : int
        Bytes the stream can give (the file's size, or the archive member's size).
    cap : int
        The most values a pairs array can sensibly hold (2 N + 16 for a template of N).
    what : str
        The array in words ("the array", "the array 'mirror'"), for messages.
    p : Path

    Returns
    -------
    ndarray
        Of the declared shape and dtype.
    """
    h = read_npy_header(fh, what, p, PairsFileError)
    if h.count > cap:
        raise PairsFileError(
            f"{what} declares an array of shape {h.shape}, far more values than a "
            f"template of {(cap - 16) // 2} vertices needs",
            p,
        )
    nbytes = h.nbytes
    if h.offset + nbytes > size:
        raise PairsFileError(
            f"{what} declares {nbytes} bytes of data but the file holds only "
            f"{max(0, size - h.offset)} after the header (truncated)",
            p,
        )
    data = fh.read(nbytes)
    if len(data) != nbytes:
        raise PairsFileError(f"{what} is truncated ({len(data)} of {nbytes} bytes)", p)
    arr = np.frombuffer(data, dtype=h.dtype, count=h.count)
    return arr.reshape(h.shape, order="F" if h.fortran else "C")


def _npz_arrays(raw: bytes, p: Path, cap: int) -> dict[str, NDArray]:
    """The arrays of an ``.npz`` archive, each member's size checked before it is inflated."""
    try:
        zf = zipfile.ZipFile(_stdio.BytesIO(raw))
    except (zipfile.BadZipFile, ValueError, EOFError, OSError) as exc:
        raise PairsFileError(f"is not a valid .npz archive ({exc})", p) from exc
    arrays: dict[str, NDArray] = {}
    with zf:
        for info in zf.infolist():
            name = info.filename[:-4] if info.filename.endswith(".npy") else info.filename
            if info.file_size > MAX_COMPRESSION_RATIO * max(1, info.compress_size) + 4096:
                raise PairsFileError(f"member {name[:40]!r} of the archive is damaged", p)
            try:
                with zf.open(info) as fh:
                    arrays[name] = _npy_from_stream(fh, info.file_size, cap, f"the array {name[:40]!r}", p)
            except (zipfile.BadZipFile, zlib.error, EOFError, NotImplementedError, RuntimeError,
                    OSError) as exc:
                raise PairsFileError(f"member {name[:40]!r} of the archive is damaged ({exc})", p) from exc
    return arrays


def _pairs_from_numpy(raw: bytes, p: Path, n: int) -> SymmetricTopology:
    """A ``.npy`` (mirror (N,) or pairs (M, 2)) or ``.npz`` pairs file from its bytes."""
    cap = 2 * n + 16
    if raw[:2] == b"PK" or p.suffix.lower() == ".npz":
        arrays = _npz_arrays(raw, p, cap)
        if "n_vertices" in arrays:
            nv = np.asarray(arrays["n_vertices"])
            if nv.size != 1 or nv.dtype.kind not in "iu" or int(nv.ravel()[0]) != n:
                raise PairsFileError(
                    f"is for a mesh of {nv.ravel()[:1].tolist()} vertices, the template has {n}", p
                )
        if "mirror" in arrays:
            return _topology_from_mirror(arrays["mirror"], n, p)
        if "pairs" in arrays:
            return SymmetricTopology.from_pairs(arrays["pairs"], n, arrays.get("midline"))
        raise PairsFileError(
            f"holds no 'mirror' or 'pairs' array (it has {', '.join(arrays)[:100] or 'nothing'})", p
        )
    arr = _npy_from_stream(_stdio.BytesIO(raw), len(raw), cap, "the array", p)
    if arr.ndim == 1:
        return _topology_from_mirror(arr, n, p)
    if arr.ndim == 2 and arr.shape[1] == 2:
        return SymmetricTopology.from_pairs(arr, n)
    raise PairsFileError(
        f"holds an array of shape {arr.shape}; expected a mirror array ({n},) or pairs (M, 2)", p
    )


def _topology_from_mirror(mirror: NDArray, n: int, p: Path) -> SymmetricTopology:
    m = np.asarray(mirror).ravel()
    if m.size != n:
        raise PairsFileError(f"the mirror array has {m.size} entries, the template has {n} vertices", p)
    return SymmetricTopology.from_mirror(m, provisional=True)  # sides: orient_topology, on the template


_SPLIT = re.compile(r"[,\s;]+")


def _pairs_from_text(raw: bytes, p: Path, n: int) -> SymmetricTopology:
    """A text pairs file (see :func:`read_pairs`) from its bytes."""
    if b"\0" in raw[:4096]:
        raise PairsFileError("is a binary file, not a text file of index pairs", p)
    pairs: list[tuple[int, int]] = []
    midline: list[int] = []
    seen_data = False
    for lineno, line in enumerate(raw.decode("utf-8", errors="replace").splitlines(), start=1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        fields = [t for t in _SPLIT.split(line) if t]
        if not all(INT_TEXT.fullmatch(t) for t in fields):
            if not seen_data:  # a header line such as "left,right"
                seen_data = True
                continue
            raise PairsFileError(
                f"line {lineno}: {line[:60]!r} is not one or two whole vertex indices", p
            )
        long = next((t for t in fields if len(t.lstrip("+-")) > 18), None)
        if long is not None:  # int() of 4,300+ digits raises; no vertex number is that long
            raise PairsFileError(
                f"line {lineno}: {long[:20]!r}... ({len(long)} digits) is not a valid vertex "
                "number",
                p,
            )
        idx = [int(t) for t in fields]
        seen_data = True
        if len(idx) == 2:
            if idx[0] == idx[1]:
                midline.append(idx[0])
            else:
                pairs.append((idx[0], idx[1]))
        elif len(idx) == 1:
            midline.append(idx[0])
        else:
            raise PairsFileError(
                f"line {lineno}: {len(idx)} numbers; a line holds a 'left,right' pair or one "
                "midline index",
                p,
            )
        bad = [i for i in idx if not 0 <= i < n]
        if bad:
            hint = ""
            if bad[0] == n:
                hint = " (indices are 0-based: is the file numbered from 1?)"
            raise PairsFileError(
                f"line {lineno}: vertex index {bad[0]} is outside 0..{n - 1}{hint}", p
            )
    if not pairs and not midline:
        raise PairsFileError("holds no vertex pairs", p)
    pa = np.array(pairs, dtype=np.int64).reshape(-1, 2)
    return SymmetricTopology.from_pairs(pa, n, np.array(midline, dtype=np.int64) if midline else None)


def write_pairs(path: PathLike, topology: SymmetricTopology, overwrite: bool = False) -> Path:
    """Write a topology as a pairs file that :func:`read_pairs` reads back.

    Parameters
    ----------
    path : str or Path
        ``.npz`` writes ``pairs``, ``midline`` and ``n_vertices`` arrays; any other extension
        (``.csv`` recommended) writes text: a ``left,right`` header, one pair per line, then
        one midline index per line.
    topology : SymmetricTopology
    overwrite : bool
        Replace an existing file only if True.

    Returns
    -------
    Path
    """
    p = Path(path)
    if p.suffix.lower() == ".npz":
        buf = _stdio.BytesIO()
        np.savez(buf, **topology.to_arrays())  # type: ignore[arg-type]  # numpy's stub: a **dict might hold allow_pickle
        payload = buf.getvalue()
    else:
        lines = [
            f"# symmetric pairs: {topology.n_vertices} vertices, {topology.n_pairs} pairs "
            f"(left = +x, 0-based), {topology.n_midline} midline vertices (single index)",
            "left,right",
        ]
        lines += [f"{a},{b}" for a, b in topology.pairs.tolist()]
        lines += [str(i) for i in topology.midline.tolist()]
        payload = ("\n".join(lines) + "\n").encode("ascii")
    try:
        write_bytes_safely(p, payload, overwrite)
    except MeshInputError as exc:
        raise PairsFileError(exc.problem, p) from exc
    return p
