"""Residuals of the collinearity condition and their analytic Jacobians.

The observation equation is the correction form of project-tables.md:

    xb + dx(xb, yb) = -c u / w,     yb + dy(xb, yb) = -c v / w,
    xb = x - x0, yb = y - y0,       (u, v, w) = R (X - X0)

with the correction (dx, dy) evaluated at the MEASURED reduced coordinates.
The residual of a mark is formed in the image plane of the measured point,

    v = (xb + dx + c u/w,  yb + dy + c v/w)      [mm, image frame, y up]

i.e. "measured point corrected for distortion" minus "projected ideal point".
This is the residual DBAT minimises for its backward (photogrammetric) lens
model (res_euler_brown_3: pinhole(X) - brown_dist(measured)), and with it the
camcal project reproduces DBAT's sigma0 (tests/test_bundle.py).  Divided by
the pixel pitch it is reported in pixels; in the pixel frame (y down) its
y component changes sign, so ``residual_px`` is measured minus computed.

Parameters of the linearisation (the ones the adjustment solves for):

* photo: a rotation increment ``d`` (R <- exp([d]x) R, so d(uvw)/dd = -[uvw]x)
  and the projection centre X0 (d(uvw)/dX0 = -R);
* point: X (d(uvw)/dX = R);
* camera: the ten parameters c x0 y0 k1 k2 k3 p1 p2 b1 b2 of PARAM_NAMES.

Everything is vectorised over marks: the caller gathers per-mark arrays.
"""
from __future__ import annotations

import numpy as np

from . import camera as cm


def residuals(xy_mm, params, R, X0, X):
    """Residuals v (n, 2) in mm and the camera-frame coordinates uvw (n, 3).

    xy_mm: measured image coordinates (n, 2) (image frame, mm)
    params: camera parameters per mark (n, 10)
    R: (n, 3, 3), X0: (n, 3) exterior orientation of each mark's photo
    X: (n, 3) the mark's object point
    """
    uvw = np.einsum("nij,nj->ni", R, X - X0)
    c = params[:, 0]
    xb = xy_mm[:, 0] - params[:, 1]
    yb = xy_mm[:, 1] - params[:, 2]
    dx, dy = _correction_rows(xb, yb, params)
    with np.errstate(divide="ignore", invalid="ignore"):
        q = c / uvw[:, 2]
        v = np.stack([xb + dx + q * uvw[:, 0], yb + dy + q * uvw[:, 1]], axis=-1)
    return v, uvw


def _correction_rows(xb, yb, p):
    """The correction (dx, dy) with parameters per row p (n, 10)."""
    r2 = xb * xb + yb * yb
    radial = r2 * (p[:, 3] + r2 * (p[:, 4] + r2 * p[:, 5]))
    p1, p2, b1, b2 = p[:, 6], p[:, 7], p[:, 8], p[:, 9]
    dx = xb * radial + p1 * (r2 + 2 * xb * xb) + 2 * p2 * xb * yb + b1 * xb + b2 * yb
    dy = yb * radial + 2 * p1 * xb * yb + p2 * (r2 + 2 * yb * yb)
    return dx, dy


def _gradient_rows(xb, yb, p):
    """d(xb + dx, yb + dy)/d(xb, yb) with parameters per row: (n, 2, 2)."""
    r2 = xb * xb + yb * yb
    k1, k2, k3, p1, p2, b1, b2 = (p[:, i] for i in range(3, 10))
    radial = r2 * (k1 + r2 * (k2 + r2 * k3))
    dradial = 2 * (k1 + r2 * (2 * k2 + 3 * r2 * k3))
    g = np.empty(xb.shape + (2, 2))
    g[:, 0, 0] = 1 + radial + xb * xb * dradial + 6 * p1 * xb + 2 * p2 * yb + b1
    g[:, 0, 1] = xb * yb * dradial + 2 * p1 * yb + 2 * p2 * xb + b2
    g[:, 1, 0] = xb * yb * dradial + 2 * p1 * yb + 2 * p2 * xb
    g[:, 1, 1] = 1 + radial + yb * yb * dradial + 2 * p1 * xb + 6 * p2 * yb
    return g


def jacobians(xy_mm, params, R, X0, X):
    """Residuals and their Jacobians.

    Returns ``v (n,2)``, ``uvw (n,3)``, ``J_photo (n,2,6)`` (rotation increment,
    then centre), ``J_point (n,2,3)`` and ``J_camera (n,2,10)`` (PARAM_NAMES order).
    """
    v, uvw = residuals(xy_mm, params, R, X0, X)
    n = v.shape[0]
    c = params[:, 0]
    u, vv, w = uvw[:, 0], uvw[:, 1], uvw[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        iw = 1.0 / w
    # dv/duvw (n, 2, 3)
    D = np.zeros((n, 2, 3))
    D[:, 0, 0] = c * iw
    D[:, 1, 1] = c * iw
    D[:, 0, 2] = -c * u * iw * iw
    D[:, 1, 2] = -c * vv * iw * iw
    J_point = D @ R  # d/dX
    J_photo = np.empty((n, 2, 6))
    # d(uvw)/dd = -[uvw]x ; D @ (-skew(uvw))
    J_photo[:, :, :3] = -(D @ _skew(uvw))
    J_photo[:, :, 3:] = -J_point
    xb = xy_mm[:, 0] - params[:, 1]
    yb = xy_mm[:, 1] - params[:, 2]
    J_cam = np.empty((n, 2, 10))
    J_cam[:, 0, 0] = u * iw
    J_cam[:, 1, 0] = vv * iw
    G = _gradient_rows(xb, yb, params)
    J_cam[:, :, 1] = -G[:, :, 0]
    J_cam[:, :, 2] = -G[:, :, 1]
    J_cam[:, :, 3:] = cm.correction_partials(xb, yb)
    return v, uvw, J_photo, J_point, J_cam


def _skew(a):
    S = np.zeros(a.shape[:-1] + (3, 3))
    S[..., 0, 1] = -a[..., 2]
    S[..., 0, 2] = a[..., 1]
    S[..., 1, 0] = a[..., 2]
    S[..., 1, 2] = -a[..., 0]
    S[..., 2, 0] = -a[..., 1]
    S[..., 2, 1] = a[..., 0]
    return S


def residuals_px(v_mm, pixel_mm):
    """Residuals in the pixel frame (x right, y down): measured minus computed."""
    out = v_mm / np.asarray(pixel_mm)[..., None]
    out[:, 1] = -out[:, 1]
    return out
