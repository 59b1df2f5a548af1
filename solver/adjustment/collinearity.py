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

from ..project import PARAM_NAMES
from ..sensor import camera as cm


def residuals(xy_mm: np.ndarray, params: np.ndarray, R: np.ndarray, X0: np.ndarray,
              X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Residuals v (n, 2) in mm and the camera-frame coordinates uvw (n, 3).

    xy_mm: measured image coordinates (n, 2) (image frame, mm)
    params: camera parameters per mark (n, 10) (PARAM_NAMES order)
    R: (n, 3, 3), X0: (n, 3) exterior orientation of each mark's photo
    X: (n, 3) the mark's object point
    """
    uvw = np.einsum("nij,nj->ni", R, X - X0)
    c = params[:, cm.C]
    xb = xy_mm[:, 0] - params[:, cm.X0]
    yb = xy_mm[:, 1] - params[:, cm.Y0]
    dx, dy = cm.correction(xb, yb, params)
    with np.errstate(divide="ignore", invalid="ignore"):
        q = c / uvw[:, 2]
        v = np.stack([xb + dx + q * uvw[:, 0], yb + dy + q * uvw[:, 1]], axis=-1)
    return v, uvw


def jacobians(xy_mm: np.ndarray, params: np.ndarray, R: np.ndarray, X0: np.ndarray, X: np.ndarray,
              known: tuple[np.ndarray, np.ndarray] | None = None):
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
    c = params[:, cm.C]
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
    xb = xy_mm[:, 0] - params[:, cm.X0]
    yb = xy_mm[:, 1] - params[:, cm.Y0]
    J_cam = np.empty((n, 2, len(PARAM_NAMES)))
    J_cam[:, 0, cm.C] = uw
    J_cam[:, 1, cm.C] = vw
    cm.correction_gradient(xb, yb, params, out=J_cam[:, :, cm.X0:cm.Y0 + 1], negate=True)
    cm.correction_partials(xb, yb, out=J_cam[:, :, cm.K1:])
    return v, uvw, J_photo, J_point, J_cam


def residuals_px(v_mm: np.ndarray, pixel_mm) -> np.ndarray:
    """Residuals in the pixel frame (x right, y down): measured minus computed."""
    out = v_mm / np.asarray(pixel_mm)[..., None]
    out[:, 1] = -out[:, 1]
    return out
