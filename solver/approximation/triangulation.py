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
from .state import MIN_ANGLE_DEG, Network, residuals

#: passes of dropping the worst ray of each point
PASSES = 3


def triangulate(net: Network, obs: Observations, use: np.ndarray, th_red: np.ndarray,
                points: np.ndarray | None = None, passes: int = PASSES) -> None:
    """Intersect ``points`` (or all) from the usable marks of oriented photos,
    dropping the worst ray of a point while it exceeds the threshold (each
    pass re-intersects only the points that lost a ray).  Updates net in place."""
    n_points = obs.P.n_points
    sel = use & net.oriented[obs.photo]
    if points is not None:
        want = np.zeros(n_points, bool)
        want[points] = True
        sel &= want[obs.point]
    idx = np.flatnonzero(sel)
    if len(idx) == 0:
        return
    idx = idx[np.argsort(obs.point[idx], kind="stable")]  # grouped by point
    u = rays(net.R[obs.photo[idx]], obs.d[idx])
    C = net.X0[obs.photo[idx]]
    pt = obs.point[idx]
    starts = np.flatnonzero(np.r_[True, pt[1:] != pt[:-1]])
    w = np.ones(len(idx))
    xyz, nr, ang = intersect(pt, C, u, n_points, weights=w)
    redo = np.ones(len(idx), bool)  # rays of the points to check in this pass
    for it in range(passes):
        sub = np.flatnonzero(redo)
        r, front = residuals(obs, net.R, net.X0, xyz, idx[sub])
        e = np.full(len(idx), -1.0)
        es = np.linalg.norm(r, axis=1) / th_red[idx[sub]]
        es[~front | ~np.isfinite(es)] = np.inf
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
        redo = hit[pt]
        ridx = np.flatnonzero(redo)
        x2, n2, a2 = intersect(pt[ridx], C[ridx], u[ridx], n_points, weights=w[ridx])
        hp = np.flatnonzero(hit)
        xyz[hp], nr[hp], ang[hp] = x2[hp], n2[hp], a2[hp]
    ok = (nr >= 2) & np.all(np.isfinite(xyz), 1) & (ang >= np.radians(MIN_ANGLE_DEG))
    touched = pt[starts]
    net.known[touched] = ok[touched]
    net.xyz[touched] = np.nan
    net.xyz[touched[ok[touched]]] = xyz[touched[ok[touched]]]
    net.angle[touched] = ang[touched]
