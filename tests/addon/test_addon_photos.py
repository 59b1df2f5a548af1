"""Importing photos: EXIF read by addon.exif, photos grouped into cameras, first focal length."""
from __future__ import annotations

import os
import struct

import pytest

from addon_support import REPO  # noqa: F401  (puts the repo on sys.path)
from addon import exif


def _ifd(entries, base):
    """A little-endian IFD at offset ``base``: entries (tag, type, count, value bytes)."""
    head = struct.pack("<H", len(entries))
    data_off = base + 2 + 12 * len(entries) + 4
    body, data = b"", b""
    for tag, typ, count, val in entries:
        if len(val) <= 4:
            body += struct.pack("<HHI", tag, typ, count) + val.ljust(4, b"\0")
        else:
            body += struct.pack("<HHII", tag, typ, count, data_off + len(data))
            data += val + (b"\0" if len(val) % 2 else b"")
    return head + body + b"\0\0\0\0" + data


def exif_segment(make="Acme", model="Model X", focal=24.0, f35=36, fpxres_cm=None):
    def asc(s):
        b = s.encode() + b"\0"
        return (2, len(b), b)

    def rat(v):
        return (5, 1, struct.pack("<II", int(round(v * 1000)), 1000))

    sub = [(0x920A, *rat(focal))]
    if f35:
        sub.append((0xA405, 3, 1, struct.pack("<H", f35)))
    if fpxres_cm:
        sub += [(0xA20E, *rat(fpxres_cm)), (0xA210, 3, 1, struct.pack("<H", 3))]
    ifd0 = [(0x010F, *asc(make)), (0x0110, *asc(model)), (0x8769, 4, 1, b"\0\0\0\0")]
    first = _ifd(ifd0, 8)
    sub_off = 8 + len(first)
    ifd0[2] = (0x8769, 4, 1, struct.pack("<I", sub_off))
    tiff = b"II*\0" + struct.pack("<I", 8) + _ifd(ifd0, 8) + _ifd(sub, sub_off)
    payload = b"Exif\0\0" + tiff
    return b"\xff\xe1" + struct.pack(">H", len(payload) + 2) + payload


def test_read_exif_and_first_camera(tmp_path):
    p = tmp_path / "a.jpg"
    p.write_bytes(b"\xff\xd8" + exif_segment(fpxres_cm=2000.0) + b"\xff\xd9")
    tags = exif.read_exif(str(p))
    assert tags["Make"] == "Acme" and tags["Model"] == "Model X"
    assert tags["FocalLength"] == pytest.approx(24.0) and tags["FocalLengthIn35mmFilm"] == 36
    first = exif.first_camera(tags, 4000, 3000)
    assert first["source"] == "FocalPlaneXResolution"
    assert first["pixel_mm"] == pytest.approx(10.0 / 2000.0) and first["c"] == pytest.approx(24.0)
    # from the 35 mm equivalent alone: a sensor with a 43.27 / 1.5 mm diagonal
    del tags["FocalPlaneXResolution"]
    first = exif.first_camera(tags, 4000, 3000)
    assert first["source"] == "FocalLengthIn35mmFilm"
    assert first["pixel_mm"] * 5000 == pytest.approx(43.2666 * 24 / 36, rel=1e-6)


def test_no_or_broken_exif_gives_a_marked_guess(tmp_path):
    for data in (b"", b"\xff\xd8\xff\xe1\x00\x10Exif\0\0II*\0\xff\xff", b"not an image at all"):
        p = tmp_path / "x.jpg"
        p.write_bytes(data)
        assert exif.read_exif(str(p)) == {}
    g = exif.first_camera({}, 6000, 4000)
    assert g["source"] == "guess" and g["pixel_mm"] * 6000 == pytest.approx(36.0)
    assert exif.read_exif(str(tmp_path / "missing.jpg")) == {}


def test_photos_are_grouped_into_cameras_by_exif(tmp_path):
    bpy = pytest.importorskip("bpy", reason="needs the bpy module")
    import numpy as np
    import addon
    from addon import operators
    bpy.ops.wm.read_factory_settings(use_empty=True)
    addon.register()
    try:
        img = bpy.data.images.new("src", 64, 48)
        img.pixels.foreach_set(np.full(64 * 48 * 4, 0.5, np.float32))
        img.filepath_raw = str(tmp_path / "plain.jpg")
        img.file_format = 'JPEG'
        img.save()
        jpeg = (tmp_path / "plain.jpg").read_bytes()
        paths = []
        for k, (model, focal) in enumerate([("Body A", 24.0), ("Body A", 24.0), ("Body B", 35.0),
                                            ("Body A", 50.0)]):
            p = tmp_path / f"IMG_{k}.jpg"
            p.write_bytes(jpeg[:2] + exif_segment(model=model, focal=focal, fpxres_cm=100.0) + jpeg[2:])
            paths.append(str(p))
        crp = bpy.context.scene.crp
        added, cams, skipped = operators.add_photos(crp, paths)
        assert added == ["IMG_0", "IMG_1", "IMG_2", "IMG_3"] and not skipped
        assert len(crp.cameras) == 3
        assert crp.photos["IMG_0"].camera == crp.photos["IMG_1"].camera != crp.photos["IMG_2"].camera
        assert crp.photos["IMG_3"].camera not in (crp.photos["IMG_0"].camera, crp.photos["IMG_2"].camera)
        cam = crp.cameras[crp.photos["IMG_2"].camera]
        assert (cam.width_px, cam.height_px) == (64, 48) and cam.c == pytest.approx(35.0)
        assert cam.pixel_mm == pytest.approx(10.0 / 100.0) and cam.model == "Body B"
        assert cam.auto_estimate and not cam.est_c  # nothing estimated before three photos carry it
        # importing the same files again adds nothing
        added, cams, skipped = operators.add_photos(crp, paths[:1])
        assert not added and len(skipped) == 1 and len(crp.photos) == 4
        # a file Blender cannot read is reported by name
        bad = tmp_path / "broken.jpg"
        bad.write_bytes(b"\xff\xd8garbage")
        added, cams, skipped = operators.add_photos(crp, [str(bad)])
        assert not added and "broken.jpg" in skipped[0]
    finally:
        addon.unregister()
