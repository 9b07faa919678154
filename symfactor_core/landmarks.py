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

Every problem with a file raises :class:`~symfactor_core.errors.LandmarkError` naming the file
and, where there is one, the line.
"""

from __future__ import annotations

import csv
import io
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from xml.parsers import expat
from xml.sax.saxutils import quoteattr

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ._files import atomic_write
from .errors import LandmarkError

__all__ = [
    "Landmarks",
    "read_landmarks",
    "write_landmarks",
    "match_landmarks",
    "LANDMARK_SUFFIXES",
]

#: File suffixes understood by :func:`read_landmarks` and :func:`write_landmarks`.
LANDMARK_SUFFIXES = (".csv", ".pp", ".fcsv")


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


def _number(text: str, path: Path, line: int, what: str) -> float:
    try:
        val = float(text)
    except (TypeError, ValueError):
        raise LandmarkError(f"line {line}: {what} {text!r} is not a number", path) from None
    if not np.isfinite(val):
        raise LandmarkError(f"line {line}: {what} is {text!r}; coordinates must be finite", path)
    return val


# ---------------------------------------------------------------------- readers
def _read_csv(path: Path, text: str) -> tuple[list[str], list[list[float]]]:
    names: list[str] = []
    pts: list[list[float]] = []
    header_seen = False
    for lineno, row in enumerate(csv.reader(io.StringIO(text)), start=1):
        if not row or all(not c.strip() for c in row) or row[0].lstrip().startswith("#"):
            continue
        cells = [c.strip() for c in row]
        if not header_seen:
            if [c.lower() for c in cells] != ["name", "x", "y", "z"]:
                raise LandmarkError(
                    f"line {lineno}: the first line must be the header 'name,x,y,z', got {','.join(row)!r}",
                    path,
                )
            header_seen = True
            continue
        if len(cells) != 4:
            raise LandmarkError(f"line {lineno}: expected 4 fields name,x,y,z, got {len(cells)}", path)
        if not cells[0]:
            raise LandmarkError(f"line {lineno}: the landmark name is empty", path)
        if cells[0] in names:
            raise LandmarkError(f"line {lineno}: landmark name {cells[0]!r} appears twice", path)
        names.append(cells[0])
        pts.append([_number(c, path, lineno, a) for c, a in zip(cells[1:], "xyz")])
    if not header_seen:
        raise LandmarkError("the file is empty; expected the header 'name,x,y,z' and one landmark a line", path)
    return names, pts


def _read_pp(path: Path, text: str) -> tuple[list[str], list[list[float]]]:
    names: list[str] = []
    pts: list[list[float]] = []
    parser = expat.ParserCreate()
    root: list[str] = []

    def start(tag: str, attrs: dict) -> None:
        line = parser.CurrentLineNumber
        if not root:
            root.append(tag)
            if tag != "PickedPoints":
                raise LandmarkError(f"line {line}: the root element is <{tag}>, expected <PickedPoints>", path)
        if tag != "point":
            return
        for a in "xyz":
            if a not in attrs:
                raise LandmarkError(f"line {line}: <point> has no {a}= attribute", path)
        name = attrs.get("name", "").strip()
        if not name:
            raise LandmarkError(f"line {line}: <point> has no name= attribute", path)
        if name in names:
            raise LandmarkError(f"line {line}: landmark name {name!r} appears twice", path)
        names.append(name)
        pts.append([_number(attrs[a], path, line, a) for a in "xyz"])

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
    return names, pts


def _read_fcsv(path: Path, text: str) -> tuple[list[str], list[list[float]]]:
    cols = ["id", "x", "y", "z", "ow", "ox", "oy", "oz", "vis", "sel", "lock", "label", "desc", "associatedNodeID"]
    ras = True  # Slicer's convention before 4.11, when files had no CoordinateSystem line
    names: list[str] = []
    pts: list[list[float]] = []
    for lineno, row in enumerate(csv.reader(io.StringIO(text)), start=1):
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
                        f"line {lineno}: unknown coordinate system {value!r}; expected RAS or LPS", path
                    )
            elif key == "columns":
                cols = [c.strip() for c in value.split(",")]
            continue
        for need in ("x", "y", "z", "label"):
            if need not in cols:
                raise LandmarkError(f"line {lineno}: the '# columns' header has no {need!r} column", path)
        if len(row) < len(cols) - 2 or len(row) <= max(cols.index(c) for c in ("x", "y", "z", "label")):
            raise LandmarkError(
                f"line {lineno}: expected {len(cols)} comma-separated fields ({','.join(cols)}), got {len(row)}",
                path,
            )
        name = row[cols.index("label")].strip()
        if not name:
            raise LandmarkError(f"line {lineno}: the landmark label is empty", path)
        if name in names:
            raise LandmarkError(f"line {lineno}: landmark label {name!r} appears twice", path)
        p = [_number(row[cols.index(a)].strip(), path, lineno, a) for a in "xyz"]
        if ras:
            p = [-p[0], -p[1], p[2]]
        names.append(name)
        pts.append(p)
    return names, pts


def read_landmarks(path: str | os.PathLike) -> Landmarks:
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
        If the file is missing, unreadable, of an unknown type, or malformed; the message
        names the file and the line.
    """
    p = Path(path)
    suf = _suffix(p)
    try:
        raw = p.read_bytes()
    except FileNotFoundError:
        raise LandmarkError("the landmark file does not exist", p) from None
    except OSError as exc:
        raise LandmarkError(f"cannot read the landmark file ({exc.strerror})", p) from None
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


def _text_csv(names: Sequence[str], pts: NDArray) -> str:
    lines = ["name,x,y,z"] + [f"{n},{_fmt(p[0])},{_fmt(p[1])},{_fmt(p[2])}" for n, p in zip(names, pts)]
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
        out.append(f"{i + 1},{_fmt(p[0])},{_fmt(p[1])},{_fmt(p[2])},0,0,0,1,1,1,0,{n},,")
    return "\n".join(out) + "\n"


def write_landmarks(
    path: str | os.PathLike,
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
        For an unknown suffix, bad names or points, or a folder that cannot be written.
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
