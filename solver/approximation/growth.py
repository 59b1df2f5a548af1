"""Growth of the network by space resection.

The photos that see most of the points already positioned are oriented by
robust space resection (estimators.resection: P3P RANSAC, then Huber-weighted
Gauss-Newton) in the network's frame (state.py), in batches; their points are
intersected (triangulation.py); whenever the number of oriented photos has
doubled the whole network is polished (polish.py).  A resection that leaves
many marks out waits until the photo sees more positioned points; at the end
it is accepted with a weaker majority.  Thresholds are per mark, in reduced
units (screening.py).
"""
from __future__ import annotations

from typing import Callable, Optional

import numpy as np

from ..estimators.resection import refine_many, resect_many
from .observations import Observations
from .polish import polish
from .screening import adaptive_threshold
from .state import Network
from .triangulation import triangulate

#: marks of positioned points a photo needs for a resection
MIN_RESECT = 5
#: polish the whole network whenever the number of oriented photos has grown by this factor
POLISH_GROWTH = 2.0
#: Levenberg-Marquardt steps of a polish while growing: the first removes the drift, a second
#: moved the network by a thousandth of the first's cost decrease (grid-200, roma, jaicov) and
#: the polish of the whole network at the end iterates to convergence anyway
GROWTH_POLISH_STEPS = 1
#: points per photo of a polish while growing (polish.thin; the final polish works on POLISH_POINTS)
GROWTH_POLISH_POINTS = 60
#: the fewest oriented photos worth a polish while growing
MIN_POLISH_PHOTOS = 4
#: share of a photo's marks of positioned points that must agree with its resection,
#: while growing and (weaker) for the last photos
FIRST_MAJORITY = 0.75
LAST_MAJORITY = 0.5
#: a photo that failed is tried again once it sees this factor more positioned points (and 3 more)
RETRY_FACTOR = 1.25
RETRY_MORE = 3
#: the photos oriented in one batch see at least this share of the best one's positioned points
BATCH_SHARE = 0.5
#: the least marks of positioned points that keep a photo's pose in refine_poses
MIN_REFINE = 3
#: refine_poses determines a photo's pose from at most this many of its marks (a random choice)
REFINE_POINTS = 300
REFINE_SEED = 11
#: Gauss-Newton iterations of refine_poses: from a polished network its poses change by less
#: than 1e-7 (rad, and relative) after the third (grid-200, camcal; roma converges in three);
#: a photo stops earlier once its step is below REFINE_PRECISION of its standard deviation
REFINE_ITERATIONS = 3
REFINE_PRECISION = 0.1


def resect_photos(net: Network, obs: Observations, use: np.ndarray, photos: np.ndarray, th_red: np.ndarray,
                  rng=0, min_share: float = LAST_MAJORITY) -> list:
    """Resection of the photos from their marks of positioned points, all at
    once: per photo (the Resection or None, the marks used, why it failed)."""
    usable = use & net.known[obs.point]  # (one mask for all photos of the batch)
    sels = [obs.on(int(i), usable) for i in photos]
    idx = np.concatenate(sels) if sels else np.zeros(0, int)
    loc = np.repeat(np.arange(len(sels)), [len(s_) for s_ in sels])
    th = np.array([float(np.median(th_red[s_])) if len(s_) else np.nan for s_ in sels])
    res = resect_many(np.take(net.xyz, obs.point[idx], 0), np.take(obs.d, idx, 0), loc, th, rng=rng,
                      min_points=MIN_RESECT)
    out = []
    for r, sel in zip(res, sels):
        if len(sel) < MIN_RESECT:
            out.append((None, sel, f"sees only {len(sel)} points positioned from other photos ({MIN_RESECT} needed)"))
        elif not r.ok:
            out.append((None, sel, r.message))
        elif r.inliers.sum() < min_share * len(sel):
            out.append((None, sel, f"only {int(r.inliers.sum())} of its {len(sel)} marks of positioned points agree "
                                   f"with any orientation (wrong marks or a wrong camera?)"))
        else:
            out.append((r, sel, ""))
    return out


def grow(net: Network, obs: Observations, use: np.ndarray, th_max: np.ndarray, limit: Optional[int] = None,
         progress: Optional[Callable] = None, total: int = 1, with_polish: bool = True) -> int:
    """Orient photos by resection from the known points until none is left (or
    ``limit`` photos were added); returns how many were added."""
    m = obs.P.n_photos
    added = 0
    th_red = adaptive_threshold(net, obs, use, th_max)
    min_share = FIRST_MAJORITY
    while True:
        kmask = use & net.known[obs.point] & ~net.oriented[obs.photo]
        cnt = np.bincount(obs.photo[kmask], minlength=m)
        last = np.array([net.fail.get(i, (0, ""))[0] for i in range(m)])
        elig = (~net.oriented) & (cnt >= MIN_RESECT) & (cnt >= np.maximum(RETRY_FACTOR * last, last + RETRY_MORE))
        if not elig.any():
            if min_share > LAST_MAJORITY and net.fail:
                # the last photos: polish, then accept a weaker majority of agreeing marks
                min_share = LAST_MAJORITY
                net.fail = {}
                if with_polish:
                    polish(net, obs, use, th_red, iterations=GROWTH_POLISH_STEPS, per_photo=GROWTH_POLISH_POINTS)
                    th_red = adaptive_threshold(net, obs, use, th_max)
                continue
            break
        cand = np.flatnonzero(elig)
        best = cnt[cand].max()
        batch = cand[cnt[cand] >= BATCH_SHARE * best]
        batch = batch[np.argsort(-cnt[batch])]
        if limit is not None:
            batch = batch[: max(0, limit - added)]
            if len(batch) == 0:
                break
        new = []
        for i, (r, sel, msg) in zip(batch, resect_photos(net, obs, use, batch, th_red, min_share=min_share)):
            if r is None:
                net.fail[int(i)] = (int(cnt[i]), msg)
                continue
            net.R[i], net.X0[i] = r.R, r.X0
            net.oriented[i] = True
            net.method[i] = "resection (P3P RANSAC + refinement)"
            net.fail.pop(int(i), None)
            new.append(int(i))
        if new:
            added += len(new)
            marks = np.concatenate([obs.on(i, use) for i in new])  # (the new photos' marks alone)
            pts = np.unique(obs.point[marks])
            triangulate(net, obs, use, th_red, points=pts)
            n_or = int(net.oriented.sum())
            # (not when the batch oriented the last photos: the caller's polish follows at once)
            if with_polish and n_or >= MIN_POLISH_PHOTOS and n_or >= POLISH_GROWTH * net.polished \
                    and not net.oriented.all():
                polish(net, obs, use, th_red, iterations=GROWTH_POLISH_STEPS, per_photo=GROWTH_POLISH_POINTS)
                net.polished = n_or
                th_red = adaptive_threshold(net, obs, use, th_max)
                net.fail = {}  # what failed may work in the polished network
            if progress:
                progress("approximation", 0.2 + 0.5 * net.oriented.sum() / max(total, 1))
    return added


def refine_poses(net: Network, obs: Observations, use: np.ndarray, th_red: np.ndarray,
                 iterations: int = REFINE_ITERATIONS) -> None:
    """Resection of every oriented photo from its current pose with all its
    marks of known points (after a polish on a thinned set), then intersection."""
    usable = use & net.known[obs.point]
    m = obs.P.n_photos
    cnt = np.bincount(obs.photo[usable], minlength=m)
    photos = np.flatnonzero(net.oriented & (cnt >= MIN_REFINE))
    if len(photos):
        sels = [obs.on(i, usable) for i in photos]
        th = np.array([float(np.median(th_red[s_])) for s_ in sels])
        idx = np.concatenate(sels)
        loc = np.repeat(np.arange(len(photos)), [len(s_) for s_ in sels])
        # up to REFINE_POINTS marks of each photo (a repeatable random choice) determine its pose
        rank = np.empty(len(idx), np.int64)
        # (by photo, then at random: one float key, loc + a number in [0, 1), sorts as the two would)
        o = np.argsort(loc + np.random.default_rng(REFINE_SEED).random(len(idx)), kind="stable")
        rank[o] = np.arange(len(idx)) - np.searchsorted(loc, loc[o])
        sub = rank < REFINE_POINTS
        idx, loc = idx[sub], loc[sub]
        R, X0, wt = refine_many(net.R[photos], net.X0[photos], loc, np.take(net.xyz, obs.point[idx], 0),
                                np.take(obs.d, idx, 0), th,
                                iterations=iterations, precision=REFINE_PRECISION)
        ok = (np.bincount(loc, wt > 0, minlength=len(photos)) >= MIN_REFINE) & np.all(np.isfinite(R), (1, 2)) \
            & np.all(np.isfinite(X0), 1)
        net.R[photos[ok]], net.X0[photos[ok]] = R[ok], X0[ok]
    triangulate(net, obs, use, th_red)
