"""The interior orientation as the network grows: the principal distance, the
principal point and the leading radial distortion of each camera.

The camera table gives c (often from EXIF, a few percent off) and usually no
distortion; what is wrong in them bends the network.  So the polish
(polish.py) estimates, with the poses and the points, the terms the camera
estimates among c, x0, y0, k1 and k2 (:class:`InteriorUnknowns`), once the
camera has MIN_INTERIOR_PHOTOS oriented photos; the marks are then reduced
again through the new values (Observations.set_params).  The unknowns are
normalised so that they weigh like the poses: the relative change of c, the
principal point and the change of the radial correction at the image corner
as shares of its radius (``k1 r^2``, ``k2 r^4``, r the half diagonal, mm).

Only what the network's geometry determines is estimated
(:meth:`InteriorUnknowns.determined`: the terms' standard deviations from
marks of their stated precision, at most MAX_SD); a camera whose c is not
determined (vertical photos of flat terrain) keeps its whole interior as
given, since the distortion terms would stand in for c.  A weak prior at the
camera table's values (sigma: the table's prior_sigma, else PRIOR_C,
PRIOR_PRINCIPAL_POINT, PRIOR_RADIAL) steadies the rest.

:func:`fit_radial` is the older, simpler step: k1, k2 fitted to the residuals
of the finished network (linear least squares in the image frame, mm,
relative to the principal point), for cameras the polish did not reach
(:func:`radial_unfitted`).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..project import PARAM_INDEX
from ..sensor import camera as cm
from .observations import Observations
from .state import Network

#: marks a camera needs for a fit
MIN_FIT_MARKS = 20
#: a fit is taken when it lowers the rms of the residuals below this share
MIN_GAIN = 0.8
#: the interior terms the polish estimates (when the camera estimates them)
POLISH_TERMS = ("c", "x0", "y0", "k1", "k2")
#: oriented photos (and marks on them) a camera needs before the polish estimates its interior
MIN_INTERIOR_PHOTOS = 5
MIN_INTERIOR_MARKS = 100
#: prior standard deviations of the normalised terms: c relative, the radial correction at the
#: corner and the principal point as shares of the corner radius
PRIOR_C = 0.1
PRIOR_RADIAL = 0.05
PRIOR_PRINCIPAL_POINT = 0.03
#: a term is estimated only where the network determines it to this standard deviation (normalised
#: units; else it keeps its value: parallel photos of a flat object do not fix c)
MAX_SD = 0.005


@dataclass
class InteriorUnknowns:
    """The interior terms the polish estimates: one column q per (camera, term).

    cam (Q,), param (Q,): camera and parameter index (project.PARAM_NAMES) of each;
    unit (Q,): the parameter change of one normalised unit (c0, 1/r^2, 1/r^4);
    start (Q,): the camera table's values (the prior's centre);
    sigma (Q,): the prior's standard deviation in normalised units;
    max_sd (Q,): the largest standard deviation at which a term is estimated."""

    cam: np.ndarray
    param: np.ndarray
    unit: np.ndarray
    start: np.ndarray
    sigma: np.ndarray
    max_sd: np.ndarray

    def __len__(self) -> int:
        return len(self.cam)

    def subset(self, keep: np.ndarray) -> "InteriorUnknowns | None":
        """The terms where keep holds (None when none)."""
        if not keep.any():
            return None
        return InteriorUnknowns(self.cam[keep], self.param[keep], self.unit[keep], self.start[keep],
                                self.sigma[keep], self.max_sd[keep])

    def determined(self, cof: np.ndarray | None, sd_marks: float) -> np.ndarray:
        """Which terms the network determines: with marks of standard deviation
        sd_marks (reduced units) and the terms' cofactor matrix cof (Q, Q), the
        term of the largest standard deviation beyond its max_sd is held at its
        value, the others' covariance conditioned on it, until every term left
        is within its limit.  Holding c holds all terms of its camera: a network
        that does not fix the principal distance is no calibration network, and
        the distortion terms would stand in for c."""
        keep = np.ones(len(self), bool)
        if cof is None:
            return ~keep
        C = np.array(cof, float) * sd_marks ** 2
        while keep.any():
            idx = np.flatnonzero(keep)
            ratio = np.sqrt(np.maximum(np.diag(C)[idx], 0)) / self.max_sd[idx]
            ratio[~np.isfinite(ratio)] = np.inf
            w = int(np.argmax(ratio))
            if ratio[w] <= 1.0:
                break
            q = idx[w]
            if self.param[q] == PARAM_INDEX["c"]:
                keep[self.cam == self.cam[q]] = False
            keep[q] = False
            # the covariance of the others with term q held: C - C_q C_q^T / C_qq
            if C[q, q] > 0 and np.isfinite(C[q, q]):
                C = C - np.outer(C[:, q], C[q, :]) / C[q, q]
        return keep

    def offsets(self, params: np.ndarray) -> np.ndarray:
        """(Q,) the current values' distance from the prior's centre, in normalised units."""
        return (params[self.cam, self.param] - self.start) / self.unit

    def apply(self, params: np.ndarray, delta: np.ndarray) -> np.ndarray:
        """Parameters (ncam, 10) moved by the normalised increments delta (Q,)."""
        out = params.copy()
        out[self.cam, self.param] += delta * self.unit
        return out

    def jacobian(self, obs: Observations, idx: np.ndarray) -> np.ndarray:
        """(k, 2, Q): d proj / d(terms) in the polish's convention (r = d - proj:
        minus the derivative of the reduced image vector d of marks idx).  The
        partials a camera's terms share (the correction's gradient for x0 and y0,
        its partials for k1 and k2) are computed once per camera."""
        J = np.zeros((len(idx), 2, len(self)))
        cam = obs.cam[idx]
        for k in np.unique(self.cam):
            on = cam == k
            # one camera (the usual case): all marks, without a copy through the mask
            sub = idx if on.all() else idx[on]
            rows = slice(None) if sub is idx else on
            c = obs.params[k, 0]
            xb = grad = part = None
            for q in np.flatnonzero(self.cam == k):
                par = self.param[q]
                if par == PARAM_INDEX["c"]:  # d = ideal / c
                    J[rows, :, q] = obs.d[sub, :2] * (self.unit[q] / c)
                    continue
                if xb is None:
                    xb = obs.xb[sub]
                if par in (PARAM_INDEX["x0"], PARAM_INDEX["y0"]):  # xb = x - x0: d ideal / d x0 = -G[:, :, 0]
                    if grad is None:
                        grad = cm.correction_gradient(xb[:, 0], xb[:, 1], obs.params[k])
                    J[rows, :, q] = grad[:, :, par - PARAM_INDEX["x0"]] * (self.unit[q] / c)
                else:  # ideal = xb + dx with dx linear in k1, k2
                    if part is None:
                        part = cm.correction_partials(xb[:, 0], xb[:, 1])
                    J[rows, :, q] = -part[:, :, par - PARAM_INDEX["k1"]] * (self.unit[q] / c)
        return J


def interior_unknowns(net: Network, obs: Observations, use: np.ndarray) -> InteriorUnknowns | None:
    """The terms of POLISH_TERMS that each camera estimates, for the cameras
    with MIN_INTERIOR_PHOTOS oriented photos and MIN_INTERIOR_MARKS live marks;
    None when there are none."""
    live = net.live(obs, use)
    cols = []
    for k, cam in enumerate(obs.P.cameras):
        terms = [t for t in POLISH_TERMS if t in cam.estimate]
        if "k1" not in terms and "k2" in terms:
            terms.remove("k2")
        if not terms:
            continue
        on = live & (obs.cam == k)
        if len(np.unique(obs.photo[on])) < MIN_INTERIOR_PHOTOS or on.sum() < MIN_INTERIOR_MARKS:
            continue
        p0 = np.asarray(cam.params, float)
        r2 = (cam.sensor_mm[0] ** 2 + cam.sensor_mm[1] ** 2) / 4  # the corner radius, squared (mm^2)
        prior = cam.prior_sigma if cam.prior_sigma is not None else np.zeros(len(p0))
        for t in terms:
            i = PARAM_INDEX[t]
            unit = {"c": p0[0], "x0": np.sqrt(r2), "y0": np.sqrt(r2), "k1": 1 / r2, "k2": 1 / r2 ** 2}[t]
            sigma = {"c": PRIOR_C, "x0": PRIOR_PRINCIPAL_POINT, "y0": PRIOR_PRINCIPAL_POINT}.get(t, PRIOR_RADIAL)
            if np.isfinite(prior[i]) and prior[i] > 0:
                sigma = min(sigma, prior[i] / unit)
            cols.append((k, i, unit, p0[i], sigma, MAX_SD))
    if not cols:
        return None
    a = np.array(cols, float)
    return InteriorUnknowns(a[:, 0].astype(int), a[:, 1].astype(int), a[:, 2], a[:, 3], a[:, 4], a[:, 5])


def radial_unfitted(net: Network, obs: Observations) -> list:
    """The cameras that estimate k1 or k2 but whose k1 the polish did not
    estimate (net.interior_judged): those fit_radial is for.  (Where the
    polish estimated k1, a fit to the residuals of its converged network
    finds nothing: on camcal, roma, jaicov, grid-200, ring36 and the
    fingerprint and lens-table networks it never changed a value.)"""
    done = set()
    if net.interior_judged is not None:
        (_, terms), keep = net.interior_judged
        done = {cam for (cam, par), k in zip(terms, keep) if k and par == PARAM_INDEX["k1"]}
    return [k for k, cam in enumerate(obs.P.cameras)
            if k not in done and any(nm in cam.estimate for nm in ("k1", "k2"))]


def fit_radial(net: Network, obs: Observations, inl: np.ndarray, cameras=None) -> tuple[np.ndarray, bool]:
    """First values of k1, k2 for cameras that estimate them (of ``cameras``,
    default all), from the residuals of the marks ``inl`` of the oriented
    network (linear least squares).  Returns (new params, whether any changed)."""
    params = obs.params.copy()
    changed = False
    for k, cam in enumerate(obs.P.cameras):
        names = [nm for nm in ("k1", "k2") if nm in cam.estimate]
        if not names or (cameras is not None and k not in cameras):
            continue
        sel = np.flatnonzero(inl & (obs.cam == k) & net.oriented[obs.photo] & net.known[obs.point])
        if len(sel) < MIN_FIT_MARKS:
            continue
        p = params[k]
        c = p[0]
        ph = obs.photo[sel]
        Rm = np.take(net.R, ph, 0)
        q = np.einsum("nij,nj->ni", Rm, np.take(net.xyz, obs.point[sel], 0) - np.take(net.X0, ph, 0))
        pred = -c * q[:, :2] / q[:, 2:3]  # ideal (mm)
        meas = cm.pixel_to_image(obs.xy[sel], cam)
        xb = meas[:, 0] - p[PARAM_INDEX["x0"]]
        yb = meas[:, 1] - p[PARAM_INDEX["y0"]]
        dx, dy = cm.correction(xb, yb, p)
        resid = np.concatenate([pred[:, 0] - (xb + dx), pred[:, 1] - (yb + dy)])
        r2 = xb * xb + yb * yb
        cols = {"k1": np.concatenate([xb * r2, yb * r2]), "k2": np.concatenate([xb * r2 ** 2, yb * r2 ** 2])}
        A = np.column_stack([cols[nm] for nm in names])
        # scale columns for conditioning
        sc = np.linalg.norm(A, axis=0)
        sc[sc == 0] = 1
        sol, *_ = np.linalg.lstsq(A / sc, resid, rcond=None)
        sol /= sc
        new = resid - A @ sol
        if np.sqrt(np.mean(new ** 2)) < MIN_GAIN * np.sqrt(np.mean(resid ** 2)):
            for nm, v in zip(names, sol):
                params[k, PARAM_INDEX[nm]] += v
            changed = True
    return params, changed
