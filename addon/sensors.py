# SPDX-License-Identifier: GPL-3.0-or-later
"""Sensor sizes, so that nobody types a pixel size (no bpy here).

Two lists:

* :data:`FORMATS`: the usual sensor formats by name ("Full frame", "APS-C",
  "1/2.3-inch", ...), the sizes Blender's own camera presets use (and those
  presets themselves when Blender is there: :func:`blender_presets`);
* :data:`BODIES`: common camera bodies, phones and drones by the EXIF make
  and model they write, with their sensor's active area.

:func:`match_body` finds a body from EXIF; :func:`pixel_mm` turns a sensor
size and an image size into the pixel pitch (the longer side of the image
along the longer side of the sensor).
"""
from __future__ import annotations

import os
import re

#: (name, width mm, height mm): the sensor formats of Blender's camera presets and a few more
FORMATS = (
    ("Full frame (36 x 24 mm)", 36.0, 24.0),
    ("APS-H Canon (27.9 x 18.6 mm)", 27.9, 18.6),
    ("APS-C (23.6 x 15.6 mm)", 23.6, 15.6),
    ("APS-C Canon (22.3 x 14.9 mm)", 22.3, 14.9),
    ("Foveon Sigma (20.7 x 13.8 mm)", 20.7, 13.8),
    ("Micro Four Thirds (17.3 x 13.0 mm)", 17.3, 13.0),
    ("1-inch (13.2 x 8.8 mm)", 13.2, 8.8),
    ("2/3-inch (8.8 x 6.6 mm)", 8.8, 6.6),
    ("1/1.3-inch (9.6 x 7.2 mm)", 9.6, 7.2),
    ("1/1.7-inch (7.6 x 5.7 mm)", 7.6, 5.7),
    ("1/1.8-inch (7.18 x 5.32 mm)", 7.18, 5.32),
    ("1/2-inch (6.4 x 4.8 mm)", 6.4, 4.8),
    ("1/2.3-inch (6.17 x 4.55 mm)", 6.17, 4.55),
    ("1/2.5-inch (5.76 x 4.29 mm)", 5.76, 4.29),
    ("1/2.7-inch (5.37 x 4.04 mm)", 5.37, 4.04),
    ("1/3.2-inch (4.54 x 3.42 mm)", 4.54, 3.42),
    ("Medium format 44 x 33 mm", 44.0, 33.0),
    ("Medium format Hasselblad (53.4 x 40 mm)", 53.4, 40.0),
    ("Super 35 (24.89 x 18.66 mm)", 24.89, 18.66),
)

#: (label, make, model pattern, sensor width mm, height mm): the make is a lower-case prefix of
#: EXIF Make, the model a case-insensitive regular expression matched at the start of EXIF Model
BODIES = (
    # compact, bridge and system cameras
    ("Olympus C-4040 Zoom", "olympus", r"C4040Z", 7.25, 5.44),
    ("Olympus C-5050 / C-5060", "olympus", r"C5050Z|C5060WZ", 7.18, 5.32),
    ("Olympus / OM System (Four Thirds)", "olympus", r"E-M1|E-M5|E-M10|OM-1|OM-5|E-P\d|E-PL\d", 17.3, 13.0),
    ("OM System OM-1 / OM-5", "om digital", r"OM-1|OM-5", 17.3, 13.0),
    ("Sony RX100 / RX10 (1-inch)", "sony", r"DSC-RX100|DSC-RX10", 13.2, 8.8),
    ("Sony Alpha 7 / 9 / 1 (full frame)", "sony", r"ILCE-7|ILCE-9|ILCE-1\b", 35.9, 24.0),
    ("Sony Alpha 6000 series / NEX (APS-C)", "sony", r"ILCE-6|ILCE-5|NEX-", 23.5, 15.6),
    ("Canon EOS full frame (5D, 6D, R, R5, R6, R8, 1D X)", "canon",
     r"Canon EOS (5D|6D|R$|R ?[3568]\b|R5|R6|1D X)", 36.0, 24.0),
    ("Canon EOS APS-C (xxD, M, R7, R10, R50, Rebel)", "canon",
     r"Canon EOS (\d{2,4}D|M\d*|R7|R10|R50|R100|Rebel|Kiss)", 22.3, 14.9),
    ("Canon PowerShot G7 X / G5 X / G9 X (1-inch)", "canon", r"Canon PowerShot G[579] X", 13.2, 8.8),
    ("Nikon full frame (D3-D6, D600-D850, Z5-Z9, Zf)", "nikon",
     r"NIKON (D[3-6]S?\b|D6[0-9]0\b|D7[5-8]0\b|D8[0-9]0\b|Z ?[5-9](\b|_)|Z f\b)", 35.9, 23.9),
    ("Nikon DX (D3xxx, D5xxx, D7xxx, D500, Z 50, Z fc, Z 30)", "nikon",
     r"NIKON (D3\d{3}|D5\d{3}|D7\d{3}|D500|Z 50|Z fc|Z 30)", 23.5, 15.6),
    ("Fujifilm X series (APS-C)", "fujifilm", r"X-T|X-H|X-S|X-E|X-Pro|X100|X-A", 23.5, 15.6),
    ("Fujifilm GFX (44 x 33)", "fujifilm", r"GFX", 43.8, 32.9),
    ("Panasonic Lumix G / GH / GX (Four Thirds)", "panasonic", r"DMC-G|DC-G", 17.3, 13.0),
    ("Panasonic Lumix S1 / S5 (full frame)", "panasonic", r"DC-S1|DC-S5", 35.6, 23.8),
    ("Panasonic Lumix LX100 (Four Thirds)", "panasonic", r"DMC-LX100|DC-LX100", 17.3, 13.0),
    ("Pentax K-1 (full frame)", "pentax", r"PENTAX K-1", 35.9, 24.0),
    ("Pentax K / Ricoh GR (APS-C)", "ricoh", r"PENTAX K-|GR", 23.5, 15.6),
    ("Leica M / Q / SL (full frame)", "leica", r"M1\d|Q\d?|SL\d?", 36.0, 24.0),
    ("Hasselblad X1D / X2D / 907X", "hasselblad", r"X1D|X2D|907X", 43.8, 32.9),
    # drones (DJI writes the camera's code name as the model)
    ("DJI 1-inch (Phantom 4 Pro, Mavic 2 Pro, Air 2S, Mavic 3 Pro tele)", "dji",
     r"FC6310|FC6360|FC6510|FC6520|FC6540|FC3411", 13.2, 8.8),
    ("DJI Mavic 2 Pro (Hasselblad L1D-20c, 1-inch)", "hasselblad", r"L1D-20c", 13.2, 8.8),
    ("DJI Mavic 3 (Hasselblad L2D-20c, Four Thirds)", "hasselblad", r"L2D-20c", 17.3, 13.0),
    ("DJI 1/2.3-inch (Phantom 3/4, Mavic Pro, Mini, Air)", "dji",
     r"FC330|FC300|FC220|FC7203|FC7303|FC3170|FC2103|FC2204|FC2403", 6.17, 4.55),
    ("DJI 1/1.3-inch (Mini 3 Pro, Mini 4 Pro)", "dji", r"FC3582|FC8482", 9.6, 7.2),
    ("DJI Zenmuse P1 (full frame)", "dji", r"ZenmuseP1", 35.9, 24.0),
    ("Parrot Anafi (1/2.4-inch)", "parrot", r"ANAFI", 6.17, 4.55),
    ("GoPro HERO (1/2.3-inch)", "gopro", r"HERO", 6.17, 4.55),
)


def pixel_mm(sensor_w_mm: float, sensor_h_mm: float, width_px: int, height_px: int) -> float:
    """The pixel pitch (square pixels) of an image of ``width_px`` x ``height_px``
    filling the sensor along its longer side."""
    return max(sensor_w_mm, sensor_h_mm) / max(int(width_px), int(height_px), 1)


def match_body(make: str, model: str):
    """``(name, width_mm, height_mm)`` of the body EXIF names, or None."""
    mk, md = (make or "").strip().lower(), (model or "").strip()
    if not md:
        return None
    for label, m, pattern, w, h in BODIES:
        if mk.startswith(m) and re.match(pattern, md, re.IGNORECASE):
            return (f"{label} ({w:g} x {h:g} mm)", w, h)
    return None


_PRESET_LINE = re.compile(r"sensor_(width|height)\s*=\s*([0-9.]+)")


def read_preset(path: str):
    """(name, width, height) from one of Blender's camera preset files (read, never run), or None."""
    try:
        with open(path, encoding="utf-8") as f:
            text = f.read(4096)
    except OSError:
        return None
    vals = dict((k, float(v)) for k, v in _PRESET_LINE.findall(text))
    if "width" not in vals:
        return None
    name = os.path.splitext(os.path.basename(path))[0].replace("_slash_", "/").replace("_", " ")
    w, h = vals["width"], vals.get("height", vals["width"] * 2 / 3)
    return (f"{name} ({w:g} x {h:g} mm)", w, h)


def blender_presets(folders) -> list:
    """The camera presets in ``folders`` (Blender's ``bpy.utils.preset_paths("camera")``)."""
    out = []
    for d in folders:
        try:
            names = sorted(os.listdir(d))
        except OSError:
            continue
        for n in names:
            if n.endswith(".py"):
                p = read_preset(os.path.join(d, n))
                if p is not None:
                    out.append(p)
    return out


def all_sensors(preset_folders=()) -> list:
    """Every sensor to choose from: the formats, Blender's presets not already
    among them (by size), the bodies; (name, width, height) each."""
    out = list(FORMATS)
    sizes = {(round(w, 2), round(h, 2)) for _, w, h in out}
    for name, w, h in blender_presets(preset_folders):
        if (round(w, 2), round(h, 2)) not in sizes:
            out.append((name, w, h))
            sizes.add((round(w, 2), round(h, 2)))
    out += [(f"{label} ({w:g} x {h:g} mm)", w, h) for label, _m, _p, w, h in BODIES]
    return out
