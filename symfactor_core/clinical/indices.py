"""The clinical indices of head and face asymmetry, each computed in the subject's symmetry frame.

Every function takes a mesh already in its symmetry frame (:func:`.signed.symmetry_frame`: the
plane of symmetry at x = 0, the subject's left on +x, +y up, +z forward), in mm. Definitions and
references are in ``docs/clinical.md``.

Cranial vault (transverse section)
    :func:`transverse_section` is the head's outline in the plane y = h (the closed loop of
    greatest area where the plane cuts the mesh); the assessment puts h 10 mm above the mean
    height of the brow landmarks (:data:`symfactor_core.clinical.measure.CRANIAL_OFFSET_MM`).
    :func:`cranial_vault_asymmetry` gives the two transcranial diagonals at +-30 degrees from the
    midsagittal axis through the middle of the outline's midsagittal length, CVA = |A - B| (mm)
    and CVAI = 100 |A - B| / max(A, B) (%), with the Children's Healthcare of Atlanta class.
    :func:`cephalic_index` = 100 * maximum width / maximum length of the same outline; the head
    circumference is its perimeter.

Face (landmarks of the template, mm or degrees)
    :func:`facial_indices`: ear offset (antero-posterior and vertical, left minus right, of the
    ear regions' area centroids), orbit level difference (left minus right, of the centres of the
    eye landmark rings), deviation of the nasal tip (lm30) and chin (lm08) from the plane (+ =
    toward the subject's left), and the cant of the orbits and of the mouth corners (lm48, lm54),
    positive when the left side is higher.

An index that cannot be computed (the scan does not cover the part it needs, or the outline is
not closed) comes back as :class:`Index` with ``value=None`` and the reason.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import MeshInputError
from ..geometry import check_faces

__all__ = [
    "Index", "Section", "transverse_section", "cranial_vault_asymmetry", "cephalic_index",
    "cvai_class", "cephalic_class", "facial_indices", "face_yaw", "landmark_facial_indices", "LANDMARK_INDEX_NEEDS",
    "CVAI_CLASSES", "CEPHALIC_CLASSES",
]

#: Children's Healthcare of Atlanta plagiocephaly severity scale: (upper bound of CVAI %, level, name).
CVAI_CLASSES = ((3.5, 1, "level 1 of 5 (normal)"), (6.25, 2, "level 2 of 5 (mild)"),
                (8.75, 3, "level 3 of 5 (moderate)"), (11.0, 4, "level 4 of 5 (severe)"),
                (np.inf, 5, "level 5 of 5 (very severe)"))
#: Cephalic index classes (anthropometric, Martin & Saller): (upper bound, name).
CEPHALIC_CLASSES = ((75.0, "dolichocephalic"), (80.0, "mesocephalic"), (85.0, "brachycephalic"),
                    (np.inf, "hyperbrachycephalic"))


@dataclass(frozen=True)
class Index:
    """One clinical index.

    Attributes
    ----------
    name : str
        Machine name (``cvai``, ``cephalic_index``, ...).
    label : str
        What a clinician reads.
    value : float or None
        None when it cannot be computed; ``reason`` says why.
    unit : str
        ``mm``, ``%``, ``deg`` or ``""``.
    category : str
        The class on a clinical scale, where one exists ("" otherwise).
    normal : str
        The normal range, as text ("" when there is no standard one).
    reason : str
        Why the value is None.
    """

    name: str
    label: str
    value: float | None
    unit: str
    category: str = ""
    normal: str = ""
    reason: str = ""

    def to_dict(self) -> dict:
        return asdict(self)


def cvai_class(cvai: float) -> tuple[int, str]:
    """The CHOA plagiocephaly level (1-5) and its name for a CVAI in %."""
    for bound, level, name in CVAI_CLASSES:
        if cvai < bound:
            return level, name
    return 5, CVAI_CLASSES[-1][2]


def cephalic_class(ci: float) -> str:
    """The anthropometric class of a cephalic index."""
    for bound, name in CEPHALIC_CLASSES:
        if ci < bound:
            return name
    return CEPHALIC_CLASSES[-1][1]


# ----------------------------------------------------------------------------- transverse section
@dataclass(frozen=True, eq=False)
class Section:
    """The head's outline in the plane y = ``level``.

    Attributes
    ----------
    level : float
        Height y of the plane, mm.
    points : (M, 3) float, mm
        The closed outline in order (the last point joins the first).
    closed : bool
        False when the plane cuts no closed loop (an open scan); ``points`` is then the longest chain.
    """

    level: float
    points: NDArray[np.float64]
    closed: bool

    @property
    def perimeter(self) -> float:
        p = self.points
        if len(p) < 2:
            return 0.0
        seg = np.diff(np.vstack([p, p[:1]]) if self.closed else p, axis=0)
        return float(np.linalg.norm(seg, axis=1).sum())

    @property
    def area(self) -> float:
        x, z = self.points[:, 0], self.points[:, 2]
        return float(0.5 * abs(np.dot(x, np.roll(z, -1)) - np.dot(z, np.roll(x, -1))))


def _section_chains(v: NDArray[np.float64], f: NDArray[np.int64], level: float) -> list[tuple[NDArray, bool]]:
    s = v[:, 1] - level
    s = np.where(s == 0.0, 1e-9, s)  # a vertex on the plane counts as above it
    sf = s[f] > 0
    n_up = sf.sum(axis=1)
    tri = f[(n_up == 1) | (n_up == 2)]
    if len(tri) == 0:
        return []
    # each cut triangle gives one segment between two of its edges; an edge is its sorted vertex pair
    e = np.stack([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]], axis=1)  # (T, 3, 2)
    crosses = (s[e[..., 0]] > 0) != (s[e[..., 1]] > 0)
    ends = e[crosses].reshape(-1, 2, 2)
    ends = np.sort(ends, axis=-1)
    keys = ends[..., 0].astype(np.int64) * len(v) + ends[..., 1]
    uniq, inv = np.unique(keys.ravel(), return_inverse=True)
    inv = inv.reshape(-1, 2)
    a, b = uniq // len(v), uniq % len(v)
    t = s[a] / (s[a] - s[b])
    pts = v[a] + t[:, None] * (v[b] - v[a])
    # walk the segments (each node has degree 2 on a closed loop, 1 at an open end)
    nbr: list[list[int]] = [[] for _ in range(len(uniq))]
    for i, j in inv:
        nbr[i].append(int(j))
        nbr[j].append(int(i))
    seen = np.zeros(len(uniq), dtype=bool)
    chains = []
    starts = [k for k in range(len(uniq)) if len(nbr[k]) == 1] + list(range(len(uniq)))
    for st in starts:
        if seen[st]:
            continue
        chain = [st]
        seen[st] = True
        prev, cur = -1, st
        while True:
            nxt = [k for k in nbr[cur] if k != prev and not seen[k]]
            if not nxt:
                break
            prev, cur = cur, nxt[0]
            seen[cur] = True
            chain.append(cur)
        closed = len(chain) > 2 and st in nbr[cur]
        chains.append((pts[chain], closed))
    return chains


def transverse_section(vertices: ArrayLike, faces: ArrayLike, level: float) -> Section:
    """The outline of the head in the plane y = ``level`` (the closed loop of greatest area).

    Parameters
    ----------
    vertices : (N, 3) float, mm, in the symmetry frame
    faces : (F, 3) int
    level : float, mm

    Returns
    -------
    Section
        ``closed=False`` when no closed loop exists (the longest open chain is kept).
    """
    v = np.asarray(vertices, dtype=float)
    f = check_faces(faces, len(v))
    chains = _section_chains(v, f, float(level))
    if not chains:
        return Section(float(level), np.zeros((0, 3)), False)
    loops = [Section(float(level), p, True) for p, c in chains if c and len(p) >= 3]
    if loops:
        return max(loops, key=lambda sec: sec.area)
    return Section(float(level), max((p for p, _ in chains), key=len), False)


def _ray_hit(points: NDArray[np.float64], origin: NDArray[np.float64], direction: NDArray[np.float64]) -> float:
    """Largest t > 0 where origin + t * direction (in x-z) crosses the closed outline; nan if none."""
    p = points[:, [0, 2]]
    q = np.roll(p, -1, axis=0)
    o = origin[[0, 2]]
    d = direction[[0, 2]]
    e = q - p
    den = d[0] * (-e[:, 1]) - d[1] * (-e[:, 0])
    with np.errstate(divide="ignore", invalid="ignore"):
        w = p - o
        t = (w[:, 0] * (-e[:, 1]) - w[:, 1] * (-e[:, 0])) / den
        u = (d[0] * w[:, 1] - d[1] * w[:, 0]) / den
    ok = (np.abs(den) > 1e-12) & (u >= 0) & (u <= 1) & (t > 0)
    return float(t[ok].max()) if np.any(ok) else float("nan")


def _diagonal(sec: Section, centre: NDArray, angle_deg: float) -> float:
    a = np.deg2rad(angle_deg)
    d = np.array([np.sin(a), 0.0, np.cos(a)])
    return _ray_hit(sec.points, centre, d) + _ray_hit(sec.points, centre, -d)


def _midsagittal_centre(sec: Section) -> NDArray[np.float64]:
    c0 = np.array([0.0, sec.level, float(sec.points[:, 2].mean())])
    front = _ray_hit(sec.points, c0, np.array([0.0, 0.0, 1.0]))
    back = _ray_hit(sec.points, c0, np.array([0.0, 0.0, -1.0]))
    return np.array([0.0, sec.level, c0[2] + 0.5 * (front - back)])


def cranial_vault_asymmetry(section: Section, angle_deg: float = 30.0) -> dict:
    """CVA and CVAI from the transcranial diagonals of a closed transverse outline.

    Parameters
    ----------
    section : Section
        From :func:`transverse_section`, in the symmetry frame.
    angle_deg : float
        Angle of each diagonal from the midsagittal (z) axis (30 degrees, as the CHOA scale).

    Returns
    -------
    dict
        ``diagonal_left_front_mm`` (from front-left to back-right), ``diagonal_right_front_mm``,
        ``cva_mm`` = |difference|, ``cvai_pct`` = 100 |difference| / longer, ``flattened_side``
        (the back end of the shorter diagonal: "right" / "left" / "none"), ``choa_level``.
    """
    if not section.closed:
        raise MeshInputError("the head's outline at the cranial level is not closed")
    c = _midsagittal_centre(section)
    a = _diagonal(section, c, angle_deg)   # +x front (left front) to back right
    b = _diagonal(section, c, -angle_deg)  # right front to back left
    if not (np.isfinite(a) and np.isfinite(b)):
        raise MeshInputError("a transcranial diagonal does not cross the head's outline")
    cva = abs(a - b)
    cvai = 100.0 * cva / max(a, b)
    side = "none" if cva < 1e-9 else ("right" if a < b else "left")
    level, _ = cvai_class(cvai)
    return {"diagonal_left_front_mm": a, "diagonal_right_front_mm": b, "cva_mm": cva, "cvai_pct": cvai,
            "flattened_side": side, "choa_level": level, "centre": c}


def cephalic_index(section: Section) -> dict:
    """Cephalic index (100 * maximum width / maximum length), width, length and circumference, mm."""
    if not section.closed:
        raise MeshInputError("the head's outline at the cranial level is not closed")
    p = section.points
    width = float(p[:, 0].max() - p[:, 0].min())
    length = float(p[:, 2].max() - p[:, 2].min())
    return {"width_mm": width, "length_mm": length, "cephalic_index": 100.0 * width / length,
            "circumference_mm": section.perimeter}


# ----------------------------------------------------------------------------- face
def _centroid(v: NDArray[np.float64], idx: NDArray[np.int64], w: NDArray[np.float64] | None = None) -> NDArray:
    if w is None:
        return v[idx].mean(axis=0)
    ww = w[idx]
    return (v[idx] * ww[:, None]).sum(axis=0) / ww.sum()


#: The landmarks the facial indices use: chin (lm08), nasal tip (lm30), mouth corners (lm48 right, lm54
#: left) and the eye rings (lm36-41 right, lm42-47 left).
_NEEDED = tuple(f"lm{k:02d}" for k in (8, 30, 48, 54, *range(36, 48)))
#: index -> the landmarks it needs.
LANDMARK_INDEX_NEEDS = {
    "orbit_level_difference_mm": tuple(f"lm{k:02d}" for k in range(36, 48)),
    "orbit_cant_deg": tuple(f"lm{k:02d}" for k in range(36, 48)),
    "mouth_cant_deg": ("lm48", "lm54"),
    "nasal_tip_deviation_mm": ("lm30",),
    "chin_deviation_mm": ("lm08",),
}


def _from_positions(pos: dict[str, NDArray[np.float64]]) -> dict[str, float | None]:
    """The landmark indices from landmark positions (symmetry frame, mm); an index whose landmarks
    are missing, or whose eyes are on the wrong sides, is None."""
    out: dict[str, float | None] = {}
    have = {n for n, p in pos.items() if np.all(np.isfinite(p))}
    if all(n in have for n in LANDMARK_INDEX_NEEDS["orbit_cant_deg"]):
        right_eye = np.mean([pos[f"lm{k:02d}"] for k in range(36, 42)], axis=0)  # subject's right: -x
        left_eye = np.mean([pos[f"lm{k:02d}"] for k in range(42, 48)], axis=0)
        ok = left_eye[0] > right_eye[0]
        out["orbit_level_difference_mm"] = float(left_eye[1] - right_eye[1]) if ok else None
        out["orbit_cant_deg"] = (float(np.degrees(np.arctan2(left_eye[1] - right_eye[1], left_eye[0] - right_eye[0])))
                                 if ok else None)
    if "lm48" in have and "lm54" in have:
        ml, mr = pos["lm54"], pos["lm48"]
        out["mouth_cant_deg"] = float(np.degrees(np.arctan2(ml[1] - mr[1], ml[0] - mr[0]))) if ml[0] > mr[0] else None
    if "lm30" in have:
        out["nasal_tip_deviation_mm"] = float(pos["lm30"][0])
    if "lm08" in have:
        out["chin_deviation_mm"] = float(pos["lm08"][0])
    return out


def landmark_facial_indices(points: ArrayLike, landmark_names: Sequence[str]) -> dict[str, float | None]:
    """Orbit level and cant, mouth cant, nasal tip and chin deviation from placed landmarks.

    The same definitions as :func:`facial_indices`, computed from landmark positions placed on
    the scan (for example clicked by a clinician) instead of from the template's landmark
    vertices after the morph: the morph's correspondence can lag behind skin that moved along the
    surface (a drooping mouth corner), the placed landmarks do not, but they carry their
    placement error (with independent errors of SD e mm per axis at each mouth corner and a mouth
    width w, the mouth cant's SD is about ``degrees(sqrt(2) e / w)``: 2.4 degrees for e = 1.5 mm
    and w = 50 mm, 0.8 degrees for e = 0.5 mm).

    Parameters
    ----------
    points : (L, 3) float, mm
        Landmark positions in the subject's symmetry frame (NaN rows: not placed).
    landmark_names : sequence of str
        Their names (``lm00`` ... ``lm67``, Multi-PIE 68).

    Returns
    -------
    dict of str -> float or None
        Only the indices whose landmarks are all placed; None where the left and right landmarks
        are on the wrong sides (the points are not in the symmetry frame).
    """
    p = np.asarray(points, dtype=float).reshape(-1, 3)
    names = [str(n) for n in landmark_names]
    if len(names) != len(p):
        raise MeshInputError(f"{len(p)} landmark points but {len(names)} names")
    return _from_positions(dict(zip(names, p)))


def face_yaw(vertices: ArrayLike, faces: ArrayLike, face: ArrayLike) -> float:
    """How far the face's own mirror plane is turned about the vertical axis, degrees.

    The symmetry plane is refined on the face's triangles alone
    (:func:`symfactor_core.scan_plane.refine_scan_symmetry_plane`, Tukey-weighted mirror ICP,
    from x = 0), and the angle of its normal from +x toward +z is returned: the angle by which the
    face's front-back direction is turned from the head's (+z) toward the subject's left.

    Parameters
    ----------
    vertices : (N, 3) float, mm, in the head's symmetry frame
    faces : (F, 3) int
    face : (N,) bool
        The face's vertices (triangles with all three corners in it are used).

    Returns
    -------
    float, degrees
    """
    from ..alignment import SymmetryPlane
    from ..scan_plane import refine_scan_symmetry_plane

    v = np.asarray(vertices, dtype=float)
    f = check_faces(faces, len(v))
    keep = np.asarray(face, dtype=bool)
    sub = f[keep[f].all(axis=1)]
    if len(sub) < 10:
        raise MeshInputError("the face has too few triangles to fit its own symmetry plane")
    used = np.unique(sub)
    remap = np.full(len(v), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    start = SymmetryPlane(normal=np.array([1.0, 0.0, 0.0]), offset=0.0, point=np.zeros(3))
    n = refine_scan_symmetry_plane(v[used], remap[sub], start).plane.normal
    return float(np.degrees(np.arctan2(n[2], n[0])))


def facial_indices(vertices: ArrayLike, landmarks: ArrayLike, landmark_names: Sequence[str],
                   ear_left: ArrayLike | None = None, ear_right: ArrayLike | None = None,
                   areas: ArrayLike | None = None, ap_yaw_deg: float = 0.0) -> dict[str, float]:
    """Ear offset, orbit level, nasal tip and chin deviation, orbit and mouth cant.

    Parameters
    ----------
    vertices : (N, 3) float, mm, in the symmetry frame
    landmarks : (68,) int
        Vertex indices of the Multi-PIE 68 landmarks (``lm00`` ... ``lm67``).
    landmark_names : sequence of str
    ear_left, ear_right : (K,) int, optional
        Vertices of each ear region (then the ear offsets are given).
    areas : (N,) float, optional
        Vertex areas, mm^2, to weight the ear centroids.
    ap_yaw_deg : float
        The ear offset's antero-posterior direction, turned about the vertical axis from +z by
        this angle (toward +x): the assessment gives the face's own mirror plane here
        (:func:`face_yaw`), so that a deformity of the cranium, which turns the whole head's
        plane, does not turn the direction the ears are compared along.

    Returns
    -------
    dict of str -> float
        mm or degrees; see the module docstring for the signs.
    """
    v = np.asarray(vertices, dtype=float)
    lm = np.asarray(landmarks, dtype=np.int64)
    names = list(landmark_names)
    if len(names) != len(lm):
        raise MeshInputError(f"{len(lm)} landmarks but {len(names)} names")
    pos = {n: v[i] for n, i in zip(names, lm)}
    missing = [n for n in _NEEDED if n not in pos]
    if missing:
        raise MeshInputError("the template lacks the landmarks " + ", ".join(missing))
    got = _from_positions(pos)
    if any(x is None for x in got.values()):
        raise MeshInputError("the landmarks' left eye is on the subject's right: the mesh is not in its symmetry frame")
    out = {n: float(x) for n, x in got.items() if x is not None}
    if ear_left is not None and ear_right is not None:
        w = None if areas is None else np.asarray(areas, dtype=float)
        el = _centroid(v, np.asarray(ear_left, dtype=np.int64), w)
        er = _centroid(v, np.asarray(ear_right, dtype=np.int64), w)
        a = np.deg2rad(ap_yaw_deg)
        out["ear_offset_ap_mm"] = float(np.cos(a) * (el[2] - er[2]) - np.sin(a) * (el[0] - er[0]))
        out["ear_offset_vertical_mm"] = float(el[1] - er[1])
    return out
