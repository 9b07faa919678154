"""VTK XML PolyData (``.vtp``): ascii, inline base64 and appended (raw or base64) data,
uncompressed or zlib/lzma compressed, reading and writing.

Read here rather than with meshio: see docs/mesh-formats.md for the measured reasons.
Compressed blocks are inflated only up to the size their array needs.
"""

from __future__ import annotations

import base64
import lzma
import re
import zlib
from pathlib import Path
from xml.etree import ElementTree

import numpy as np
from numpy.typing import NDArray

from ..errors import MeshInputError
from ..limits import limit
from ._common import (
    MAX_COMPRESSION_RATIO,
    check_declared,
    strips_to_triangles,
    triangulate_polygons,
)

# ---------------------------------------------------------------------------- VTK XML (.vtp)
_VTK_XML_TYPES = {
    "Int8": "i1",
    "UInt8": "u1",
    "Int16": "i2",
    "UInt16": "u2",
    "Int32": "i4",
    "UInt32": "u4",
    "Int64": "i8",
    "UInt64": "u8",
    "Float32": "f4",
    "Float64": "f8",
}


class _VtpDecoder:
    """Decodes the DataArrays of one .vtp file (ascii, binary inline, appended raw/base64).

    Every array is read with the number of values the file's counts imply; block headers
    are checked against it before anything is decoded, and decompression stops there.
    """

    def __init__(
        self, root: ElementTree.Element, appended: bytes | None, encoding: str, path: Path
    ) -> None:
        self.path = path
        self.order = "<" if root.get("byte_order", "LittleEndian") == "LittleEndian" else ">"
        header_type = root.get("header_type", "UInt32")
        if header_type not in ("UInt32", "UInt64"):
            raise MeshInputError(f"unsupported header_type {header_type[:40]!r}", path)
        self.header = np.dtype(self.order + ("u4" if header_type == "UInt32" else "u8"))
        comp = root.get("compressor")
        if comp in (None, ""):
            self.compressor = None
        elif comp in ("vtkZLibDataCompressor", "vtkLZMADataCompressor"):
            self.compressor = comp
        else:
            raise MeshInputError(
                f"compressor {comp[:40]} is not supported (zlib and LZMA are); re-save the file "
                "with zlib compression or none",
                path,
            )
        self.appended = appended
        self.encoding = encoding
        self._next_offset: dict[int, int] = {}
        if appended is not None and encoding != "raw":
            offs = sorted({self._offset(e) for e in root.iter("DataArray") if e.get("offset")})
            self._next_offset = {a: b for a, b in zip(offs, offs[1:])}

    def _offset(self, el: ElementTree.Element) -> int:
        try:
            off = int(el.get("offset", "0"))
        except ValueError:
            raise MeshInputError(f"a DataArray offset is not a number: {el.get('offset', '')[:40]!r}",
                                 self.path) from None
        if off < 0:
            raise MeshInputError(f"a DataArray has a negative offset ({off})", self.path)
        return off

    def min_bytes(self, el: ElementTree.Element) -> float:
        """The fewest file bytes one value of this array can take."""
        if el.get("format", "ascii") == "ascii":
            return 2
        size = np.dtype(_VTK_XML_TYPES.get(el.get("type", ""), "u1")).itemsize
        return size / MAX_COMPRESSION_RATIO if self.compressor else size

    # .... block layer
    def _words(self, buf: bytes, start: int, count: int, what: str) -> list[int]:
        hs = self.header.itemsize
        if start < 0 or count < 0 or start + count * hs > len(buf):
            raise MeshInputError(
                f"{what}: the data block header runs past the end of the data (truncated or "
                "damaged file)",
                self.path,
            )
        return [int(x) for x in np.frombuffer(buf, self.header, count, start)]

    def _inflate(self, block: bytes, expect: int, what: str) -> bytes:
        """Decompress one block into exactly ``expect`` bytes, never more."""
        try:
            if self.compressor == "vtkZLibDataCompressor":
                d = zlib.decompressobj()
                out = d.decompress(block, expect)
                if not d.eof and d.decompress(d.unconsumed_tail, 1):
                    raise MeshInputError(
                        f"{what}: a compressed block holds more than the {expect} bytes its "
                        "header declares",
                        self.path,
                    )
                done = d.eof
            else:
                dx = lzma.LZMADecompressor()
                out = dx.decompress(block, max_length=expect)
                if not dx.eof and dx.decompress(b"", max_length=1):
                    raise MeshInputError(
                        f"{what}: a compressed block holds more than the {expect} bytes its "
                        "header declares",
                        self.path,
                    )
                done = dx.eof
        except (zlib.error, lzma.LZMAError, EOFError) as exc:
            raise MeshInputError(f"{what}: a compressed block is damaged ({exc})", self.path) from exc
        if len(out) != expect or not done:
            raise MeshInputError(
                f"{what}: a compressed block gives {len(out)} bytes{'' if done else ' and is incomplete'}"
                f", its header declares {expect}",
                self.path,
            )
        return out

    def _compressed(self, head: list[int], sizes: list[int], payload: bytes, start: int,
                    nbytes: int, what: str) -> tuple[bytes, int]:
        """Inflate the blocks described by ``head`` = (nb, block size, last size) and sizes."""
        nb, bs, last = head
        total = 0 if nb == 0 else (nb - 1) * bs + (last if last else bs)
        if total != nbytes:
            raise MeshInputError(
                f"{what}: the data blocks hold {total} bytes, but the array's declared size "
                f"needs {nbytes}",
                self.path,
            )
        if any(s < 0 for s in sizes) or start + sum(sizes) > len(payload):
            raise MeshInputError(f"{what}: the compressed data is truncated", self.path)
        if nbytes > MAX_COMPRESSION_RATIO * max(1, sum(sizes)):
            raise MeshInputError(
                f"{what}: {sum(sizes)} compressed bytes cannot hold the {nbytes} bytes the "
                "header declares (damaged file)",
                self.path,
            )
        out, a = [], start
        for i, s in enumerate(sizes):
            expect = last if (i == nb - 1 and last) else bs
            out.append(self._inflate(payload[a : a + s], expect, what))
            a += s
        return b"".join(out), a

    def _from_bytes(self, buf: bytes, start: int, nbytes: int, what: str) -> bytes:
        """Raw (appended) layout: header then payload."""
        hs = self.header.itemsize
        if self.compressor is None:
            (size,) = self._words(buf, start, 1, what)
            if size != nbytes:
                raise MeshInputError(
                    f"{what}: the data block holds {size} bytes, but the array's declared size "
                    f"needs {nbytes}",
                    self.path,
                )
            if start + hs + size > len(buf):
                raise MeshInputError(f"{what}: the data is truncated", self.path)
            return buf[start + hs : start + hs + size]
        head = self._words(buf, start, 3, what)
        sizes = self._words(buf, start + 3 * hs, head[0], what)
        return self._compressed(head, sizes, buf, start + (3 + head[0]) * hs, nbytes, what)[0]

    def _b64(self, text: str, what: str) -> bytes:
        try:
            return base64.b64decode(text)
        except ValueError as exc:
            raise MeshInputError(f"{what}: the base64 data is damaged ({exc})", self.path) from exc

    def _from_base64(self, text: str, nbytes: int, what: str) -> bytes:
        """Base64 layout: header and payload, encoded together or one after the other."""
        t = "".join(text.split())
        hs = self.header.itemsize
        if self.compressor is None:
            first = 4 * ((hs + 2) // 3)
            if t[:first].endswith("="):  # header encoded on its own
                (size,) = self._words(self._b64(t[:first], what), 0, 1, what)
                data, at = self._b64(t[first:], what), 0
            else:
                data = self._b64(t, what)
                (size,), at = self._words(data, 0, 1, what), hs
            if size != nbytes:
                raise MeshInputError(
                    f"{what}: the data block holds {size} bytes, but the array's declared size "
                    f"needs {nbytes}",
                    self.path,
                )
            if at + size > len(data):
                raise MeshInputError(f"{what}: the data is truncated", self.path)
            return data[at : at + size]
        lead = self._b64(t[: 4 * hs], what)  # 3 header words, always 4*hs characters
        nb = self._words(lead, 0, 1, what)[0]
        if nb < 0 or 4 * ((3 + nb) * hs) > 3 * len(t) + 12:
            raise MeshInputError(f"{what}: the data block header is damaged", self.path)
        hchars = 4 * (((3 + nb) * hs + 2) // 3)
        head = self._b64(t[:hchars], what)
        words = self._words(head, 0, 3 + nb, what)
        payload = self._b64(t[hchars:], what)
        return self._compressed(words[:3], words[3:], payload, 0, nbytes, what)[0]

    def array(self, el: ElementTree.Element, what: str, count: int) -> NDArray:
        """The ``count`` values of DataArray ``el``, native byte order, declared type."""
        tname = el.get("type")
        if tname not in _VTK_XML_TYPES:
            raise MeshInputError(f"{what}: unsupported DataArray type {str(tname)[:40]!r}", self.path)
        dt = np.dtype(self.order + _VTK_XML_TYPES[tname])
        fmt = el.get("format", "ascii")
        if fmt == "ascii":
            text = (el.text or "").split()
            if len(text) != count:
                raise MeshInputError(
                    f"{what}: the array holds {len(text)} values, but {count} are declared",
                    self.path,
                )
            try:
                if dt.kind == "f":  # parse, then round to the declared type as VTK does
                    return np.fromiter(map(float, text), np.float64, count).astype(dt.newbyteorder("="))
                return np.fromiter(map(int, text), np.int64, count)
            except (ValueError, OverflowError):
                raise MeshInputError(f"{what}: a value is not a {tname} number", self.path) from None
        nbytes = count * dt.itemsize
        if fmt == "binary":
            payload = self._from_base64(el.text or "", nbytes, what)
        elif fmt == "appended":
            if self.appended is None:
                raise MeshInputError(f"{what} refers to appended data but there is none", self.path)
            offset = self._offset(el)
            if self.encoding == "raw":
                payload = self._from_bytes(self.appended, offset, nbytes, what)
            else:
                chars = self.appended.decode("ascii", errors="replace")
                # one array's base64 runs from its offset to the next offset (or the end)
                end = self._next_offset.get(offset, len(chars))
                payload = self._from_base64(chars[offset:end], nbytes, what)
        else:
            raise MeshInputError(f"{what}: unknown DataArray format {fmt[:40]!r}", self.path)
        return np.frombuffer(payload, dtype=dt, count=count).astype(dt.newbyteorder("="))


def _xml_int(el: ElementTree.Element, name: str, path: Path) -> int:
    """An integer attribute (0 when absent)."""
    text = el.get(name, "0")
    try:
        return int(text)
    except ValueError:
        raise MeshInputError(f"{name}={text[:40]!r} is not a whole number", path) from None


def read_vtp(raw: bytes, path: Path) -> tuple[NDArray, NDArray]:
    """VTK XML PolyData -> vertices (N, 3) float64 mm, triangles (F, 3) int64."""
    data = raw
    app_at = data.find(b"<AppendedData")
    appended = None
    encoding = "raw"
    if app_at >= 0:
        tag_end = data.find(b">", app_at)
        tag = data[app_at : tag_end + 1].decode("ascii", errors="replace")
        m = re.search(r'encoding\s*=\s*"(\w+)"', tag)
        encoding = m.group(1) if m else "raw"
        under = data.find(b"_", tag_end)
        close = data.rfind(b"</AppendedData>")
        if tag_end < 0 or under < 0 or close < under:
            raise MeshInputError("the appended data section is damaged", path)
        appended = data[under + 1 : close]
        if encoding != "raw":
            appended = appended.rstrip()
        xml = data[:app_at] + b"</VTKFile>"
    else:
        xml = data
    if b"<!ENTITY" in xml or b"<!DOCTYPE" in xml:
        raise MeshInputError("holds XML entity or DOCTYPE declarations, which VTK files never do", path)
    try:
        root = ElementTree.fromstring(xml)
    except ElementTree.ParseError as exc:
        raise MeshInputError(f"is not a valid VTK XML file ({exc})", path) from exc
    if root.tag != "VTKFile":
        raise MeshInputError(f"is not a VTK XML file (root element <{root.tag[:40]}>)", path)
    if root.get("type") != "PolyData":
        raise MeshInputError(
            f"holds a {str(root.get('type'))[:40]} dataset; only PolyData (surface meshes) can be "
            "read. Extract its surface (e.g. ParaView's Extract Surface) and save it as .vtp",
            path,
        )
    dec = _VtpDecoder(root, appended, encoding, path)
    pieces = root.findall("./PolyData/Piece")
    if not pieces:
        raise MeshInputError("has no PolyData Piece", path)
    all_v, all_f, base = [], [], 0
    for pc in pieces:
        npts = _xml_int(pc, "NumberOfPoints", path)
        pa = pc.find("./Points/DataArray")
        if pa is None:
            if npts:
                raise MeshInputError("has no Points array", path)
            continue
        if _xml_int(pa, "NumberOfComponents", path) not in (0, 3) and npts:
            raise MeshInputError("the Points array does not have 3 components", path)
        check_declared(base + npts, "points", "MAX_VERTICES", 3 * dec.min_bytes(pa), len(data),
                        path, "NumberOfPoints")
        pts = dec.array(pa, "Points", 3 * npts).astype(np.float64).reshape(npts, 3)
        faces = []
        for section, conv in (("Polys", triangulate_polygons), ("Strips", strips_to_triangles)):
            sec = pc.find(section)
            ncells = _xml_int(pc, "NumberOf" + section, path)
            if sec is None:
                if ncells:
                    raise MeshInputError(
                        f"NumberOf{section}={ncells} but the piece has no {section} section", path
                    )
                continue
            arrays = {e.get("Name"): e for e in sec.findall("DataArray")}
            if "connectivity" not in arrays or "offsets" not in arrays:
                raise MeshInputError(f"{section} lacks its connectivity or offsets array", path)
            check_declared(ncells, f"{section} cells", "MAX_FACES",
                            dec.min_bytes(arrays["offsets"]), len(data), path,
                            f"NumberOf{section}")
            ends = dec.array(arrays["offsets"], f"{section} offsets", ncells).astype(np.int64)
            counts = np.diff(np.concatenate([[0], ends]))
            if np.any(counts < 0):
                raise MeshInputError(f"{section}: the offsets decrease", path)
            n_conn = int(ends[-1]) if ends.size else 0
            check_declared(n_conn, f"{section} connectivity entries", "", 0, 0, path, section)
            if n_conn - 2 * ncells > limit("MAX_FACES"):
                check_declared(n_conn - 2 * ncells, "triangles", "MAX_FACES", 0, 0, path, section)
            conn = dec.array(arrays["connectivity"], f"{section} connectivity", n_conn)
            faces.append(conv(counts, conn.astype(np.int64), path))
        f = np.concatenate(faces) if faces else np.zeros((0, 3), np.int64)
        all_v.append(pts)
        all_f.append(f + base)
        base += npts
    if not all_v:
        return np.zeros((0, 3)), np.zeros((0, 3), np.int64)
    return np.concatenate(all_v), np.concatenate(all_f)


def _vtp_binary(arr: NDArray, block: int = 1 << 15) -> str:
    """Inline base64 of a zlib-compressed array with a UInt64 block header (VTK's layout)."""
    raw = np.ascontiguousarray(arr).tobytes()
    chunks = [raw[i : i + block] for i in range(0, len(raw), block)]
    comp = [zlib.compress(c, 6) for c in chunks]
    last = len(raw) % block  # size of the last, partial block; 0 when it is full
    head = np.array([len(chunks), block, last] + [len(c) for c in comp], dtype="<u8")
    return base64.b64encode(head.tobytes()).decode() + base64.b64encode(b"".join(comp)).decode()


def bytes_vtp(v: NDArray, f: NDArray) -> bytes:
    """VTP (inline base64, zlib-compressed) of vertices (N, 3) mm (Float64, exact) and triangles (F, 3)."""
    pts = _vtp_binary(v.astype("<f8"))
    conn = _vtp_binary(f.astype("<i8").ravel())
    offs = _vtp_binary(np.arange(3, 3 * f.shape[0] + 1, 3, dtype="<i8"))
    return (
        '<?xml version="1.0"?>\n'
        '<VTKFile type="PolyData" version="1.0" byte_order="LittleEndian" '
        'header_type="UInt64" compressor="vtkZLibDataCompressor">\n'
        "  <!-- written by symfactor; units mm -->\n"
        "  <PolyData>\n"
        f'    <Piece NumberOfPoints="{v.shape[0]}" NumberOfVerts="0" NumberOfLines="0" '
        f'NumberOfStrips="0" NumberOfPolys="{f.shape[0]}">\n'
        "      <Points>\n"
        '        <DataArray type="Float64" Name="Points" NumberOfComponents="3" format="binary">\n'
        f"          {pts}\n"
        "        </DataArray>\n"
        "      </Points>\n"
        "      <Polys>\n"
        '        <DataArray type="Int64" Name="connectivity" format="binary">\n'
        f"          {conn}\n"
        "        </DataArray>\n"
        '        <DataArray type="Int64" Name="offsets" format="binary">\n'
        f"          {offs}\n"
        "        </DataArray>\n"
        "      </Polys>\n"
        "    </Piece>\n"
        "  </PolyData>\n"
        "</VTKFile>\n"
    ).encode("ascii")
