"""Spatial intersection: object points from the rays of two or more oriented
photos, vectorised over all points at once.

A mark gives a ray from the projection centre ``C`` along the unit vector
``u = R^T d / |d|`` (``d = (x/c, y/c, -1)``, the camera looks along -z).  The
point nearest to all its rays in the least-squares sense solves

    sum_k (I - u_k u_k^T) X = sum_k (I - u_k u_k^T) C_k.

The smallest eigenvalue ``lmin`` of the 3 x 3 matrix on the left measures how
well the rays cut: for two rays at an angle t it is ``1 - cos t``; the
*effective angle of intersection* reported here is ``arccos(1 - 2 lmin / n)``
for n rays (the angle itself for two rays).
"""
from __future__ import annotations

import numpy as np


def rays(R: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Unit ray directions in the object frame: R (n,3,3) or (3,3) per mark, d (n,3)."""
    if R.ndim == 2:
        u = d @ R
    else:
        u = np.einsum("nji,nj->ni", R, d)
    # (the norm written out: numpy's norm along a row of 3 loops per row, 10x slower)
    return u / np.sqrt(u[:, 0] * u[:, 0] + u[:, 1] * u[:, 1] + u[:, 2] * u[:, 2])[:, None]


def intersect(point: np.ndarray, centre: np.ndarray, u: np.ndarray, n_points: int, weights=None):
    """Least-squares intersection of rays grouped by point index.

    point: (k,) point index of each ray; centre (k,3); u (k,3) unit directions.
    Returns (xyz (n_points,3), n_rays (n_points,), angle (n_points,) radians),
    nan where a point has fewer than two rays or the rays are parallel."""
    point = np.asarray(point)
    w = np.ones(len(point)) if weights is None else np.asarray(weights, float)
    # A = sum w (I - u u^T) = (sum w) I - sum w u u^T (symmetric: six sums), b = sum w (C - u (u.C))
    # per ray the eleven terms (rows: w, w > 0, the six of w u u^T, the three of b),
    # each summed per point by one bincount
    ux, uy, uz = u[:, 0], u[:, 1], u[:, 2]
    uc = ux * centre[:, 0] + uy * centre[:, 1] + uz * centre[:, 2]
    wx, wy, wz = w * ux, w * uy, w * uz
    terms = (w, w > 0, wx * ux, wy * uy, wz * uz, wx * uy, wx * uz, wy * uz,
             w * centre[:, 0] - wx * uc, w * centre[:, 1] - wy * uc, w * centre[:, 2] - wz * uc)
    sums = np.empty((11, n_points))
    for i, t in enumerate(terms):
        sums[i] = np.bincount(point, t, minlength=n_points)
    n = np.rint(sums[1]).astype(np.int64)
    xyz = np.full((n_points, 3), np.nan)
    angle = np.zeros(n_points)
    ok = n >= 2
    if ok.any():
        s_ = sums[:, ok]
        ws = s_[0]
        a00, a11, a22 = ws - s_[2], ws - s_[3], ws - s_[4]
        a01, a02, a12 = -s_[5], -s_[6], -s_[7]
        lmin = smallest_eigenvalue(a00, a11, a22, a01, a02, a12) / np.maximum(ws, 1e-300)
        angle[ok] = np.arccos(np.clip(1 - 2 * lmin, -1, 1))
        good = lmin > 1e-10
        if good.any():
            xyz[np.flatnonzero(ok)[good]] = solve_symmetric(a00[good], a11[good], a22[good], a01[good], a02[good],
                                                            a12[good], s_[8:11, good].T)
    return xyz, n, angle


def smallest_eigenvalue(a00, a11, a22, a01, a02, a12) -> np.ndarray:
    """The smallest eigenvalue of symmetric 3 x 3 matrices given by their six
    elements (arrays), in closed form (the trigonometric solution of the
    characteristic cubic; Smith 1961)."""
    q = (a00 + a11 + a22) / 3
    p1 = a01 * a01 + a02 * a02 + a12 * a12
    b00, b11, b22 = a00 - q, a11 - q, a22 - q
    p = np.sqrt((b00 * b00 + b11 * b11 + b22 * b22 + 2 * p1) / 6)
    ps = np.where(p > 0, p, 1.0)
    det = (b00 * (b11 * b22 - a12 * a12) - a01 * (a01 * b22 - a12 * a02) + a02 * (a01 * a12 - b11 * a02))
    r = np.clip(det / (2 * ps ** 3), -1.0, 1.0)
    phi = np.arccos(r) / 3
    return np.where(p > 0, q + 2 * p * np.cos(phi + 2 * np.pi / 3), q)


def solve_symmetric(a00, a11, a22, a01, a02, a12, b: np.ndarray) -> np.ndarray:
    """Solutions x (k, 3) of symmetric 3 x 3 systems A x = b (b (k, 3)) by the
    adjugate (the cofactors), row by row."""
    c00 = a11 * a22 - a12 * a12
    c01 = a02 * a12 - a01 * a22
    c02 = a01 * a12 - a02 * a11
    c11 = a00 * a22 - a02 * a02
    c12 = a01 * a02 - a00 * a12
    c22 = a00 * a11 - a01 * a01
    det = a00 * c00 + a01 * c01 + a02 * c02
    with np.errstate(divide="ignore", invalid="ignore"):
        x = np.column_stack([c00 * b[:, 0] + c01 * b[:, 1] + c02 * b[:, 2],
                             c01 * b[:, 0] + c11 * b[:, 1] + c12 * b[:, 2],
                             c02 * b[:, 0] + c12 * b[:, 1] + c22 * b[:, 2]]) / det[:, None]
    return x
