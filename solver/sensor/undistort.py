"""Resampling a photo into its ideal (pinhole) image: the undistorted photo.

The undistorted image has the size and pixel pitch of the photo and the same
principal point (x0, y0); a pixel at image coordinates x (mm, from the image
centre, y up) shows what the photo shows at ``distort(x - (x0, y0))``, i.e.
the ideal image of a pinhole camera with principal distance c.  The affinity
and shear terms (b1, b2) are part of the correction, so the undistorted image
has square pixels.

Images are numpy arrays of shape (height, width[, channels]) with row 0 at the
top (the pixel frame of project.py).  Pure numpy, vectorised; rows are
processed in blocks so that a 24-megapixel photo needs little extra memory.
"""
from __future__ import annotations

import numpy as np

from . import camera as cm
from ..project import Camera

#: parameters that change the image geometry (c only scales the ideal image by
#: itself, it does not move pixels: the undistorted image keeps the pitch)
_DISTORTION = slice(3, 10)

#: pixels resampled at a time by undistort_image (measured: 1e5..2e5 is fastest,
#: 2 MP and 24 MP alike; benchmarks/bench_undistort.py)
_BLOCK_PIXELS = 1 << 17

#: largest error (px) of the interpolated distortion map against the exact one;
#: undistort_image halves its grid step until the estimated error is half of it
MAP_TOLERANCE_PX = 0.005


def has_distortion(params) -> bool:
    p = np.asarray(params, float)
    return bool(np.any(p[_DISTORTION] != 0.0))


def source_positions(cam: Camera, params, rows: slice | None = None) -> np.ndarray:
    """For every pixel centre of the undistorted image (rows ``rows``), the
    position (x_px, y_px) on the photo it samples: shape (nrows, width, 2)."""
    p = np.asarray(params, float)
    r0, r1 = (0, cam.height_px) if rows is None else (rows.start, rows.stop)
    u = np.arange(cam.width_px) + 0.5
    v = np.arange(r0, r1) + 0.5
    uu, vv = np.meshgrid(u, v)
    xy_mm = cm.pixel_to_image(np.stack([uu, vv], -1), cam)
    ideal = xy_mm - p[[cm.X0, cm.Y0]]
    measured = cm.distort(ideal, p)
    return cm.image_to_pixel(measured, cam)


def _grid_positions(cam: Camera, params, step: int):
    """Exact source positions on a coarse grid of pixel centres every ``step`` px
    (covering the whole image): ((ny, nx, 2) positions, node count)."""
    nx = int(np.ceil((cam.width_px - 1) / step)) + 1
    ny = int(np.ceil((cam.height_px - 1) / step)) + 1
    u = 0.5 + step * np.arange(nx)
    v = 0.5 + step * np.arange(ny)
    uu, vv = np.meshgrid(u, v)
    p = np.asarray(params, float)
    ideal = cm.pixel_to_image(np.stack([uu, vv], -1), cam) - p[[cm.X0, cm.Y0]]
    return cm.image_to_pixel(cm.distort(ideal, p), cam)


def _grid_columns(grid: np.ndarray, step: int, width: int) -> np.ndarray:
    """The coarse map interpolated along every grid row to all pixel columns: (ny, width, 2)."""
    fu = np.arange(width) / step
    iu = np.minimum(fu.astype(np.intp), max(grid.shape[1] - 2, 0))
    tu = (fu - iu).astype(grid.dtype)[None, :, None]
    return grid[:, iu] * (1 - tu) + grid[:, np.minimum(iu + 1, grid.shape[1] - 1)] * tu


def _grid_rows(cols: np.ndarray, step: int, r0: int, r1: int) -> np.ndarray:
    """Then between grid rows, for the pixel rows r0..r1: (r1 - r0, width, 2)."""
    fv = np.arange(r0, r1) / step
    iv = np.minimum(fv.astype(np.intp), max(cols.shape[0] - 2, 0))
    tv = (fv - iv).astype(cols.dtype)[:, None, None]
    return cols[iv] * (1 - tv) + cols[np.minimum(iv + 1, cols.shape[0] - 1)] * tv


def _interpolate_grid(grid: np.ndarray, step: int, width: int, r0: int, r1: int) -> np.ndarray:
    """Bilinear interpolation of the coarse map at the pixel centres of rows r0..r1."""
    return _grid_rows(_grid_columns(grid, step, width), step, r0, r1)


def _pixel_centres(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    uu, vv = np.meshgrid(u, v)
    return np.stack([uu, vv], -1)


def _interpolation_error(grid: np.ndarray) -> float:
    """Estimated largest error (px) of bilinear interpolation between the nodes of
    a map grid (ny, nx, 2): h^2/8 |f''| per axis, from second differences of the nodes."""
    e = 0.0
    for axis in (0, 1):
        if grid.shape[axis] >= 3:
            e += float(np.max(np.abs(np.diff(grid, 2, axis=axis)))) / 8
    return e


class _DisplacementMap:
    """The distortion map as displacements (source position - pixel centre, px,
    float32: small numbers, so single precision keeps them to ~1e-5 px), exact
    on a grid every ``step`` px and bilinear in between (step 1 = exact everywhere).
    Stored planar, (2, rows, width): dx and dy each contiguous."""

    def __init__(self, cam: Camera, params, step: int):
        self.cam, self.params, self.step = cam, np.asarray(params, float), int(step)
        grid = None
        while self.step > 1:  # a finer grid where the lens bends the map too much for this one
            grid = _grid_positions(cam, self.params, self.step)
            if _interpolation_error(grid) <= MAP_TOLERANCE_PX / 2:
                break
            self.step //= 2
        if self.step > 1:
            ny, nx = grid.shape[:2]
            nodes = _pixel_centres(0.5 + self.step * np.arange(nx), 0.5 + self.step * np.arange(ny))
            cols = _grid_columns((grid - nodes).astype(np.float32), self.step, cam.width_px)
            self.cols = np.ascontiguousarray(np.moveaxis(cols, -1, 0))  # (2, ny, width)
            # the difference to the next grid row (0 after the last one)
            self.dcols = np.zeros_like(self.cols)
            self.dcols[:, :-1] = np.diff(self.cols, axis=1)

    def rows(self, r0: int, r1: int) -> np.ndarray:
        """Displacements (dx, dy) at the pixel centres of rows r0..r1: (2, r1 - r0, width) float32."""
        if self.step <= 1:
            exact = source_positions(self.cam, self.params, slice(r0, r1))
            centres = _pixel_centres(np.arange(self.cam.width_px) + 0.5, np.arange(r0, r1) + 0.5)
            return np.ascontiguousarray(np.moveaxis((exact - centres).astype(np.float32), -1, 0))
        fv = np.arange(r0, r1) / self.step
        iv = np.minimum(fv.astype(np.intp), max(self.cols.shape[1] - 2, 0))
        tv = (fv - iv).astype(np.float32)[None, :, None]
        d = np.take(self.cols, iv, axis=1)
        t = np.take(self.dcols, iv, axis=1)
        t *= tv
        d += t
        return d


def _map_rows(cam: Camera, params, r0: int, r1: int, step: int = 8) -> np.ndarray:
    """The source positions (x_px, y_px) that :func:`undistort_image` samples for
    rows r0..r1, (r1 - r0, width, 2): the interpolated map, compare :func:`source_positions`."""
    d = np.moveaxis(_DisplacementMap(cam, params, step).rows(r0, r1), 0, -1)
    return d + _pixel_centres(np.arange(cam.width_px) + 0.5, np.arange(r0, r1) + 0.5)


def _clamp(i0: np.ndarray, frac: np.ndarray, n: int):
    """Clamp cell indices and weights to the image like :func:`sample_bilinear`
    (in place); return where the position i0 + frac is outside it."""
    outside = (i0 < -1) | ((i0 == -1) & (frac <= 0.5)) | (i0 > n - 1) | ((i0 == n - 1) & (frac >= 0.5))
    lo = i0 < 0
    i0[lo] = 0
    frac[lo] = 0.0
    hi = i0 > n - 2
    i0[hi] = max(n - 2, 0)
    frac[hi] = 1.0 if n > 1 else 0.0
    return outside


def _axis_indices(d: np.ndarray, base: np.ndarray, n: int, axis: int):
    """Bilinear cell index and weight along one image axis for the source
    pixel-centre coordinates ``base + d`` (base: integers, d: float32
    displacements, (rows, width)), clamped to the image; and the pixels outside it
    as (line indices along ``axis``, mask over those lines).  Only the lines
    (columns for x, rows for y) that reach the border are checked."""
    fl = np.floor(d)
    frac = np.subtract(d, fl, out=d)
    i0 = fl.astype(np.intp)
    i0 += base
    other = 1 - axis
    sel = np.flatnonzero((i0.min(axis=other) < 0) | (i0.max(axis=other) > n - 2))
    if not sel.size:
        return i0, frac, (sel, None)
    sub_i, sub_f = np.take(i0, sel, axis=axis), np.take(frac, sel, axis=axis)
    outside = _clamp(sub_i, sub_f, n)
    if axis == 1:
        i0[:, sel], frac[:, sel] = sub_i, sub_f
    else:
        i0[sel], frac[sel] = sub_i, sub_f
    return i0, frac, (sel, outside)


def _sample_displaced(flat: np.ndarray, h: int, w: int, d: np.ndarray, r0: int, fill, out: np.ndarray):
    """Bilinear samples of the image ``flat`` (h*w, C) at the pixel centres of
    rows r0.. displaced by d (2, n, w) into ``out`` (n*w, C) float32; indices and
    weights computed once for all channels, arithmetic on contiguous arrays."""
    n = d.shape[1]
    ch = flat.shape[1]
    x0, fx, (selx, outx) = _axis_indices(d[0], np.arange(w)[None, :], w, 1)
    y0, fy, (sely, outy) = _axis_indices(d[1], np.arange(r0, r0 + n)[:, None], h, 0)
    i = y0
    i *= w
    i += x0
    i = i.ravel()
    if ch > 1:  # weights per sample, so that every operation below is one flat loop
        fx = np.repeat(fx.ravel(), ch).reshape(-1, ch)
        fy = np.repeat(fy.ravel(), ch).reshape(-1, ch)
    else:
        fx = fx.reshape(-1, 1)
        fy = fy.reshape(-1, 1)
    dx = 1 if w > 1 else 0
    dy = w if h > 1 else 0
    f32 = np.float32
    top = np.take(flat, i, axis=0).astype(f32, copy=False)
    t = np.subtract(np.take(flat[dx:], i, axis=0), top, dtype=f32)
    t *= fx
    top += t
    bottom = np.take(flat[dy:], i, axis=0).astype(f32, copy=False)
    np.subtract(np.take(flat[dy + dx:], i, axis=0), bottom, out=t, dtype=f32)
    t *= fx
    bottom += t
    np.subtract(bottom, top, out=t)
    t *= fy
    np.add(top, t, out=out)
    out3 = out.reshape(n, w, ch)
    if outx is not None and outx.any():
        r, c = np.nonzero(outx)
        out3[r, selx[c]] = fill
    if outy is not None and outy.any():
        r, c = np.nonzero(outy)
        out3[sely[r], c] = fill


def sample_bilinear(image: np.ndarray, xy_px: np.ndarray, fill=0.0) -> np.ndarray:
    """Bilinear samples of ``image`` at pixel-frame positions xy_px (..., 2);
    positions outside the image get ``fill``."""
    img = np.asarray(image)
    h, w = img.shape[:2]
    flat = img.reshape(h * w, -1)
    shape = xy_px.shape[:-1]
    x = xy_px[..., 0].ravel() - 0.5  # to pixel-centre indices
    y = xy_px[..., 1].ravel() - 0.5
    inside = (x > -0.5) & (x < w - 0.5) & (y > -0.5) & (y < h - 0.5)
    np.clip(x, 0, w - 1, out=x)
    np.clip(y, 0, h - 1, out=y)
    x0 = np.minimum(x.astype(np.intp), max(w - 2, 0))
    y0 = np.minimum(y.astype(np.intp), max(h - 2, 0))
    fx = (x - x0).astype(np.float32)[:, None]
    fy = (y - y0).astype(np.float32)[:, None]
    dx = 1 if w > 1 else 0
    dy = w if h > 1 else 0
    i = y0 * w + x0
    a = np.take(flat, i, axis=0).astype(np.float32)
    top = a + (np.take(flat, i + dx, axis=0) - a) * fx
    c = np.take(flat, i + dy, axis=0).astype(np.float32)
    bottom = c + (np.take(flat, i + dy + dx, axis=0) - c) * fx
    out = top + (bottom - top) * fy
    out[~inside] = fill
    return out.reshape(shape + img.shape[2:])


def undistort_image(image: np.ndarray, cam: Camera, params=None, *, block_rows: int | None = None,
                    fill=0.0, step: int = 8) -> np.ndarray:
    """The photo resampled into its ideal image (same shape, float32).

    step: the distortion map is computed exactly every ``step`` pixels and
    interpolated bilinearly in between (the map is smooth: the interpolation
    error is far below a hundredth of a pixel for lens distortion); where the
    lens bends the map more (a strong distortion on few pixels), the step is
    halved until the estimated error is below MAP_TOLERANCE_PX / 2; 1 = exact
    at every pixel.  The map is kept as float32 displacements and the photo is
    sampled in float32, all channels at once, ``block_rows`` rows at a time
    (default: blocks of about 2**17 pixels, which stay in the processor's cache);
    a uint8 photo is never copied to floating point whole."""
    img = np.asarray(image)
    if img.shape[0] != cam.height_px or img.shape[1] != cam.width_px:
        raise ValueError(f"image is {img.shape[1]} x {img.shape[0]} px but camera {cam.id!r} is "
                         f"{cam.width_px} x {cam.height_px} px")
    p = cam.params if params is None else np.asarray(params, float)
    h, w = img.shape[:2]
    flat = np.ascontiguousarray(img).reshape(h * w, -1)
    out = np.empty(img.shape, np.float32)
    out_flat = out.reshape(h * w, -1)
    dmap = _DisplacementMap(cam, p, step)
    block_rows = max(1, _BLOCK_PIXELS // max(w, 1) if block_rows is None else int(block_rows))
    for r0 in range(0, h, block_rows):
        r1 = min(h, r0 + block_rows)
        _sample_displaced(flat, h, w, dmap.rows(r0, r1), r0, fill, out_flat[r0 * w:r1 * w])
    return out


def undistort_points_px(xy_px: np.ndarray, cam: Camera, params=None) -> np.ndarray:
    """Where measured marks (pixels on the photo) lie on the undistorted photo."""
    p = cam.params if params is None else np.asarray(params, float)
    ideal = cm.undistort(cm.pixel_to_image(xy_px, cam), p)
    return cm.image_to_pixel(ideal + p[[cm.X0, cm.Y0]], cam)


def distort_points_px(xy_px: np.ndarray, cam: Camera, params=None) -> np.ndarray:
    """Inverse of :func:`undistort_points_px`."""
    p = cam.params if params is None else np.asarray(params, float)
    ideal = cm.pixel_to_image(xy_px, cam) - p[[cm.X0, cm.Y0]]
    return cm.image_to_pixel(cm.distort(ideal, p), cam)
