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
    return u / np.linalg.norm(u, axis=1, keepdims=True)


def intersect(point: np.ndarray, centre: np.ndarray, u: np.ndarray, n_points: int, weights=None):
    """Least-squares intersection of rays grouped by point index.

    point: (k,) point index of each ray; centre (k,3); u (k,3) unit directions.
    Returns (xyz (n_points,3), n_rays (n_points,), angle (n_points,) radians),
    nan where a point has fewer than two rays or the rays are parallel."""
    w = np.ones(len(point)) if weights is None else np.asarray(weights, float)
    # A = sum w (I - u u^T) = (sum w) I - sum w u u^T (symmetric: six sums), b = sum w (C - u (u.C))
    wsum = np.bincount(point, w, minlength=n_points)
    n = np.bincount(point, w > 0, minlength=n_points)
    A = np.zeros((n_points, 3, 3))
    for i, j in ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2)):
        v = -np.bincount(point, w * u[:, i] * u[:, j], minlength=n_points)
        A[:, i, j] = v
        A[:, j, i] = v
    for i in range(3):
        A[:, i, i] += wsum
    uc = np.sum(u * centre, axis=1) * w
    b = np.column_stack([np.bincount(point, w * centre[:, i] - uc * u[:, i], minlength=n_points)
                         for i in range(3)])
    xyz = np.full((n_points, 3), np.nan)
    angle = np.zeros(n_points)
    ok = n >= 2
    if ok.any():
        ev = np.linalg.eigvalsh(A[ok])
        lmin = ev[:, 0] / np.maximum(wsum[ok], 1e-300)
        angle[ok] = np.arccos(np.clip(1 - 2 * lmin, -1, 1))
        good = ok.copy()
        good[ok] = lmin > 1e-10
        if good.any():
            xyz[good] = np.linalg.solve(A[good], b[good][..., None])[..., 0]
    return xyz, n, angle

