"""First values of the interior orientation from the oriented network.

The camera table gives c (often from EXIF) and usually no distortion; what
is wrong in them stays in the residuals of the network.  Once the network
stands, the leading radial terms of every camera that estimates them are
fitted to those residuals (linear least squares in the image frame, mm,
relative to the principal point), and the marks are reduced again
(Observations.set_params).
"""
from __future__ import annotations

import numpy as np

from ..project import PARAM_INDEX
from ..sensor import camera as cm
from .observations import Observations
from .state import Network

#: marks a camera needs for a fit
MIN_FIT_MARKS = 20
#: a fit is taken when it lowers the rms of the residuals below this share
MIN_GAIN = 0.8


def fit_radial(net: Network, obs: Observations, inl: np.ndarray) -> tuple[np.ndarray, bool]:
    """First values of k1, k2 for cameras that estimate them, from the
    residuals of the marks ``inl`` of the oriented network (linear least
    squares).  Returns (new params, whether any changed)."""
    params = obs.params.copy()
    changed = False
    for k, cam in enumerate(obs.P.cameras):
        names = [nm for nm in ("k1", "k2") if nm in cam.estimate]
        if not names:
            continue
        sel = np.flatnonzero(inl & (obs.cam == k) & net.oriented[obs.photo] & net.known[obs.point])
        if len(sel) < MIN_FIT_MARKS:
            continue
        p = params[k]
        c = p[0]
        Rm = net.R[obs.photo[sel]]
        q = np.einsum("nij,nj->ni", Rm, net.xyz[obs.point[sel]] - net.X0[obs.photo[sel]])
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
