"""Reading and writing photos as numpy arrays.

Arrays are (height, width[, channels]) with row 0 at the top.  8-bit PNG
(grey, RGB, RGBA, palette) and binary PPM/PGM are read and written here in
numpy + zlib, fast (PNG's Average and Paeth filters are undone along the
image's anti-diagonals, vectorised: a 1600 x 1200 RGB photo in about a
second instead of 35 s pixel by pixel).  JPEG, TIFF and the rest are read with
Pillow, an optional dependency of the command line only (``pip install
pillow``), never of the extension: inside Blender the add-on passes its own
reader (``bpy.data.images``).  Every reader bounds its work by the image's
declared size (:data:`MAX_PIXELS`, decompression limited to what the header
announces).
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


#: the largest image read (pixels): a header claiming more is refused before anything is decompressed
MAX_PIXELS = 2 ** 28


def _unfilter(raw: np.ndarray, filters: np.ndarray, ch: int) -> np.ndarray:
    """Undo PNG's row filters (8 bits per sample, ``ch`` samples per pixel): raw
    (h, w, ch) uint8 -> the image.  Rows filtered with None/Sub/Up alone are done
    row by row (each vectorised); Average and Paeth depend on the decoded pixel to
    the left AND the row above, so then the whole image is decoded along its
    anti-diagonals (every pixel of one depends only on the two before it), each
    diagonal vectorised: h + w numpy steps instead of h * w Python ones."""
    h, w, _ = raw.shape
    if not np.any(filters >= 3):
        out = np.empty((h, w, ch), np.uint8)
        prev = np.zeros((w, ch), np.uint8)
        for r in range(h):
            f, line = filters[r], raw[r]
            if f == 0:
                cur = line
            elif f == 1:
                cur = (np.cumsum(line, axis=0, dtype=np.int64) & 255).astype(np.uint8)
            else:
                cur = line + prev  # uint8 arithmetic wraps modulo 256
            out[r] = cur
            prev = out[r]
        return out
    # skewed layout: pixel (r, x) at [r + 1, r + x + 2], so a diagonal is a column, the pixel to the left
    # and the one above are in the column before, the one above-left two before (row 0 and columns 0-1 zero)
    S = np.zeros((h + 1, h + w + 1, ch), np.int16)
    O = np.zeros_like(S)
    for r in range(h):
        S[r + 1, r + 2:r + 2 + w] = raw[r]
    f = filters.astype(np.int8)
    is1, is2, is3, is4 = ((f == k)[:, None] for k in (1, 2, 3, 4))
    for d in range(h + w - 1):
        lo, hi = max(0, d - w + 1), min(h - 1, d) + 1
        col = d + 2
        a = O[lo + 1:hi + 1, col - 1]  # left
        b = O[lo:hi, col - 1]  # above
        c = O[lo:hi, col - 2]  # above left
        p = a + b - c
        pa, pb, pc = np.abs(p - a), np.abs(p - b), np.abs(p - c)
        paeth = np.where((pa <= pb) & (pa <= pc), a, np.where(pb <= pc, b, c))
        pred = np.where(is1[lo:hi], a, np.where(is2[lo:hi], b, np.where(is3[lo:hi], (a + b) >> 1,
                                                                          np.where(is4[lo:hi], paeth, 0))))
        O[lo + 1:hi + 1, col] = (S[lo + 1:hi + 1, col] + pred) & 255
    out = np.empty((h, w, ch), np.uint8)
    for r in range(h):
        out[r] = O[r + 1, r + 2:r + 2 + w]
    return out


def _read_png(data: bytes, name: str) -> np.ndarray:
    pos, idat, hdr, palette = 8, [], None, None
    while pos + 8 <= len(data):
        n, kind = struct.unpack(">I4s", data[pos:pos + 8])
        body = data[pos + 8:pos + 8 + n]
        if kind == b"IHDR":
            hdr = struct.unpack(">IIBBBBB", body)
        elif kind == b"PLTE":
            palette = np.frombuffer(body, np.uint8).reshape(-1, 3)
        elif kind == b"IDAT":
            idat.append(body)
        elif kind == b"IEND":
            break
        pos += 12 + n
    if hdr is None:
        raise ProjectError(f"{name}: not a valid PNG file (no header)")
    w, h, depth, ctype, _, _, interlace = hdr
    ch = {0: 1, 2: 3, 3: 1, 4: 2, 6: 4}.get(ctype)
    if depth != 8 or ch is None or interlace or (ctype == 3 and palette is None):
        raise ProjectError(f"{name}: only 8-bit, non-interlaced grey/RGB(A)/palette PNG files are read here"
                           " (with Pillow installed, every kind)")
    if w * h > MAX_PIXELS:
        raise ProjectError(f"{name}: {w} x {h} px is larger than the {MAX_PIXELS} pixels read")
    stride = w * ch
    expected = h * (stride + 1)
    z = zlib.decompressobj()
    try:
        raw = z.decompress(b"".join(idat), expected + 1)  # bounded: a compression bomb stops here
    except zlib.error as e:
        raise ProjectError(f"{name}: corrupt PNG data ({e})") from None
    if len(raw) != expected:
        raise ProjectError(f"{name}: {'truncated' if len(raw) < expected else 'too much'} PNG data")
    rows = np.frombuffer(raw, np.uint8).reshape(h, stride + 1)
    filters = rows[:, 0]
    if np.any(filters > 4):
        r = int(np.flatnonzero(filters > 4)[0])
        raise ProjectError(f"{name}: bad PNG filter type {filters[r]} on row {r}")
    img = _unfilter(rows[:, 1:].reshape(h, w, ch), filters, ch)
    if ctype == 3:
        idx = img[..., 0]
        if idx.max(initial=0) >= len(palette):
            raise ProjectError(f"{name}: a palette index beyond the palette")
        return palette[idx]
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
        from PIL import Image  # optional: the command line's reader of JPEG, TIFF, ... (never the add-on's)
    except ImportError:
        raise ProjectError(f"{name}: reading this image format needs Pillow (pip install pillow); PNG and PPM are"
                           " read without it, and inside Blender the add-on reads every format") from None
    try:
        with Image.open(path) as im:
            if im.width * im.height > MAX_PIXELS:
                raise ProjectError(f"{name}: {im.width} x {im.height} px is larger than the {MAX_PIXELS} pixels read")
            return np.asarray(im.convert("RGB") if im.mode not in ("L", "RGB", "RGBA") else im)
    except (OSError, SyntaxError, ValueError) as e:
        raise ProjectError(f"{name}: cannot be read as an image ({e})") from None
