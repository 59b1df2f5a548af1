# SPDX-License-Identifier: GPL-3.0-or-later
"""A small EXIF reader (pure Python, no bpy): the few tags that tell which camera
took a photo and its focal length.  Reads JPEG (APP1 "Exif") and TIFF files;
anything else, or a damaged file, gives an empty dict.

:func:`first_camera` turns the tags into a first interior orientation:
pixel pitch from the body's sensor (addon/sensors.py), FocalPlaneXResolution
or the 35 mm equivalent focal length, c from FocalLength.
"""
from __future__ import annotations

import math
import struct

from . import sensors

TAGS = {
    0x010F: "Make", 0x0110: "Model", 0x0112: "Orientation", 0x8769: "ExifIFD",
    0x920A: "FocalLength", 0xA405: "FocalLengthIn35mmFilm", 0xA20E: "FocalPlaneXResolution",
    0xA20F: "FocalPlaneYResolution", 0xA210: "FocalPlaneResolutionUnit", 0xA002: "PixelXDimension",
    0xA003: "PixelYDimension", 0xA434: "LensModel", 0xA431: "BodySerialNumber", 0xA435: "LensSerialNumber",
}
_SIZES = {1: 1, 2: 1, 3: 2, 4: 4, 5: 8, 7: 1, 9: 4, 10: 8}
_UNIT_MM = {2: 25.4, 3: 10.0, 4: 1.0, 5: 0.001}
#: the diagonal of a 36 x 24 mm frame: what the 35 mm equivalent focal length refers to
FULL_FRAME_DIAGONAL_MM = 43.2666
#: a "normal" lens: focal length = the frame's diagonal (c = this x diagonal)
NORMAL_LENS_FOV_FACTOR = 50.0 / FULL_FRAME_DIAGONAL_MM
#: longer sensor sides (mm) believed from FocalPlaneXResolution
PLAUSIBLE_SENSOR_MM = (1.0, 80.0)


def _tiff(buf: bytes) -> dict:
    if len(buf) < 8:
        return {}
    bo = {b"II": "<", b"MM": ">"}.get(buf[:2])
    if bo is None or struct.unpack(bo + "H", buf[2:4])[0] != 42:
        return {}
    out = {}

    def ifd(off, depth=0):
        if depth > 2 or off + 2 > len(buf):
            return
        n = struct.unpack(bo + "H", buf[off:off + 2])[0]
        for k in range(n):
            e = off + 2 + 12 * k
            if e + 12 > len(buf):
                return
            tag, typ, count = struct.unpack(bo + "HHI", buf[e:e + 8])
            name = TAGS.get(tag)
            if name is None or typ not in _SIZES:
                continue
            size = _SIZES[typ] * count
            data = buf[e + 8:e + 12] if size <= 4 else None
            if data is None:
                p = struct.unpack(bo + "I", buf[e + 8:e + 12])[0]
                data = buf[p:p + size]
                if len(data) < size:
                    continue
            if typ == 2:
                val = data.split(b"\0", 1)[0].decode("utf-8", "replace").strip()
            elif typ == 3:
                val = struct.unpack(bo + "H", data[:2])[0]
            elif typ in (4, 9):
                val = struct.unpack(bo + ("I" if typ == 4 else "i"), data[:4])[0]
            elif typ in (5, 10):
                a, b = struct.unpack(bo + ("II" if typ == 5 else "ii"), data[:8])
                val = a / b if b else math.nan
            else:
                val = data
            if name == "ExifIFD":
                ifd(int(val), depth + 1)
            else:
                out[name] = val

    ifd(struct.unpack(bo + "I", buf[4:8])[0])
    return out


def read_exif(path: str) -> dict:
    """The tags of TAGS found in a JPEG or TIFF file ({} if none or unreadable)."""
    try:
        with open(path, "rb") as f:
            head = f.read(2)
            if head in (b"II", b"MM"):
                return _tiff(head + f.read(1 << 20))
            if head != b"\xff\xd8":
                return {}
            while True:
                marker = f.read(2)
                if len(marker) < 2 or marker[0] != 0xFF or marker[1] in (0xD9, 0xDA):
                    return {}
                (length,) = struct.unpack(">H", f.read(2))
                seg = f.read(length - 2)
                if marker[1] == 0xE1 and seg[:6] == b"Exif\0\0":
                    return _tiff(seg[6:])
    except (OSError, struct.error, ValueError, IndexError):
        return {}


def camera_key(tags: dict, width_px: int, height_px: int) -> tuple:
    """Photos with the same key are taken with the same camera (body, lens, focal length, size)."""
    f = tags.get("FocalLength")
    return (tags.get("Make", ""), tags.get("Model", ""), tags.get("BodySerialNumber", ""),
            tags.get("LensModel", ""), round(f, 2) if isinstance(f, float) and math.isfinite(f) else None,
            int(width_px), int(height_px))


def first_camera(tags: dict, width_px: int, height_px: int) -> dict:
    """A first interior orientation from EXIF: {pixel_mm, c, source, sensor}.

    The pixel pitch comes, in this order, from the sensor of the body EXIF
    names (addon/sensors.py), from FocalPlaneXResolution when it gives a
    plausible sensor, from the 35 mm equivalent focal length; c from
    FocalLength.  Without any of these: a full-frame width and c = 50 mm
    (a normal lens), with ``source`` "guess" so the panel asks for the sensor."""
    w, h = int(width_px), int(height_px)
    f = tags.get("FocalLength")
    f = f if isinstance(f, float) and math.isfinite(f) and f > 0 else None
    pixel, source, sensor = None, "guess", ""
    body = sensors.match_body(tags.get("Make", ""), tags.get("Model", ""))
    if body is not None:
        sensor, pixel, source = body[0], sensors.pixel_mm(body[1], body[2], w, h), "camera table"
    res, unit = tags.get("FocalPlaneXResolution"), tags.get("FocalPlaneResolutionUnit", 2)
    if pixel is None and isinstance(res, float) and math.isfinite(res) and res > 0 and unit in _UNIT_MM:
        pixel = _UNIT_MM[unit] / res
        source = "FocalPlaneXResolution"
        if not PLAUSIBLE_SENSOR_MM[0] <= pixel * max(w, h) <= PLAUSIBLE_SENSOR_MM[1]:
            pixel, source = None, "guess"
    f35 = tags.get("FocalLengthIn35mmFilm")
    if pixel is None and f and isinstance(f35, int) and f35 > 0:
        pixel = FULL_FRAME_DIAGONAL_MM * f / f35 / math.hypot(w, h)
        source = "FocalLengthIn35mmFilm"
    if pixel is None:
        # no sensor size: a full-frame width and a normal lens, consistent with each other
        return {"pixel_mm": 36.0 / max(w, h, 1), "c": 50.0, "source": "guess", "sensor": "", "focal_mm": f or 0.0}
    c = f if f else NORMAL_LENS_FOV_FACTOR * pixel * math.hypot(w, h)
    return {"pixel_mm": pixel, "c": c, "source": source, "sensor": sensor, "focal_mm": f or 0.0}
