"""Property-based (fuzz) tests of the mesh and pairs readers (reliability issue 9).

Valid small meshes are written in every format (symfactor's writers and hand-written ASCII
variants) and must read back equal. Mutated files (truncated, bytes flipped, header counts
changed, NaN/Inf or huge coordinates, bad indices, junk appended) must either read correctly
or be refused with a one-line MeshInputError starting with the path, from a specific check
(never the catch-all "could not be read as ..."), within a time and memory bound. Mutations
whose effect is known (count lies, truncation of data, bad coordinates or indices) must be
refused.

Run long: ``python3 -m pytest tests/test_fuzz_mesh.py --hypothesis-profile=long
--hypothesis-show-statistics -q``.
"""

from __future__ import annotations

import os
import re
import struct
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from _reliability import bounded
from hypothesis import assume, event, given
from hypothesis import strategies as st

from symfactor_core import io as sio
from symfactor_core.errors import MeshInputError
from symfactor_core.io import PairsFileError, read_mesh, read_pairs, write_pairs
from symfactor_core.topology import SymmetricTopology

pytestmark = pytest.mark.fuzz

TIME_S = 5.0


# ---------------------------------------------------------------------------- file builders
def _fan(polys):
    out = []
    for p in polys:
        out += [[p[0], p[i], p[i + 1]] for i in range(1, len(p) - 1)]
    return np.array(out, dtype=np.int64).reshape(-1, 3)


def _r(x):
    return repr(float(x))


def _ply_ascii(v, polys):
    head = (f"ply\nformat ascii 1.0\nelement vertex {len(v)}\nproperty double x\n"
            f"property double y\nproperty double z\nelement face {len(polys)}\n"
            "property list uchar int vertex_indices\nend_header\n")
    body = "".join(f"{_r(a)} {_r(b)} {_r(c)}\n" for a, b, c in v)
    body += "".join(f"{len(p)} {' '.join(map(str, p))}\n" for p in polys)
    return (head + body).encode()


def _ply_be(v, polys):
    head = (f"ply\nformat binary_big_endian 1.0\nelement vertex {len(v)}\nproperty double x\n"
            f"property double y\nproperty double z\nelement face {len(polys)}\n"
            "property list uchar int vertex_indices\nend_header\n").encode()
    body = np.asarray(v, dtype=">f8").tobytes()
    body += b"".join(struct.pack(f">B{len(p)}i", len(p), *p) for p in polys)
    return head + body


def _stl_ascii(v, polys):
    rows = ["solid fuzz"]
    for t in _fan(polys):
        rows += ["facet normal 0 0 0", " outer loop"]
        with np.errstate(over="ignore"):  # beyond float32: written as inf, which the reader must refuse
            rows += [" vertex " + " ".join(repr(float(np.float32(x))) for x in v[i]) for i in t]
        rows += [" endloop", "endfacet"]
    return ("\n".join(rows + ["endsolid fuzz"]) + "\n").encode()


def _vtk_ascii(v, polys):
    size = sum(len(p) + 1 for p in polys)
    text = ("# vtk DataFile Version 4.2\nfuzz\nASCII\nDATASET POLYDATA\n"
            f"POINTS {len(v)} double\n" + "".join(f"{_r(a)} {_r(b)} {_r(c)}\n" for a, b, c in v))
    if polys:
        text += f"POLYGONS {len(polys)} {size}\n" + "".join(
            f"{len(p)} {' '.join(map(str, p))}\n" for p in polys)
    return text.encode()


def _vtp_ascii(v, polys):
    conn = " ".join(str(i) for p in polys for i in p)
    offs = " ".join(map(str, np.cumsum([len(p) for p in polys]).tolist()))
    pts = " ".join(_r(x) for x in np.asarray(v).ravel())
    return ('<?xml version="1.0"?>\n<VTKFile type="PolyData" version="0.1">\n<PolyData>\n'
            f'<Piece NumberOfPoints="{len(v)}" NumberOfPolys="{len(polys)}">\n'
            f'<Points><DataArray type="Float64" NumberOfComponents="3" format="ascii">{pts}'
            '</DataArray></Points>\n<Polys><DataArray type="Int64" Name="connectivity" '
            f'format="ascii">{conn}</DataArray><DataArray type="Int64" Name="offsets" '
            f'format="ascii">{offs}</DataArray></Polys>\n</Piece>\n</PolyData>\n</VTKFile>\n').encode()


def _obj_poly(v, polys):
    return ("".join(f"v {_r(a)} {_r(b)} {_r(c)}\n" for a, b, c in v)
            + "".join("f " + " ".join(str(i + 1) for i in p) + "\n" for p in polys)).encode()


def _off_poly(v, polys):
    return (f"OFF\n{len(v)} {len(polys)} 0\n" + "".join(f"{_r(a)} {_r(b)} {_r(c)}\n" for a, b, c in v)
            + "".join(f"{len(p)} {' '.join(map(str, p))}\n" for p in polys)).encode()


def _ours(ext):
    return lambda v, polys: sio._WRITERS[ext](np.asarray(v, float), np.asarray(polys, np.int64).reshape(-1, 3))


#: name -> (extension, builder(v, polys) -> bytes, polygons allowed, float32 only)
FORMATS = {
    "obj": (".obj", _ours(".obj"), False, False),
    "off": (".off", _ours(".off"), False, False),
    "ply": (".ply", _ours(".ply"), False, False),
    "stl": (".stl", _ours(".stl"), False, True),
    "vtk": (".vtk", _ours(".vtk"), False, False),
    "vtp": (".vtp", _ours(".vtp"), False, False),
    "obj_poly": (".obj", _obj_poly, True, False),
    "off_poly": (".off", _off_poly, True, False),
    "ply_ascii": (".ply", _ply_ascii, True, False),
    "ply_be": (".ply", _ply_be, True, False),
    "stl_ascii": (".stl", _stl_ascii, False, True),
    "vtk_ascii": (".vtk", _vtk_ascii, True, False),
    "vtp_ascii": (".vtp", _vtp_ascii, True, False),
}
TEXT = {"obj", "off", "obj_poly", "off_poly", "ply_ascii", "stl_ascii", "vtk_ascii", "vtp_ascii"}

#: header counts, per format: regex whose group 1 is a count
COUNT_FIELDS = {
    "ply": [rb"element vertex (\d+)", rb"element face (\d+)"],
    "off": [rb"\n(\d+) \d+ 0\n", rb"\n\d+ (\d+) 0\n"],
    "vtk": [rb"POINTS (\d+) ", rb"POLYGONS (\d+) ", rb"POLYGONS \d+ (\d+)"],
    "vtp": [rb'NumberOfPoints="(\d+)"', rb'NumberOfPolys="(\d+)"'],
}
for _k in ("ply_ascii", "ply_be"):
    COUNT_FIELDS[_k] = COUNT_FIELDS["ply"]
COUNT_FIELDS["off_poly"] = COUNT_FIELDS["off"]
COUNT_FIELDS["vtk_ascii"] = COUNT_FIELDS["vtk"]
COUNT_FIELDS["vtp_ascii"] = COUNT_FIELDS["vtp"]


@st.composite
def meshes(draw, polygons: bool, need_faces: bool):
    """(v (N, 3) float64 mm, list of polygons) with 1..60 vertices."""
    n = draw(st.integers(1, 60))
    coord = st.floats(-500, 500, allow_nan=False, width=64)
    v = np.array(draw(st.lists(st.tuples(coord, coord, coord), min_size=n, max_size=n)), float)
    assume(n == 1 or np.ptp(v, axis=0).max() >= 1e-3)  # all vertices at one point: refused as degenerate
    idx = st.integers(0, n - 1)
    k = st.integers(3, 5) if polygons else st.just(3)
    polys = draw(st.lists(k.flatmap(lambda m: st.lists(idx, min_size=m, max_size=m)),
                          min_size=1 if need_faces else 0, max_size=60))
    return v, polys


@st.composite
def files(draw):
    name = draw(st.sampled_from(sorted(FORMATS)))
    ext, build, polygons, _ = FORMATS[name]
    v, polys = draw(meshes(polygons and draw(st.booleans()), need_faces=ext == ".stl"))
    return name, v, polys


# ---------------------------------------------------------------------------- the property
def _read_checked(path: Path, data: bytes):
    """read_mesh within the time and memory bounds: the Mesh, or the MeshInputError from a
    specific check (never the catch-all)."""
    result = bounded(read_mesh, path, MeshInputError, TIME_S)
    if isinstance(result, MeshInputError):
        assert "could not be read as a" not in str(result), f"catch-all fired: {result}"
    return result


def _equal(mesh, name, v, polys):
    ext, _, _, f32 = FORMATS[name]
    f = _fan(polys)
    if f32:
        np.testing.assert_array_equal(mesh.vertices[mesh.faces], v[f].astype(np.float32).astype(float))
    else:
        np.testing.assert_array_equal(mesh.vertices, v)
        np.testing.assert_array_equal(mesh.faces, f)


@given(files())
def test_valid_files_read_back_equal(tmp_path_factory, case):
    name, v, polys = case
    ext, build, _, _ = FORMATS[name]
    data = build(v, polys)
    path = tmp_path_factory.mktemp("ok") / f"m{ext}"
    path.write_bytes(data)
    result = _read_checked(path, data)
    assert not isinstance(result, MeshInputError), str(result)
    _equal(result, name, v, polys)
    event(f"{name}: read back equal")


LIES = [-1, 0, 2**31, 2**63, 10**9, +1, -1j]  # +1 / -1j: truth + 1, truth - 1


@st.composite
def mutations(draw):
    name, v, polys = draw(files())
    kinds = ["truncate", "flip", "junk", "nan", "huge", "index"]
    if name in COUNT_FIELDS or name == "stl":
        kinds.append("lie")
    return name, v, polys, draw(st.sampled_from(kinds)), draw(st.randoms(use_true_random=False))


def _mutate(name, v, polys, kind, rnd):
    """(bytes, must_refuse) of a mutated file."""
    ext, build, _, _ = FORMATS[name]
    v = np.array(v, dtype=float)
    polys = [list(p) for p in polys]
    if kind == "nan":
        k = rnd.randrange(len(v))
        v[k, rnd.randrange(3)] = rnd.choice([np.nan, np.inf, -np.inf])
        used = {i for p in polys for i in p}
        return build(v, polys), ext != ".stl" or k in used  # STL keeps only used corners
    if kind == "huge":
        k = rnd.randrange(len(v))
        v[k, rnd.randrange(3)] = rnd.choice([1, -1]) * 10.0 ** rnd.uniform(6.1, 300)
        used = {i for p in polys for i in p}
        return build(v, polys), ext != ".stl" or k in used
    if kind == "index":
        if not polys or ext == ".stl":
            return build(v, polys), False
        p = polys[rnd.randrange(len(polys))]
        bad = rnd.choice([len(v), len(v) + rnd.randrange(1000)] + ([] if "obj" in name else [-1, -7]))
        if "obj" in name:  # the writers add 1; 0 is no OBJ vertex number
            bad = rnd.choice([len(v), -1])
        p[rnd.randrange(len(p))] = bad
        return build(v, polys), True
    data = build(v, polys)
    if kind == "truncate":
        cut = rnd.randrange(len(data))
        out = data[:cut]
        if name in TEXT:
            strict = name not in ("obj", "obj_poly") and cut <= data.rstrip().rfind(b"\n")
            if name == "vtp_ascii":
                strict = cut <= data.rstrip().rfind(b">")
        elif name == "vtk":
            strict = cut < len(data.rstrip(b"\n"))
        elif name == "vtp":
            strict = cut <= data.rstrip().rfind(b">")
        else:  # binary PLY and STL: every byte counts
            strict = True
        if name in ("vtk", "vtk_ascii") and data[cut:].startswith(b"POLYGONS"):
            # Cut at the line break before POLYGONS: a complete legacy point set, a legal file
            # that no reader can tell from a cut one; the property checks that it reads as one.
            strict = False
        return out, strict
    if kind == "flip":
        b = bytearray(data)
        for _ in range(rnd.randint(1, 8)):
            b[rnd.randrange(len(b))] = rnd.randrange(256)
        return bytes(b), False
    if kind == "junk":
        junk = bytes(rnd.randrange(256) for _ in range(rnd.randint(1, 64)))
        return data + rnd.choice([junk, b"3 0 1 2\n", b"v 1 2 3\n", b"\n", b"f 1 2\n"]), False
    # a header lie
    lie = rnd.choice(LIES)
    if name == "stl":
        truth = (len(data) - 84) // 50
        val = truth + 1 if lie == 1 else truth - 1 if lie == -1j else lie
        b = bytearray(data)
        b[80:84] = struct.pack("<I", val % 2**32)
        return bytes(b), val % 2**32 != truth
    pattern = re.compile(rnd.choice(COUNT_FIELDS[name]))
    m = pattern.search(data)
    if m is None:  # a point set has no POLYGONS line
        return data, False
    truth = int(m.group(1))
    val = truth + 1 if lie == 1 else truth - 1 if lie == -1j else lie
    return data[: m.start(1)] + str(val).encode() + data[m.end(1):], val != truth


@given(mutations())
def test_mutated_files_are_read_correctly_or_refused(tmp_path_factory, case):
    name, v, polys, kind, rnd = case
    data, must_refuse = _mutate(name, v, polys, kind, rnd)
    ext = FORMATS[name][0]
    path = tmp_path_factory.mktemp("mut") / f"m{ext}"
    path.write_bytes(data)
    if not data:
        must_refuse = True
    result = _read_checked(path, data)
    refused = isinstance(result, MeshInputError)
    event(f"{name}: {'refused' if refused else 'accepted'} {kind}{' (must refuse)' if must_refuse else ''}")
    if must_refuse:
        assert refused, f"{kind} accepted: {result!r}"
    elif kind == "truncate" and name in ("vtk", "vtk_ascii") and not refused and "POLYGONS" not in data.decode("latin-1"):
        np.testing.assert_array_equal(result.vertices, np.asarray(v, float))  # the points, unchanged
        assert len(result.faces) == 0


# ---------------------------------------------------------------------------- pairs files
@st.composite
def topologies(draw):
    n = draw(st.integers(2, 40))
    order = draw(st.permutations(list(range(n))))
    n_pairs = draw(st.integers(0, n // 2))
    pairs = np.array(order[: 2 * n_pairs], dtype=np.int64).reshape(-1, 2)
    midline = np.array(sorted(order[2 * n_pairs:]), dtype=np.int64)
    return SymmetricTopology.from_pairs(pairs, n, midline if midline.size else None)


@given(topologies(), st.sampled_from([".csv", ".npz", ".npy"]),
       st.sampled_from(["none", "truncate", "flip", "junk"]), st.randoms(use_true_random=False))
def test_pairs_files_read_back_or_are_refused(tmp_path_factory, topo, ext, kind, rnd):
    folder = tmp_path_factory.mktemp("pairs")
    path = folder / f"p{ext}"
    if ext == ".npy":
        np.save(path, topo.mirror)
    else:
        write_pairs(path, topo)
    data = path.read_bytes()
    if kind == "truncate":
        data = data[: rnd.randrange(len(data))]
    elif kind == "flip":
        b = bytearray(data)
        for _ in range(rnd.randint(1, 8)):
            b[rnd.randrange(len(b))] = rnd.randrange(256)
        data = bytes(b)
    elif kind == "junk":
        data += bytes(rnd.randrange(256) for _ in range(rnd.randint(1, 64)))
    path.write_bytes(data)
    t0 = time.perf_counter()
    try:
        got = read_pairs(path, topo.n_vertices)
    except PairsFileError as exc:
        msg = str(exc)
        assert msg.startswith(str(path) + ": ") and "\n" not in msg, msg
        event(f"pairs {ext}: refused {kind}")
    else:
        event(f"pairs {ext}: accepted {kind}")
        if kind == "none":  # a mirror array (.npy) does not say which side is left
            assert got.mirror.tolist() == topo.mirror.tolist()
            assert ext == ".npy" or got == topo
    assert time.perf_counter() - t0 < TIME_S


# ---------------------------------------------------------------------------- special files
SPECIALS = ["fifo", "dev_zero", "dev_urandom", "folder", "empty"]


def _special(folder: Path, name: str, kind: str) -> Path:
    p = folder / name
    if kind == "fifo":
        os.mkfifo(p)
    elif kind == "dev_zero":
        p.symlink_to("/dev/zero")
    elif kind == "dev_urandom":
        p.symlink_to("/dev/urandom")
    elif kind == "folder":
        p.mkdir()
    else:
        p.write_bytes(b"")
    return p


def _within(seconds, fn):
    """Run fn in a thread; fail (instead of hanging) if it does not finish in time."""
    out = {}

    def run():
        try:
            fn()
        except BaseException as exc:  # noqa: BLE001 - handed to the test
            out["exc"] = exc

    t = threading.Thread(target=run, daemon=True)
    t.start()
    t.join(seconds)
    assert not t.is_alive(), "the reader blocked"
    return out.get("exc")


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="needs FIFOs and /dev")
@pytest.mark.parametrize("kind", SPECIALS)
@pytest.mark.parametrize("ext", sio.MESH_EXTENSIONS)
def test_special_files_are_refused_at_once(tmp_path, ext, kind):
    p = _special(tmp_path, f"m{ext}", kind)
    exc = _within(TIME_S, lambda: read_mesh(p))
    assert isinstance(exc, MeshInputError), repr(exc)
    msg = str(exc)
    assert msg.startswith(str(p)) and "\n" not in msg
    want = {"fifo": "named pipe", "dev_zero": "device", "dev_urandom": "device",
            "folder": "folder", "empty": "empty file"}[kind]
    assert want in msg, msg


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="needs FIFOs and /dev")
@pytest.mark.parametrize("kind", SPECIALS)
@pytest.mark.parametrize("ext", [".csv", ".npy", ".npz"])
def test_special_pairs_files_are_refused_at_once(tmp_path, ext, kind):
    p = _special(tmp_path, f"p{ext}", kind)
    exc = _within(TIME_S, lambda: read_pairs(p, 4))
    assert isinstance(exc, PairsFileError), repr(exc)
    assert str(exc).startswith(str(p)) and "\n" not in str(exc)
