"""Robust spatial intersection of the network's points.

Every point seen on two or more oriented photos is intersected from its rays
(geometry.intersection, least squares in the network's frame); while a
point's worst ray misses it by more than the threshold (reduced units, per
mark), rays are dropped and the point intersected again: of a point with a
few rays (up to ``SHORT_MAX_RAYS``) those outside its best two-ray hypothesis
(every pair of its rays intersected: the pair that most rays fit; a wrong ray
pulls a track's least-squares intersection so far that a good ray may miss
it most), of a longer track its worst ray.  A point counts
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
#: a point with 3 to this many rays left keeps the rays that fit its best two-ray hypothesis (a
#: facade point seen 16 times with 3 marks clicked anywhere: the least-squares intersection flies
#: off so far that dropping the worst ray, pass by pass, drops good ones)
SHORT_MAX_RAYS = 20
#: (hypotheses x rays) tested at once at most
CONSENSUS_CHUNK = 2 ** 20
#: a ray the point lies behind ranks beyond every ray in front (this many thresholds and more)
BEHIND_RANK = 1e12


def _misses(Rk, C, dk, thk, X):
    """How far each ray misses its point ``X`` (rows: per ray), in thresholds: its
    residual (reduced units, as state.residuals computes it) over ``thk``; a ray the
    point lies behind ranks beyond every ray in front, by the angle it misses by."""
    d = X - C
    p = np.einsum("nij,nj->ni", Rk, d)
    with np.errstate(divide="ignore", invalid="ignore"):
        r = dk[:, :2] + p[:, :2] / p[:, 2:3]
        es = np.sqrt(r[:, 0] ** 2 + r[:, 1] ** 2) / thk
        behind = ~(p[:, 2] < 0) | ~np.isfinite(es)
        if behind.any():
            # the angle between the ray and the point's direction (-z of the camera frame is the view)
            cosang = -p[behind, 2] / np.sqrt(np.einsum("ni,ni->n", p[behind], p[behind]))
            es[behind] = BEHIND_RANK * (2.0 - np.where(np.isfinite(cosang), cosang, -1.0))
    return es


def _consensus(pt, Rk, C, u, dk, thk, w, bad):
    """For the points ``bad`` (indices) with 3 to SHORT_MAX_RAYS live rays (``w`` > 0):
    the rays (indices into the rays) outside the best two-ray hypothesis, every pair
    of the point's rays intersected and the others tested against it: the pair that
    most rays fit (within the threshold), of those the one they fit best."""
    live = np.flatnonzero((w > 0) & np.isin(pt, bad))
    if not len(live):
        return np.zeros(0, int)
    order = live[np.argsort(pt[live], kind="stable")]
    p_ = pt[order]
    starts = np.flatnonzero(np.r_[True, p_[1:] != p_[:-1]])
    lens = np.diff(np.r_[starts, len(order)])
    drop = []
    for L in np.unique(lens):
        ia, ib = np.triu_indices(L, 1)  # the pairs of a point's rays
        npair = len(ia)
        all_g = starts[lens == L]  # the points with L rays (positions in ``order``)
        step = max(1, CONSENSUS_CHUNK // (npair * L))
        for c0 in range(0, len(all_g), step):
            drop.append(_best_hypotheses(all_g[c0:c0 + step], order, L, ia, ib, Rk, C, u, dk, thk))
    return np.concatenate(drop) if drop else np.zeros(0, int)


def _best_hypotheses(g, order, L, ia, ib, Rk, C, u, dk, thk):
    """_consensus for the points with L rays at positions ``g`` of ``order``."""
    npair = len(ia)
    ra = order[g[:, None] + ia[None, :]].ravel()  # (points x pairs) first and second ray
    rb = order[g[:, None] + ib[None, :]].ravel()
    hyp = np.arange(len(ra))
    X, _, _ = intersect(np.r_[hyp, hyp], np.r_[C[ra], C[rb]], np.r_[u[ra], u[rb]], len(hyp))
    rays_ = order[g[:, None] + np.arange(L)[None, :]]  # (points, L)
    every = np.repeat(rays_, npair, axis=0)  # (hypotheses, L): the rays of its point
    es = _misses(Rk[every.ravel()], C[every.ravel()], dk[every.ravel()], thk[every.ravel()],
                 np.repeat(X, L, axis=0)).reshape(-1, L)
    es[~np.isfinite(X[:, 0])] = np.inf
    fit = es <= 1.0
    count = fit.sum(axis=1)
    cost = np.where(fit, es * es, 0.0).sum(axis=1)
    # the best hypothesis of every point: most rays fitting, then the smallest cost (at most L:
    # every ray that fits adds at most 1)
    rank = (count * (L + 1.0) - cost).reshape(len(g), npair)
    best = np.argmax(rank, axis=1) + npair * np.arange(len(g))
    out = ~fit[best] & (count[best] >= 2)[:, None]
    return rays_[out]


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
        es = _misses(Rk[sub], C[sub], dk[sub], thk[sub], np.take(xyz, pt[sub], 0))
        e = np.full(len(idx), -1.0)
        e[sub] = es
        e[w == 0] = -1
        worst = np.maximum.reduceat(e, starts)
        gmax = np.repeat(worst, np.diff(np.r_[starts, len(idx)]))
        drop = (e == gmax) & (e > 1.0)
        if not drop.any():
            break
        # a short track: the rays outside its best two-ray hypothesis instead of its worst
        n_live = np.add.reduceat((w > 0).astype(np.int64), starts)
        short = (worst > 1.0) & (n_live >= 3) & (n_live <= SHORT_MAX_RAYS)
        if short.any():
            bad = pt[starts[short]]
            drop &= ~np.isin(pt, bad)
            drop[_consensus(pt, Rk, C, u, dk, thk, w, bad)] = True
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
