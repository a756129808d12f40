"""A reader of the uncompressed scanline OpenEXR files Blender writes (single- or multi-part, half / float /
uint channels): what Cycles' render passes come back as (:mod:`hccepose.synth.cycles`). Compressed files are
refused with a clear error; we write them uncompressed (``exr_codec = "NONE"``)."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

_MAGIC = 20000630
_MULTIPART = 0x1000
_TILED = 0x200
_DTYPES = {0: np.dtype("<u4"), 1: np.dtype("<f2"), 2: np.dtype("<f4")}


def _headers(b: bytes, multipart: bool) -> tuple[list[dict[str, tuple[str, bytes]]], int]:
    p, parts = 8, []
    while True:
        attrs: dict[str, tuple[str, bytes]] = {}
        if multipart and b[p] == 0:
            return parts, p + 1
        while b[p] != 0:
            e = b.index(b"\0", p)
            name = b[p:e].decode()
            f = b.index(b"\0", e + 1)
            typ = b[e + 1:f].decode()
            (n,) = struct.unpack_from("<i", b, f + 1)
            attrs[name] = (typ, b[f + 5:f + 5 + n])
            p = f + 5 + n
        p += 1
        parts.append(attrs)
        if not multipart:
            return parts, p


def _channels(raw: bytes) -> list[tuple[str, np.dtype]]:
    q, out = 0, []
    while raw[q] != 0:
        e = raw.index(b"\0", q)
        (ptype,) = struct.unpack_from("<i", raw, e + 1)
        out.append((raw[q:e].decode(), _DTYPES[ptype]))
        q = e + 17
    return out


def read_exr(path: str | Path) -> dict[str, np.ndarray]:
    """Every channel of an uncompressed scanline EXR file: {full channel name: (H, W) array (float32 for half and
    float, uint32 for uint)}, e.g. ``"ViewLayer.Depth.Z"``. ValueError naming the file when it is not one."""
    path = Path(path)
    b = path.read_bytes()
    if len(b) < 8 or struct.unpack_from("<i", b, 0)[0] != _MAGIC:
        raise ValueError(f"{path}: not an OpenEXR file")
    (version,) = struct.unpack_from("<i", b, 4)
    if version & _TILED:
        raise ValueError(f"{path}: tiled EXR files are not read (write scanline files)")
    parts, p = _headers(b, bool(version & _MULTIPART))
    tables, out = [], {}
    for attrs in parts:
        x0, y0, x1, y1 = struct.unpack("<4i", attrs["dataWindow"][1])
        if attrs["compression"][1] != b"\0":
            raise ValueError(f"{path}: compressed EXR (codec {attrs['compression'][1][0]}); write it uncompressed")
        n_chunks = y1 - y0 + 1
        tables.append(np.frombuffer(b, "<u8", n_chunks, p))
        p += 8 * n_chunks
    for k, attrs in enumerate(parts):
        x0, y0, x1, y1 = struct.unpack("<4i", attrs["dataWindow"][1])
        width, height = x1 - x0 + 1, y1 - y0 + 1
        chans = _channels(attrs["channels"][1])
        planes = {name: np.zeros((height, width), np.uint32 if dt.kind == "u" else np.float32) for name, dt in chans}
        skip = 4 if len(parts) > 1 or version & _MULTIPART else 0  # the part number before each chunk
        for offset in tables[k]:
            q = int(offset) + skip
            y, _size = struct.unpack_from("<ii", b, q)
            q += 8
            for name, dt in chans:
                planes[name][y - y0] = np.frombuffer(b, dt, width, q)
                q += dt.itemsize * width
        out.update(planes)
    return out
