"""Reproducers of reliability issue 9 for the mesh and pairs readers (one test each).

Every bad file must be refused quickly, with a one-line MeshInputError (PairsFileError for
pairs files) that starts with the path and says what is wrong; good files the old readers
refused (binary PLY mixing quads and triangles) must read.
"""

from __future__ import annotations

import base64
import struct
import time
import tracemalloc
import zlib

import numpy as np
import pytest

from symfactor_core import io as sio
from symfactor_core.errors import MeshInputError
from symfactor_core.io import PairsFileError, read_mesh, read_pairs, write_mesh


def _refused(path, match, cls=MeshInputError, seconds=5.0):
    t0 = time.perf_counter()
    with pytest.raises(cls, match=match) as e:
        read_mesh(path)
    assert time.perf_counter() - t0 < seconds
    msg = str(e.value)
    assert msg.startswith(str(path)) and "\n" not in msg, msg
    return msg


def _ico():
    """A closed 42-vertex, 80-triangle sphere (subdivided icosahedron)."""
    trimesh = pytest.importorskip("trimesh")
    s = trimesh.creation.icosphere(subdivisions=1)
    return np.asarray(s.vertices, dtype=np.float64), np.asarray(s.faces, dtype=np.int64)


def _ascii_ply(v, f, nv=None, nf=None, polys=None):
    nv = len(v) if nv is None else nv
    faces = polys if polys is not None else [list(t) for t in f]
    nf = len(faces) if nf is None else nf
    head = (f"ply\nformat ascii 1.0\nelement vertex {nv}\nproperty double x\nproperty double y\n"
            f"property double z\nelement face {nf}\nproperty list uchar int vertex_indices\n"
            "end_header\n")
    body = "".join(" ".join(repr(float(x)) for x in r) + "\n" for r in v)
    body += "".join(f"{len(p)} " + " ".join(map(str, p)) + "\n" for p in faces)
    return (head + body).encode()


# ---------------------------------------------------------------------------- 2. declared sizes
def test_vtp_number_of_points_lie_is_refused_at_once(tmp_path):
    """Reproducer: a small .vtp accepted as a 62.5-million-vertex point set (22 s, 2.9 GB)."""
    v, f = _ico()
    p = write_mesh(tmp_path / "m.vtp", v, f)
    text = p.read_bytes().replace(b'NumberOfPoints="42"', b'NumberOfPoints="62500000"')
    p.write_bytes(text)
    assert "62500000" in _refused(p, "NumberOfPoints")
    p.write_bytes(text.replace(b"62500000", b"43"))
    _refused(p, "declared size|need")


def test_vtp_zlib_bomb_is_refused_without_inflating(tmp_path):
    """A compressed Points array declaring 15 M points, its block far too small to hold them."""
    npts = 15_000_000
    nbytes = npts * 3 * 8
    comp = zlib.compress(b"\0" * (1 << 20), 9)  # a 1 MB stream in ~1 kB
    head = np.array([1, nbytes, 0, len(comp)], dtype="<u8").tobytes()
    data = base64.b64encode(head).decode() + base64.b64encode(comp).decode()
    xml = ('<?xml version="1.0"?>\n<VTKFile type="PolyData" version="1.0" byte_order='
           '"LittleEndian" header_type="UInt64" compressor="vtkZLibDataCompressor"><PolyData>'
           f'<Piece NumberOfPoints="{npts}" NumberOfPolys="0"><Points><DataArray type="Float64" '
           f'NumberOfComponents="3" format="binary">{data}</DataArray></Points></Piece>'
           "</PolyData></VTKFile>\n")
    p = tmp_path / "bomb.vtp"
    p.write_text(xml)
    assert p.stat().st_size < 8_000_000
    tracemalloc.start()
    try:
        _refused(p, "compressed bytes cannot hold|need at least")
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 64 * p.stat().st_size + (16 << 20)


def test_vtp_block_decompressing_to_more_than_declared_is_refused(tmp_path):
    v, f = _ico()
    raw = np.ascontiguousarray(v.astype("<f8")).tobytes()
    comp = zlib.compress(raw + b"\0" * 4096)  # inflates past the declared size
    head = np.array([1, 1 << 15, len(raw), len(comp)], dtype="<u8").tobytes()
    data = base64.b64encode(head).decode() + base64.b64encode(comp).decode()
    p = tmp_path / "more.vtp"
    p.write_text('<VTKFile type="PolyData" header_type="UInt64" compressor="vtkZLibDataCompressor">'
                 f'<PolyData><Piece NumberOfPoints="{len(v)}"><Points><DataArray type="Float64" '
                 f'NumberOfComponents="3" format="binary">{data}</DataArray></Points></Piece>'
                 "</PolyData></VTKFile>")
    _refused(p, "more than the")


@pytest.mark.parametrize("count", ["1000000000", "2147483648", "9223372036854775808", "-1"])
def test_binary_counts_that_do_not_fit_the_file(tmp_path, count):
    v, f = _ico()
    for ext, old in ((".ply", b"element vertex 42\n"), (".vtk", b"POINTS 42 double")):
        p = write_mesh(tmp_path / f"m{ext}", v, f, overwrite=True)
        new = old.replace(b"42", count.encode())
        p.write_bytes(p.read_bytes().replace(old, new, 1))
        _refused(p, "declares")
    p = write_mesh(tmp_path / "m.stl", v, f)
    raw = bytearray(p.read_bytes())
    raw[80:84] = struct.pack("<I", min(int(count) % 2**32, 2**32 - 1))
    p.write_bytes(bytes(raw))
    _refused(p, "triangles")


# ---------------------------------------------------------------------------- 3. coordinates
def test_huge_finite_coordinates_are_refused(tmp_path):
    """Reproducer: vertices x 1e200 crashed later stages with LinAlgError."""
    v, f = _ico()
    p = tmp_path / "huge.ply"
    p.write_bytes(sio._WRITERS[".ply"](v * 1e200, f))
    msg = _refused(p, "larger in magnitude than 1e\\+06 mm")
    assert "vertex 0" in msg and "mm" in msg
    with pytest.raises(MeshInputError, match="vertex 3"):
        w = v.copy()
        w[3, 1] = -2e6
        write_mesh(tmp_path / "w.obj", w, f)


# ---------------------------------------------------------------------------- 4. ASCII counts
@pytest.mark.parametrize("nv", [10**9, 2**31, 2**63, -1, 43, 41, 122])
def test_ascii_ply_vertex_count_lies_are_refused(tmp_path, nv):
    """Reproducer: a wrong vertex count made face lines read as vertices (122 v, 0 f)."""
    v, f = _ico()
    p = tmp_path / "lie.ply"
    p.write_bytes(_ascii_ply(v, f, nv=nv))
    _refused(p, "declares|line")


@pytest.mark.parametrize("nf", [-1, 0, 79, 81])
def test_ascii_ply_face_count_lies_are_refused(tmp_path, nf):
    v, f = _ico()
    p = tmp_path / "lie.ply"
    p.write_bytes(_ascii_ply(v, f, nf=nf))
    msg = _refused(p, "declares|line")
    if nf in (0, 79):  # 9 header lines, 42 vertex lines: the first undeclared line is named
        assert f"line {10 + 42 + nf}:" in msg
    if nf == 81:
        assert "ends after 80 of the 81" in msg


def test_truncated_ascii_ply_is_refused(tmp_path, ict_npz):
    """Reproducer: 4,880 of 11,248 vertices and 0 faces came back as a point set."""
    v = ict_npz["vertices"].astype(np.float64)
    f = ict_npz["triangles"].astype(np.int64)
    text = _ascii_ply(v, f)
    lines = text.split(b"\n")
    p = tmp_path / "trunc.ply"
    p.write_bytes(b"\n".join(lines[: 9 + 4880]) + b"\n")
    msg = _refused(p, "ends after 4880 of the 11248")
    assert "line 4889:" in msg  # the last line of the file


def test_ascii_ply_extra_lines_are_refused(tmp_path):
    v, f = _ico()
    p = tmp_path / "extra.ply"
    p.write_bytes(_ascii_ply(v, f) + b"3 0 1 2\n")
    assert "line 132:" in _refused(p, "data after")


def test_off_counts_must_match_the_content(tmp_path):
    v, f = _ico()
    good = write_mesh(tmp_path / "m.off", v, f).read_bytes()
    p = tmp_path / "lie.off"
    for counts in (b"42 79 0", b"41 80 0", b"42 81 0", b"43 80 0", b"-1 80 0", b"42 -1 0"):
        p.write_bytes(good.replace(b"42 80 0", counts, 1))
        _refused(p, "declares")


@pytest.mark.parametrize("bare", ["f", "f ", "f\t", "  f  # nothing"])
def test_obj_bare_face_line_is_an_error(tmp_path, bare):
    p = tmp_path / "bare.obj"
    p.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n" + bare + "\n")
    assert "line 5" in _refused(p, "corners")


# ---------------------------------------------------------------------------- 5. mixed PLY
@pytest.mark.parametrize("fmt", ["binary_little_endian", "binary_big_endian", "ascii"])
def test_ply_mixing_quads_and_triangles_reads_as_fans(tmp_path, fmt):
    """Reproducer: trimesh refused this file ("PLY is unexpected length!"); VTK reads it."""
    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [2, 0, 0], [2, 1, 0], [3, 0.5, 0]],
                 dtype=float)
    polys = [[0, 1, 2, 3], [1, 4, 5], [0, 4, 6, 5, 3]]
    head = (f"ply\nformat {fmt} 1.0\nelement vertex 7\nproperty float x\nproperty float y\n"
            "property float z\nproperty uchar red\nelement face 3\n"
            "property list uchar int vertex_indices\nproperty int flags\nend_header\n").encode()
    if fmt == "ascii":
        body = "".join(f"{a} {b} {c} 7\n" for a, b, c in v) + "".join(
            f"{len(q)} {' '.join(map(str, q))} 5\n" for q in polys)
        data = head + body.encode()
    else:
        o = "<" if "little" in fmt else ">"
        body = b"".join(struct.pack(o + "fffB", *r, 7) for r in v)
        body += b"".join(struct.pack(f"{o}B{len(q)}ii", len(q), *q, 5) for q in polys)
        data = head + body
    p = tmp_path / "mixed.ply"
    p.write_bytes(data)
    mesh = read_mesh(p)
    np.testing.assert_array_equal(mesh.vertices, v)
    assert mesh.faces.tolist() == [[0, 1, 2], [0, 2, 3], [1, 4, 5], [0, 4, 6], [0, 6, 5], [0, 5, 3]]
    pv = pytest.importorskip("pyvista")
    ref = pv.read(p).triangulate()
    assert ref.n_cells == 6


@pytest.mark.parametrize("fmt", ["binary_little_endian", "binary_big_endian", "ascii"])
@pytest.mark.parametrize("types", [("float", "uchar", "int"), ("double", "uint8", "uint32"),
                                   ("float", "int", "int"), ("double", "ushort", "ushort")])
def test_own_ply_reader_agrees_with_trimesh(tmp_path, ict_npz, fmt, types):
    trimesh = pytest.importorskip("trimesh")
    vt, ct, it = types
    v = ict_npz["vertices"][:3000].astype(np.float64)
    f = ict_npz["triangles"].astype(np.int64)
    f = f[(f < 3000).all(axis=1)]
    o = {"ascii": "", "binary_little_endian": "<", "binary_big_endian": ">"}[fmt]
    code = {"float": "f4", "double": "f8", "uchar": "u1", "uint8": "u1", "int": "i4",
            "uint32": "u4", "ushort": "u2"}
    head = (f"ply\nformat {fmt} 1.0\ncomment test\nelement vertex {len(v)}\nproperty {vt} x\n"
            f"property {vt} y\nproperty {vt} z\nproperty {vt} nx\nelement face {len(f)}\n"
            f"property list {ct} {it} vertex_indices\nelement edge 1\nproperty int vertex1\n"
            "property int vertex2\nend_header\n").encode()
    if fmt == "ascii":
        body = "".join(f"{a!r} {b!r} {c!r} 0\n" for a, b, c in v.astype(code[vt]).tolist())
        body += "".join(f"3 {a} {b} {c}\n" for a, b, c in f.tolist()) + "0 1\n"
        data = head + body.encode()
    else:
        vr = np.zeros(len(v), dtype=[(k, o + code[vt]) for k in "xyzn"])
        for j, k in enumerate("xyz"):
            vr[k] = v[:, j]
        fr = np.zeros(len(f), dtype=[("n", o + code[ct]), ("i", o + code[it], (3,))])
        fr["n"], fr["i"] = 3, f
        data = head + vr.tobytes() + fr.tobytes() + np.array([0, 1], o + "i4").tobytes()
    p = tmp_path / "t.ply"
    p.write_bytes(data)
    ours = read_mesh(p)
    theirs = trimesh.load(p, process=False, maintain_order=True)
    np.testing.assert_array_equal(ours.vertices, np.asarray(theirs.vertices, dtype=np.float64))
    np.testing.assert_array_equal(ours.faces, np.asarray(theirs.faces))


def test_own_stl_reader_agrees_with_trimesh(tmp_path, ict_npz):
    trimesh = pytest.importorskip("trimesh")
    v = ict_npz["vertices"].astype(np.float64)
    f = ict_npz["triangles"].astype(np.int64)[:2000]
    b = write_mesh(tmp_path / "b.stl", v, f)
    a = tmp_path / "a.stl"
    rows = ["solid test"]
    for t in f:
        rows += ["  facet normal 0 0 1", "    outer loop"]
        rows += [f"      vertex {x!r} {y!r} {z!r}" for x, y, z in v[t].astype(np.float32).tolist()]
        rows += ["    endloop", "  endfacet"]
    a.write_text("\n".join(rows + ["endsolid test"]) + "\n")
    solid = tmp_path / "solid_header.stl"
    solid.write_bytes(b"solid but binary".ljust(80) + b.read_bytes()[80:])
    for p in (a, b, solid):
        ours = read_mesh(p)
        theirs = trimesh.load(b, process=False)
        np.testing.assert_array_equal(ours.vertices[ours.faces],
                                      np.asarray(theirs.vertices)[np.asarray(theirs.faces)])


# ---------------------------------------------------------------------------- 6. empty files
@pytest.mark.parametrize("ext", [".obj", ".off", ".ply", ".stl", ".vtk", ".vtp"])
def test_empty_file_says_empty(tmp_path, ext):
    p = tmp_path / f"empty{ext}"
    p.write_bytes(b"")
    msg = _refused(p, "empty file")
    assert "not a PLY file" not in msg


# ---------------------------------------------------------------------------- pairs files
def test_npy_pairs_with_a_huge_declared_shape_is_refused(tmp_path):
    p = tmp_path / "lie.npy"
    np.save(p, np.arange(6))
    raw = p.read_bytes().replace(b"(6,)", b"(10000000000,)")
    p.write_bytes(raw)
    t0 = time.perf_counter()
    with pytest.raises(PairsFileError, match="far more values") as e:
        read_pairs(p, 6)
    assert time.perf_counter() - t0 < 2 and str(e.value).startswith(str(p))
    q = tmp_path / "lie.npz"
    np.savez_compressed(q, mirror=np.zeros(10_000_000, dtype=np.int64))
    with pytest.raises(PairsFileError, match="far more values"):
        read_pairs(q, 6)


def test_vtp_number_of_polys_zero_does_not_drop_the_faces(tmp_path):
    v, f = _ico()
    p = write_mesh(tmp_path / "m.vtp", v, f)
    p.write_bytes(p.read_bytes().replace(b'NumberOfPolys="80"', b'NumberOfPolys="0"'))
    _refused(p, "declared size needs 0|holds")


# ---------------------------------------------------------------- issue 10: hostile-user review
_PLY_HEAD = "ply\nformat {fmt} 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
_PLY_TRI = "0 0 0\n1 0 0\n0 1 0\n"


@pytest.mark.parametrize("extra, match", [
    ("element junk 0\n" * 1_000_000, "KiB|more than 64 elements"),
    ("element junk 0\n" * 100, "more than 64 elements"),
    ("property uchar q\n" * 300, "more than 256 properties"),
    ("comment " + "x" * 70_000 + "\n", "64 KiB"),
], ids=["1e6-elements", "100-elements", "300-properties", "70k-comment"])
def test_ply_header_is_bounded(tmp_path, extra, match):
    p = tmp_path / "big_header.ply"
    p.write_text(_PLY_HEAD.format(fmt="ascii") + extra + "end_header\n" + _PLY_TRI)
    _refused(p, match, seconds=2.0)


def test_ply_binary_header_with_300000_properties_is_refused_fast(tmp_path):
    p = tmp_path / "props.ply"
    head = _PLY_HEAD.format(fmt="binary_little_endian") + "property uchar q\n" * 300_000
    p.write_bytes(head.encode() + b"end_header\n" + b"\0" * 64)
    _refused(p, "KiB|more than 256 properties", seconds=2.0)


def test_ply_header_at_the_bounds_still_reads(tmp_path):
    p = tmp_path / "wide.ply"
    props = "".join(f"property uchar q{i}\n" for i in range(253))
    junk = "".join(f"element junk{i} 0\n" for i in range(63))
    p.write_text(_PLY_HEAD.format(fmt="ascii") + props + junk + "end_header\n"
                 + "".join(f"{r} " + " ".join(["1"] * 253) + "\n" for r in _PLY_TRI.splitlines()))
    assert read_mesh(p).n_vertices == 3


def test_ply_element_without_properties_is_checked_against_the_limits(tmp_path):
    p = tmp_path / "junk.ply"
    p.write_text(_PLY_HEAD.format(fmt="ascii") + "element junk 1000000000000000000\nend_header\n" + _PLY_TRI)
    _refused(p, "'element junk' declares 1000000000000000000 junk records, more than")


@pytest.mark.parametrize("suffix, text", [
    (".ply", _PLY_HEAD.format(fmt="ascii") + "end_header\n0 0 0\n1_0 0 0\n0 1 0\n"),
    (".ply", _PLY_HEAD.format(fmt="ascii").replace("vertex 3", "vertex 3_0") + "end_header\n" + _PLY_TRI),
    (".off", "OFF\n3 1 0\n0 0 0\n1_0 0 0\n0 1 0\n3 0 1 2\n"),
    (".obj", "v 0 0 0\nv 1_0 0 0\nv 0 1 0\nf 1 2 3\n"),
    (".obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3_0\n"),
    (".vtk", "# vtk DataFile Version 3.0\nt\nASCII\nDATASET POLYDATA\nPOINTS 3 float\n"
             "0 0 0\n1_0 0 0\n0 1 0\nPOLYGONS 1 4\n3 0 1 2\n"),
])
def test_numbers_with_underscores_are_refused(tmp_path, suffix, text):
    p = tmp_path / ("under" + suffix)
    p.write_text(text)
    _refused(p, "underscore|plain|whole number|vertex numbers")


@pytest.mark.parametrize("body", ["0 0 0 1 0 0 0 1 0 5 5 5", "0 0 0\n1 0 0\n0 1 0\n5 5 5",
                                  "0 0 0 1 0 0\n0 1 0 5"])
def test_vtk_ascii_points_beyond_the_declared_count_are_refused(tmp_path, body):
    p = tmp_path / "extra.vtk"
    p.write_text("# vtk DataFile Version 3.0\nt\nASCII\nDATASET POLYDATA\nPOINTS 3 float\n"
                 f"{body}\nPOLYGONS 1 4\n3 0 1 2\n")
    _refused(p, "numbers follow the POINTS coordinates")


def test_vtk_ascii_cells_beyond_the_declared_size_are_refused(tmp_path):
    p = tmp_path / "extra_cells.vtk"
    p.write_text("# vtk DataFile Version 3.0\nt\nASCII\nDATASET POLYDATA\nPOINTS 3 float\n"
                 "0 0 0 1 0 0 0 1 0\nPOLYGONS 1 4\n3 0 1 2 7\n")
    _refused(p, "numbers follow the POLYGONS cell entries")


def test_vtk_ascii_cut_inside_its_last_line_is_refused(tmp_path):
    """A legacy ASCII VTK file cut inside its last number read as a point set with a changed last
    coordinate ("1.28683421e-113" cut to "1.28683421e-1", the POLYGONS section gone): the
    mesh-fuzz test found it from a fresh clone. A file that does not end with a line break is
    refused; the same file with it is read, faces and all."""
    from symfactor_core.io import read_mesh

    whole = ("# vtk DataFile Version 4.2\nfuzz\nASCII\nDATASET POLYDATA\nPOINTS 4 double\n0.0 0.0 0.0\n"
             "0.0 1.41225124 1.15737244\n0.0 1.11255389 1.90916005\n0.0 1.29646091 1.28683421e-113\n"
             "POLYGONS 1 4\n3 0 1 2\n")
    cut = whole[:whole.index("e-113") + 3]
    assert cut.endswith("1.28683421e-1")
    p = tmp_path / "cut.vtk"
    p.write_text(cut)
    _refused(p, "does not end with a line break")
    p.write_text(whole)
    m = read_mesh(p)
    assert m.n_faces == 1 and m.vertices[3, 2] == 1.28683421e-113


@pytest.mark.parametrize("line", ["v 0 0 0 abc", "v 0 0 0 1 2", "v 0 0 0 1 2 3 4", "v 0 0"])
def test_obj_vertex_lines_must_hold_3_4_or_6_numbers(tmp_path, line):
    p = tmp_path / "bad_v.obj"
    p.write_text(f"v 1 0 0\n{line}\nv 0 1 0\nf 1 2 3\n")
    assert "line 2" in _refused(p, "3, 4 or 6 numbers")


@pytest.mark.parametrize("line", ["v 0 0 0 1", "v 0 0 0 0.5 0.25 1", "v 0 0 0 # note"])
def test_obj_vertex_lines_with_w_or_colour_still_read(tmp_path, line):
    p = tmp_path / "ok_v.obj"
    p.write_text(f"v 1 0 0\n{line}\nv 0 1 0\nf 1 2 3\n")
    np.testing.assert_array_equal(read_mesh(p).vertices[1], [0, 0, 0])


@pytest.mark.parametrize("text, match", [
    ("OFF 4 2 0\n", "need at least 4 lines, but only 0 lines follow"),
    ("OFF\n3 5 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n", "need at least 5 lines, but only 1 lines"),
])
def test_off_count_messages_speak_of_lines(tmp_path, text, match):
    p = tmp_path / "short.off"
    p.write_text(text)
    assert "bytes" not in _refused(p, match)


def test_pairs_index_of_200000_digits_is_named(tmp_path):
    for text in ("0,1\n" + "9" * 200_000 + ",2\n", "9" * 200_000 + ",2\n"):
        p = tmp_path / "long.txt"
        p.write_text(text)
        with pytest.raises(PairsFileError, match="is not a valid vertex number") as e:
            read_pairs(p, 3)
        assert str(e.value).startswith(str(p)) and "line " in str(e.value)


@pytest.mark.parametrize("scale", [1e-300, 1e-9])
def test_degenerate_mesh_is_refused_with_the_path(tmp_path, scale):
    p = tmp_path / "tiny.obj"
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]]) * scale
    p.write_text("".join(f"v {a!r} {b!r} {c!r}\n" for a, b, c in v.tolist()) + "f 1 2 3\nf 1 3 4\n")
    _refused(p, "degenerate: every vertex is at the same point")


def test_small_but_real_mesh_still_reads(tmp_path):
    p = tmp_path / "small.obj"
    p.write_text("v 0 0 0\nv 0.001 0 0\nv 0 0.001 0\nf 1 2 3\n")
    assert read_mesh(p).n_vertices == 3
