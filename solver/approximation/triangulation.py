"""Robust spatial intersection of the network's points.

Every point seen on two or more oriented photos is intersected from its rays
(geometry.intersection, least squares in the network's frame); while a
point's worst ray misses it by more than the threshold (reduced units, per
mark), that ray is dropped and the point intersected again.  A point counts
as positioned (``Network.known``) with two rays or more that cut at
``MIN_ANGLE_DEG`` or wider.
"""
from __future__ import annotations

import numpy as np

from ..geometry.intersection import intersect, rays
from .observations import Observations
from .state import MIN_ANGLE_DEG, Network

#: passes of dropping the worst ray of each point
PASSES = 3


def triangulate(net: Network, obs: Observations, use: np.ndarray, th_red: np.ndarray,
                points: np.ndarray | None = None, passes: int = PASSES) -> None:
    """Intersect ``points`` (or all) from the usable marks of oriented photos,
    dropping the worst ray of a point while it exceeds the threshold (each
    pass re-intersects only the points that lost a ray).  Updates net in place."""
    n_points = obs.P.n_points
    if points is None:
        sel = use & net.oriented[obs.photo]
        idx = obs.point_order[sel[obs.point_order]]  # grouped by point
    else:  # the marks of the points alone (a growth step adds a few photos' points)
        idx = obs.of_points(np.unique(points))
        idx = idx[use[idx] & net.oriented[obs.photo[idx]]]
    if len(idx) == 0:
        return
    ph = obs.photo[idx]  # (rows gathered by np.take: 4x faster than fancy indexing for rows of 3 or 3x3)
    Rk = np.take(net.R, ph, 0)
    C = np.take(net.X0, ph, 0)
    dk = np.take(obs.d, idx, 0)
    thk = th_red[idx]
    u = rays(Rk, dk)
    pt = obs.point[idx]
    starts = np.flatnonzero(np.r_[True, pt[1:] != pt[:-1]])
    w = np.ones(len(idx))
    xyz, nr, ang = intersect(pt, C, u, n_points, weights=w)
    sub = slice(None)  # the rays of the points to check in this pass: all in the first
    for it in range(passes):
        # residuals (reduced units) as state.residuals computes them
        p = np.einsum("nij,nj->ni", Rk[sub], np.take(xyz, pt[sub], 0) - C[sub])
        with np.errstate(divide="ignore", invalid="ignore"):
            r = dk[sub, :2] + p[:, :2] / p[:, 2:3]
            es = np.sqrt(r[:, 0] ** 2 + r[:, 1] ** 2) / thk[sub]
        es[~(p[:, 2] < 0) | ~np.isfinite(es)] = np.inf
        e = np.full(len(idx), -1.0)
        e[sub] = es
        e[w == 0] = -1
        worst = np.maximum.reduceat(e, starts)
        gmax = np.repeat(worst, np.diff(np.r_[starts, len(idx)]))
        drop = (e == gmax) & (e > 1.0)
        if not drop.any():
            break
        w[drop] = 0.0
        hit = np.zeros(n_points, bool)
        hit[pt[drop]] = True
        sub = np.flatnonzero(hit[pt])
        x2, n2, a2 = intersect(pt[sub], C[sub], u[sub], n_points, weights=w[sub])
        hp = np.flatnonzero(hit)
        xyz[hp], nr[hp], ang[hp] = x2[hp], n2[hp], a2[hp]
    ok = (nr >= 2) & np.all(np.isfinite(xyz), 1) & (ang >= np.radians(MIN_ANGLE_DEG))
    touched = pt[starts]
    net.known[touched] = ok[touched]
    net.xyz[touched] = np.nan
    net.xyz[touched[ok[touched]]] = xyz[touched[ok[touched]]]
    net.angle[touched] = ang[touched]
