"""The approximation's result, and the reason for every photo and point left out.

The network (state.py, by now in the object frame) becomes a Result
(result.py) of stage "approximation": poses, points and the camera
parameters as approximated, residuals in pixels (measured minus computed,
through the full camera model), the marks screened out with their reasons,
and in ``unoriented`` / ``unpositioned`` a sentence for each photo and point
that could not be oriented or positioned, with the numbers.
"""
from __future__ import annotations

import time

import numpy as np
import scipy.sparse as sp

from ..project import ProjectError
from ..result import Result
from ..sensor import camera as cm
from .feasibility import NAMED, count_reasons, names
from .growth import MIN_RESECT
from .models import MIN_PAIR
from .observations import Observations
from .state import MIN_ANGLE_DEG, Network


def explain(res: Result, net: Network, obs: Observations, use: np.ndarray, screened: dict, C: sp.spmatrix,
            general: str, out_of_reach: dict | None = None) -> None:
    """Fill ``res.unoriented`` and ``res.unpositioned`` with why each photo and
    point was left out (``general``: the reason that stopped the whole
    approximation, if one did; ``out_of_reach``: photo index -> why the
    feasibility check found it out of reach of the solved block)."""
    out_of_reach = out_of_reach or {}
    P = obs.P
    m, n = P.n_photos, P.n_points
    nm = np.bincount(obs.photo[use], minlength=m) if m else np.zeros(0, int)
    scr = np.array(sorted(screened), int)
    scr_ok = scr[(obs.photo[scr] >= 0) & (obs.photo[scr] < m) & (obs.point[scr] >= 0) & (obs.point[scr] < n)] \
        if len(scr) else scr
    nbad_photo = np.bincount(obs.photo[scr_ok], minlength=m) if m else np.zeros(0, int)
    nbad_point = np.bincount(obs.point[scr_ok], minlength=n) if n else np.zeros(0, int)
    kn_photo = np.bincount(obs.photo[use & net.known[obs.point]], minlength=m) if m else np.zeros(0, int)
    rowmax = np.zeros(m)
    if m:
        Co = C.tocsr().copy()
        Co.setdiag(0)
        Co.eliminate_zeros()
        if Co.nnz:
            rowmax = Co.max(axis=1).toarray().ravel()
    for i in range(m):
        if net.oriented[i]:
            continue
        if nm[i] == 0:
            why = "no usable marks"
            if nbad_photo[i]:
                why += f" ({nbad_photo[i]} marks screened out)"
        elif nm[i] < MIN_RESECT:
            why = f"too few marks: {nm[i]} ({MIN_RESECT} or more needed, {MIN_PAIR} to pair with another photo)"
        elif i in out_of_reach:
            why = out_of_reach[i]
        elif i in net.fail:
            why = net.fail[i][1]
        elif rowmax[i] == 0:
            why = f"none of its {nm[i]} points is seen on another photo"
        elif general and not net.oriented.any():
            why = general
        elif kn_photo[i] < MIN_RESECT:
            why = (f"only {kn_photo[i]} of its {nm[i]} points are positioned from the oriented photos "
                   f"({MIN_RESECT} needed), and no model with an oriented photo could be connected")
        else:
            why = general or "could not be oriented (degenerate geometry)"
        res.unoriented[P.photos[i].id] = why
    rays_all = np.bincount(obs.point[use], minlength=n)
    rays_or = np.bincount(obs.point[use & net.oriented[obs.photo]], minlength=n)
    first_photo = np.full(n, -1)
    uk = np.flatnonzero(use)
    first_photo[obs.point[uk[::-1]]] = obs.photo[uk[::-1]]
    for j in np.flatnonzero(~net.known):
        if rays_all[j] == 0:
            why = "all its marks were screened out" if nbad_point[j] else "not marked on any photo"
        elif rays_all[j] == 1:
            why = f"seen on only one photo ({P.photos[first_photo[j]].id})"
        elif rays_or[j] < 2:
            why = f"seen on {rays_all[j]} photos, but only {rays_or[j]} of them could be oriented"
        elif net.angle[j] < np.radians(MIN_ANGLE_DEG):
            why = f"its rays intersect at {np.degrees(net.angle[j]):.2f} deg (too narrow to position it)"
        else:
            why = "its rays do not agree (wrong marks?)"
        res.unpositioned[P.point_ids[j]] = why


def screened_list(obs: Observations, screened: dict) -> list:
    """The screened marks as the result lists them: photo and point ids, mark index, reason."""
    P = obs.P
    m, n = P.n_photos, P.n_points
    return [{"photo": P.photos[obs.photo[k]].id if 0 <= obs.photo[k] < m else str(obs.photo[k]),
             "point": P.point_ids[obs.point[k]] if 0 <= obs.point[k] < n else str(obs.point[k]),
             "mark": int(k), "reason": why} for k, why in sorted(screened.items())]


def finish(res: Result, net: Network, obs: Observations, use: np.ndarray, screened: dict, C: sp.spmatrix,
           warnings: list, t_start: float, out_of_reach: dict | None = None) -> Result:
    """Write the network (object frame) into the result: poses, points,
    residuals (px), screened marks, reasons, message."""
    P = obs.P
    m, n = P.n_photos, P.n_points
    res.camera_params = obs.params.copy()
    res.R[net.oriented] = net.R[net.oriented]
    res.X0[net.oriented] = net.X0[net.oriented]
    res.photo_ok = net.oriented.copy()
    res.point_ok = net.known.copy()
    res.xyz[net.known] = net.xyz[net.known]
    res.method = list(net.method)
    used = use & net.oriented[obs.photo] & net.known[obs.point]
    res.used_marks = used
    resid = np.full((len(obs.photo), 2), np.nan)
    for k, cam in enumerate(P.cameras):
        sel = np.flatnonzero(used & (obs.cam == k))
        for i in np.unique(obs.photo[sel]):
            s_i = sel[obs.photo[sel] == i]
            px = cm.project_to_pixel(cam, net.R[i], net.X0[i], net.xyz[obs.point[s_i]], res.camera_params[k])
            resid[s_i] = obs.xy[s_i] - px
    res.residuals_px = resid
    rr = resid[used]
    res.rms_px = float(np.sqrt(np.mean(rr ** 2))) if len(rr) else float("nan")
    res.screened = screened_list(obs, screened)
    explain(res, net, obs, use, screened, C, "", out_of_reach)
    n_ok = int(net.oriented.sum())
    if n_ok and not used.any():
        posed = names([P.photos[i].id for i in np.flatnonzero(net.oriented)])
        why = count_reasons(res.unpositioned.values(), (" (", ":"))
        raise ProjectError(f"{n_ok} photo(s) ({posed}) could be given a pose, but none of the {n} points could be "
                           f"positioned from them ({why}): the marks do not fit the camera (its principal distance, "
                           "pixel size, image size?)")
    on_a_line(P, net, used)
    warnings = warnings + unused_control_and_checks(P, res.unpositioned) + thin_self_calibration(P, net)
    res.warnings = warnings
    res.converged = n_ok >= 2 or (n_ok >= 1 and len(P.control) > 0)
    res.message = (f"approximation: {n_ok} of {m} photos oriented, {int(net.known.sum())} of {n} points "
                   f"positioned, {len(res.screened)} marks screened out")
    res.timing = {"approximation": time.perf_counter() - t_start}
    return res


#: points whose spread across their line is below this share of their length lie on a line
LINE_SHARE = 1e-3


def on_a_line(P, net: Network, used: np.ndarray) -> None:
    """Refuse a network whose positioned points lie on one straight line
    (ProjectError): photos turn freely about it, no adjustment can converge."""
    X = net.xyz[net.known]
    if len(X) < 3:
        return
    sv = np.linalg.svd(X - X.mean(0), compute_uv=False)
    if sv[0] > 0 and sv[1] < LINE_SHARE * sv[0]:
        raise ProjectError(f"the {len(X)} points positioned lie on one straight line (their spread across it is "
                           f"{sv[1] / sv[0]:.2g} of their length): the photos cannot be oriented about a line (the "
                           "rotation about it is free); mark points off the line")


#: photos a camera that estimates its interior needs (from different directions, some rolled)
MIN_SELF_CALIBRATION_PHOTOS = 3


def thin_self_calibration(P, net: Network) -> list:
    """Warnings for cameras that estimate interior terms from fewer than
    MIN_SELF_CALIBRATION_PHOTOS oriented photos (a pair does not separate c and
    the principal point from the poses): the adjustment may not converge."""
    out = []
    cams = np.array([ph.camera for ph in P.photos], int)
    for k, cam in enumerate(P.cameras):
        n_or = int(np.sum(net.oriented & (cams == k)))
        if cam.estimate and 0 < n_or < MIN_SELF_CALIBRATION_PHOTOS:
            out.append(f"camera {cam.id} estimates {' '.join(cam.estimate)} from {n_or} photo(s): a "
                       f"self-calibration needs {MIN_SELF_CALIBRATION_PHOTOS} or more photos from different "
                       "directions (some rolled by 90 deg); hold these parameters fixed (the camera's estimate) "
                       "or add photos")
    return out


def unused_control_and_checks(P, unpositioned: dict) -> list:
    """Warnings for the control points and check points that the solution cannot
    use (not marked, on one photo only, ...): their coordinates would otherwise be
    dropped without a word (a control point whose id differs from its marks' by a
    letter, a check point of another project)."""
    out = []
    for what, table, effect in (("control point", P.control, "its coordinates are not used"),
                                ("check point", P.checkpoints, "no difference is computed for it")):
        if not len(table):
            continue
        ids = [P.point_ids[j] for j in table.point if P.point_ids[j] in unpositioned]
        if ids:
            whys = "; ".join(f"{pid}: {unpositioned[pid]}" for pid in ids[:NAMED])
            more = f"; and {len(ids) - NAMED} more" if len(ids) > NAMED else ""
            out.append(f"{len(ids)} {what}(s) of {len(table)} cannot be positioned, {effect} ({whys}{more})")
    return out
