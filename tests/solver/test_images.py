"""Photos outside Blender: the PNG reader undoes every filter exactly (vectorised),
refuses what it cannot read with the file named, bounds its work by the header;
JPEG through Pillow when it is installed (the command line's optional dependency)."""
from __future__ import annotations

import struct
import zlib

import numpy as np
import pytest

from solver.io import images
from solver.project import ProjectError


def _chunk(kind, data):
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)


def encode_png(img: np.ndarray, filters, ctype=None, palette=None) -> bytes:
    """A PNG whose rows use the given filter types (0-4), as an encoder may choose them."""
    a = img if img.ndim == 3 else img[..., None]
    h, w, ch = a.shape
    a = a.astype(np.int32)
    left = np.zeros_like(a)
    left[:, 1:] = a[:, :-1]
    up = np.zeros_like(a)
    up[1:] = a[:-1]
    ul = np.zeros_like(a)
    ul[1:, 1:] = a[:-1, :-1]
    p = left + up - ul
    pa, pb, pc = np.abs(p - left), np.abs(p - up), np.abs(p - ul)
    paeth = np.where((pa <= pb) & (pa <= pc), left, np.where(pb <= pc, up, ul))
    preds = [np.zeros_like(a), left, up, (left + up) >> 1, paeth]
    raw = b"".join(bytes([f]) + ((a[r] - preds[f][r]) & 255).astype(np.uint8).tobytes()
                   for r, f in enumerate(filters))
    ctype = {1: 0, 2: 4, 3: 2, 4: 6}[ch] if ctype is None else ctype
    body = _chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, ctype, 0, 0, 0))
    if palette is not None:
        body += _chunk(b"PLTE", palette.astype(np.uint8).tobytes())
    return b"\x89PNG\r\n\x1a\n" + body + _chunk(b"IDAT", zlib.compress(raw)) + _chunk(b"IEND", b"")


@pytest.mark.parametrize("channels", [1, 2, 3, 4])
@pytest.mark.parametrize("filters", ["none-sub-up", "all five", "paeth"])
def test_every_filter_is_undone_exactly(tmp_path, channels, filters):
    g = np.random.default_rng(channels)
    h, w = 37, 53
    img = g.integers(0, 256, (h, w, channels)).astype(np.uint8)
    img[5:15, 10:30] = 200  # flat areas too, where Paeth picks every branch
    f = {"none-sub-up": g.integers(0, 3, h), "all five": g.integers(0, 5, h), "paeth": np.full(h, 4)}[filters]
    path = tmp_path / "x.png"
    path.write_bytes(encode_png(img, f))
    out = images.read_image(path)
    assert np.array_equal(out, img[..., 0] if channels == 1 else img)


def test_palette_png(tmp_path):
    g = np.random.default_rng(2)
    pal = g.integers(0, 256, (16, 3))
    idx = g.integers(0, 16, (20, 30)).astype(np.uint8)
    (tmp_path / "p.png").write_bytes(encode_png(idx, g.integers(0, 5, 20), ctype=3, palette=pal))
    assert np.array_equal(images.read_image(tmp_path / "p.png"), pal[idx])


def test_write_then_read(tmp_path):
    img = np.random.default_rng(3).integers(0, 256, (40, 60, 3)).astype(np.uint8)
    images.write_png(tmp_path / "w.png", img)
    assert np.array_equal(images.read_image(tmp_path / "w.png"), img)
    assert not list(tmp_path.glob("*.part"))


def test_bad_pngs_are_named_errors(tmp_path):
    img = np.zeros((10, 10, 3), np.uint8)
    good = encode_png(img, [0] * 10)
    (tmp_path / "t.png").write_bytes(good[:45])
    with pytest.raises(ProjectError, match=r"t.png: (truncated PNG data|corrupt PNG data)"):
        images.read_image(tmp_path / "t.png")
    raw = b"".join(b"\x07" + bytes(30) for _ in range(10))
    bad = good[:33] + _chunk(b"IDAT", zlib.compress(raw)) + _chunk(b"IEND", b"")
    (tmp_path / "f.png").write_bytes(bad)
    with pytest.raises(ProjectError, match=r"f.png: bad PNG filter type 7 on row 0"):
        images.read_image(tmp_path / "f.png")
    with pytest.raises(ProjectError, match=r"nothere.png: cannot be read"):
        images.read_image(tmp_path / "nothere.png")


def test_a_decompression_bomb_is_bounded(tmp_path):
    """A header of 10 x 10 px with 100 MB of zeros behind it: refused after reading
    what the header announces, not after inflating it all."""
    import time
    hdr = _chunk(b"IHDR", struct.pack(">IIBBBBB", 10, 10, 8, 2, 0, 0, 0))
    bomb = zlib.compress(bytes(100 * 2 ** 20), 9)
    (tmp_path / "b.png").write_bytes(b"\x89PNG\r\n\x1a\n" + hdr + _chunk(b"IDAT", bomb) + _chunk(b"IEND", b""))
    t0 = time.perf_counter()
    with pytest.raises(ProjectError, match="too much PNG data"):
        images.read_image(tmp_path / "b.png")
    assert time.perf_counter() - t0 < 1.0
    huge = _chunk(b"IHDR", struct.pack(">IIBBBBB", 100000, 100000, 8, 2, 0, 0, 0))
    (tmp_path / "h.png").write_bytes(b"\x89PNG\r\n\x1a\n" + huge + _chunk(b"IEND", b""))
    with pytest.raises(ProjectError, match="larger than"):
        images.read_image(tmp_path / "h.png")


def test_jpeg_without_pillow_says_what_to_install(tmp_path, sample_dir):
    try:
        import PIL  # noqa: F401
        pytest.skip("Pillow is installed: JPEGs are read")
    except ImportError:
        pass
    with pytest.raises(ProjectError, match=r"IMG_01.jpg: reading this image format needs Pillow \(pip install"):
        images.read_image(sample_dir / "photos" / "IMG_01.jpg")


def test_colmap_export_of_the_sample_with_its_photos(tmp_path, sample_dir):
    """With Pillow (the command line's optional reader of JPEGs) the sample's COLMAP
    model with its 12 undistorted photos is written in seconds (measured: 5 s in all,
    the solve 1 s of it, on a loaded 2-core machine)."""
    pytest.importorskip("PIL", reason="Pillow reads the sample's JPEGs outside Blender (pip install pillow)")
    from solver.io.colmap import write_colmap
    from solver.io.tables import read_project
    from solver.pipeline import solve
    r = solve(read_project(sample_dir))
    info = write_colmap(r, tmp_path / "cm")
    assert info["images"] == 12 and not info["skipped"]
    out = images.read_image(tmp_path / "cm" / "images" / "IMG_01.png")
    assert out.shape[:2] == (1200, 1600)
