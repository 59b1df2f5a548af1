"""Thresholds and screening: which marks the approximation trusts.

All thresholds are per mark in reduced units (observations.py), derived from
pixels.  While the network grows the threshold is generous (a fraction of
the image diagonal: the lens is not known yet); once enough photos are
oriented it follows the residuals of the network itself (ten robust standard
deviations).  At the end a mark whose residual stays beyond six robust
standard deviations of its photo (at least the floor of its camera and six
times its stated sigma) is screened out with its reason, as is each mark of
a two-ray point whose rays miss each other.

The robust standard deviation of a 2-D residual is its median length / 1.177
(the median of a Rayleigh distribution is 1.177 sigma).
"""
from __future__ import annotations

import numpy as np

from ..estimators.coplanarity import reduced_vectors
from ..estimators.resection import XY_SWAP_MIN_MARKS, xy_swap_reason
from ..geometry.intersection import intersect, rays
from ..sensor import camera as cm
from .observations import Observations
from .state import MIN_ANGLE_DEG, Network

#: median length of a 2-D Gaussian residual in units of its sigma (Rayleigh)
RAYLEIGH_MEDIAN = 1.177
#: the working threshold while growing, in robust standard deviations of the network's residuals
WORK_SIGMAS = 10.0
#: the final screening threshold, in robust standard deviations of the photo's residuals
SCREEN_SIGMAS = 6.0
#: residuals the working threshold needs before it follows the network
MIN_RESIDUALS = 20


def adaptive_threshold(net: Network, obs: Observations, use: np.ndarray, th_max: np.ndarray) -> np.ndarray:
    """The working threshold (reduced units, per mark): ten robust standard
    deviations of the residuals of the network so far, at least the floor
    (3 px, or a fraction of the image diagonal that is larger for a camera of
    unknown distortion), at most th_max."""
    live = np.flatnonzero(net.live(obs, use))
    if len(live) < MIN_RESIDUALS:
        return th_max
    r, front = net.residuals(obs, live)
    e_px = np.linalg.norm(r, axis=1) / obs.px_to_red[live]
    sig = float(np.median(e_px[front])) / RAYLEIGH_MEDIAN if front.any() else np.inf
    return np.clip(WORK_SIGMAS * sig * obs.px_to_red, obs.floor_red, th_max)


def final_threshold(net: Network, obs: Observations, use: np.ndarray, th_grow: np.ndarray) -> np.ndarray:
    """Screening threshold per mark: 6 robust standard deviations of the
    residuals of its photo (at least the floor of its camera and 6 times the
    mark's sigma, at most the growth threshold)."""
    live = net.live(obs, use)
    r, front = net.residuals(obs, np.arange(len(obs.photo)))
    e_px = np.linalg.norm(r, axis=1) / np.where(obs.px_to_red > 0, obs.px_to_red, 1)
    m = obs.P.n_photos
    med = np.zeros(m)
    for i in np.unique(obs.photo[live]):
        ei = e_px[obs.on(i, live)]
        med[i] = np.median(ei) if len(ei) else 0
    glob = np.median(e_px[live]) if live.any() else 0
    sig = np.maximum(med, glob) / RAYLEIGH_MEDIAN
    # a camera whose distortion is to be estimated but given as 0 leaves its
    # distortion in the residuals: screen only what lies far beyond that
    sig_mark = np.maximum(SCREEN_SIGMAS * sig[np.clip(obs.photo, 0, m - 1)], obs.floor_px)
    sigma_px = np.asarray(obs.P.marks.sigma_px, float)
    sigma_px = np.where(np.isfinite(sigma_px), sigma_px, 0)
    sig_mark = np.maximum(sig_mark, SCREEN_SIGMAS * sigma_px)
    return np.minimum(sig_mark * obs.px_to_red, th_grow)


def inliers(net: Network, obs: Observations, use: np.ndarray, th: np.ndarray) -> np.ndarray:
    """Per mark: usable, live and within the threshold (in front of its photo)."""
    r, front = net.residuals(obs, np.arange(len(obs.photo)))
    e = np.linalg.norm(r, axis=1)
    with np.errstate(invalid="ignore"):
        return use & (front & (e < th) & net.oriented[obs.photo] & net.known[obs.point])


def far_marks(net: Network, obs: Observations, use: np.ndarray, th: np.ndarray) -> dict:
    """Live marks whose residual lies beyond the threshold (or behind the photo): {mark: reason}."""
    r, front = net.residuals(obs, np.arange(len(obs.photo)))
    e = np.linalg.norm(r, axis=1)
    bad = net.live(obs, use) & ((e > th) | ~front)
    return {int(k): (f"residual {e[k] / obs.px_to_red[k]:.1f} px, far beyond the others "
                     f"(threshold {th[k] / obs.px_to_red[k]:.1f} px): probably a wrong mark")
            for k in np.flatnonzero(bad)}


def disagreeing_pairs(net: Network, obs: Observations, use: np.ndarray, th: np.ndarray) -> dict:
    """Marks of unpositioned points seen on exactly two oriented photos whose
    rays miss each other by more than the threshold: {mark: reason}."""
    sel = use & net.oriented[obs.photo] & ~net.known[obs.point]
    nray = np.bincount(obs.point[sel], minlength=obs.P.n_points)
    sel &= nray[obs.point] == 2
    idx = np.flatnonzero(sel)
    if len(idx) == 0:
        return {}
    idx = idx[np.argsort(obs.point[idx], kind="stable")]  # the two marks of a point side by side
    ph = obs.photo[idx]
    u = rays(np.take(net.R, ph, 0), np.take(obs.d, idx, 0))
    xyz, nr, ang = intersect(obs.point[idx], np.take(net.X0, ph, 0), u, obs.P.n_points)
    r, front = net.residuals(obs, idx, xyz=xyz)
    e = np.linalg.norm(r, axis=1) / th[idx]
    e = np.where(front & np.isfinite(e), e, np.inf)
    a, b = idx[0::2], idx[1::2]
    ea, eb = e[0::2], e[1::2]
    pt = obs.point[a]
    wide = ang[pt] >= np.radians(MIN_ANGLE_DEG)
    bad = wide & (np.maximum(ea, eb) > 1.0)
    out = {}
    for ka, kb, j, x in zip(a[bad], b[bad], pt[bad], np.maximum(ea, eb)[bad]):
        miss = x * th[ka] / obs.px_to_red[ka] * 2
        for k, other in ((ka, kb), (kb, ka)):
            out[int(k)] = (f"point {obs.P.point_ids[j]} is seen on two photos whose rays miss each other "
                           f"(about {miss:.0f} px): this mark or the one on photo "
                           f"{obs.P.photos[obs.photo[other]].id} is wrong")
    return out


#: an oriented photo is tried with x and y exchanged when this share of its marks was screened
#: out (outside the image included)
SWAP_SCREENED_SHARE = 0.2


def xy_swapped_photos(net: Network, obs: Observations, screened: dict, th_red: np.ndarray) -> dict:
    """Oriented photos whose marks (of positioned points, those outside the image
    included) fit one orientation with x and y exchanged much better than as given
    (estimators.resection.xy_swap_reason, at the photo's threshold ``th_red``):
    {photo: reason}.  Tried only on photos with SWAP_SCREENED_SHARE of their marks
    screened out: over a flat scene a mirrored photo is resected with a majority of
    its marks and then bends every point it sees."""
    P = obs.P
    m = P.n_photos
    n_all = np.bincount(obs.photo[(obs.photo >= 0) & (obs.photo < m)], minlength=m)
    scr = np.array([k for k in screened if 0 <= k < len(obs.photo) and 0 <= obs.photo[k] < m], int)
    n_scr = np.bincount(obs.photo[scr], minlength=m)
    out = {}
    for i in np.flatnonzero(net.oriented & (n_scr >= SWAP_SCREENED_SHARE * np.maximum(n_all, 1))):
        pt = obs.point
        sel = np.flatnonzero((obs.photo == i) & (pt >= 0) & (pt < P.n_points) & np.all(np.isfinite(obs.xy), axis=1))
        sel = sel[net.known[pt[sel]]]
        if len(sel) < XY_SWAP_MIN_MARKS:
            continue
        q = int(obs.cam[sel[0]])
        cam, p = P.cameras[q], obs.params[q]
        th = float(np.median(th_red[obs.on(int(i))])) if len(obs.on(int(i))) else float(np.median(th_red))

        def vectors(xy_px):
            return reduced_vectors(cm.undistort(cm.pixel_to_image(xy_px, cam), p), p[0])

        why = xy_swap_reason(P.photos[i].id, net.xyz[pt[sel]], vectors(obs.xy[sel]), vectors(obs.xy[sel][:, ::-1]),
                             th)
        if why:
            out[int(i)] = why
    return out
