"""Minimal OpenEXR reader/writer for single-channel height maps, numpy only.

Why not cv2: OpenCV 5's pip wheels are built without OpenEXR (``cv2.imwrite('h.exr')``
fails with "could not find a writer"), and 4.x needs OPENCV_IO_ENABLE_OPENEXR. The
contract's height files are simple — one scanline part, one f32 channel ``Y`` — so this
module reads and writes them directly.

Reads: single-part scanline images, channels FLOAT/HALF/UINT, compression NONE, RLE, ZIPS
or ZIP (what ``deocclude::raster::write_exr`` and most tools write for heights). Picks the
only channel, else ``Y``, ``Z`` or ``R`` (the same rule as ``deocclude::raster::read_exr``).
Writes: one FLOAT channel ``Y``, uncompressed, increasing Y — bit-exact for NaN and every
other f32.
"""

from __future__ import annotations

import os
import struct
import tempfile
import zlib

import numpy as np

MAGIC = b"\x76\x2f\x31\x01"
MAX_PIXELS = 1 << 28  # deocclude::raster::MAX_PIXELS
_PIXEL_DTYPES = {0: np.dtype("<u4"), 1: np.dtype("<f2"), 2: np.dtype("<f4")}
_COMPRESSIONS = {0: ("NONE", 1), 1: ("RLE", 1), 2: ("ZIPS", 1), 3: ("ZIP", 16)}
_OTHER_COMPRESSIONS = {4: "PIZ", 5: "PXR24", 6: "B44", 7: "B44A", 8: "DWAA", 9: "DWAB"}


class ExrError(ValueError):
    """A file this module cannot read; the message names the file."""


def _cstr(buf: bytes, pos: int, path: str) -> tuple[str, int]:
    end = buf.find(b"\0", pos, pos + 256)
    if end < 0:
        raise ExrError(f"{path}: damaged EXR header (unterminated name)")
    return buf[pos:end].decode("latin-1"), end + 1


def _parse_header(buf: bytes, path: str) -> tuple[dict, int]:
    if len(buf) < 8 or buf[:4] != MAGIC:
        raise ExrError(f"{path}: not an OpenEXR file")
    (flags,) = struct.unpack_from("<I", buf, 4)
    if flags & 0xFF != 2:
        raise ExrError(f"{path}: EXR version {flags & 0xFF}, expected 2")
    if flags & 0x200:
        raise ExrError(f"{path}: tiled EXR is not supported (write scanlines)")
    if flags & 0x1800:
        raise ExrError(f"{path}: multi-part or deep EXR is not supported")
    pos, attrs = 8, {}
    while True:
        if pos >= len(buf):
            raise ExrError(f"{path}: damaged EXR header (truncated)")
        if buf[pos] == 0:
            return attrs, pos + 1
        name, pos = _cstr(buf, pos, path)
        kind, pos = _cstr(buf, pos, path)
        if pos + 4 > len(buf):
            raise ExrError(f"{path}: damaged EXR header (truncated)")
        (size,) = struct.unpack_from("<i", buf, pos)
        pos += 4
        if size < 0 or pos + size > len(buf):
            raise ExrError(f"{path}: damaged EXR header (attribute {name} size)")
        attrs[name] = (kind, buf[pos : pos + size])
        pos += size


def _channels(raw: bytes, path: str) -> list[tuple[str, int]]:
    out, pos = [], 0
    while pos < len(raw) and raw[pos] != 0:
        name, pos = _cstr(raw, pos, path)
        if pos + 16 > len(raw):
            raise ExrError(f"{path}: damaged channel list")
        ptype, _linear, xs, ys = struct.unpack_from("<iB3xii", raw, pos)
        pos += 16
        if ptype not in _PIXEL_DTYPES:
            raise ExrError(f"{path}: channel {name}: unknown pixel type {ptype}")
        if xs != 1 or ys != 1:
            raise ExrError(f"{path}: channel {name}: subsampled channels are not supported")
        out.append((name, ptype))
    return out


def _undo_predictor_interleave(t: bytes) -> bytes:
    # ZIP/RLE store bytes as deltas (+128) of two interleaved halves.
    a = np.frombuffer(t, dtype=np.uint8)
    # out[0] = t[0], out[i] = out[i-1] + t[i] - 128 (mod 256)
    a = ((np.cumsum(a.astype(np.int64) - 128) + 128) & 0xFF).astype(np.uint8)
    half = (len(a) + 1) // 2
    out = np.empty_like(a)
    out[0::2] = a[:half]
    out[1::2] = a[half:]
    return out.tobytes()


def _unrle(data: bytes, expected: int, path: str) -> bytes:
    out = bytearray()
    i = 0
    while i < len(data) and len(out) < expected:
        n = struct.unpack_from("b", data, i)[0]
        i += 1
        if n < 0:
            out += data[i : i - n]
            i -= n
        else:
            if i >= len(data):
                raise ExrError(f"{path}: damaged RLE data")
            out += data[i : i + 1] * (n + 1)
            i += 1
    return bytes(out)


def read_exr(path: str) -> np.ndarray:
    """Reads a single-channel height map as a float32 array of shape (height, width)."""
    try:
        with open(path, "rb") as f:
            buf = f.read()
    except OSError as e:
        raise ExrError(f"{path}: {e.strerror}") from None
    attrs, pos = _parse_header(buf, path)
    for req in ("channels", "compression", "dataWindow"):
        if req not in attrs:
            raise ExrError(f"{path}: EXR header lacks {req}")
    chans = _channels(attrs["channels"][1], path)
    if not chans:
        raise ExrError(f"{path}: EXR has no channel")
    comp = attrs["compression"][1][0]
    if comp not in _COMPRESSIONS:
        name = _OTHER_COMPRESSIONS.get(comp, str(comp))
        raise ExrError(f"{path}: EXR compression {name} is not supported (use NONE, RLE, ZIPS or ZIP)")
    lines_per_chunk = _COMPRESSIONS[comp][1]
    x0, y0, x1, y1 = struct.unpack("<4i", attrs["dataWindow"][1][:16])
    w, h = x1 - x0 + 1, y1 - y0 + 1
    if w <= 0 or h <= 0:
        raise ExrError(f"{path}: image has zero width or height")
    if w * h > MAX_PIXELS:
        raise ExrError(f"{path}: {w}×{h} pixels exceeds the limit of {MAX_PIXELS}")
    if len(chans) == 1:
        want = 0
    else:
        names = [c[0] for c in chans]
        want = next((names.index(n) for n in ("Y", "Z", "R") if n in names), None)
        if want is None:
            raise ExrError(f"{path}: EXR has several channels and none named Y, Z or R")
    dtypes = [_PIXEL_DTYPES[t] for _, t in chans]  # channels are stored sorted by name
    line_bytes = sum(d.itemsize for d in dtypes) * w
    n_chunks = -(-h // lines_per_chunk)
    if pos + 8 * n_chunks > len(buf):
        raise ExrError(f"{path}: EXR offset table is truncated")
    offsets = struct.unpack_from(f"<{n_chunks}Q", buf, pos)
    out = np.empty((h, w), dtype=np.float32)
    filled = np.zeros(h, dtype=bool)
    for off in offsets:
        if off + 8 > len(buf):
            raise ExrError(f"{path}: EXR chunk offset past the end of the file")
        cy, size = struct.unpack_from("<ii", buf, off)
        first = cy - y0
        if size < 0 or off + 8 + size > len(buf) or first < 0 or first >= h:
            raise ExrError(f"{path}: damaged EXR chunk")
        nlines = min(lines_per_chunk, h - first)
        expected = nlines * line_bytes
        data = buf[off + 8 : off + 8 + size]
        if size != expected:  # compressed (a chunk that would grow is stored raw)
            try:
                if comp in (2, 3):
                    data = _undo_predictor_interleave(zlib.decompress(data))
                elif comp == 1:
                    data = _undo_predictor_interleave(_unrle(data, expected, path))
            except zlib.error as e:
                raise ExrError(f"{path}: damaged EXR chunk ({e})") from None
        if len(data) != expected:
            raise ExrError(f"{path}: EXR chunk decodes to {len(data)} bytes, expected {expected}")
        at = 0
        for line in range(nlines):
            for ci, d in enumerate(dtypes):
                n = d.itemsize * w
                if ci == want:
                    out[first + line] = np.frombuffer(data, dtype=d, count=w, offset=at).astype(np.float32)
                at += n
        filled[first : first + nlines] = True
    if not filled.all():
        raise ExrError(f"{path}: EXR is missing scanlines")
    return out


def _attr(name: str, kind: str, value: bytes) -> bytes:
    return name.encode() + b"\0" + kind.encode() + b"\0" + struct.pack("<i", len(value)) + value


def encode_exr(height: np.ndarray) -> bytes:
    """One FLOAT channel "Y", uncompressed, one scanline per chunk."""
    a = np.ascontiguousarray(height, dtype="<f4")
    if a.ndim != 2 or a.shape[0] == 0 or a.shape[1] == 0:
        raise ValueError("height map must be a non-empty 2-D array")
    h, w = a.shape
    header = bytearray(MAGIC + struct.pack("<I", 2))
    header += _attr("channels", "chlist", b"Y\0" + struct.pack("<iB3xii", 2, 0, 1, 1) + b"\0")
    header += _attr("compression", "compression", b"\0")
    header += _attr("dataWindow", "box2i", struct.pack("<4i", 0, 0, w - 1, h - 1))
    header += _attr("displayWindow", "box2i", struct.pack("<4i", 0, 0, w - 1, h - 1))
    header += _attr("lineOrder", "lineOrder", b"\0")
    header += _attr("pixelAspectRatio", "float", struct.pack("<f", 1.0))
    header += _attr("screenWindowCenter", "v2f", struct.pack("<2f", 0.0, 0.0))
    header += _attr("screenWindowWidth", "float", struct.pack("<f", 1.0))
    header += b"\0"
    table_end = len(header) + 8 * h
    chunk = 8 + 4 * w
    offsets = struct.pack(f"<{h}Q", *(table_end + y * chunk for y in range(h)))
    body = bytearray()
    rows = a.tobytes()
    for y in range(h):
        body += struct.pack("<ii", y, 4 * w) + rows[y * 4 * w : (y + 1) * 4 * w]
    return bytes(header) + offsets + bytes(body)


def write_exr(path: str, height: np.ndarray) -> None:
    """Writes `height` (2-D, any float dtype; NaN = no surface) atomically."""
    data = encode_exr(height)
    d = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(prefix="." + os.path.basename(path) + ".", suffix=".tmp", dir=d)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
