"""Mesh and pairs files: exact round trips, files written by VTK/pyvista, every bad input.

Precision promised (and checked here bit for bit):
- .obj, .off, .ply, .vtk, .vtp written by symfactor: float64 coordinates exactly.
- .stl: float32 (the format stores nothing else); vertex order recovered exactly from the
  template's triangles.
- files written by VTK/pyvista: exactly what VTK itself reads back from the same file.
"""

from __future__ import annotations

import io

import numpy as np
import pytest

from symfactor_core import io as sio
from symfactor_core import modelfile
from symfactor_core._npy import NpyHeader, read_npy_header
from symfactor_core.correspondence import check_mesh_against_template
from symfactor_core.errors import MeshInputError, ModelFileError, SymfactorError, TopologyError
from symfactor_core.io import (
    MESH_EXTENSIONS,
    Mesh,
    PairsFileError,
    read_mesh,
    read_meshes,
    read_pairs,
    triangulate_polygons,
    write_mesh,
    write_pairs,
)

EXACT_FORMATS = [".obj", ".off", ".ply", ".vtk", ".vtp"]


# ---------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def head(ict_npz):
    """ICT head vertices with float64 noise (values float32 cannot hold) and its triangles."""
    rng = np.random.default_rng(7)
    v = ict_npz["vertices"].astype(np.float64) + rng.normal(0.0, 1e-3, ict_npz["vertices"].shape)
    assert not np.array_equal(v, v.astype(np.float32))  # the float64 test can fail
    return v, ict_npz["triangles"].astype(np.int64), ict_npz["quads"].astype(np.int64)


def _small():
    """A 6-vertex mesh of 4 triangles (a quad strip folded in 3D)."""
    v = np.array(
        [[0, 0, 0], [1, 0, 0.1], [2, 0, 0], [0, 1, 0.2], [1, 1, 0.3], [2, 1, 0.1]], dtype=float
    )
    f = np.array([[0, 1, 4], [0, 4, 3], [1, 2, 5], [1, 5, 4]], dtype=np.int64)
    return v, f


def _pv():
    return pytest.importorskip("pyvista")


def _polydata(v, cells_k):
    """pyvista PolyData from vertices and an (F, k) face array."""
    pv = _pv()
    k = cells_k.shape[1]
    flat = np.hstack([np.full((cells_k.shape[0], 1), k), cells_k]).ravel()
    return pv.PolyData(np.asarray(v), flat)


# ---------------------------------------------------------------------------- round trips
@pytest.mark.parametrize("ext", EXACT_FORMATS)
def test_round_trip_is_exact_float64(tmp_path, head, ext):
    v, f, _ = head
    path = write_mesh(tmp_path / f"head{ext}", v, f)
    mesh = read_mesh(path)
    assert isinstance(mesh, Mesh) and mesh.path == path
    assert mesh.vertices.dtype == np.float64 and mesh.faces.dtype == np.int64
    np.testing.assert_array_equal(mesh.vertices, v)  # bit for bit, vertex order kept
    np.testing.assert_array_equal(mesh.faces, f)


def test_stl_round_trip_float32_and_template_order(tmp_path, head):
    v, f, _ = head
    path = write_mesh(tmp_path / "head.stl", v, f)
    raw = read_mesh(path)
    # read alone: vertices numbered by first occurrence in the triangle list (documented)
    _, first = np.unique(f.ravel(), return_index=True)
    first_order = f.ravel()[np.sort(first)]
    np.testing.assert_array_equal(raw.vertices, v[first_order].astype(np.float32))
    np.testing.assert_array_equal(raw.vertices[raw.faces], v[f].astype(np.float32))
    assert not np.array_equal(first_order, np.arange(len(v)))  # so the remap below is needed
    # with the template's triangles the template order comes back exactly (float32)
    mesh = check_mesh_against_template(raw, len(v), faces=f)
    np.testing.assert_array_equal(mesh.vertices, v.astype(np.float32).astype(np.float64))
    np.testing.assert_array_equal(mesh.faces, f)


def test_stl_without_template_faces_is_refused_for_correspondence(tmp_path):
    v, f = _small()
    path = write_mesh(tmp_path / "s.stl", v, f)
    with pytest.raises(MeshInputError, match="STL") as e:
        check_mesh_against_template(read_mesh(path), len(v))
    assert str(path) in str(e.value)


def test_stl_with_reordered_triangles_is_refused(tmp_path):
    v, f = _small()
    path = write_mesh(tmp_path / "s.stl", v, f[::-1])
    with pytest.raises(MeshInputError, match="not the template's triangles") as e:
        check_mesh_against_template(read_mesh(path), len(v), faces=f)
    assert str(path) in str(e.value)


def test_stl_point_set_cannot_be_written(tmp_path):
    v, _ = _small()
    with pytest.raises(MeshInputError, match="no faces"):
        write_mesh(tmp_path / "p.stl", v, None)
    assert not (tmp_path / "p.stl").exists()


@pytest.mark.parametrize("ext", [".ply", ".obj", ".off", ".vtk", ".vtp"])
def test_point_set_round_trip(tmp_path, ext):
    v, _ = _small()
    mesh = read_mesh(write_mesh(tmp_path / f"p{ext}", v, None))
    np.testing.assert_array_equal(mesh.vertices, v)
    assert mesh.faces.shape == (0, 3)


@pytest.mark.parametrize("ext", [".ply", ".obj", ".stl", ".vtk", ".vtp"])
def test_files_we_write_are_read_identically_by_vtk(tmp_path, head, ext):
    pv = _pv()
    v, f, _ = head
    path = write_mesh(tmp_path / f"head{ext}", v, f)
    ours = check_mesh_against_template(read_mesh(path), len(v), faces=f)
    theirs = pv.read(path)
    if ext == ".stl":  # VTK merges STL corners its own way: compare triangle corners
        np.testing.assert_array_equal(theirs.points[theirs.regular_faces], ours.vertices[f])
        return
    if ext in (".ply", ".obj"):  # VTK's PLY and OBJ readers keep float32 only
        np.testing.assert_allclose(theirs.points, v, rtol=2e-7, atol=1e-30)
    else:
        np.testing.assert_array_equal(theirs.points, v)
    np.testing.assert_array_equal(theirs.regular_faces, f)


# ---------------------------------------------------------------------------- written by VTK
def _vtk_write(poly, path, legacy_version=None, ascii=False, mode=None, compressor=None,
               header64=False, encode=True):
    """Write with VTK's own writers, with every option we claim to read."""
    import vtk  # optional dependency (the app extra), imported only by the tests that need it

    if str(path).endswith(".vtk"):
        w = vtk.vtkPolyDataWriter()
        if legacy_version is not None:
            w.SetFileVersion(legacy_version)
        w.SetFileTypeToASCII() if ascii else w.SetFileTypeToBinary()
    else:
        w = vtk.vtkXMLPolyDataWriter()
        {"ascii": w.SetDataModeToAscii, "binary": w.SetDataModeToBinary,
         "appended": w.SetDataModeToAppended}[mode]()
        {None: w.SetCompressorTypeToNone, "zlib": w.SetCompressorTypeToZLib,
         "lzma": w.SetCompressorTypeToLZMA}[compressor]()
        w.SetHeaderTypeToUInt64() if header64 else w.SetHeaderTypeToUInt32()
        w.SetEncodeAppendedData(encode)
    w.SetFileName(str(path))
    w.SetInputData(poly)
    assert w.Write() == 1


VTK_VARIANTS = {
    "legacy51-binary": dict(name="m.vtk"),
    "legacy51-ascii": dict(name="m.vtk", ascii=True),
    "legacy42-binary": dict(name="m.vtk", legacy_version=42),
    "legacy42-ascii": dict(name="m.vtk", legacy_version=42, ascii=True),
    "vtp-ascii": dict(name="m.vtp", mode="ascii"),
    "vtp-binary-raw": dict(name="m.vtp", mode="binary"),
    "vtp-binary-zlib": dict(name="m.vtp", mode="binary", compressor="zlib"),
    "vtp-binary-zlib-u64": dict(name="m.vtp", mode="binary", compressor="zlib", header64=True),
    "vtp-binary-lzma": dict(name="m.vtp", mode="binary", compressor="lzma"),
    "vtp-appended-raw": dict(name="m.vtp", mode="appended", encode=False),
    "vtp-appended-raw-zlib": dict(name="m.vtp", mode="appended", compressor="zlib", encode=False),
    "vtp-appended-base64": dict(name="m.vtp", mode="appended"),
    "vtp-appended-base64-zlib-u64": dict(name="m.vtp", mode="appended", compressor="zlib",
                                         header64=True),
}


@pytest.mark.parametrize("variant", list(VTK_VARIANTS))
@pytest.mark.parametrize("cells", ["triangles", "quads"])
def test_vtk_written_files_read_back_identically(tmp_path, head, variant, cells):
    pv = _pv()
    v, f, q = head
    opts = dict(VTK_VARIANTS[variant])
    path = tmp_path / opts.pop("name")
    src = f if cells == "triangles" else q
    poly = _polydata(v, src)
    poly.point_data["extra"] = np.arange(len(v), dtype=float)  # attributes must be skipped
    poly.field_data["note"] = np.array([1.0, 2.0])
    _vtk_write(poly, path, **opts)
    mesh = read_mesh(path)
    ref = pv.read(path)  # what VTK reads from the very same file
    np.testing.assert_array_equal(mesh.vertices, np.asarray(ref.points, dtype=np.float64))
    if "ascii" not in variant:  # binary files keep float64 bit for bit
        np.testing.assert_array_equal(mesh.vertices, v)
    else:  # VTK's ASCII writer keeps about 6 significant digits
        np.testing.assert_allclose(mesh.vertices, v, rtol=1e-5, atol=1e-4)
    expected = f if cells == "triangles" else np.concatenate(
        [q[:, [0, 1, 2]], q[:, [0, 2, 3]]], axis=1).reshape(-1, 3)  # (0,1,2),(0,2,3) per quad
    np.testing.assert_array_equal(mesh.faces, expected)


@pytest.mark.parametrize(
    "name", ["a.vtk", "a.vtp", "a.ply", "a.stl", "a.obj", "a_ascii.vtk", "a_ascii.vtp", "a_ascii.ply"]
)
def test_pyvista_save_defaults_read_back(tmp_path, name):
    pv = _pv()
    sphere = pv.Sphere(theta_resolution=12, phi_resolution=9)  # float32 points, with normals
    path = tmp_path / name
    sphere.save(path, binary="ascii" not in name)
    mesh = read_mesh(path)
    ref = pv.read(path)
    if name.endswith(".stl"):
        np.testing.assert_array_equal(mesh.vertices[mesh.faces], ref.points[ref.regular_faces])
        return
    np.testing.assert_array_equal(mesh.vertices, ref.points)
    np.testing.assert_array_equal(mesh.faces, ref.regular_faces)
    if "ascii" not in name:
        np.testing.assert_array_equal(mesh.vertices, sphere.points)


def test_triangle_strips_in_vtk_files(tmp_path):
    pv = _pv()
    v, _ = _small()
    strip = pv.PolyData(v, strips=np.array([6, 0, 3, 1, 4, 2, 5]))
    for name in ("s.vtk", "s.vtp"):
        strip.save(tmp_path / name)
        mesh = read_mesh(tmp_path / name)
        ref = pv.read(tmp_path / name).triangulate()
        np.testing.assert_array_equal(mesh.vertices, v)
        # the same oriented triangles as VTK's own strip splitting (up to corner rotation)
        assert _oriented(mesh.faces) == _oriented(ref.regular_faces)
        n = np.cross(v[mesh.faces[:, 1]] - v[mesh.faces[:, 0]], v[mesh.faces[:, 2]] - v[mesh.faces[:, 0]])
        assert np.all(n[:, 2] < 0)  # one orientation (the strip's first triangle faces -z)


def _oriented(faces):
    """Triangles rotated to start at their smallest index (orientation kept), sorted."""
    r = [np.roll(t, -int(np.argmin(t))) for t in np.asarray(faces)]
    return sorted(map(tuple, np.array(r).tolist()))


# ---------------------------------------------------------------------------- polygons
def test_triangulate_polygons_fan_order():
    tri = triangulate_polygons([4, 3, 5], [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11])
    assert tri.tolist() == [[0, 1, 2], [0, 2, 3], [4, 5, 6], [7, 8, 9], [7, 9, 10], [7, 10, 11]]


MIXED_VERTS = "0 0 0\n1 0 0\n1 1 0\n0 1 0\n2 0 0\n2 1 0\n3 0.5 0\n"


def _mixed_files(tmp_path):
    """The same polygons (quad 0123, triangle 145, pentagon 0 4 6 5 3) in every text format."""
    faces = [[0, 1, 2, 3], [1, 4, 5], [0, 4, 6, 5, 3]]
    expected = [[0, 1, 2], [0, 2, 3], [1, 4, 5], [0, 4, 6], [0, 6, 5], [0, 5, 3]]
    vlines = MIXED_VERTS.strip().splitlines()
    obj = "# mixed\n" + "".join(f"v {ln}\n" for ln in vlines) + "vt 0 0\nvn 0 0 1\n" + "".join(
        "f " + " ".join(f"{i + 1}/1/1" for i in fc) + "\n" for fc in faces)
    off = f"OFF\n# mixed\n{len(vlines)} {len(faces)} 0\n" + MIXED_VERTS + "".join(
        f"{len(fc)} " + " ".join(map(str, fc)) + "\n" for fc in faces)
    ply = (f"ply\nformat ascii 1.0\nelement vertex {len(vlines)}\nproperty float x\n"
           "property float y\nproperty float z\n"
           f"element face {len(faces)}\nproperty list uchar int vertex_indices\nend_header\n"
           + MIXED_VERTS + "".join(f"{len(fc)} " + " ".join(map(str, fc)) + "\n" for fc in faces))
    conn = sum(faces, [])
    vtk42 = ("# vtk DataFile Version 4.2\nmixed\nASCII\nDATASET POLYDATA\n"
             f"POINTS {len(vlines)} float\n" + MIXED_VERTS
             + f"POLYGONS {len(faces)} {len(conn) + len(faces)}\n"
             + "".join(f"{len(fc)} " + " ".join(map(str, fc)) + "\n" for fc in faces))
    offsets = np.cumsum([len(fc) for fc in faces]).tolist()
    vtp = ('<?xml version="1.0"?>\n<VTKFile type="PolyData" version="0.1">\n<PolyData>\n'
           f'<Piece NumberOfPoints="{len(vlines)}" NumberOfPolys="{len(faces)}">\n'
           '<Points><DataArray type="Float32" NumberOfComponents="3" format="ascii">'
           + MIXED_VERTS + "</DataArray></Points>\n<Polys>"
           '<DataArray type="Int32" Name="connectivity" format="ascii">' + " ".join(map(str, conn))
           + '</DataArray><DataArray type="Int32" Name="offsets" format="ascii">'
           + " ".join(map(str, offsets)) + "</DataArray></Polys>\n</Piece>\n</PolyData>\n</VTKFile>\n")
    out = {}
    for ext, text in ((".obj", obj), (".off", off), (".ply", ply), (".vtk", vtk42), (".vtp", vtp)):
        p = tmp_path / f"mixed{ext}"
        p.write_text(text)
        out[ext] = p
    return out, expected


def test_quads_and_polygons_split_as_documented_in_every_format(tmp_path):
    files, expected = _mixed_files(tmp_path)
    verts = np.array([ln.split() for ln in MIXED_VERTS.strip().splitlines()], dtype=float)
    for ext, p in files.items():
        mesh = read_mesh(p)
        np.testing.assert_array_equal(mesh.vertices, verts, err_msg=ext)
        assert mesh.faces.tolist() == expected, ext


def test_obj_negative_indices_and_unreferenced_vertices_kept(tmp_path):
    p = tmp_path / "neg.obj"
    p.write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 9 9 9\nf -4 -3 -2\n")
    mesh = read_mesh(p)
    assert mesh.n_vertices == 4  # the unreferenced vertex is kept (vertex order is sacred)
    assert mesh.faces.tolist() == [[0, 1, 2]]


# ---------------------------------------------------------------------------- bad input
def _assert_error(path, match, cls=MeshInputError):
    with pytest.raises(cls, match=match) as e:
        read_mesh(path)
    assert str(path) in str(e.value), str(e.value)
    return e.value


def test_missing_file(tmp_path):
    _assert_error(tmp_path / "nope.ply", "not found")


def test_folder_given_for_a_file(tmp_path):
    d = tmp_path / "scan.obj"
    d.mkdir()
    _assert_error(d, "folder")


def test_unsupported_extension(tmp_path):
    p = tmp_path / "scan.xyz"
    p.write_text("1 2 3\n")
    _assert_error(p, "unsupported mesh format")
    (tmp_path / "noext").write_text("1 2 3\n")
    _assert_error(tmp_path / "noext", "unsupported mesh format")
    # a path that is not there is "not found", not a format problem (a mistyped folder read as one)
    _assert_error(tmp_path / "nosuchdir", "folder or mesh file not found")


@pytest.mark.parametrize("ext", MESH_EXTENSIONS)
def test_garbage_and_empty_files(tmp_path, ext):
    rng = np.random.default_rng(1)
    p = tmp_path / f"garbage{ext}"
    p.write_bytes(rng.integers(0, 256, 3000, dtype=np.uint8).tobytes())
    err = _assert_error(p, ".")
    assert isinstance(err, SymfactorError)
    e = tmp_path / f"empty{ext}"
    e.write_bytes(b"")
    _assert_error(e, ".")
    t = tmp_path / f"text{ext}"
    t.write_text("hello, this is not a mesh\n")
    _assert_error(t, ".")


@pytest.mark.parametrize("ext", [".ply", ".stl", ".off", ".vtk", ".vtp"])
def test_truncated_files(tmp_path, head, ext):
    v, f, _ = head
    p = write_mesh(tmp_path / f"head{ext}", v, f)
    data = p.read_bytes()
    p.write_bytes(data[: int(len(data) * 0.6)])
    err = _assert_error(p, ".")
    assert err.__cause__ is None or isinstance(err.__cause__, Exception)


def test_no_vertices(tmp_path):
    p = tmp_path / "comments.obj"
    p.write_text("# only a comment\n")
    _assert_error(p, "no vertices")
    q = tmp_path / "zero.off"
    q.write_text("OFF\n0 0 0\n")
    _assert_error(q, "no vertices")


@pytest.mark.parametrize("ext", [".obj", ".off", ".ply", ".vtk"])
def test_non_finite_coordinates(tmp_path, ext):
    v, f = _small()
    p = write_mesh(tmp_path / f"ok{ext}", v, f)
    text = p.read_bytes()
    if ext in (".obj", ".off"):
        p.write_bytes(text.replace(b"\n1 0 0.10000000000000001", b"\nnan 0 0.1", 1)
                      .replace(b"v 1 0 0.10000000000000001", b"v nan 0 0.1", 1))
    else:  # binary: overwrite vertex 1's x with NaN in the file's byte order
        order = "<" if ext == ".ply" else ">"
        good = np.array([1.0], dtype=order + "f8").tobytes()
        assert text.count(good) >= 1
        p.write_bytes(text.replace(good, np.array([np.nan], dtype=order + "f8").tobytes(), 1))
    err = _assert_error(p, "non-finite")
    assert "vertex 1" in str(err)


@pytest.mark.parametrize("ext", [".obj", ".off", ".ply", ".vtk", ".vtp"])
def test_faces_referencing_missing_vertices(tmp_path, ext):
    v, f = _small()
    bad = f.copy()
    bad[2, 1] = 6  # the mesh has vertices 0..5
    p = tmp_path / f"bad{ext}"
    # write through the private writers so the file really holds the bad index
    p.write_bytes(sio._WRITERS[ext](v, bad))
    # the array checks are symfactor_core.geometry.check_faces: it names the bad index and the range
    _assert_error(p, "vertex 6, outside 0..5")


def test_degenerate_shapes(tmp_path):
    p = tmp_path / "flat.obj"
    p.write_text("v 1 2\nv 3 4\n")
    _assert_error(p, "x, y and z")
    q = tmp_path / "two.obj"
    q.write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nf 1 2\n")
    _assert_error(q, "at least 3")
    r = tmp_path / "two.off"
    r.write_text("OFF\n3 1 0\n0 0 0\n1 0 0\n1 1 0\n2 0 1\n")
    _assert_error(r, "at least 3")
    s = tmp_path / "grid.vtk"
    s.write_text("# vtk DataFile Version 4.2\nx\nASCII\nDATASET STRUCTURED_POINTS\n")
    _assert_error(s, "POLYDATA")
    t = tmp_path / "grid.vtp"
    t.write_text('<?xml version="1.0"?><VTKFile type="ImageData"></VTKFile>')
    _assert_error(t, "PolyData")


def test_mesh_arrays_validated_and_never_shared(tmp_path):
    v, f = _small()
    v0, f0 = v.copy(), f.copy()
    m = Mesh(v, f)
    v[0, 0] = 99.0
    assert m.vertices[0, 0] == 0.0  # no memory shared with the caller
    with pytest.raises(ValueError):
        m.vertices[0, 0] = 1.0  # read-only
    with pytest.raises(MeshInputError, match=r"\(N, 3\)"):
        Mesh(np.zeros((4, 2)), None)
    with pytest.raises(MeshInputError, match=r"\(F, 3\)"):
        Mesh(v0, f0[:, :2])
    with pytest.raises(MeshInputError, match="whole numbers"):
        Mesh(v0, f0 + 0.5)


# ---------------------------------------------------------------------------- writing
def test_write_refuses_to_overwrite(tmp_path):
    v, f = _small()
    p = write_mesh(tmp_path / "m.ply", v, f)
    before = p.read_bytes()
    with pytest.raises(MeshInputError, match="already exists") as e:
        write_mesh(p, v * 2, f)
    assert str(p) in str(e.value)
    assert p.read_bytes() == before
    write_mesh(p, v * 2, f, overwrite=True)
    np.testing.assert_array_equal(read_mesh(p).vertices, v * 2)
    assert sorted(q.name for q in tmp_path.iterdir()) == ["m.ply"]  # no temporary files left


def test_write_refuses_an_input_file(tmp_path):
    v, f = _small()
    p = tmp_path / "scan.obj"
    p.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    original = p.read_bytes()
    mesh = read_mesh(p)
    with pytest.raises(MeshInputError, match="already exists"):
        write_mesh(mesh.path, mesh.vertices * 2, mesh.faces)
    assert p.read_bytes() == original


def test_write_bad_requests(tmp_path):
    v, f = _small()
    with pytest.raises(MeshInputError, match="cannot write format"):
        write_mesh(tmp_path / "m.xyz", v, f)
    with pytest.raises(MeshInputError, match="does not exist"):
        write_mesh(tmp_path / "no" / "m.ply", v, f)
    with pytest.raises(MeshInputError, match="folder"):
        write_mesh(tmp_path, v, f)
    bad = v.copy()
    bad[3, 2] = np.inf
    with pytest.raises(MeshInputError, match="non-finite"):
        write_mesh(tmp_path / "m.ply", bad, f)
    with pytest.raises(MeshInputError, match="outside 0..5"):
        write_mesh(tmp_path / "m.ply", v, f + 3)
    assert list(tmp_path.iterdir()) == []


# ---------------------------------------------------------------------------- several meshes
def test_read_meshes_folder_sorted_by_name(tmp_path):
    v, f = _small()
    names = ["c.vtp", "a.ply", "b.obj"]
    for i, n in enumerate(names):
        write_mesh(tmp_path / n, v + i, f)
    (tmp_path / "README.txt").write_text("not a mesh")
    (tmp_path / "._a.ply").write_bytes(b"\x00\x05\x16\x07 macOS resource fork")
    (tmp_path / "sub.ply").mkdir()
    calls = []
    meshes = read_meshes(tmp_path, progress=lambda d, t: calls.append((d, t)))
    assert [m.path.name for m in meshes] == ["a.ply", "b.obj", "c.vtp"]
    for m, shift in zip(meshes, [1, 2, 0]):
        np.testing.assert_array_equal(m.vertices, v + shift)
    assert calls == [(1, 3), (2, 3), (3, 3)]
    given = read_meshes([tmp_path / "c.vtp", tmp_path / "a.ply"])
    assert [m.path.name for m in given] == ["c.vtp", "a.ply"]


def test_read_meshes_errors(tmp_path):
    with pytest.raises(MeshInputError, match="no mesh files") as e:
        read_meshes(tmp_path)
    assert str(tmp_path) in str(e.value)
    with pytest.raises(MeshInputError, match="not found"):
        read_meshes(tmp_path / "missing")
    with pytest.raises(MeshInputError, match="empty"):
        read_meshes([])
    (tmp_path / "bad.ply").write_text("nonsense")
    with pytest.raises(MeshInputError, match="bad.ply"):
        read_meshes(tmp_path)


# ---------------------------------------------------------------------------- correspondence
def test_check_mesh_against_template(tmp_path):
    v, f = _small()
    p = write_mesh(tmp_path / "m.ply", v, f)
    mesh = read_mesh(p)
    assert check_mesh_against_template(mesh, 6, f, need_faces=True) is mesh
    # same connectivity, triangles listed in another order with rotated corners: accepted
    shuffled = np.roll(f[[2, 0, 3, 1]], 1, axis=1)
    assert check_mesh_against_template(Mesh(v, shuffled, p), 6, f) is not None
    with pytest.raises(MeshInputError, match="has 6 vertices but the template has 7") as e:
        check_mesh_against_template(mesh, 7)
    assert str(p) in str(e.value)
    flipped = f.copy()
    flipped[0], flipped[1] = [0, 1, 3], [1, 4, 3]  # flip the diagonal of the first quad
    with pytest.raises(MeshInputError, match="triangles differ") as e:
        check_mesh_against_template(mesh, 6, flipped)
    assert str(p) in str(e.value)
    with pytest.raises(MeshInputError, match="3 triangles"):
        check_mesh_against_template(Mesh(v, f[:3], p), 6, f)
    cloud = Mesh(v, None, tmp_path / "cloud.ply")
    assert check_mesh_against_template(cloud, 6, f) is cloud
    with pytest.raises(MeshInputError, match="point set") as e:
        check_mesh_against_template(cloud, 6, f, need_faces=True)
    assert "cloud.ply" in str(e.value)


# ---------------------------------------------------------------------------- pairs files
def test_read_pairs_text_with_header_comments_and_midline(tmp_path, ict_npz, ict_topology):
    n = len(ict_npz["vertices"])
    lines = ["# ICT head pairs", "left ; right"]
    lines += [f"{a}\t{b}  # pair" for a, b in ict_npz["pairs"].tolist()]
    lines += [f"{i}" for i in ict_npz["midline"].tolist()]
    p = tmp_path / "pairs.txt"
    p.write_text("\n".join(lines) + "\n")
    topo = read_pairs(p, n)
    assert topo == ict_topology
    np.testing.assert_array_equal(topo.left, ict_npz["pairs"][:, 0])


def test_pairs_round_trip(tmp_path, ict_topology, ict_npz):
    n = ict_topology.n_vertices
    for name in ("p.csv", "p.npz"):
        path = write_pairs(tmp_path / name, ict_topology)
        assert read_pairs(path, n) == ict_topology
        with pytest.raises(PairsFileError, match="already exists"):
            write_pairs(path, ict_topology)
    np.save(tmp_path / "mirror.npy", ict_npz["mirror"])
    assert read_pairs(tmp_path / "mirror.npy", n).mirror.tolist() == ict_topology.mirror.tolist()
    np.savez(tmp_path / "m.npz", mirror=ict_npz["mirror"])
    assert read_pairs(tmp_path / "m.npz", n).mirror.tolist() == ict_topology.mirror.tolist()
    # implicit midline: every vertex in no pair
    np.savez(tmp_path / "pairs_only.npz", pairs=ict_npz["pairs"])
    assert read_pairs(tmp_path / "pairs_only.npz", n) == ict_topology


PAIR_ERRORS = {
    "two pairs": ("0,1\n1,2\n", "appears in 2 pairs"),
    "out of range": ("0,1\n2,7\n", "outside 0..5"),
    "one-based": ("1,2\n3,6\n", "0-based"),
    "garbage line": ("0,1\nabc,def\n", "line 2"),
    "three numbers": ("0,1,2\n", "3 numbers"),
    "midline and pair": ("0,1\n1\n", "both in a pair and on the midline"),
    "uncovered": ("0,1\n2\n", "neither in a pair nor on the midline"),
    "empty": ("# nothing\n", "no vertex pairs"),
}


@pytest.mark.parametrize("case", list(PAIR_ERRORS))
def test_read_pairs_errors_name_the_file(tmp_path, case):
    text, match = PAIR_ERRORS[case]
    p = tmp_path / "pairs.csv"
    p.write_text(text)
    with pytest.raises(PairsFileError, match=match) as e:
        read_pairs(p, 6)
    assert isinstance(e.value, TopologyError) and isinstance(e.value, MeshInputError)
    assert str(p) in str(e.value)


def test_read_pairs_numpy_errors(tmp_path):
    np.save(tmp_path / "notinv.npy", np.array([1, 2, 0, 3]))
    with pytest.raises(PairsFileError, match="involution") as e:
        read_pairs(tmp_path / "notinv.npy", 4)
    assert "notinv.npy" in str(e.value)
    np.save(tmp_path / "short.npy", np.array([1, 0]))
    with pytest.raises(PairsFileError, match="2 entries"):
        read_pairs(tmp_path / "short.npy", 4)
    np.save(tmp_path / "obj.npy", np.array([{"a": 1}], dtype=object), allow_pickle=True)
    with pytest.raises(PairsFileError, match="pickle"):
        read_pairs(tmp_path / "obj.npy", 4)
    np.savez(tmp_path / "other.npz", foo=np.arange(3))
    with pytest.raises(PairsFileError, match="no 'mirror' or 'pairs'"):
        read_pairs(tmp_path / "other.npz", 4)
    with pytest.raises(PairsFileError, match="not found"):
        read_pairs(tmp_path / "missing.csv", 4)
    with pytest.raises(PairsFileError, match="folder"):
        read_pairs(tmp_path, 4)
    (tmp_path / "bin.csv").write_bytes(b"\x00\x01\x02")
    with pytest.raises(PairsFileError, match="binary"):
        read_pairs(tmp_path / "bin.csv", 4)
    (tmp_path / "bad.npz").write_bytes(b"PK garbage")
    with pytest.raises(PairsFileError, match="bad.npz"):
        read_pairs(tmp_path / "bad.npz", 4)


@pytest.mark.parametrize("ext", [".off", ".obj", ".ply"])
def test_files_we_write_are_read_identically_by_trimesh(tmp_path, head, ext):
    trimesh = pytest.importorskip("trimesh")
    v, f, _ = head
    path = write_mesh(tmp_path / f"head{ext}", v, f)
    theirs = trimesh.load(path, process=False, maintain_order=True)
    np.testing.assert_array_equal(theirs.vertices, v)
    np.testing.assert_array_equal(theirs.faces, f)


OBJ_VARIANTS = {
    "plain": "v {v}\n", "crlf": "v {v}\r\n", "tab": "v\t{v}\n", "indented": "  v {v}\n",
    "colour": "v {v} 0.5 0.5 0.5\n",
}


@pytest.mark.parametrize("vline", list(OBJ_VARIANTS))
@pytest.mark.parametrize("fstyle", ["{a} {b} {c}", "{a}/{a} {b}/{b} {c}/{c}", "{a}//1 {b}//1 {c}//1"])
def test_obj_spellings_read_the_same(tmp_path, vline, fstyle):
    v, f = _small()
    text = "# test\nmtllib x.mtl\no thing\n"
    text += "".join(OBJ_VARIANTS[vline].format(v=" ".join(repr(float(x)) for x in row)) for row in v)
    text += "vt 0 0\nvn 0 0 1\ns off\ng part\nusemtl m\n"
    text += "".join("f " + fstyle.format(a=a + 1, b=b + 1, c=c + 1) + "\n" for a, b, c in f)
    p = tmp_path / "m.obj"
    p.write_bytes(text.encode())
    mesh = read_mesh(p)
    np.testing.assert_array_equal(mesh.vertices, v)
    np.testing.assert_array_equal(mesh.faces, f)


def test_one_npy_header_reader_for_pairs_and_model_files(tmp_path):
    """Pairs files and model files read .npy headers with symfactor_core._npy.read_npy_header;
    each caller keeps its own error type."""
    buf = io.BytesIO()
    np.save(buf, np.arange(6, dtype=np.int64).reshape(2, 3))
    raw = buf.getvalue()
    h = read_npy_header(io.BytesIO(raw), "the array", None)
    assert h == NpyHeader(np.dtype("<i8"), (2, 3), False, len(raw) - 48) and h.nbytes == 48
    future = raw[:6] + b"\x03\x00" + raw[8:]  # .npy format 3.0
    p = tmp_path / "future.npy"
    p.write_bytes(future)
    with pytest.raises(PairsFileError, match="format 3.0"):
        read_pairs(p, 6)
    with pytest.raises(ModelFileError, match="the 'mean' array is in .npy format 3.0"):
        modelfile._parse_header(io.BytesIO(future), "mean", len(future), p)
    garbled = raw.replace(b"'shape'", b"'shap\x00'")
    p.write_bytes(garbled)
    with pytest.raises(PairsFileError, match="unreadable header") as e:
        read_pairs(p, 6)
    assert str(e.value).startswith(str(p))
