"""The spatial similarity transformation ``dst = s R src + t`` (Hattori &
Myint's equation 18), in closed form by the SVD (Arun, Huang & Blostein 1987),
and for control that gives only some coordinates of a point (planimetric
points, height points) by least squares from the closed-form starts.

Coordinates are reduced to their centroids before any product is formed, so
map coordinates of a million metres lose no precision.
"""
from __future__ import annotations

import numpy as np


def similarity_transform(src, dst, weights=None):
    """Closed-form similarity (s, R, t) with ``dst ~= s * R @ src + t``.

    src, dst: (n, 3) corresponding points (n >= 3, not collinear);
    weights: optional (n,).  R is a proper rotation (det +1).

    Following Arun: with both point sets reduced to their (weighted)
    centroids, ``N = sum w_i dst_i src_i^T = U S V^T`` and
    ``R = U diag(1, 1, det(U V^T)) V^T``; the scale is
    ``s = trace(S D) / sum w_i |src_i|^2`` (Umeyama's least-squares scale)."""
    src = np.asarray(src, float)
    dst = np.asarray(dst, float)
    w = np.ones(len(src)) if weights is None else np.asarray(weights, float)
    w = w / w.sum()
    ms = w @ src
    md = w @ dst
    a = src - ms
    b = dst - md
    N = (b * w[:, None]).T @ a
    U, S, Vt = np.linalg.svd(N)
    D = np.ones(3)
    D[2] = np.sign(np.linalg.det(U @ Vt)) or 1.0
    R = (U * D) @ Vt
    var = float(np.sum(w * np.sum(a * a, 1)))
    s = float(np.sum(S * D) / var) if var > 0 else 1.0
    t = md - s * R @ ms
    return s, R, t


def apply(s, R, t, X):
    return s * np.asarray(X, float) @ R.T + t


def similarity_masked(src, dst, known, weights=None, starts=()):
    """Similarity from partially known target coordinates.

    src: (n,3) model points; dst: (n,3) target coordinates with ``known``
    (n,3) bool saying which are given (e.g. X, Y of planimetric points, Z of
    height points).  At least 7 known coordinates in a non-degenerate
    arrangement are needed (e.g. two planimetric points and three height points).

    Starts: the closed form on the fully known points when there are three,
    else the closed form on planimetric points lifted to the plane, plus any
    rotations given in ``starts`` and a set of rotations covering the sphere;
    each is refined by Gauss-Newton on the known coordinates.
    Returns (s, R, t, rms)."""
    from scipy.optimize import least_squares
    from . import rotation

    src = np.asarray(src, float)
    dst = np.asarray(dst, float)
    known = np.asarray(known, bool) & np.isfinite(dst)
    w = np.ones(len(src)) if weights is None else np.asarray(weights, float)
    if known.sum() < 7:
        raise ValueError(f"only {int(known.sum())} known coordinates (7 needed for a similarity)")
    # centre both sides
    ms = src.mean(0)
    a = src - ms
    md = np.array([np.nanmean(np.where(known[:, k], dst[:, k], np.nan)) if known[:, k].any() else 0.0
                   for k in range(3)])
    b = np.where(known, dst - md, 0.0)
    ext = np.max(np.linalg.norm(a, axis=1)) or 1.0
    ext_d = np.nanmax(np.abs(np.where(known, b, np.nan))) if known.any() else 1.0

    rot_starts = [np.asarray(R, float) for R in starts]
    full = known.all(1)
    if full.sum() >= 3:
        s0, R0, _ = similarity_transform(src[full], dst[full])
        rot_starts.insert(0, R0)
    else:
        plan = known[:, 0] & known[:, 1]
        if plan.sum() >= 2:  # planimetric points: treat them as if at the mean height
            tmp = dst.copy()
            tmp[:, 2] = np.where(known[:, 2], dst[:, 2], md[2])
            sel = plan
            if sel.sum() >= 3:
                rot_starts.append(similarity_transform(src[sel], tmp[sel])[1])
    for om in (0, 90, 180, 270):
        for ph in (-90, 0, 90, 180):
            for ka in (0, 90, 180, 270):
                rot_starts.append(rotation.from_opk(*np.radians([om, ph, ka])))
    ii, kk = np.nonzero(known)
    sw = np.sqrt(w[ii])

    def fun(x, R0):
        R = rotation.exp_so3(x[:3]) @ R0
        s = np.exp(x[3])
        pred = s * a @ R.T + x[4:7]
        return sw * (pred[ii, kk] - b[ii, kk]) / ext_d

    best = None
    for R0 in rot_starts:
        pred = a @ R0.T
        # scale and shift start by linear least squares on the known coordinates
        A = np.zeros((len(ii), 4))
        A[:, 0] = pred[ii, kk]
        A[np.arange(len(ii)), 1 + kk] = 1.0
        sol0, *_ = np.linalg.lstsq(A, b[ii, kk], rcond=None)
        s0 = sol0[0] if sol0[0] > 0 else ext_d / ext
        x0 = np.concatenate([np.zeros(3), [np.log(s0)], sol0[1:]])
        sol = least_squares(fun, x0, args=(R0,), method="lm", max_nfev=200)
        cost = float(np.sum(sol.fun ** 2))
        if best is None or cost < best[0] - 1e-12:
            best = (cost, sol.x, R0)
        if cost < 1e-20:
            break
    cost, x, R0 = best
    R = rotation.orthonormalise(rotation.exp_so3(x[:3]) @ R0)
    s = float(np.exp(x[3]))
    t = md + x[4:7] - s * R @ ms
    rms = float(np.sqrt(cost / len(ii)) * ext_d)
    return s, R, t, rms
