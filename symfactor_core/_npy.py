"""The one safe reader of NumPy ``.npy`` headers, for model files and pairs files.

:func:`read_npy_header` reads and checks the header at the start of a ``.npy`` stream (a
whole ``.npy`` file or one member of an ``.npz`` archive) *before* any data is read: the
magic, the format version (1.0 and 2.0, what ``numpy.save`` writes for every plain array),
the header length, the header itself (parsed by numpy's own safe ``read_array_header_*``, no
``eval``), no Python objects (nothing is ever unpickled) and no negative dimensions. What
the data may be (dtype kinds, how many values, how many bytes must follow) is the caller's
rule, checked from the returned :class:`NpyHeader` before the data is read.

It lives here, not in :mod:`symfactor_core.io` or :mod:`symfactor_core.modelfile`, because
both use it (pairs files and model files) and neither should import the other. Each caller
passes its own error type (``PairsFileError``, ``ModelFileError``), so its callers see the
exceptions they always saw.
"""

from __future__ import annotations

import io
import math
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import IO

import numpy as np

from .errors import MeshInputError

__all__ = ["NpyHeader", "read_npy_header", "NPY_MAGIC", "MAX_NPY_HEADER_BYTES"]

#: The first six bytes of every ``.npy`` stream.
NPY_MAGIC = b"\x93NUMPY"
#: Largest ``.npy`` header accepted, bytes (numpy's own default limit).
MAX_NPY_HEADER_BYTES = 10_000

#: Builds the exception raised for a bad header from ``(problem, path)``, as every
#: :class:`~symfactor_core.errors.MeshInputError` subclass does.
ErrorType = Callable[[str, "Path | None"], Exception]


@dataclass(frozen=True)
class NpyHeader:
    """What a ``.npy`` header declares.

    Attributes
    ----------
    dtype : numpy.dtype
        Never an object dtype.
    shape : tuple of int
        Every dimension >= 0.
    fortran : bool
        Data stored column-major.
    offset : int
        Bytes before the data (magic, version, header length and header).
    """

    dtype: np.dtype
    shape: tuple[int, ...]
    fortran: bool
    offset: int

    @property
    def count(self) -> int:
        """Number of values the header declares (the product of ``shape``)."""
        return math.prod(self.shape)

    @property
    def nbytes(self) -> int:
        """Bytes of data the header declares (``count * dtype.itemsize``)."""
        return self.count * self.dtype.itemsize


def _reason(exc: BaseException) -> str:
    """The first line of an exception's message, at most 120 characters."""
    lines = str(exc).strip().splitlines()
    text = lines[0] if lines else type(exc).__name__
    return text if len(text) <= 120 else text[:117] + "..."


def _read_exactly(fh: IO[bytes], n: int, what: str, path: Path | None, error: ErrorType) -> bytes:
    data = fh.read(n)
    if len(data) != n:
        raise error(f"{what} is cut short; the file is damaged or truncated", path)
    return data


def read_npy_header(
    fh: IO[bytes],
    what: str,
    path: Path | None,
    error: ErrorType = MeshInputError,
    max_header_bytes: int = MAX_NPY_HEADER_BYTES,
) -> NpyHeader:
    """Read and check the ``.npy`` header at the current position of ``fh``.

    Parameters
    ----------
    fh : binary file-like
        Positioned at the start of the ``.npy`` stream; left just after the header (at the
        data), having read at most ``12 + max_header_bytes`` bytes.
    what : str
        The array in words, for messages ("the 'mean' array", "the array").
    path : Path or None
        The file, put at the start of messages by ``error``.
    error : callable
        ``error(problem, path)`` gives the exception to raise, e.g. ``ModelFileError``.
    max_header_bytes : int
        Longest header accepted.

    Returns
    -------
    NpyHeader

    Raises
    ------
    error
        Not ``.npy`` data, a format other than 1.0 or 2.0, a header longer than
        ``max_header_bytes`` or that numpy cannot parse, Python objects (pickles), a negative
        dimension, or the stream ends inside the header.
    """
    pre = _read_exactly(fh, 8, what, path, error)
    if not pre.startswith(NPY_MAGIC):
        raise error(f"{what} is not a NumPy array (.npy); the file is damaged", path)
    version = (pre[6], pre[7])
    if version not in ((1, 0), (2, 0)):
        raise error(
            f"{what} is in .npy format {version[0]}.{version[1]}; only formats 1.0 and 2.0 "
            "(what numpy.save writes) are read",
            path,
        )
    width = 2 if version == (1, 0) else 4
    size_bytes = _read_exactly(fh, width, what, path, error)
    hlen = int.from_bytes(size_bytes, "little")
    if hlen > max_header_bytes:
        raise error(
            f"{what} has a {hlen}-byte header, more than {max_header_bytes}; the file is damaged", path
        )
    raw = pre + size_bytes + _read_exactly(fh, hlen, what, path, error)
    fmt = np.lib.format
    read = fmt.read_array_header_1_0 if version == (1, 0) else fmt.read_array_header_2_0
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            buf = io.BytesIO(raw)
            fmt.read_magic(buf)
            shape, fortran, dtype = read(buf, max_header_size=max_header_bytes)
    except Exception as exc:  # ValueError, SyntaxError, RecursionError... of a garbled header
        raise error(f"{what} has an unreadable header ({_reason(exc)}); the file is damaged", path) from exc
    if dtype.hasobject:
        raise error(
            f"{what} holds Python objects (pickled data), which symfactor never loads", path
        )
    if any(d < 0 for d in shape):
        raise error(f"{what} declares a negative shape {shape}; the file is damaged", path)
    return NpyHeader(dtype, tuple(int(d) for d in shape), bool(fortran), len(raw))
