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


#: columns of the stacked Jacobian of :func:`jacobian_rows`: photo (rotation increment, centre),
#: camera (PARAM_NAMES order), point
PHOTO_COLS, CAMERA_COLS, POINT_COLS = slice(0, 6), slice(6, 6 + len(PARAM_NAMES)), slice(6 + len(PARAM_NAMES), 9 + len(PARAM_NAMES))
N_COLS = 9 + len(PARAM_NAMES)


def jacobian_rows(xy_mm: np.ndarray, params: np.ndarray, R: np.ndarray, X0: np.ndarray, X: np.ndarray,
                  known: tuple[np.ndarray, np.ndarray] | None = None):
    """Residuals v (n, 2), uvw (n, 3) and every partial as a row: J (2, N_COLS, n),
    ``J[k, i]`` the partials of all marks' residual component k by unknown i
    (photo, camera, point: PHOTO_COLS, CAMERA_COLS, POINT_COLS).

    Each of the ~40 partials is one pass over contiguous vectors (in this
    layout, not written with a stride across an (n, 2, N_COLS) array, which
    would stream the whole array through memory once per partial).  With q = c/w,
    the image coordinates' partials d(v)/d(uvw) are the rows q (1, 0, -u/w) and
    q (0, 1, -v/w); times R they give d/dX (= -d/dX0), and with
    d(uvw)/dd = -[uvw]x the rotation partials are q (-uv/w, w + u^2/w, -v) and
    q (-(w + v^2/w), uv/w, u).  ``known``: (v, uvw) of these arguments if
    already computed."""
    v, uvw = residuals(xy_mm, params, R, X0, X) if known is None else known
    n = v.shape[0]
    c = params[:, cm.C]
    u, vv, w = uvw[:, 0], uvw[:, 1], uvw[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        iw = 1.0 / w
    q = c * iw
    uw, vw = u * iw, vv * iw
    J = np.empty((2, N_COLS, n))
    Jm = J.transpose(2, 0, 1)  # (n, 2, N_COLS): a mark's Jacobian (a view)
    qu = q * u
    J[0, 0] = -qu * vw
    J[0, 1] = q * (w + u * uw)
    J[0, 2] = -q * vv
    J[1, 0] = -q * (w + vv * vw)
    J[1, 1] = qu * vw
    J[1, 2] = qu
    Rt = R.reshape(n, 9).T  # (9, n): R[:, i, j] is Rt[3 i + j]
    pt = POINT_COLS.start
    for j in range(3):
        r2 = Rt[6 + j]
        J[0, pt + j] = q * (Rt[j] - uw * r2)
        J[1, pt + j] = q * (Rt[3 + j] - vw * r2)
    np.negative(J[:, pt:pt + 3], out=J[:, 3:6])
    xb = xy_mm[:, 0] - params[:, cm.X0]
    yb = xy_mm[:, 1] - params[:, cm.Y0]
    c0 = CAMERA_COLS.start
    J[0, c0 + cm.C] = uw
    J[1, c0 + cm.C] = vw
    cm.correction_gradient(xb, yb, params, out=Jm[:, :, c0 + cm.X0:c0 + cm.Y0 + 1], negate=True)
    cm.correction_partials(xb, yb, out=Jm[:, :, c0 + cm.K1:CAMERA_COLS.stop])
    return v, uvw, J


def jacobians(xy_mm: np.ndarray, params: np.ndarray, R: np.ndarray, X0: np.ndarray, X: np.ndarray,
              known: tuple[np.ndarray, np.ndarray] | None = None):
    """Residuals and their Jacobians.

    Returns ``v (n,2)``, ``uvw (n,3)``, ``J_photo (n,2,6)`` (rotation increment,
    then centre), ``J_point (n,2,3)`` and ``J_camera (n,2,10)`` (PARAM_NAMES
    order): views of :func:`jacobian_rows`' rows.  ``known``: (v, uvw) of these
    arguments if already computed.
    """
    v, uvw, J = jacobian_rows(xy_mm, params, R, X0, X, known)
    Jm = J.transpose(2, 0, 1)
    return v, uvw, Jm[:, :, PHOTO_COLS], Jm[:, :, POINT_COLS], Jm[:, :, CAMERA_COLS]


def residuals_px(v_mm: np.ndarray, pixel_mm) -> np.ndarray:
    """Residuals in the pixel frame (x right, y down): measured minus computed."""
    out = v_mm / np.asarray(pixel_mm)[..., None]
    out[:, 1] = -out[:, 1]
    return out
