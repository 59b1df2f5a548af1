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

from ..sensor import camera as cm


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


def _gradient_rows(xb, yb, p, out=None, sign=1.0):
    """d(xb + dx, yb + dy)/d(xb, yb) with parameters per row: (n, 2, 2)
    (times ``sign``, into ``out`` if given)."""
    r2 = xb * xb + yb * yb
    k1, k2, k3, p1, p2, b1, b2 = (p[:, i] for i in range(3, 10))
    radial = r2 * (k1 + r2 * (k2 + r2 * k3))
    dradial = 2 * (k1 + r2 * (2 * k2 + 3 * r2 * k3))
    g = np.empty(xb.shape + (2, 2)) if out is None else out
    one = 1 + radial
    cross = xb * yb * dradial + 2 * p1 * yb + 2 * p2 * xb
    g[:, 0, 0] = one + xb * xb * dradial + 6 * p1 * xb + 2 * p2 * yb + b1
    g[:, 0, 1] = cross + b2
    g[:, 1, 0] = cross
    g[:, 1, 1] = one + yb * yb * dradial + 2 * p1 * xb + 6 * p2 * yb
    if sign != 1.0:
        g *= sign
    return g


def jacobians(xy_mm, params, R, X0, X, known=None):
    """Residuals and their Jacobians.

    Returns ``v (n,2)``, ``uvw (n,3)``, ``J_photo (n,2,6)`` (rotation increment,
    then centre), ``J_point (n,2,3)`` and ``J_camera (n,2,10)`` (PARAM_NAMES order).

    With q = c/w, the image coordinates' partials d(v)/d(uvw) are the rows
    q (1, 0, -u/w) and q (0, 1, -v/w); times R they give d/dX (= -d/dX0), and
    with d(uvw)/dd = -[uvw]x the rotation partials are
    q (-uv/w, w + u^2/w, -v) and q (-(w + v^2/w), uv/w, u).
    ``known``: (v, uvw) of these arguments if already computed.
    """
    v, uvw = residuals(xy_mm, params, R, X0, X) if known is None else known
    n = v.shape[0]
    c = params[:, 0]
    u, vv, w = uvw[:, 0], uvw[:, 1], uvw[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        iw = 1.0 / w
    q = c * iw
    uw, vw = u * iw, vv * iw
    J_point = np.empty((n, 2, 3))
    J_point[:, 0] = q[:, None] * (R[:, 0] - uw[:, None] * R[:, 2])
    J_point[:, 1] = q[:, None] * (R[:, 1] - vw[:, None] * R[:, 2])
    J_photo = np.empty((n, 2, 6))
    J_photo[:, 0, 0] = -q * u * vw
    J_photo[:, 0, 1] = q * (w + u * uw)
    J_photo[:, 0, 2] = -q * vv
    J_photo[:, 1, 0] = -q * (w + vv * vw)
    J_photo[:, 1, 1] = q * u * vw
    J_photo[:, 1, 2] = q * u
    np.negative(J_point, out=J_photo[:, :, 3:])
    xb = xy_mm[:, 0] - params[:, 1]
    yb = xy_mm[:, 1] - params[:, 2]
    J_cam = np.empty((n, 2, 10))
    J_cam[:, 0, 0] = uw
    J_cam[:, 1, 0] = vw
    _gradient_rows(xb, yb, params, out=J_cam[:, :, 1:3], sign=-1.0)
    cm.correction_partials(xb, yb, out=J_cam[:, :, 3:])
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
