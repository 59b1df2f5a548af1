"""Reading and writing photos as numpy arrays without extra dependencies.

Arrays are (height, width[, channels]) with row 0 at the top.  8-bit PNG and
binary PPM/PGM are read and written here in numpy + zlib; other formats
(JPEG, TIFF, ...) are read with Pillow when it is installed.  Inside Blender
the add-on passes its own reader (``bpy.data.images``) instead.
"""
from __future__ import annotations

import os
import struct
import zlib

import numpy as np

from ..project import ProjectError
from .outputs import Staging, staged

_PNG = b"\x89PNG\r\n\x1a\n"


def write_png(path, image: np.ndarray, staging: Staging | None = None) -> None:
    """An 8-bit PNG (grey, grey+alpha, RGB or RGBA) from uint8 or float (0-255) data
    (atomically, or into ``staging``)."""
    a = np.asarray(image)
    if a.dtype != np.uint8:
        a = np.clip(np.rint(a), 0, 255).astype(np.uint8)
    if a.ndim == 2:
        a = a[..., None]
    h, w, ch = a.shape
    ctype = {1: 0, 2: 4, 3: 2, 4: 6}[ch]
    raw = np.concatenate([np.zeros((h, 1), np.uint8), a.reshape(h, w * ch)], axis=1).tobytes()

    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    data = _PNG + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, ctype, 0, 0, 0)) + \
        chunk(b"IDAT", zlib.compress(raw, 6)) + chunk(b"IEND", b"")
    with staged(staging) as st:
        st.write_bytes(path, data)


def _read_png(data: bytes, name: str) -> np.ndarray:
    pos, idat, hdr = 8, [], None
    while pos + 8 <= len(data):
        n, kind = struct.unpack(">I4s", data[pos:pos + 8])
        body = data[pos + 8:pos + 8 + n]
        if kind == b"IHDR":
            hdr = struct.unpack(">IIBBBBB", body)
        elif kind == b"IDAT":
            idat.append(body)
        elif kind == b"IEND":
            break
        pos += 12 + n
    if hdr is None:
        raise ProjectError(f"{name}: not a valid PNG file (no header)")
    w, h, depth, ctype, _, _, interlace = hdr
    ch = {0: 1, 2: 3, 4: 2, 6: 4}.get(ctype)
    if depth != 8 or ch is None or interlace:
        raise ProjectError(f"{name}: only 8-bit, non-interlaced grey/RGB(A) PNG files are read without Pillow")
    try:
        raw = np.frombuffer(zlib.decompress(b"".join(idat)), np.uint8)
    except zlib.error as e:
        raise ProjectError(f"{name}: corrupt PNG data ({e})") from None
    stride = w * ch
    if raw.size != h * (stride + 1):
        raise ProjectError(f"{name}: truncated PNG data")
    rows = raw.reshape(h, stride + 1)
    out = np.zeros((h, stride), np.int32)
    prev = np.zeros(stride, np.int32)
    for r in range(h):
        f, line = rows[r, 0], rows[r, 1:].astype(np.int32)
        if f == 0:
            cur = line
        elif f == 2:
            cur = (line + prev) & 255
        elif f == 1:
            cur = np.cumsum(line.reshape(w, ch), axis=0).reshape(stride) & 255
        elif f in (3, 4):  # these depend nonlinearly on the bytes to the left: per pixel (slow)
            cur = np.zeros(stride, np.int32)
            left = np.zeros(ch, np.int32)
            upleft = np.zeros(ch, np.int32)
            for x in range(0, stride, ch):
                a, b = left, prev[x:x + ch]
                if f == 3:
                    v = line[x:x + ch] + (a + b) // 2
                else:
                    p = a + b - upleft
                    pa, pb, pc = np.abs(p - a), np.abs(p - b), np.abs(p - upleft)
                    pred = np.where((pa <= pb) & (pa <= pc), a, np.where(pb <= pc, b, upleft))
                    v = line[x:x + ch] + pred
                cur[x:x + ch] = v & 255
                left, upleft = cur[x:x + ch], b
        else:
            raise ProjectError(f"{name}: bad PNG filter type {f} on row {r}")
        out[r] = cur
        prev = cur
    img = out.astype(np.uint8).reshape(h, w, ch)
    return img[..., 0] if ch == 1 else img


def _read_pnm(data: bytes, name: str) -> np.ndarray:
    parts, pos = [], 0
    while len(parts) < 4:
        while pos < len(data) and data[pos:pos + 1].isspace():
            pos += 1
        if data[pos:pos + 1] == b"#":
            pos = data.index(b"\n", pos)
            continue
        end = pos
        while end < len(data) and not data[end:end + 1].isspace():
            end += 1
        parts.append(data[pos:end])
        pos = end
    magic, w, h, mx = parts[0], int(parts[1]), int(parts[2]), int(parts[3])
    ch = 3 if magic == b"P6" else 1
    if mx > 255:
        raise ProjectError(f"{name}: 16-bit PNM files are not supported")
    px = np.frombuffer(data[pos + 1:pos + 1 + w * h * ch], np.uint8)
    if px.size != w * h * ch:
        raise ProjectError(f"{name}: truncated PNM data")
    return px.reshape(h, w, ch) if ch == 3 else px.reshape(h, w)


def read_image(path) -> np.ndarray:
    """A photo as a uint8 array (h, w[, c])."""
    path = os.fspath(path)
    name = os.path.basename(path)
    try:
        with open(path, "rb") as f:
            data = f.read()
    except OSError as e:
        raise ProjectError(f"{path}: cannot be read ({e.strerror})") from None
    if data.startswith(_PNG):
        return _read_png(data, name)
    if data[:2] in (b"P5", b"P6"):
        return _read_pnm(data, name)
    try:
        from PIL import Image  # optional
    except ImportError:
        raise ProjectError(f"{name}: reading this image format needs Pillow (PNG and PPM are read without it);"
                           " inside Blender the add-on reads it") from None
    with Image.open(path) as im:
        return np.asarray(im.convert("RGB") if im.mode not in ("L", "RGB", "RGBA") else im)
