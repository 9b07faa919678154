"""Measurement behind docs/mesh-formats.md: symfactor's VTK/VTP readers against meshio.

Issue 10 asks to "use meshio for VTK/VTP unless measured reasons say otherwise". This script
measures, on the ict_head template (11,248 vertices, 22,288 triangles):

1. read time (median of ``--repeat`` reads) of legacy VTK (ASCII, BINARY) and VTP (ascii,
   inline base64 raw, inline base64 zlib-compressed) with ``symfactor_core.io.read_mesh`` and
   with ``meshio.read``, and whether both give the same vertices (order kept) and faces;
2. mixed polygons (triangles, quads and a pentagon interleaved in one POLYGONS list);
3. the hostile inputs of tests/test_io_reliability.py and tests/test_fuzz_mesh.py (declared
   sizes larger than the file, truncated files, NaN, huge counts, a zlib bomb in a VTP, ...):
   each read runs in a child process limited to ``--mem-gb`` of address space and
   ``--timeout`` seconds, and reports wall time, peak traced (numpy) memory, peak RSS, and the
   exception type and message (or what was accepted).

meshio is not a dependency of symfactor: ``pip install meshio`` to run this.

Usage: python bench/bench_mesh_io.py [--repeat 5] [--mem-gb 3] [--timeout 60]
"""

from __future__ import annotations

import argparse
import base64
import contextlib
import io
import json
import platform
import resource
import subprocess
import sys
import tempfile
import time
import tracemalloc
import zlib
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from symfactor_core.datasets import load_dataset  # noqa: E402
from symfactor_core.io import read_mesh, write_mesh  # noqa: E402

try:  # optional: the benchmark's subject, not a symfactor dependency
    import meshio
except ImportError:  # pragma: no cover
    meshio = None


# ---------------------------------------------------------------------------- file builders
def _vtk_ascii(v: np.ndarray, polys: list[list[int]], npts: int | None = None) -> bytes:
    size = sum(len(p) + 1 for p in polys)
    text = ("# vtk DataFile Version 4.2\nbench\nASCII\nDATASET POLYDATA\n"
            f"POINTS {len(v) if npts is None else npts} double\n"
            + "".join(f"{a!r} {b!r} {c!r}\n" for a, b, c in np.asarray(v, float).tolist()))
    if polys:
        text += f"POLYGONS {len(polys)} {size}\n" + "".join(
            f"{len(p)} {' '.join(map(str, p))}\n" for p in polys)
    return text.encode()


def _vtp(v: np.ndarray, f: np.ndarray, fmt: str) -> bytes:
    """VTP with ``fmt`` "ascii" or "base64" (inline binary, no compression, UInt32 header)."""
    offs = np.arange(3, 3 * len(f) + 1, 3)

    def array(a: np.ndarray, typ: str, name: str, ncomp: int = 1) -> str:
        if fmt == "ascii":
            body = " ".join(repr(x) for x in a.ravel().tolist())
        else:
            raw = np.ascontiguousarray(a).tobytes()
            body = base64.b64encode(np.uint32(len(raw)).tobytes() + raw).decode()
        return (f'<DataArray type="{typ}" Name="{name}" NumberOfComponents="{ncomp}" '
                f'format="{"ascii" if fmt == "ascii" else "binary"}">{body}</DataArray>')

    return ('<?xml version="1.0"?>\n<VTKFile type="PolyData" version="1.0" '
            'byte_order="LittleEndian" header_type="UInt32">\n<PolyData>\n'
            f'<Piece NumberOfPoints="{len(v)}" NumberOfPolys="{len(f)}">\n'
            f'<Points>{array(v.astype("<f8"), "Float64", "Points", 3)}</Points>\n'
            f'<Polys>{array(f.astype("<i8").ravel(), "Int64", "connectivity")}'
            f'{array(offs.astype("<i8"), "Int64", "offsets")}</Polys>\n'
            "</Piece>\n</PolyData>\n</VTKFile>\n").encode()


def _ico() -> tuple[np.ndarray, np.ndarray]:
    """The 42-vertex, 80-triangle sphere of the reliability tests (built without trimesh)."""
    t = (1 + 5 ** 0.5) / 2
    v = np.array([[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t],
                  [0, -1, -t], [0, 1, -t], [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]], float)
    f = [[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4],
         [11, 10, 2], [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8],
         [3, 8, 9], [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]]
    verts, mid, faces = list(v / np.linalg.norm(v, axis=1, keepdims=True)), {}, []

    def m(a: int, b: int) -> int:
        key = (min(a, b), max(a, b))
        if key not in mid:
            p = verts[a] + verts[b]
            verts.append(p / np.linalg.norm(p))
            mid[key] = len(verts) - 1
        return mid[key]

    for a, b, c in f:
        ab, bc, ca = m(a, b), m(b, c), m(c, a)
        faces += [[a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca]]
    return 50.0 * np.array(verts), np.array(faces, dtype=np.int64)


def _zlib_bomb() -> bytes:
    npts = 15_000_000
    comp = zlib.compress(b"\0" * (1 << 20), 9)
    head = np.array([1, npts * 24, 0, len(comp)], dtype="<u8").tobytes()
    data = base64.b64encode(head).decode() + base64.b64encode(comp).decode()
    return ('<?xml version="1.0"?>\n<VTKFile type="PolyData" version="1.0" byte_order='
            '"LittleEndian" header_type="UInt64" compressor="vtkZLibDataCompressor"><PolyData>'
            f'<Piece NumberOfPoints="{npts}" NumberOfPolys="0"><Points><DataArray type="Float64" '
            f'NumberOfComponents="3" format="binary">{data}</DataArray></Points></Piece>'
            "</PolyData></VTKFile>\n").encode()


def hostile_files(folder: Path) -> dict[str, Path]:
    """The hostile cases of tests/test_io_reliability.py and tests/test_fuzz_mesh.py."""
    v, f = _ico()
    tri = [list(t) for t in f.tolist()]
    out: dict[str, Path] = {}

    def put(name: str, ext: str, data: bytes) -> None:
        p = folder / f"{name}{ext}"
        p.write_bytes(data)
        out[name] = p

    binary = write_mesh(folder / "ico.vtk", v, f).read_bytes()
    for count in ("1000000000", "2147483648", "-1"):
        put(f"vtk_binary_POINTS_{count}", ".vtk", binary.replace(b"POINTS 42 double", f"POINTS {count} double".encode()))
    put("vtk_binary_POLYGONS_size_1e9", ".vtk", binary.replace(b"POLYGONS 80 320", b"POLYGONS 80 1000000000"))
    put("vtk_binary_truncated_half", ".vtk", binary[: len(binary) // 2])
    put("vtk_binary_truncated_in_cells", ".vtk", binary[:-100])
    ascii_ = _vtk_ascii(v, tri)
    put("vtk_ascii_truncated_half", ".vtk", ascii_[: len(ascii_) // 2])
    put("vtk_ascii_POINTS_1e9", ".vtk", _vtk_ascii(v, tri, npts=1_000_000_000))
    put("vtk_ascii_POINTS_43_of_42", ".vtk", _vtk_ascii(v, tri, npts=43))
    put("vtk_ascii_POINTS_41_of_42", ".vtk", _vtk_ascii(v, tri, npts=41))
    nan = v.copy()
    nan[5, 1] = np.nan
    put("vtk_ascii_nan", ".vtk", _vtk_ascii(nan, tri))
    put("vtk_ascii_huge_coordinates", ".vtk", _vtk_ascii(v * 1e200, tri))
    bad = [t[:] for t in tri]
    bad[2][1] = 42
    put("vtk_ascii_index_out_of_range", ".vtk", _vtk_ascii(v, bad))
    put("vtk_ascii_underscore_number", ".vtk",
        b"# vtk DataFile Version 3.0\nt\nASCII\nDATASET POLYDATA\nPOINTS 3 float\n"
        b"0 0 0\n1_0 0 0\n0 1 0\nPOLYGONS 1 4\n3 0 1 2\n")
    put("vtk_ascii_extra_points", ".vtk",
        b"# vtk DataFile Version 3.0\nt\nASCII\nDATASET POLYDATA\nPOINTS 3 float\n"
        b"0 0 0 1 0 0 0 1 0 5 5 5\nPOLYGONS 1 4\n3 0 1 2\n")
    put("vtk_ascii_extra_cell_entries", ".vtk",
        b"# vtk DataFile Version 3.0\nt\nASCII\nDATASET POLYDATA\nPOINTS 3 float\n"
        b"0 0 0 1 0 0 0 1 0\nPOLYGONS 1 4\n3 0 1 2 7\n")
    vtp = write_mesh(folder / "ico.vtp", v, f).read_bytes()
    put("vtp_NumberOfPoints_62500000", ".vtp", vtp.replace(b'NumberOfPoints="42"', b'NumberOfPoints="62500000"'))
    put("vtp_NumberOfPolys_0", ".vtp", vtp.replace(b'NumberOfPolys="80"', b'NumberOfPolys="0"'))
    put("vtp_truncated_half", ".vtp", vtp[: len(vtp) // 2])
    put("vtp_zlib_bomb_15M_points", ".vtp", _zlib_bomb())
    raw = np.ascontiguousarray(v.astype("<f8")).tobytes()
    comp = zlib.compress(raw + b"\0" * 4096)
    head = np.array([1, 1 << 15, len(raw), len(comp)], dtype="<u8").tobytes()
    data = base64.b64encode(head).decode() + base64.b64encode(comp).decode()
    put("vtp_block_inflates_past_its_size", ".vtp",
        ('<VTKFile type="PolyData" header_type="UInt64" compressor="vtkZLibDataCompressor">'
         f'<PolyData><Piece NumberOfPoints="{len(v)}"><Points><DataArray type="Float64" '
         f'NumberOfComponents="3" format="binary">{data}</DataArray></Points></Piece>'
         "</PolyData></VTKFile>").encode())
    return out


def _vtu(npts: int, points_data: str, compressor: bool) -> bytes:
    comp = ' compressor="vtkZLibDataCompressor"' if compressor else ""
    return ('<?xml version="1.0"?>\n<VTKFile type="UnstructuredGrid" version="1.0" byte_order='
            f'"LittleEndian" header_type="UInt64"{comp}><UnstructuredGrid>'
            f'<Piece NumberOfPoints="{npts}" NumberOfCells="0"><Points><DataArray type="Float64" '
            f'Name="Points" NumberOfComponents="3" format="binary">{points_data}</DataArray></Points>'
            '<Cells><DataArray type="Int64" Name="connectivity" format="ascii"></DataArray>'
            '<DataArray type="Int64" Name="offsets" format="ascii"></DataArray>'
            '<DataArray type="UInt8" Name="types" format="ascii"></DataArray></Cells></Piece>'
            "</UnstructuredGrid></VTKFile>\n").encode()


def meshio_native_files(folder: Path) -> dict[str, Path]:
    """The same hostile ideas in the formats meshio does read (UNSTRUCTURED_GRID .vtk, .vtu)."""
    v, f = _ico()
    m = meshio.Mesh(v, [("triangle", f)])
    out: dict[str, Path] = {}

    def put(name: str, ext: str, data: bytes) -> None:
        q = folder / f"{name}{ext}"
        q.write_bytes(data)
        out[name] = q

    a, b = folder / "ug_ascii.vtk", folder / "ug_binary.vtk"
    with contextlib.redirect_stderr(io.StringIO()), contextlib.redirect_stdout(io.StringIO()):
        meshio.write(a, m, binary=False)
    meshio.write(b, m, binary=True)
    asc, binary = a.read_bytes(), b.read_bytes()
    put("ug_vtk_good_binary", ".vtk", binary)
    for count in ("1000000000", "-1"):
        put(f"ug_vtk_binary_POINTS_{count}", ".vtk", binary.replace(b"POINTS 42 ", f"POINTS {count} ".encode()))
        put(f"ug_vtk_ascii_POINTS_{count}", ".vtk", asc.replace(b"POINTS 42 ", f"POINTS {count} ".encode()))
    put("ug_vtk_binary_truncated_half", ".vtk", binary[: len(binary) // 2])
    put("ug_vtk_ascii_truncated_half", ".vtk", asc[: len(asc) // 2])
    line = asc.split(b"POINTS 42 ")[1].split(b"\n")[1]
    put("ug_vtk_ascii_nan", ".vtk", asc.replace(line, b"nan" + line[line.index(b" "):], 1))
    put("ug_vtk_ascii_huge_coordinates", ".vtk", asc.replace(line, b"1e300" + line[line.index(b" "):], 1))
    c = folder / "good.vtu"
    meshio.write(c, m, binary=True, compression="zlib")
    vtu = c.read_bytes()
    put("vtu_good_zlib", ".vtu", vtu)
    put("vtu_NumberOfPoints_62500000", ".vtu", vtu.replace(b'NumberOfPoints="42"', b'NumberOfPoints="62500000"'))
    put("vtu_truncated_half", ".vtu", vtu[: len(vtu) // 2])
    # zlib bombs: 96 MiB (4.19 M points, within symfactor's limits) and 480 MiB (20.97 M points)
    # of zeros, each in one compressed block of ~0.1 / 0.5 MB
    for mib in (96, 480):
        n = mib << 20
        z = zlib.compressobj(9)
        comp = b"".join(z.compress(bytes(1 << 20)) for _ in range(mib)) + z.flush()
        head = np.array([1, n, 0, len(comp)], dtype="<u8").tobytes()
        data = base64.b64encode(head).decode() + base64.b64encode(comp).decode()
        put(f"vtu_zlib_bomb_{mib}MiB", ".vtu", _vtu(n // 24, data, True))
        put(f"vtp_zlib_bomb_{mib}MiB", ".vtp", _vtu(n // 24, data, True).replace(b"UnstructuredGrid", b"PolyData"))
    return out


# ---------------------------------------------------------------------------- readers
def _meshio_read(path: Path):
    """``meshio.read``; meshio has no reader for VTK XML PolyData (.vtp), its XML reader is for
    .vtu, so a .vtp is given to that one. On a file it cannot read, meshio 5.3 prints the
    reader's error to stdout and calls ``sys.exit(1)``: both are captured and re-raised as
    ``SystemExit("<printed text>")`` so the tables show what was printed."""
    buf = io.StringIO()
    try:
        with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(buf):
            return meshio.read(path, file_format="vtu" if path.suffix == ".vtp" else None)
    except SystemExit as exc:
        raise SystemExit(f"sys.exit({exc.code}) after printing: {' '.join(buf.getvalue().split())}") from None


def _faces_of(m) -> tuple[int, list[tuple[str, int]]]:
    blocks = [(c.type, len(c.data)) for c in m.cells]
    return sum(n for _, n in blocks), blocks


def child(reader: str, path: str) -> None:
    """Read one file, print one JSON line: time, peak memory, outcome."""
    p = Path(path)
    tracemalloc.start()
    t0 = time.perf_counter()
    try:
        if reader == "ours":
            m = read_mesh(p)
            outcome = f"accepted: {m.n_vertices} vertices, {m.n_faces} triangles"
        else:
            m = _meshio_read(p)
            n_cells, blocks = _faces_of(m)
            finite = bool(np.isfinite(m.points).all())
            outcome = (f"accepted: {len(m.points)} points, cells {blocks}"
                       + ("" if finite else ", NON-FINITE points"))
        kind = "ok"
    except BaseException as exc:  # noqa: BLE001 - the point is to see what happens
        kind = type(exc).__name__
        outcome = " ".join(str(exc).split())[:160]
    dt = time.perf_counter() - t0
    peak = tracemalloc.get_traced_memory()[1]
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    print(json.dumps({"kind": kind, "outcome": outcome, "s": dt, "traced_mb": peak / 2**20,
                      "rss_mb": rss / 2**20}))


def run_child(reader: str, path: Path, mem_gb: float, timeout: float) -> dict:
    lim = int(mem_gb * 2**30)

    def limit() -> None:
        resource.setrlimit(resource.RLIMIT_AS, (lim, lim))

    t0 = time.perf_counter()
    try:
        r = subprocess.run([sys.executable, __file__, "--child", reader, str(path)],
                           capture_output=True, text=True, timeout=timeout, preexec_fn=limit,
                           env={"OPENBLAS_NUM_THREADS": "1", "PATH": "/usr/bin:/bin"})
    except subprocess.TimeoutExpired:
        return {"kind": "TIMEOUT", "outcome": f"killed after {timeout:g} s", "s": timeout,
                "traced_mb": float("nan"), "rss_mb": float("nan")}
    lines = [ln for ln in r.stdout.splitlines() if ln.startswith("{")]
    if not lines:
        err = " ".join(r.stderr.split())[-160:]
        return {"kind": f"CRASH rc={r.returncode}", "outcome": err, "s": time.perf_counter() - t0,
                "traced_mb": float("nan"), "rss_mb": float("nan")}
    return json.loads(lines[-1])


def timing(folder: Path, repeat: int) -> None:
    ds = load_dataset("ict_head")
    v, f = ds.vertices, ds.faces
    files = {
        "VTK legacy ASCII": (folder / "head_ascii.vtk", _vtk_ascii(v, [list(t) for t in f.tolist()])),
        "VTK legacy BINARY (ours)": (folder / "head_binary.vtk", None),
        "VTP ascii": (folder / "head_ascii.vtp", _vtp(v, f, "ascii")),
        "VTP base64 raw": (folder / "head_b64.vtp", _vtp(v, f, "base64")),
        "VTP base64 zlib (ours)": (folder / "head_zlib.vtp", None),
    }
    print(f"\n## Read time, ict_head ({len(v)} vertices, {len(f)} triangles), median of {repeat}\n")
    print("| file | size (kB) | ours (ms) | meshio (ms) | meshio result |")
    print("|---|---:|---:|---:|---|")
    for label, (p, data) in files.items():
        if data is None:
            write_mesh(p, v, f, overwrite=True)
        else:
            p.write_bytes(data)
        ts = []
        for _ in range(repeat):
            t0 = time.perf_counter()
            ours = read_mesh(p)
            ts.append(time.perf_counter() - t0)
        assert np.array_equal(ours.vertices, v) and np.array_equal(ours.faces, f)
        tm, note = [], ""
        for _ in range(repeat):
            t0 = time.perf_counter()
            try:
                m = _meshio_read(p)
            except BaseException as exc:  # noqa: BLE001 - SystemExit included, see _meshio_read
                note = f"{type(exc).__name__}: {' '.join(str(exc).split())[:150]}".replace(str(folder) + "/", "")
                break
            tm.append(time.perf_counter() - t0)
        if tm:
            same_v = np.array_equal(np.asarray(m.points, float), v)
            tri = [c.data for c in m.cells if c.type == "triangle"]
            same_f = len(tri) == 1 and np.array_equal(tri[0], f)
            note = f"points {'identical, same order' if same_v else 'DIFFER'}; faces {'identical' if same_f else 'DIFFER'}"
        mt = f"{1e3 * np.median(tm):.1f}" if tm else "-"
        print(f"| {label} | {p.stat().st_size / 1e3:.0f} | {1e3 * np.median(ts):.1f} | {mt} | {note} |")
    # for scale: meshio on the same head in the formats it does read (ours reads neither)
    m0 = meshio.Mesh(v, [("triangle", f)])
    for label, p, kw in (("UNSTRUCTURED_GRID .vtk BINARY (meshio-written)", folder / "head_ug.vtk", {"binary": True}),
                         (".vtu base64 zlib (meshio-written)", folder / "head.vtu", {"binary": True, "compression": "zlib"})):
        with contextlib.redirect_stderr(io.StringIO()):
            meshio.write(p, m0, **kw)
        tm = []
        for _ in range(repeat):
            t0 = time.perf_counter()
            m = _meshio_read(p)
            tm.append(time.perf_counter() - t0)
        same = np.array_equal(m.points, v) and np.array_equal(m.cells[0].data, f)
        print(f"| {label} | {p.stat().st_size / 1e3:.0f} | (not read: not POLYDATA) | {1e3 * np.median(tm):.1f} | "
              f"{'identical, same order' if same else 'DIFFER'} |")


def mixed(folder: Path) -> None:
    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [2, 0, 0], [2, 1, 0], [3, 0.5, 0]], float) * 10
    polys = [[0, 1, 3], [1, 4, 5, 2], [1, 2, 3], [4, 6, 5], [0, 1, 2, 3], [1, 4, 6, 5, 2]]
    p = folder / "mixed.vtk"
    p.write_bytes(_vtk_ascii(v, polys))
    print("\n## Mixed polygons: POLYGONS tri, quad, tri, tri, quad, pentagon (file order)\n")
    ours = read_mesh(p)
    print(f"- ours: {ours.n_faces} triangles in file order, polygons split as fans: {ours.faces.tolist()}")
    try:
        m = _meshio_read(p)
    except BaseException as exc:  # noqa: BLE001
        print(f"- meshio: {type(exc).__name__}: {' '.join(str(exc).split())[:200]}".replace(str(folder) + "/", ""))
        p = folder / "mixed_ug.vtk"
        with contextlib.redirect_stderr(io.StringIO()):
            meshio.write(p, meshio.Mesh(v, [("polygon" if len(q) > 4 else ("quad" if len(q) == 4 else "triangle"), [q])
                                        for q in polys]), binary=False)
        m = _meshio_read(p)
        print("- meshio, the same polygons written by meshio as an UNSTRUCTURED_GRID and read back: cell blocks "
              f"{[(c.type, c.data.tolist()) for c in m.cells]} (not triangulated: a caller would have to)")
        return
    print(f"- meshio: cell blocks {[(c.type, c.data.tolist()) for c in m.cells]} "
          "(grouped by polygon size; the file's face order is not kept, quads and polygons are not triangulated)")


def hostile(folder: Path, mem_gb: float, timeout: float) -> None:
    files = hostile_files(folder)
    print(f"\n## Hostile inputs: child process, address space <= {mem_gb:g} GB, timeout {timeout:g} s\n")
    print("| case | size (B) | reader | result | message | s | traced peak (MB) | peak RSS (MB) |")
    print("|---|---:|---|---|---|---:|---:|---:|")
    for name, p in files.items():
        for reader in ("ours", "meshio"):
            r = run_child(reader, p, mem_gb, timeout)
            msg = r["outcome"].replace(str(folder) + "/", "").replace("|", "/")
            print(f"| {name} | {p.stat().st_size} | {reader} | {r['kind']} | {msg} | {r['s']:.2f} | "
                  f"{r['traced_mb']:.1f} | {r['rss_mb']:.0f} |")


def hostile_native(folder: Path, mem_gb: float, timeout: float) -> None:
    files = meshio_native_files(folder)
    print("\n## meshio on the formats it reads (UNSTRUCTURED_GRID .vtk written by meshio, .vtu), "
          "same limits\n")
    print("| case | size (B) | reader | result | message | s | traced peak (MB) | peak RSS (MB) |")
    print("|---|---:|---|---|---|---:|---:|---:|")
    for name, p in files.items():
        readers = ("ours", "meshio") if p.suffix == ".vtp" else ("meshio",)
        for reader in readers:
            r = run_child(reader, p, mem_gb, timeout)
            msg = r["outcome"].replace(str(folder) + "/", "").replace("|", "/")
            print(f"| {name} | {p.stat().st_size} | {reader} | {r['kind']} | {msg} | {r['s']:.2f} | "
                  f"{r['traced_mb']:.1f} | {r['rss_mb']:.0f} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--mem-gb", type=float, default=3.0)
    ap.add_argument("--timeout", type=float, default=60.0)
    ap.add_argument("--child", nargs=2, metavar=("READER", "PATH"), help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.child:
        child(*a.child)
        return
    if meshio is None:
        sys.exit("meshio is not installed: pip install meshio")
    print(f"python bench/bench_mesh_io.py --repeat {a.repeat} --mem-gb {a.mem_gb:g} --timeout {a.timeout:g}")
    print(f"meshio {meshio.__version__}, numpy {np.__version__}, Python {platform.python_version()}, "
          f"{platform.machine()}, load average {open('/proc/loadavg').read().split()[0]}")
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        timing(folder, a.repeat)
        mixed(folder)
        hostile(folder, a.mem_gb, a.timeout)
        hostile_native(folder, a.mem_gb, a.timeout)


if __name__ == "__main__":
    main()
