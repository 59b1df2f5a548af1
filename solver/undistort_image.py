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


def _interpolate_grid(grid: np.ndarray, step: int, width: int, r0: int, r1: int) -> np.ndarray:
    """Bilinear interpolation of the coarse map at the pixel centres of rows r0..r1."""
    fu = np.arange(width) / step
    fv = np.arange(r0, r1) / step
    iu = np.minimum(fu.astype(np.intp), grid.shape[1] - 2) if grid.shape[1] > 1 else np.zeros(width, np.intp)
    iv = np.minimum(fv.astype(np.intp), grid.shape[0] - 2) if grid.shape[0] > 1 else np.zeros(r1 - r0, np.intp)
    tu = (fu - iu)[None, :, None]
    tv = (fv - iv)[:, None, None]
    iu1 = np.minimum(iu + 1, grid.shape[1] - 1)
    iv1 = np.minimum(iv + 1, grid.shape[0] - 1)
    a = grid[iv][:, iu]
    b = grid[iv][:, iu1]
    c = grid[iv1][:, iu]
    d = grid[iv1][:, iu1]
    return (a * (1 - tu) + b * tu) * (1 - tv) + (c * (1 - tu) + d * tu) * tv


def sample_bilinear(image: np.ndarray, xy_px: np.ndarray, fill=0.0) -> np.ndarray:
    """Bilinear samples of ``image`` at pixel-frame positions xy_px (..., 2);
    positions outside the image get ``fill``."""
    img = np.asarray(image)
    h, w = img.shape[:2]
    x = xy_px[..., 0] - 0.5  # to pixel-centre indices
    y = xy_px[..., 1] - 0.5
    inside = (x > -0.5) & (x < w - 0.5) & (y > -0.5) & (y < h - 0.5)
    x = np.clip(x, 0, w - 1)
    y = np.clip(y, 0, h - 1)
    x0 = np.minimum(np.floor(x).astype(np.intp), w - 2) if w > 1 else np.zeros(x.shape, np.intp)
    y0 = np.minimum(np.floor(y).astype(np.intp), h - 2) if h > 1 else np.zeros(y.shape, np.intp)
    x1 = np.minimum(x0 + 1, w - 1)
    y1 = np.minimum(y0 + 1, h - 1)
    fx = (x - x0).astype(np.float32)
    fy = (y - y0).astype(np.float32)
    if img.ndim == 3:
        fx, fy = fx[..., None], fy[..., None]
        inside = inside[..., None]
    a = img[y0, x0].astype(np.float32)
    b = img[y0, x1].astype(np.float32)
    c = img[y1, x0].astype(np.float32)
    d = img[y1, x1].astype(np.float32)
    top = a + (b - a) * fx
    bottom = c + (d - c) * fx
    out = top + (bottom - top) * fy
    return np.where(inside, out, np.float32(fill))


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
    grid = _grid_positions(cam, p, step) if step > 1 else None
    for r0 in range(0, cam.height_px, block_rows):
        r1 = min(cam.height_px, r0 + block_rows)
        pos = source_positions(cam, p, slice(r0, r1)) if grid is None else \
            _interpolate_grid(grid, step, cam.width_px, r0, r1)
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
