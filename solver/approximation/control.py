"""The start from control: photos that see enough full control points are
oriented directly in the object frame.

Each such photo is oriented by Bopp & Krauss's exact DLT with the known
interior orientation (five constraints; the plane homography for a flat
field), checked against a robust resection from the control (P3P RANSAC);
when the camera estimates distortion that is still unknown and the photo
sees enough non-coplanar control, Okamoto's DLT with distortion terms gives
the pose and the first distortion values (estimators.dlt).

Frame: the object frame of the control shifted to the centroid of the full
control points (``offset``), so that coordinates of a million metres keep
their digits; the caller adds the offset back.  Image vectors and
thresholds are in reduced units (observations.py); the DLTs work on ideal
image coordinates in mm.
"""
from __future__ import annotations

from typing import Optional

import numpy as np

from ..estimators import dlt
from ..estimators.resection import reprojection, resect
from ..project import PARAM_INDEX, Project
from ..sensor import camera as cm
from .observations import Observations
from .state import Network

#: full control points the project needs before photos are oriented from them
MIN_FULL_CONTROL = 4
#: full control points a photo needs to be oriented from the control (DLT)
MIN_CONTROL_MARKS = 6
#: control points (full, not coplanar) a photo needs for Okamoto's DLT with distortion
MIN_OKAMOTO = 8
#: the DLT's pose is kept unless the resection's rms is smaller by this factor
DLT_PREFERENCE = 1.5
#: Okamoto's distortion is taken when it lowers the rms (mm) below this share of the pose without it
OKAMOTO_GAIN = 0.8


def full_control(project: Project) -> Optional[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """(xyz per point (n, 3), nan where not full control; which points are
    full control; their centroid), or None with fewer than MIN_FULL_CONTROL."""
    Cn = project.control
    if len(Cn) == 0:
        return None
    full = np.all(np.isfinite(Cn.xyz), 1)
    if full.sum() < MIN_FULL_CONTROL:
        return None
    cxyz = np.full((project.n_points, 3), np.nan)
    cxyz[Cn.point[full]] = Cn.xyz[full]
    offset = np.nanmean(Cn.xyz[full], 0)
    return cxyz, np.all(np.isfinite(cxyz), 1), offset


def control_start(net: Network, obs: Observations, use: np.ndarray, th: np.ndarray) -> Optional[np.ndarray]:
    """Orient the photos that see >= MIN_CONTROL_MARKS full control points in
    the object frame.  Returns the offset (centroid of the control) when two
    or more were oriented, else None (and net unchanged)."""
    P = obs.P
    got = full_control(P)
    if got is None:
        return None
    cxyz, has, offset = got
    sel_all = use & has[obs.point]
    cnt = np.bincount(obs.photo[sel_all], minlength=P.n_photos)
    cand = np.flatnonzero(cnt >= MIN_CONTROL_MARKS)
    if len(cand) < 2:
        return None
    oriented = []
    dist = {}  # camera -> distortion first values of its photos (Okamoto)
    for i in cand:
        sel = obs.on(i, sel_all)
        X = cxyz[obs.point[sel]] - offset
        how, R, X0, par = orient_from_control(X, obs, sel, float(np.median(th[sel])), P.photos[i].id)
        if R is None:
            continue
        net.R[i], net.X0[i] = R, X0
        net.method[i] = how
        oriented.append(int(i))
        if par is not None:
            dist.setdefault(int(obs.cam[sel[0]]), []).append(par)
    if len(oriented) < 2:
        for i in oriented:
            net.method[i] = ""
        return None
    net.oriented[oriented] = True
    if dist:  # the camera's first distortion values: the median over its photos
        params = obs.params.copy()
        for k, pars in dist.items():
            params[k, 3:8] = np.median(np.array(pars)[:, 3:8], axis=0)
        obs.set_params(params)
    return offset


def orient_from_control(X: np.ndarray, obs: Observations, sel: np.ndarray, th: float, photo_id: str):
    """(method, R, X0, distortion params or None) of one photo from control
    points X (centred coordinates) seen by its marks ``sel``: the exact DLT
    (the plane homography for coplanar points), checked against (and else
    replaced by) the robust resection, then Okamoto's DLT where it applies.
    (None, None, None, None) when nothing fits."""
    r = resect(X, obs.d[sel], th=th, min_points=4)
    cand = []
    if r.ok:
        cand.append((r.rms, "resection from control points (P3P RANSAC + refinement)", r.R, r.X0, r.inliers))
    ideal = obs.ideal[sel]
    c = obs.params[obs.cam[sel[0]], 0]
    inl = r.inliers if r.ok and r.inliers.sum() >= MIN_CONTROL_MARKS else np.ones(len(sel), bool)
    try:
        if dlt.flatness(X[inl]) > dlt.WEAK_FLATNESS:
            o = dlt.exact_dlt(X[inl], ideal[inl], kind="interior", interior=(c, 0.0, 0.0), photo=photo_id)
            how = "dlt (Bopp & Krauss, exact, 5 constraints: known interior orientation)"
        else:
            o = dlt.orient_planar(X[inl], ideal[inl], interior=(c, 0.0, 0.0), photo=photo_id)
            how = "dlt (plane homography, known interior orientation)"
        Rd, X0d = np.asarray(o["R"], float), np.asarray(o["X0"], float)
        rr, front = reprojection(Rd, X0d, X, obs.d[sel])
        en = np.linalg.norm(rr, axis=1)
        ok = front & (en < th)
        # a DLT fits a mirror image too (an improper "rotation"): such control is no start
        if ok.sum() >= max(MIN_CONTROL_MARKS, 0.5 * len(sel)) and np.linalg.det(Rd) > 0:
            cand.append((float(np.sqrt(np.mean(en[ok] ** 2))) * 0.999, how, Rd, X0d, ok))
    except (dlt.DLTError, ValueError, np.linalg.LinAlgError, KeyError):
        pass
    if not cand:
        return None, None, None, None
    # the DLT is preferred unless the resection fits clearly better
    cand.sort(key=lambda c_: c_[0])
    dl = [c_ for c_ in cand if c_[1].startswith("dlt")]
    pick = dl[0] if dl and dl[0][0] <= DLT_PREFERENCE * cand[0][0] else cand[0]
    oka = okamoto(X, obs, sel, pick, photo_id)
    if oka is not None:
        return oka
    return pick[1], pick[2], pick[3], None


def okamoto(X: np.ndarray, obs: Observations, sel: np.ndarray, pick: tuple, photo_id: str):
    """Okamoto's DLT with the distortion terms the camera estimates, for a
    photo that sees >= MIN_OKAMOTO non-coplanar control points, while the
    camera's distortion is still unknown (all 0) and c, x0, y0 are the given
    ones (Bopp & Krauss's five constraints).  Returns (method, R, X0,
    params) when it fits the agreeing marks clearly better than the pose
    ``pick`` without distortion, else None."""
    k = int(obs.cam[sel[0]])
    cam = obs.P.cameras[k]
    p = obs.params[k]
    names = tuple(nm for nm in dlt.DISTORTION_NAMES if nm in cam.estimate)
    inl = pick[4]
    if not names or np.any(p[3:8]) or inl.sum() < MIN_OKAMOTO:
        return None
    Xi = X[inl]
    if dlt.flatness(Xi) <= dlt.WEAK_FLATNESS:
        return None
    # one more agreeing point than the unknowns need (11 + the distortion terms, 2 equations a point)
    while names and inl.sum() < max(MIN_CONTROL_MARKS, -(-(11 + len(names)) // 2)) + 1:
        names = names[:-1]
    if not names:
        return None
    xy_mm = cm.pixel_to_image(obs.xy[sel[inl]], cam)
    try:
        o = dlt.orient_photo(Xi, xy_mm, interior=(p[0], p[1], p[2]), distortion=names, photo=photo_id)
    except (dlt.DLTError, ValueError, np.linalg.LinAlgError):
        return None
    rr, _ = reprojection(pick[2], pick[3], Xi, obs.d[sel[inl]])
    plain_mm = float(np.sqrt(np.mean(np.sum(rr ** 2, 1) / 2))) * p[0]
    if not np.isfinite(o["rms_mm"]) or o["rms_mm"] >= OKAMOTO_GAIN * plain_mm:
        return None
    how = f"dlt (Okamoto, with distortion {' '.join(names)}; Bopp & Krauss, 5 constraints: known interior)"
    params = p.copy()
    for nm in names:
        params[PARAM_INDEX[nm]] = o["params"][PARAM_INDEX[nm]]
    return how, np.asarray(o["R"], float), np.asarray(o["X0"], float), params


def orient_leftovers(net: Network, obs: Observations, use: np.ndarray, th: np.ndarray) -> None:
    """Photos still unoriented after the growth that see >= MIN_CONTROL_MARKS
    control points: orient them from the control (the network is in the object frame by now)."""
    P = obs.P
    got = full_control(P)
    if got is None:
        return
    cxyz, has, offset = got
    for i in np.flatnonzero(~net.oriented):
        sel = obs.on(i, use & has[obs.point])
        if len(sel) < MIN_CONTROL_MARKS:
            continue
        how, R, X0, _ = orient_from_control(cxyz[obs.point[sel]] - offset, obs, sel, float(np.median(th[sel])),
                                            P.photos[i].id)
        if R is None:
            continue
        net.R[i], net.X0[i] = R, X0 + offset
        net.oriented[i] = True
        net.method[i] = how
        net.fail.pop(int(i), None)
