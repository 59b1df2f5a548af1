"""Solving while the user marks: a quick re-solve from the last solution, and
the full solve that leaves the flagged marks out.

Two entry points, both at the pipeline's layer (they compose
:func:`solver.pipeline.solve`, :func:`solver.adjustment.bundle.adjust` and
the intersection of rays):

* :func:`resolve` -- after one change of the marks (a new, moved or deleted
  mark), the solution again, fast: a *warm start* from the previous Result
  (photos, points and camera parameters matched by their ids; a point that
  has just got its second ray on oriented photos is intersected from its
  rays), then at most :data:`LIVE_ITERATIONS` Levenberg-Marquardt iterations
  with the precision and the blunder detection *deferred* to the full solve
  (the structure of the problem is the previous one plus the new mark, so
  one or two iterations converge).  A photo that has just got enough marks
  to be oriented, or no usable previous solution, makes it a *cold* solve
  (the whole approximation), reported as such in ``Result.live``.
* :func:`solve` -- the full solve (approximation, adjustment, precision,
  blunders): the adjustment's solution leaves out the marks it flags; those the
  user has put back (``protect``) are kept in; each flag says whether it is
  left out, why (its normalised residual w against the critical value), and
  its residual against the clean solution.

``Result.live`` (a dict) says how a result was made: ``start`` ("warm" or
"cold"), ``why`` (for a cold start), ``new_points`` (intersected),
``seconds``.
"""
from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from . import pipeline
from .geometry.intersection import intersect, rays
from .project import Project
from .result import Result
from .sensor import camera as cm

#: Levenberg-Marquardt iterations of a live re-solve (a warm start converges in one or two)
LIVE_ITERATIONS = 5
#: common points the first pair of photos needs (the relative orientation): approximation.models.MIN_PAIR
#: (not imported, to keep scipy out of the add-on's start; tests/solver/test_live.py checks they agree)
MIN_PAIR_POINTS = 8
#: marks of positioned points a further photo needs to be oriented: approximation.growth.MIN_RESECT
MIN_PHOTO_MARKS = 5
#: normalised residual above which the adjustment flags a mark (its default critical value)
CRITICAL_W = 4.0


# -- the full solve, flagged marks excluded --------------------------------------------------------
def solve(project: Project, *, mark_mask=None, protect=None, exclude_flagged: bool = True, progress=None,
          should_stop=None, first=None, previous: Result | None = None, **options) -> Result:
    """The full solve of ``project`` (marks outside ``mark_mask`` left out).  The
    adjustment leaves out the marks its blunder detection flags
    (solver.adjustment.adjust); those in ``protect`` (bool per mark: the user
    vouches for them) are put back: the solution is then adjusted again with every
    other flagged mark left out and the protected ones in, flagged but kept
    (``excluded`` False).  ``exclude_flagged`` False keeps every mark in
    (``keep_flagged``).  ``options`` go to :func:`solver.pipeline.solve`
    (no_control, approx_only, ...), or to ``first`` when given (a function like it
    that makes the first pass).  With ``previous`` (the last live solution) the
    adjustment starts from it when every photo it can orient is oriented there (no
    approximation from nothing); else, or when that does not converge, from the
    approximation."""
    t0 = time.perf_counter()
    n = len(project.marks)
    keep = np.ones(n, bool) if mark_mask is None else np.asarray(mark_mask, bool).copy()
    protect = np.zeros(n, bool) if protect is None else np.asarray(protect, bool)
    options = {k: v for k, v in options.items() if k != "drop_flagged"}
    if not exclude_flagged:
        options["keep_flagged"] = True
    adjust_opts = {k: v for k, v in options.items() if k not in ("no_control", "approx_only")}
    work = project.without_control() if options.get("no_control") else project
    start, why, _n = warm_start(work, previous, keep) if previous is not None and not options.get(
        "approx_only") else (None, "", 0)
    if start is not None:  # from the live solution: no approximation from nothing
        result = adjust(work, start, progress=progress, should_stop=should_stop, mark_mask=keep, **adjust_opts)
        if not result.converged:
            start = None
    if start is None:
        result = _cold(project, keep, progress=progress, should_stop=should_stop, first=first, **options)
    back = [fl for fl in result.flagged if fl.get("excluded") and protect[fl["mark"]]]
    if back and result.stage == "adjustment" and not (should_stop and should_stop()):
        out = [fl for fl in result.flagged if fl.get("excluded") and not protect[fl["mark"]]]
        for fl in out:
            keep[fl["mark"]] = False
        again = adjust(work, result, progress=progress, should_stop=should_stop, mark_mask=keep,
                       **{**adjust_opts, "keep_flagged": True})
        if again.converged or not result.converged:
            kept = [{**fl, "excluded": False} for fl in again.flagged]
            again.flagged = sorted(out + kept, key=lambda f: -f["w"] if np.isfinite(f["w"]) else 0.0)
            again.warnings.append(f"{len(back)} flagged marks put back by the user are kept in the solution")
            result = replace(again, screened=result.screened, timing=result.timing)
    for fl in result.flagged:
        fl["excluded"] = bool(fl.get("excluded", False))
        fl["reason"] = explain(fl)
    result.timing = {**result.timing, "total": time.perf_counter() - t0}
    result.live = {"start": "warm" if start is not None else "cold", "why": "full solve", "new_points": 0,
                   "seconds": result.timing["total"]}
    return result


def adjust(*args, **kwargs):
    """solver.adjustment.bundle.adjust, imported when first used (scipy is slow to import)."""
    from .adjustment.bundle import adjust as _adjust
    return _adjust(*args, **kwargs)


def explain(fl: dict) -> str:
    """A flag's reason in words, with its w (after the adjustment's own reason, when it gives one)."""
    w = float(fl.get("w", np.nan))
    what = "left out of the solution" if fl.get("excluded") else "kept in the solution"
    base = (f"normalised residual w = {w:.1f}: its residual is {w:.1f} times its standard deviation (above "
            f"{CRITICAL_W:g} flags a blunder); {what}")
    own = str(fl.get("reason", "") or "")
    return base if not own or "normalised residual w =" in own else f"{own}; {base}"


def _cold(project, keep, *, progress=None, should_stop=None, first=None, **options) -> Result:
    """pipeline.solve (or ``first``) on the marks in ``keep``, returned as a Result of the whole project."""
    options = {k: v for k, v in options.items() if k != "drop_flagged"}
    first = first or pipeline.solve
    if keep.all():
        return first(project, progress=progress, should_stop=should_stop, **options)
    sub = project.with_marks(project.marks.subset(keep))
    r = first(sub, progress=progress, should_stop=should_stop, **options)
    if r.stage != "adjustment" or not r.photo_ok.any():
        return _remap_marks(r, project, keep)
    adjust_opts = {k: v for k, v in options.items() if k not in ("no_control", "approx_only")}
    work = project.without_control() if options.get("no_control") else project
    screened = _remap_screened(r.screened, keep)  # (the adjustment leaves them out from the start)
    again = adjust(work, replace(r, screened=screened), should_stop=should_stop, mark_mask=keep, **adjust_opts)
    again.timing = {**r.timing, "total": r.timing.get("total", 0.0) + again.timing.get("adjustment", 0.0)}
    again.screened = screened
    return again


def _remap_screened(screened: list, keep) -> list:
    """The screened marks of a project restricted to the marks in ``keep``, indexed in the whole project."""
    idx = np.flatnonzero(keep)
    return [{**s, "mark": int(idx[s["mark"]])} for s in screened]


def _remap_marks(r: Result, project: Project, keep) -> Result:
    """A Result of a project restricted to the marks in ``keep``, for the whole project."""
    idx = np.flatnonzero(keep)
    n = len(project.marks)
    res = None
    if r.residuals_px is not None:
        res = np.full((n, 2), np.nan)
        res[idx] = r.residuals_px
    used = None
    if r.used_marks is not None:
        used = np.zeros(n, bool)
        used[idx] = r.used_marks
    flagged = [{**fl, "mark": int(idx[fl["mark"]])} for fl in r.flagged]
    return replace(r, project=project, residuals_px=res, used_marks=used, flagged=flagged,
                   screened=_remap_screened(r.screened, keep))


# -- the live re-solve -----------------------------------------------------------------------------
def warm_start(project: Project, previous: Result, mark_mask=None):
    """Start values for ``project`` from ``previous`` (matched by photo, point and
    camera ids).  Returns ``(start, why)``: ``start`` a Result (stage
    "approximation") or None when a cold start is needed, ``why`` saying why,
    ``new_points`` how many points were intersected for it."""
    if previous is None:
        return None, "no previous solution", 0
    if not previous.photo_ok.any():
        return None, "no photo was oriented before", 0
    P, Q = project, previous.project
    n = len(P.marks)
    keep = np.ones(n, bool) if mark_mask is None else np.asarray(mark_mask, bool)
    start = Result(project=P, camera_params=np.array([c.params for c in P.cameras], float).reshape(-1, 10),
                   R=np.full((P.n_photos, 3, 3), np.nan), X0=np.full((P.n_photos, 3), np.nan),
                   xyz=np.full((P.n_points, 3), np.nan), photo_ok=np.zeros(P.n_photos, bool),
                   point_ok=np.zeros(P.n_points, bool), method=[""] * P.n_photos)
    cam_of = {c.id: k for k, c in enumerate(Q.cameras)}
    for k, cam in enumerate(P.cameras):
        q = cam_of.get(cam.id)
        if q is not None:  # estimated parameters from the last solution, fixed ones as given now
            est = cam.estimated_mask()
            start.camera_params[k, est] = previous.camera_params[q, est]
    ph_of = {p.id: i for i, p in enumerate(Q.photos)}
    for i, ph in enumerate(P.photos):
        q = ph_of.get(ph.id)
        if q is not None and previous.photo_ok[q]:
            start.R[i], start.X0[i] = previous.R[q], previous.X0[q]
            start.photo_ok[i] = True
            start.method[i] = previous.method[q] if q < len(previous.method) else ""
    pt_of = {pid: j for j, pid in enumerate(Q.point_ids)}
    for j, pid in enumerate(P.point_ids):
        q = pt_of.get(pid)
        if q is not None and previous.point_ok[q]:
            start.xyz[j] = previous.xyz[q]
            start.point_ok[j] = True
    m = P.marks
    on_oriented = keep & start.photo_ok[m.photo]
    # a photo that is not oriented but now could be: the approximation orients it (cold)
    known_rays = np.bincount(m.photo[keep & start.point_ok[m.point]], minlength=P.n_photos)
    can = ~start.photo_ok & (known_rays >= MIN_PHOTO_MARKS)
    if can.any():
        names = ", ".join(P.photos[i].id for i in np.flatnonzero(can)[:5])
        return None, f"photo(s) {names} can be oriented now", 0
    # points with two rays or more on oriented photos and no position yet: intersect them
    rays_n = np.bincount(m.point[on_oriented], minlength=P.n_points)
    new = ~start.point_ok & (rays_n >= 2)
    n_new = 0
    if new.any():
        sel = np.flatnonzero(on_oriented & new[m.point])
        xyz, nr, _angle = intersect(m.point[sel], start.X0[m.photo[sel]], mark_rays(P, start, sel), P.n_points)
        ok = new & (nr >= 2) & np.all(np.isfinite(xyz), axis=1)
        start.xyz[ok] = xyz[ok]
        start.point_ok |= ok
        n_new = int(ok.sum())
    return start, "", n_new


def mark_rays(project: Project, start: Result, sel: np.ndarray) -> np.ndarray:
    """Unit ray directions (object frame) of the marks ``sel`` on oriented photos of ``start``."""
    m = project.marks
    d = np.empty((len(sel), 3))
    cam_of_mark = project.photo_camera()[m.photo[sel]]
    for k in np.unique(cam_of_mark):
        cam = project.cameras[k]
        p = start.camera_params[k]
        s = cam_of_mark == k
        ideal = cm.undistort(cm.pixel_to_image(m.xy_px[sel[s]], cam), p)
        d[s, :2] = ideal
        d[s, 2] = -p[0]
    return rays(start.R[m.photo[sel]], d)


def resolve(project: Project, previous: Result | None, *, mark_mask=None, progress=None, should_stop=None,
            max_iterations: int = LIVE_ITERATIONS, cold_options=None, **options) -> Result:
    """The solution of ``project`` after a small change, from ``previous``: a warm
    start and a few iterations without precision and blunder detection, or a
    cold (full) solve when the warm start cannot be made (see the module
    docstring).  ``options`` go to the adjustment (datum, ...);
    ``cold_options`` to pipeline.solve when it is a cold start."""
    t0 = time.perf_counter()
    n = len(project.marks)
    keep = np.ones(n, bool) if mark_mask is None else np.asarray(mark_mask, bool)
    start, why, n_new = warm_start(project, previous, keep)
    if start is None:
        r = _cold(project, keep, progress=progress, should_stop=should_stop, **(cold_options or {}))
        r.live = {"start": "cold", "why": why, "new_points": 0, "seconds": time.perf_counter() - t0}
        return r
    r = adjust(project, start, progress=progress, should_stop=should_stop, mark_mask=keep,
               max_iterations=max_iterations, precision=False, blunders=False, **options)
    if r.message.startswith("diverged") or not r.photo_ok.any():
        why = f"the warm start did not hold ({r.message})"
        r = _cold(project, keep, should_stop=should_stop, **(cold_options or {}))
        r.live = {"start": "cold", "why": why, "new_points": 0, "seconds": time.perf_counter() - t0}
        return r
    r.live = {"start": "warm", "why": "", "new_points": n_new, "seconds": time.perf_counter() - t0}
    r.timing = {**r.timing, "total": r.live["seconds"]}
    return r
