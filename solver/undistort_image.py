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
from .project import Camera

#: parameters that change the image geometry (c only scales the ideal image by
#: itself, it does not move pixels: the undistorted image keeps the pitch)
_DISTORTION = slice(3, 10)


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
    tu = (fu - iu)[None, :, None]
    return grid[:, iu] * (1 - tu) + grid[:, np.minimum(iu + 1, grid.shape[1] - 1)] * tu


def _grid_rows(cols: np.ndarray, step: int, r0: int, r1: int) -> np.ndarray:
    """Then between grid rows, for the pixel rows r0..r1: (r1 - r0, width, 2)."""
    fv = np.arange(r0, r1) / step
    iv = np.minimum(fv.astype(np.intp), max(cols.shape[0] - 2, 0))
    tv = (fv - iv)[:, None, None]
    return cols[iv] * (1 - tv) + cols[np.minimum(iv + 1, cols.shape[0] - 1)] * tv


def _interpolate_grid(grid: np.ndarray, step: int, width: int, r0: int, r1: int) -> np.ndarray:
    """Bilinear interpolation of the coarse map at the pixel centres of rows r0..r1."""
    return _grid_rows(_grid_columns(grid, step, width), step, r0, r1)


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
    a = flat[i].astype(np.float32)
    top = a + (flat[i + dx] - a) * fx
    c = flat[i + dy].astype(np.float32)
    bottom = c + (flat[i + dy + dx] - c) * fx
    out = top + (bottom - top) * fy
    out[~inside] = fill
    return out.reshape(shape + img.shape[2:])


def undistort_image(image: np.ndarray, cam: Camera, params=None, *, block_rows: int = 256,
                    fill=0.0, step: int = 8) -> np.ndarray:
    """The photo resampled into its ideal image (same shape, float32).

    step: the distortion map is computed exactly every ``step`` pixels and
    interpolated bilinearly in between (the map is smooth: the interpolation
    error is far below a hundredth of a pixel for lens distortion); 1 = exact
    at every pixel."""
    img = np.asarray(image)
    if img.shape[0] != cam.height_px or img.shape[1] != cam.width_px:
        raise ValueError(f"image is {img.shape[1]} x {img.shape[0]} px but camera {cam.id!r} is "
                         f"{cam.width_px} x {cam.height_px} px")
    p = cam.params if params is None else np.asarray(params, float)
    out = np.empty(img.shape, np.float32)
    cols = _grid_columns(_grid_positions(cam, p, step), step, cam.width_px) if step > 1 else None
    for r0 in range(0, cam.height_px, block_rows):
        r1 = min(cam.height_px, r0 + block_rows)
        pos = source_positions(cam, p, slice(r0, r1)) if cols is None else _grid_rows(cols, step, r0, r1)
        out[r0:r1] = sample_bilinear(img, pos, fill)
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
