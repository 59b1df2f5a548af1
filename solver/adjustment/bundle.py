"""Self-calibrating bundle adjustment.

``adjust(project, start)`` refines every oriented photo (R, X0), every
positioned point and the estimated parameters of every camera
(``Camera.estimate``, any subset of c x0 y0 k1 k2 k3 p1 p2 b1 b2, optional
a-priori values and sigmas ``Camera.prior_sigma``) so that the weighted sum of
squared mark residuals (plus control, scale bar and camera prior terms) is
least.

* Observation model: the correction form of project-tables.md, residual in
  the image plane of the measured point (solver/adjustment/collinearity.py);
  this is DBAT's residual and reproduces its sigma0 on the camcal project.
* Solution: the generic Levenberg-Marquardt of solver/numerics/lm.py
  (Marquardt's diagonal damping of the full normal matrix, Nielsen's damping
  update) on the problem of solver/adjustment/problem.py, with analytic
  Jacobians; each step solves the reduced normal equations after eliminating
  the 3x3 point blocks (solver/adjustment/normal.py), Jacobi-scaled and
  Cholesky-factored.  Rotation updates are multiplicative (R <- exp([d]x) R),
  so no angle is ever singular.
* Convergence: when no parameter changes by more than ``tolerance`` times its
  (conditional) standard deviation, or the cost stops decreasing (relative
  1e-12).  Divergence (damping beyond 1e10, no convergence within
  ``max_iterations``, points behind their cameras, non-finite values) stops
  the iteration and is reported: ``converged`` False, ``status`` (an
  ``lm.Termination``) and ``message`` saying why, with the last consistent
  state (never a half-updated one).
* Options: :class:`solver.adjustment.options.AdjustOptions` (validated).
* Datum: datum.py; statistics: precision.py; blunders: blunders.py (this
  module orchestrates them; they never call back into it).
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable, Optional

import numpy as np

from ..numerics.lm import LMRun, Termination
from ..project import Project
from ..result import Result
from . import blunders
from . import collinearity as col
from . import precision
from .normal import Factor, Reduced
from .options import AdjustOptions
from .problem import Problem, iterate

#: points named in the message about rays that do not intersect
WEAK_POINTS_NAMED = 10


@dataclass
class AdjustmentState:
    """What one adjustment leaves for its precision, its blunder detection and
    diagnostics (``Result.adjustment``; not part of the result JSON)."""

    problem: Problem
    run: LMRun  # the final state, its linearisation, iterations, status
    options: AdjustOptions
    reduced: Optional[Reduced] = None  # the undamped reduced system of run.lin (the precision reuses it)
    factor: Optional[Factor] = None  # its Cholesky factor (when regular)
    covariance: Optional[precision.Covariance] = None


def message(status: Termination, iterations: int, max_iterations: int, lam: float = float("nan"),
            behind: int = 0) -> str:
    """The words of a termination status (like scipy's message table)."""
    if status == Termination.CONVERGED:
        return f"converged after {iterations} iterations"
    if status == Termination.MAX_ITERATIONS:
        return f"did not converge within {max_iterations} iterations"
    if status == Termination.NO_DESCENT:
        return (f"diverged: no step reduces the residuals any more (damping {lam:.1e}) after "
                f"{iterations} iterations; the approximations may be wrong")
    if status == Termination.NON_FINITE_START:
        return "the start gives non-finite residuals (a point at a photo's centre?)"
    if status == Termination.CANCELLED:
        return f"cancelled after {iterations} iterations"
    if status == Termination.REJECTED:
        return f"diverged: {behind} marks have their point behind the camera"
    return "rank deficient"


def adjust(project: Project, start: Result, *, progress: Optional[Callable[[str, float], None]] = None,
           should_stop: Optional[Callable[[], bool]] = None, mark_mask: Optional[np.ndarray] = None,
           **options) -> Result:
    """Bundle adjustment of ``project`` from the approximations in ``start``.

    options: the fields of :class:`AdjustOptions` (max_iterations, tolerance,
    lambda0, datum, datum_points, precision, blunders, critical_value,
    mark_weights); an unknown or invalid one raises TypeError or ValueError.
    mark_mask: the marks that take part (default all).
    Returns a Result with stage "adjustment"; ``result.adjustment`` holds the
    :class:`AdjustmentState`.
    """
    opt = AdjustOptions.from_kwargs(**options)
    t0 = time.perf_counter()
    prob = Problem(project, start, mark_mask, opt.datum, opt.datum_points, opt.mark_weights)
    state0 = (start.camera_params.copy(), start.R.copy(), start.X0.copy(), prob.xyz0.copy())
    run = iterate(prob, state0, **opt.lm(), progress=progress, should_stop=should_stop)
    adj = AdjustmentState(prob, run, opt)
    msg = message(run.status, run.iterations, opt.max_iterations, run.lam, run.lin.violations
                  if run.status == Termination.REJECTED else 0)
    if run.status != Termination.CANCELLED:
        rank = _rank_check(adj)
        if rank:
            msg = rank if run.converged else f"{msg}; {rank}"
            if run.converged:
                run.status = Termination.SINGULAR
    t1 = time.perf_counter()
    result = _make_result(project, start, prob, run, msg)
    result.timing = {"adjustment": t1 - t0}
    result.adjustment = adj
    if result.converged and opt.precision:
        t2 = time.perf_counter()
        adj.covariance = precision.compute(prob, run.lin, run.state, result, adj.reduced, adj.factor)
        result.timing["precision"] = time.perf_counter() - t2
    if result.converged and opt.blunders and opt.mark_weights is None:
        t3 = time.perf_counter()
        blunders.detect(project, start, adj, result, readjust=adjust)
        result.timing["blunders"] = time.perf_counter() - t3
    prob.forget()  # the caches are not kept in the result
    return result


def _rank_check(adj: AdjustmentState) -> str:
    """'' when the undamped reduced system is regular (its factor kept), else why not."""
    prob, lin = adj.problem, adj.run.lin
    try:
        adj.reduced = prob.reduced_system(lin, 0.0)
        msg, adj.factor = precision.rank_check(prob, adj.reduced.S)
    except np.linalg.LinAlgError:
        msg = "rank deficient: singular point blocks"
    weak = precision.weak_points(prob, lin)
    if weak:
        msg = (msg + "; " if msg else "rank deficient: ") + (
            "points whose rays do not intersect (nearly parallel): " + ", ".join(weak[:WEAK_POINTS_NAMED])
            + (" ..." if len(weak) > WEAK_POINTS_NAMED else ""))
    return msg or ""


def _make_result(project: Project, start: Result, prob: Problem, run: LMRun, msg: str) -> Result:
    cam_params, R, X0, xyz = run.state
    P = project
    m = P.n_photos
    photo_ok = np.zeros(m, bool)
    photo_ok[prob.ph_adj] = True
    point_ok = prob.adj_pt.copy()
    xyz_out = np.where(point_ok[:, None], xyz, np.nan)
    R_out = np.where(photo_ok[:, None, None], R, np.nan)
    X0_out = np.where(photo_ok[:, None], X0, np.nan)
    lin = run.lin
    resid = np.full((len(P.marks), 2), np.nan)
    resid[prob.mark_idx] = col.residuals_px(lin.v_mm, prob.pixel_mm)
    used = np.zeros(len(P.marks), bool)
    used[prob.mark_idx] = True
    red = max(prob.redundancy, 0)
    s0 = float(np.sqrt(lin.cost / red)) if red > 0 else float("nan")
    rv = resid[used]
    rms = float(np.sqrt(np.mean(rv ** 2))) if len(rv) else float("nan")
    unoriented = dict(start.unoriented)
    unoriented.update(prob.unoriented)
    unpositioned = dict(start.unpositioned)
    unpositioned.update(prob.unpositioned)
    r = Result(project=P, camera_params=cam_params, R=R_out, X0=X0_out, xyz=xyz_out, photo_ok=photo_ok,
               point_ok=point_ok, method=list(start.method) if start.method else [""] * m,
               unoriented=unoriented, unpositioned=unpositioned, stage="adjustment",
               converged=bool(run.converged), iterations=int(run.iterations), message=msg,
               datum=prob.datum.description, sigma0=s0, redundancy=int(prob.redundancy), rms_px=rms,
               residuals_px=resid, used_marks=used, warnings=list(prob.warnings), status=int(run.status))
    if not run.converged:
        r.warnings.append(msg)
    return r
