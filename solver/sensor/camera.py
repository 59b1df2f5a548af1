"""The camera model of the project tables (docs: project-tables.md).

Image coordinates (mm, image centre, x right, y up) relative to the principal
point, ``xb = x - x0``, ``yb = y - y0``, ``r2 = xb^2 + yb^2``; the correction

    dx = xb*(k1 r2 + k2 r2^2 + k3 r2^3) + p1 (r2 + 2 xb^2) + 2 p2 xb yb + b1 xb + b2 yb
    dy = yb*(k1 r2 + k2 r2^2 + k3 r2^3) + 2 p1 xb yb + p2 (r2 + 2 yb^2)

turns a measured point into its ideal (pinhole) position ``xb + dx``, and the
collinearity condition is ``xb + dx = -c u/w``, ``yb + dy = -c v/w`` with
``(u, v, w) = R (X - X0)``.  All functions are vectorised over points.
"""
from __future__ import annotations

import numpy as np

from ..project import PARAM_INDEX, Camera

#: Positions of the parameters in a parameter vector (PARAM_NAMES order).
C, X0, Y0 = PARAM_INDEX["c"], PARAM_INDEX["x0"], PARAM_INDEX["y0"]
K1, K2, K3 = PARAM_INDEX["k1"], PARAM_INDEX["k2"], PARAM_INDEX["k3"]
P1, P2 = PARAM_INDEX["p1"], PARAM_INDEX["p2"]
B1, B2 = PARAM_INDEX["b1"], PARAM_INDEX["b2"]


# -- pixel <-> image frame ----------------------------------------------------
def pixel_to_image(xy_px: np.ndarray, cam: Camera) -> np.ndarray:
    return pixel_to_image_arrays(xy_px, cam.width_px, cam.height_px, cam.pixel_mm)


def pixel_to_image_arrays(xy_px: np.ndarray, width_px, height_px, pixel_mm) -> np.ndarray:
    """:func:`pixel_to_image` with the image size and pixel pitch given per point
    (arrays broadcasting against ``xy_px[..., 0]``): marks of several cameras at once."""
    xy_px = np.asarray(xy_px, float)
    x = (xy_px[..., 0] - width_px / 2.0) * pixel_mm
    y = (height_px / 2.0 - xy_px[..., 1]) * pixel_mm
    return np.stack([x, y], axis=-1)


def marks_to_image(cameras, camera_of_mark: np.ndarray, xy_px: np.ndarray):
    """Marks in pixels (n, 2) of the cameras ``cameras[camera_of_mark]`` -> image
    coordinates (n, 2) in mm, and each mark's pixel pitch (n,) in mm."""
    pitch = np.array([c.pixel_mm for c in cameras], float)[camera_of_mark]
    w = np.array([c.width_px for c in cameras], float)[camera_of_mark]
    h = np.array([c.height_px for c in cameras], float)[camera_of_mark]
    return pixel_to_image_arrays(xy_px, w, h, pitch), pitch


#: a mark up to this far (px) outside the image frame still counts as on the photo
IMAGE_BORDER_PX = 1.0


def marks_inside(cameras, camera_of_mark: np.ndarray, xy_px: np.ndarray, border_px: float = IMAGE_BORDER_PX):
    """(n,) bool: the marks (pixels) lie on their photos (within ``border_px``)."""
    w = np.array([c.width_px for c in cameras], float)[camera_of_mark]
    h = np.array([c.height_px for c in cameras], float)[camera_of_mark]
    x, y = xy_px[:, 0], xy_px[:, 1]
    with np.errstate(invalid="ignore"):
        return (x >= -border_px) & (y >= -border_px) & (x <= w + border_px) & (y <= h + border_px)


def image_to_pixel(xy_mm: np.ndarray, cam: Camera) -> np.ndarray:
    xy_mm = np.asarray(xy_mm, float)
    u = xy_mm[..., 0] / cam.pixel_mm + cam.width_px / 2.0
    v = cam.height_px / 2.0 - xy_mm[..., 1] / cam.pixel_mm
    return np.stack([u, v], axis=-1)


# -- distortion ---------------------------------------------------------------
def correction(xb: np.ndarray, yb: np.ndarray, p: np.ndarray):
    """The correction (dx, dy) at reduced coordinates (xb, yb) for parameters p:
    one vector (10,) for all points, or one row per point (n, 10)."""
    r2 = xb * xb + yb * yb
    radial = r2 * (p[..., K1] + r2 * (p[..., K2] + r2 * p[..., K3]))
    p1, p2 = p[..., P1], p[..., P2]
    dx = xb * radial + p1 * (r2 + 2 * xb * xb) + 2 * p2 * xb * yb + p[..., B1] * xb + p[..., B2] * yb
    dy = yb * radial + 2 * p1 * xb * yb + p2 * (r2 + 2 * yb * yb)
    return dx, dy


def correction_partials(xb: np.ndarray, yb: np.ndarray, out=None) -> np.ndarray:
    """d(dx, dy)/d(k1, k2, k3, p1, p2, b1, b2): shape (n, 2, 7), independent of p
    (into ``out`` if given)."""
    r2 = xb * xb + yb * yb
    r4 = r2 * r2
    r6 = r4 * r2
    J = np.empty(np.shape(xb) + (2, 7)) if out is None else out
    J[..., 0, 0] = xb * r2
    J[..., 0, 1] = xb * r4
    J[..., 0, 2] = xb * r6
    J[..., 0, 3] = r2 + 2 * xb * xb
    J[..., 0, 4] = 2 * xb * yb
    J[..., 0, 5] = xb
    J[..., 0, 6] = yb
    J[..., 1, 0] = yb * r2
    J[..., 1, 1] = yb * r4
    J[..., 1, 2] = yb * r6
    J[..., 1, 3] = J[..., 0, 4]
    J[..., 1, 4] = r2 + 2 * yb * yb
    J[..., 1, 5:] = 0.0
    return J


def correction_gradient(xb: np.ndarray, yb: np.ndarray, p: np.ndarray, out=None, negate: bool = False) -> np.ndarray:
    """d(xb + dx, yb + dy)/d(xb, yb): shape (n, 2, 2), p one vector (10,) or one
    row per point (n, 10); into ``out`` if given, negated with ``negate`` (the
    partials of the residual by the principal point)."""
    r2 = xb * xb + yb * yb
    k1, k2, k3, p1, p2 = p[..., K1], p[..., K2], p[..., K3], p[..., P1], p[..., P2]
    radial = r2 * (k1 + r2 * (k2 + r2 * k3))
    dradial = 2 * (k1 + r2 * (2 * k2 + 3 * r2 * k3))  # d(radial)/d(r2) * 2
    g = np.empty(np.shape(xb) + (2, 2)) if out is None else out
    one = 1 + radial
    cross = xb * yb * dradial + 2 * p1 * yb + 2 * p2 * xb
    g[..., 0, 0] = one + xb * xb * dradial + 6 * p1 * xb + 2 * p2 * yb + p[..., B1]
    g[..., 0, 1] = cross + p[..., B2]
    g[..., 1, 0] = cross
    g[..., 1, 1] = one + yb * yb * dradial + 2 * p1 * xb + 6 * p2 * yb
    if negate:
        np.negative(g, out=g)
    return g


def undistort(xy_mm: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Measured image coordinates (mm) -> ideal coordinates relative to the
    principal point (``xb + dx``, ``yb + dy``)."""
    xy_mm = np.asarray(xy_mm, float)
    xb = xy_mm[..., 0] - p[X0]
    yb = xy_mm[..., 1] - p[Y0]
    dx, dy = correction(xb, yb, p)
    return np.stack([xb + dx, yb + dy], axis=-1)


def distort(ideal: np.ndarray, p: np.ndarray, iterations: int = 20) -> np.ndarray:
    """Inverse of :func:`undistort`: ideal coordinates (relative to the principal
    point) -> measured image coordinates (mm), by Newton iteration."""
    ideal = np.asarray(ideal, float)
    shape = ideal.shape
    t = ideal.reshape(-1, 2)
    xb = t[:, 0].copy()
    yb = t[:, 1].copy()
    for _ in range(iterations):
        dx, dy = correction(xb, yb, p)
        fx = xb + dx - t[:, 0]
        fy = yb + dy - t[:, 1]
        g = correction_gradient(xb, yb, p)
        det = g[:, 0, 0] * g[:, 1, 1] - g[:, 0, 1] * g[:, 1, 0]
        sx = (g[:, 1, 1] * fx - g[:, 0, 1] * fy) / det
        sy = (-g[:, 1, 0] * fx + g[:, 0, 0] * fy) / det
        xb -= sx
        yb -= sy
        if np.max(np.abs(sx) + np.abs(sy), initial=0.0) < 1e-12:
            break
    return np.stack([xb + p[X0], yb + p[Y0]], axis=-1).reshape(shape)


# -- collinearity ---------------------------------------------------------------
def camera_coordinates(R: np.ndarray, X0_: np.ndarray, X: np.ndarray) -> np.ndarray:
    """(u, v, w) = R (X - X0) for points X (n,3); R (3,3) or per point (n,3,3)."""
    d = np.asarray(X, float) - X0_
    if R.ndim == 2:
        return d @ R.T
    return np.einsum("nij,nj->ni", R, d)


def project_ideal(R, X0_, X, c) -> np.ndarray:
    """Ideal image coordinates relative to the principal point: ``-c (u, v)/w``."""
    uvw = camera_coordinates(R, X0_, X)
    return -np.asarray(c)[..., None] * uvw[..., :2] / uvw[..., 2:3]


def project_to_pixel(cam: Camera, R, X0_, X, params=None) -> np.ndarray:
    """Where object points X appear, in pixels, on the (distorted) photo."""
    p = cam.params if params is None else params
    ideal = project_ideal(R, X0_, X, p[C])
    return image_to_pixel(distort(ideal, p), cam)


def param_vector(values: dict) -> np.ndarray:
    p = np.zeros(len(PARAM_INDEX))
    for k, v in values.items():
        p[PARAM_INDEX[k]] = v
    return p
