"""Landmark files: CSV ``name,x,y,z``, MeshLab picked points (``.pp``) and Slicer ``.fcsv``.

A landmark set is a list of names with one 3D point each, in the mesh's own frame, mm. The
format follows the file's suffix:

* ``.csv``: a header ``name,x,y,z`` then one landmark a line (the format of the shipped data;
  lines starting with ``#`` and blank lines are skipped).
* ``.pp``: MeshLab's PickedPoints XML, one ``<point x= y= z= name= active=/>`` per landmark.
* ``.fcsv``: 3D Slicer's markups fiducial CSV. Slicer shows model files in RAS but reads and
  writes model files as LPS, so the coordinates of a mesh file are LPS: we write
  ``# CoordinateSystem = LPS`` with the mesh coordinates unchanged, and convert a file that
  says RAS (or gives no coordinate system, as before Slicer 4.11) to LPS by negating x and y.

Every problem with a file raises :class:`~symfactor_core.errors.LandmarkError`, one line
starting with the file's path and naming the line where there is one.

Limits (:mod:`symfactor_core.limits`): only regular files are read (a pipe, device or folder
is refused at once, see :func:`~symfactor_core.files.read_input_bytes`); a file may hold at
most ``MAX_LANDMARKS`` (100,000) landmarks, each coordinate within ``MAX_COORDINATE_MM``
(1e6 mm); a name at most ``MAX_NAME_CHARS`` (1,000) characters, without control characters
(tab is allowed; NUL, CR and the rest are refused, naming the line), in all three formats; a
CSV field may be at most 131,072 characters (Python's csv limit). Coordinates must be plain
decimal or exponent numbers (``1_0``, which Python's ``float`` reads as 10, is refused).
Reading takes time linear in the file's size.

Round trips are exact: :func:`write_landmarks` writes every coordinate as the shortest text
that reads back to the same float, and refuses a name the file could not give back unchanged
(leading or trailing white space, which readers strip; control characters other than tab;
in ``.csv`` a leading ``#``, which marks a comment line). A name starting with ``"`` is
written quoted in ``.csv`` and ``.fcsv``.

Size: about 550 lines, one concern (the three landmark formats share one name and coordinate
checker, and reading and writing are kept together so that round trips stay exact); a third of
the lines are the messages that name the file and line.
"""

from __future__ import annotations

import csv
import io
import math
import os
import re
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from xml.parsers import expat
from xml.sax.saxutils import quoteattr

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import LandmarkError
from .files import atomic_write, read_input_bytes
from .limits import limit

__all__ = [
    "Landmarks",
    "read_landmarks",
    "write_landmarks",
    "match_landmarks",
    "LANDMARK_SUFFIXES",
]

#: File suffixes understood by :func:`read_landmarks` and :func:`write_landmarks`.
LANDMARK_SUFFIXES = (".csv", ".pp", ".fcsv")

#: Characters no landmark file can hold in a name: controls but tab (CR, NUL, ...), lone
#: surrogates (not UTF-8) and U+FFFE / U+FFFF (not XML).
_UNWRITABLE = re.compile("[\x00-\x08\x0a-\x1f\x7f-\x9f\ud800-\udfff\ufffe\uffff]")

#: The longest landmark name read or written, in characters, in every format.
MAX_NAME_CHARS = 1000

#: A coordinate's text: a plain decimal or exponent number, or nan/inf words (then refused
#: as non-finite). Python's float() also takes ``1_0``, which no landmark format means.
_NUMBER = re.compile(r"\s*[+-]?(?:(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][+-]?[0-9]+)?|nan|inf|infinity)\s*", re.I)


@dataclass(frozen=True)
class Landmarks:
    """Named 3D landmarks.

    Attributes
    ----------
    names : tuple of str
        Unique, non-empty names, in file order.
    points : (L, 3) float64
        Positions in the mesh's frame, mm.
    path : Path or None
        The file they were read from.
    """

    names: tuple[str, ...]
    points: NDArray[np.float64] = field(repr=False)
    path: Path | None = None

    def __post_init__(self) -> None:
        pts = np.array(self.points, dtype=np.float64).reshape(-1, 3)
        pts.setflags(write=False)
        object.__setattr__(self, "points", pts)
        object.__setattr__(self, "names", tuple(str(n) for n in self.names))
        _validate(self.names, pts, self.path)

    def __len__(self) -> int:
        return len(self.names)

    def as_dict(self) -> dict[str, NDArray[np.float64]]:
        """``{name: (3,) point}``."""
        return {n: self.points[i] for i, n in enumerate(self.names)}


def _validate(names: Sequence[str], pts: NDArray, path: Path | None) -> None:
    if len(names) != len(pts):
        raise LandmarkError(f"{len(names)} names but {len(pts)} points", path)
    seen: set[str] = set()
    for i, n in enumerate(names):
        if not n.strip():
            raise LandmarkError(f"landmark {i + 1} has an empty name", path)
        if n in seen:
            raise LandmarkError(f"landmark name {n!r} appears twice; names must be unique", path)
        if "," in n or "\n" in n:
            raise LandmarkError(f"landmark name {n!r} contains a comma or line break", path)
        seen.add(n)
    if not np.all(np.isfinite(pts)):
        i = int(np.flatnonzero(~np.all(np.isfinite(pts), axis=1))[0])
        raise LandmarkError(f"landmark {names[i]!r} has a NaN or infinite coordinate", path)


def _suffix(path: Path) -> str:
    suf = path.suffix.lower()
    if suf not in LANDMARK_SUFFIXES:
        raise LandmarkError(
            f"unknown landmark file type {path.suffix!r}; use one of {', '.join(LANDMARK_SUFFIXES)}", path
        )
    return suf


def _show(text: str, width: int = 40) -> str:
    """``repr(text)`` cut to about ``width`` characters (messages stay one short line)."""
    r = repr(text)
    return r if len(r) <= width else r[: width - 4] + "...'"


def _number(text: str, path: Path, line: int, what: str, cap: float) -> float:
    """Coordinate ``text`` as a float, finite and within +-``cap`` mm."""
    if not isinstance(text, str) or not _NUMBER.fullmatch(text):
        raise LandmarkError(f"line {line}: {what} {_show(text)} is not a number", path)
    val = float(text)
    if not math.isfinite(val):
        raise LandmarkError(f"line {line}: {what} is {_show(text)}; coordinates must be finite", path)
    if abs(val) > cap:
        raise LandmarkError(
            f"line {line}: {what} = {val:.6g} mm is beyond the +-{cap:g} mm symfactor accepts "
            "(SYMFACTOR_MAX_COORDINATE_MM)", path,
        )
    return val


class _Collector:
    """Names and points of a file being read: unique names, at most ``MAX_LANDMARKS`` rows.

    A set keeps the duplicate check O(1) a row (it was a list scan: quadratic time).
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        self.names: list[str] = []
        self.points: list[list[float]] = []
        self.seen: set[str] = set()
        self.cap = int(limit("MAX_LANDMARKS"))
        self.coord_cap = float(limit("MAX_COORDINATE_MM"))

    def _check_name(self, name: str, line: int, what: str) -> None:
        """Refuse a name over ``MAX_NAME_CHARS`` or holding a control character (tab is fine)."""
        if len(name) > MAX_NAME_CHARS:
            raise LandmarkError(
                f"line {line}: {what} {_show(name)} is {len(name):,} characters long, more than "
                f"the {MAX_NAME_CHARS:,} symfactor reads", self.path,
            )
        bad = _UNWRITABLE.search(name)
        if bad is not None:
            raise LandmarkError(
                f"line {line}: {what} {_show(name)} holds the control or invalid character "
                f"{bad.group()!r}", self.path,
            )

    def add(self, name: str, coords: Sequence[str], line: int, what: str = "landmark name") -> list[float]:
        """Append landmark ``name`` with coordinate texts ``coords`` (x, y, z); return the point."""
        if name in self.seen:
            raise LandmarkError(f"line {line}: {what} {_show(name)} appears twice", self.path)
        self._check_name(name, line, what)
        if len(self.names) >= self.cap:
            raise LandmarkError(
                f"line {line}: the file holds more than {self.cap:,} landmarks, the most symfactor reads "
                "(SYMFACTOR_MAX_LANDMARKS)", self.path,
            )
        try:
            p = [float(c) for c in coords] if not any("_" in c for c in coords) else []
        except ValueError:
            p = []
        cap = self.coord_cap
        if len(p) != 3 or not (abs(p[0]) <= cap and abs(p[1]) <= cap and abs(p[2]) <= cap):  # NaN fails too
            p = [_number(c, self.path, line, a, cap) for c, a in zip(coords, "xyz")]  # the precise message
        self.seen.add(name)
        self.names.append(name)
        self.points.append(p)
        return p


def _csv_rows(text: str, path: Path) -> Iterator[tuple[int, list[str]]]:
    """``(line, row)`` of a CSV text; a malformed row raises LandmarkError naming its line.

    Line ends may be LF, CRLF or CR; ``line`` is the physical line where the row ends.
    """
    reader = csv.reader(io.StringIO(text, newline=""))
    while True:
        try:
            row = next(reader)
        except StopIteration:
            return
        except csv.Error as exc:
            problem = str(exc)
            if "field larger than field limit" in problem:
                problem = f"a field is longer than {csv.field_size_limit():,} characters"
            raise LandmarkError(f"line {reader.line_num}: not a valid CSV line ({problem})", path) from None
        yield reader.line_num, row


# ---------------------------------------------------------------------- readers
def _read_csv(path: Path, text: str) -> tuple[list[str], list[list[float]]]:
    out = _Collector(path)
    header_seen = False
    for lineno, row in _csv_rows(text, path):
        if not row or all(not c.strip() for c in row) or row[0].lstrip().startswith("#"):
            continue
        cells = [c.strip() for c in row]
        if not header_seen:
            if [c.lower() for c in cells] != ["name", "x", "y", "z"]:
                raise LandmarkError(
                    f"line {lineno}: the first line must be the header 'name,x,y,z', got {_show(','.join(row))}",
                    path,
                )
            header_seen = True
            continue
        if len(cells) != 4:
            raise LandmarkError(f"line {lineno}: expected 4 fields name,x,y,z, got {len(cells)}", path)
        if not cells[0]:
            raise LandmarkError(f"line {lineno}: the landmark name is empty", path)
        out.add(cells[0], cells[1:], lineno)
    if not header_seen:
        raise LandmarkError("the file is empty; expected the header 'name,x,y,z' and one landmark a line", path)
    return out.names, out.points


def _read_pp(path: Path, text: str) -> tuple[list[str], list[list[float]]]:
    out = _Collector(path)
    parser = expat.ParserCreate()
    root: list[str] = []

    def start(tag: str, attrs: dict) -> None:
        line = parser.CurrentLineNumber
        if not root:
            root.append(tag)
            if tag != "PickedPoints":
                raise LandmarkError(f"line {line}: the root element is <{_show(tag)[1:-1]}>, expected <PickedPoints>", path)
        if tag != "point":
            return
        for a in "xyz":
            if a not in attrs:
                raise LandmarkError(f"line {line}: <point> has no {a}= attribute", path)
        name = attrs.get("name", "").strip()
        if not name:
            raise LandmarkError(f"line {line}: <point> has no name= attribute", path)
        out.add(name, [attrs[a] for a in "xyz"], line)

    parser.StartElementHandler = start
    try:
        parser.Parse(text, True)
    except expat.ExpatError as exc:
        raise LandmarkError(
            f"line {exc.lineno}: not valid XML ({expat.ErrorString(exc.code)}); a MeshLab .pp file "
            "is expected", path,
        ) from None
    if not root:
        raise LandmarkError("the file is empty; expected MeshLab <PickedPoints> XML", path)
    return out.names, out.points


def _read_fcsv(path: Path, text: str) -> tuple[list[str], list[list[float]]]:
    cols = ["id", "x", "y", "z", "ow", "ox", "oy", "oz", "vis", "sel", "lock", "label", "desc", "associatedNodeID"]
    ras = True  # Slicer's convention before 4.11, when files had no CoordinateSystem line
    out = _Collector(path)
    where: dict[str, int] | None = None  # column of x, y, z, label in `cols`
    for lineno, row in _csv_rows(text, path):
        if not row or all(not c.strip() for c in row):
            continue
        first = row[0].strip()
        if first.startswith("#"):
            line = ",".join(row).lstrip("#").strip()
            key, _, value = line.partition("=")
            key, value = key.strip().lower(), value.strip()
            if key == "coordinatesystem":
                if value.upper() in ("RAS", "0"):
                    ras = True
                elif value.upper() in ("LPS", "1"):
                    ras = False
                else:
                    raise LandmarkError(
                        f"line {lineno}: unknown coordinate system {_show(value)}; expected RAS or LPS", path
                    )
            elif key == "columns":
                cols = [c.strip() for c in value.split(",")]
                where = None
            continue
        if where is None:
            for need in ("x", "y", "z", "label"):
                if need not in cols:
                    raise LandmarkError(f"line {lineno}: the '# columns' header has no {need!r} column", path)
            where = {c: cols.index(c) for c in ("x", "y", "z", "label")}
        if len(row) < len(cols) - 2 or len(row) <= max(where.values()):
            shown = ",".join(cols)
            shown = shown if len(shown) <= 80 else shown[:77] + "..."
            raise LandmarkError(
                f"line {lineno}: expected {len(cols)} comma-separated fields ({shown}), got {len(row)}", path,
            )
        name = row[where["label"]].strip()
        if not name:
            raise LandmarkError(f"line {lineno}: the landmark label is empty", path)
        p = out.add(name, [row[where[a]].strip() for a in "xyz"], lineno, "landmark label")
        if ras:
            p[0], p[1] = -p[0], -p[1]
    return out.names, out.points


def read_landmarks(path: str | os.PathLike[str]) -> Landmarks:
    """Read a landmark file (``.csv``, ``.pp`` or ``.fcsv``, by suffix).

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    Landmarks
        Names in file order and (L, 3) points, mm, in the mesh's frame.

    Raises
    ------
    LandmarkError
        If the file is missing, not a regular file (a folder, pipe or device), empty,
        unreadable, of an unknown type, malformed, or beyond the limits (module docstring);
        the message is one line, starts with the file's path and names the line.
    """
    p = Path(path)
    suf = _suffix(p)
    if not p.exists():
        raise LandmarkError("the landmark file does not exist", p)
    raw = read_input_bytes(p, what="landmark file", error=LandmarkError)
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise LandmarkError(
            f"not a text file (byte {exc.start} is not UTF-8); expected a {suf} landmark file", p
        ) from None
    reader = {".csv": _read_csv, ".pp": _read_pp, ".fcsv": _read_fcsv}[suf]
    names, pts = reader(p, text)
    if not names:
        raise LandmarkError("the file holds no landmarks", p)
    return Landmarks(tuple(names), np.asarray(pts, dtype=np.float64), p)


# ---------------------------------------------------------------------- writers
def _fmt(v: float) -> str:
    return repr(float(v))  # shortest string that reads back to the same float


def _field(name: str) -> str:
    """A name as a CSV field: quoted (quotes doubled) when it starts with a quote."""
    return '"' + name.replace('"', '""') + '"' if name.startswith('"') else name


def _text_csv(names: Sequence[str], pts: NDArray) -> str:
    lines = ["name,x,y,z"] + [f"{_field(n)},{_fmt(p[0])},{_fmt(p[1])},{_fmt(p[2])}" for n, p in zip(names, pts)]
    return "\n".join(lines) + "\n"


def _text_pp(names: Sequence[str], pts: NDArray, mesh_name: str) -> str:
    out = [
        "<!DOCTYPE PickedPoints>",
        "<PickedPoints>",
        " <DocumentData>",
        f"  <DataFileName name={quoteattr(mesh_name)}/>",
        '  <templateName name=""/>',
        " </DocumentData>",
    ]
    for n, p in zip(names, pts):
        out.append(
            f' <point x="{_fmt(p[0])}" y="{_fmt(p[1])}" z="{_fmt(p[2])}" active="1" name={quoteattr(n)}/>'
        )
    out.append("</PickedPoints>")
    return "\n".join(out) + "\n"


def _text_fcsv(names: Sequence[str], pts: NDArray) -> str:
    out = [
        "# Markups fiducial file version = 4.11",
        "# CoordinateSystem = LPS",
        "# columns = id,x,y,z,ow,ox,oy,oz,vis,sel,lock,label,desc,associatedNodeID",
    ]
    for i, (n, p) in enumerate(zip(names, pts)):
        out.append(f"{i + 1},{_fmt(p[0])},{_fmt(p[1])},{_fmt(p[2])},0,0,0,1,1,1,0,{_field(n)},,")
    return "\n".join(out) + "\n"


def write_landmarks(
    path: str | os.PathLike[str],
    names: Sequence[str] | Landmarks,
    points: ArrayLike | None = None,
    mesh_name: str = "",
) -> Path:
    """Write landmarks; the format follows the suffix (``.csv``, ``.pp``, ``.fcsv``).

    The file is written to a temporary file in the same folder and renamed, so an existing
    file is never left half-written.

    Parameters
    ----------
    path : str or Path
    names : sequence of str, or Landmarks
        Unique, non-empty names without commas.
    points : (L, 3) float, optional
        mm; required unless ``names`` is a :class:`Landmarks`.
    mesh_name : str
        For ``.pp``: the mesh file the points belong to (MeshLab's ``DataFileName``).

    Returns
    -------
    Path

    Raises
    ------
    LandmarkError
        For an unknown suffix, bad names or points, a name the file could not give back
        unchanged or a coordinate beyond ``MAX_COORDINATE_MM`` (see the module docstring),
        or a folder that cannot be written.
    """
    p = Path(path)
    suf = _suffix(p)
    if isinstance(names, Landmarks):
        lm = names
    else:
        if points is None:
            raise LandmarkError("points are required with a list of names", p)
        pts = np.asarray(points, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise LandmarkError(f"points must be (L, 3), got shape {pts.shape}", p)
        try:
            lm = Landmarks(tuple(names), pts, None)
        except LandmarkError as exc:
            raise LandmarkError(exc.problem, p) from None
    _check_writable(lm, suf, p)
    if suf == ".csv":
        text = _text_csv(lm.names, lm.points)
    elif suf == ".pp":
        text = _text_pp(lm.names, lm.points, mesh_name)
    else:
        text = _text_fcsv(lm.names, lm.points)
    def write(tmp: str) -> None:
        with open(tmp, "w", encoding="utf-8", newline="\n") as fh:
            fh.write(text)

    return atomic_write(p, write, overwrite=True, error=LandmarkError, what="landmark file")


def _unwritable(name: str, suffix: str) -> str | None:
    """Why a ``suffix`` file could not give ``name`` back unchanged, or None."""
    if len(name) > MAX_NAME_CHARS:
        return f"is longer than the {MAX_NAME_CHARS:,} characters symfactor reads back"
    if name != name.strip():
        return "starts or ends with white space, which readers strip"
    bad = _UNWRITABLE.search(name)
    if bad is not None:
        return f"contains the character U+{ord(bad.group()):04X}, which landmark files cannot hold"
    if suffix == ".csv" and name.startswith("#"):
        return "starts with '#', which marks a comment line in a .csv landmark file (use .fcsv or .pp)"
    return None


def _check_writable(lm: Landmarks, suffix: str, path: Path) -> None:
    """Refuse what would not read back equal: odd names, coordinates beyond the limit."""
    for n in lm.names:
        why = _unwritable(n, suffix)
        if why is not None:
            raise LandmarkError(f"cannot write the landmark name {_show(n)}: it {why}", path)
    cap = float(limit("MAX_COORDINATE_MM"))
    if lm.points.size and float(np.abs(lm.points).max()) > cap:
        i = int(np.flatnonzero(np.abs(lm.points).max(axis=1) > cap)[0])
        raise LandmarkError(
            f"landmark {_show(lm.names[i])} has a coordinate beyond the +-{cap:g} mm symfactor reads "
            "back (SYMFACTOR_MAX_COORDINATE_MM)", path,
        )


# ---------------------------------------------------------------------- matching
def match_landmarks(
    template_names: Sequence[str],
    template_indices: ArrayLike,
    landmarks: Landmarks,
    min_count: int = 3,
) -> tuple[NDArray[np.int64], NDArray[np.float64], tuple[str, ...]]:
    """Pair scan landmarks with template vertices by name.

    Parameters
    ----------
    template_names : sequence of str
        Names of the template's landmarks.
    template_indices : (L,) int
        Template vertex of each named landmark.
    landmarks : Landmarks
        Landmarks placed on a scan.
    min_count : int
        Fewest names that must match.

    Returns
    -------
    template_vertex : (K,) int
        Template vertex index of each matched landmark, in the scan file's order.
    scan_points : (K, 3) float
        The matched scan landmarks, mm.
    unknown : tuple of str
        Scan landmark names the template does not have (ignored).

    Raises
    ------
    LandmarkError
        If fewer than ``min_count`` names match (the message names the file).
    """
    idx = np.asarray(template_indices, dtype=np.int64).reshape(-1)
    if len(idx) != len(template_names):
        raise LandmarkError(f"{len(template_names)} template landmark names but {len(idx)} indices")
    lookup = {str(n): int(i) for n, i in zip(template_names, idx)}
    keep = [k for k, n in enumerate(landmarks.names) if n in lookup]
    unknown = tuple(n for n in landmarks.names if n not in lookup)
    if len(keep) < min_count:
        example = ", ".join(list(template_names)[:3])
        raise LandmarkError(
            f"only {len(keep)} of the {len(landmarks)} landmark names match the template's "
            f"(for example {example}); at least {min_count} are needed",
            landmarks.path,
        )
    tv = np.array([lookup[landmarks.names[k]] for k in keep], dtype=np.int64)
    return tv, landmarks.points[keep].copy(), unknown
