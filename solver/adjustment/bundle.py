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
  update; undamped Gauss-Newton steps once the linear model holds, chord steps
  from the last factor while they shrink fast) on the problem of
  solver/adjustment/problem.py, with analytic Jacobians; each step solves the
  reduced normal equations after eliminating the 3x3 point blocks
  (solver/adjustment/normal.py), Jacobi-scaled and Cholesky-factored.
  Rotation updates are multiplicative (R <- exp([d]x) R), so no angle is ever
  singular.
* Convergence: when the step solved at a fresh linearisation changes no
  estimable function by more than ``tolerance`` times its standard deviation
  (``sqrt(d^T N d) / sigma0``, the same in every datum: sound for free
  networks); a step that can no longer lower the cost measurably (relative
  1e-12) is followed by chord steps until one is below the tolerance.  The
  last, converged step is taken without a new linearisation, and the rank
  check reuses that linearisation's undamped factor.  Free networks: every step is projected onto the inner-constraint
  datum with the Helmert basis of the current state (problem.py).  Divergence (damping beyond 1e10, no convergence within
  ``max_iterations``, points behind their cameras, non-finite values) stops
  the iteration and is reported: ``converged`` False, ``status`` (an
  ``lm.Termination``) and ``message`` saying why, with the last consistent
  state (never a half-updated one).
* Options: :class:`solver.adjustment.options.AdjustOptions` (validated).
* Blunders (blunders.py): the solution returned is the clean one, the flagged
  marks left out (weight zero) and reported with their residuals, normalised
  residuals and reasons; the marks the approximation screened start outside
  the least-squares solution and are tested back in (``keep_flagged``: the
  least-squares solution of all marks instead).
* Datum: datum.py; statistics: precision.py; blunders: blunders.py (this
  module orchestrates them; they never call back into it).
* Timing (``result.timing``): adjustment (setup, the least-squares iteration,
  rank check), precision (the covariance of the solution returned), blunders
  (the rest of the detection).
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable, Optional

import numpy as np

from ..numerics.lm import LMRun, Termination
from ..numerics.rows import put_rows
from ..project import Project
from ..result import Result
from . import blunders
from . import collinearity as col
from . import precision
from .normal import Factor, Reduced
from .options import AdjustOptions
from .problem import MIN_PHOTO_MARKS, Problem, iterate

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
    lambda0, datum, datum_points, precision, blunders, keep_flagged,
    critical_value, mark_weights); an unknown or invalid one raises TypeError or
    ValueError.  mark_mask: the marks that take part (default all).

    With ``blunders`` (the default) the returned solution is the clean one: the
    flagged marks are left out (weight zero) and reported in ``result.flagged``
    with their residuals and normalised residuals in that solution and a reason;
    with ``keep_flagged`` the least-squares solution of all marks is returned and
    the flags only reported.  Returns a Result with stage "adjustment";
    ``result.adjustment`` holds the :class:`AdjustmentState`.
    """
    opt = AdjustOptions.from_kwargs(**options)
    t0 = time.perf_counter()
    prob = Problem(project, start, mark_mask, opt.datum, opt.datum_points, opt.mark_weights)
    detecting = opt.blunders and opt.mark_weights is None
    # the approximation's screened marks are left out from the start (the detection tests them)
    state0 = (start.camera_params.copy(), start.R.copy(), start.X0.copy(), prob.xyz0.copy())
    pre = blunders.screened_start(prob, start.screened, state0) if detecting and not opt.keep_flagged else None
    run = iterate(prob, state0, **opt.lm(), progress=progress, should_stop=should_stop)
    adj = AdjustmentState(prob, run, opt)
    msg = message(run.status, run.iterations, opt.max_iterations, run.lam, run.lin.violations
                  if run.status == Termination.REJECTED else 0)
    rank = ""
    if run.status != Termination.CANCELLED:
        rank = _rank_check(adj)
        if rank:
            msg = rank if run.converged else f"{msg}; {rank}"
            if run.converged:
                run.status = Termination.SINGULAR
    t1 = time.perf_counter()
    result = _make_result(project, start, prob, run, msg)
    timing = {"adjustment": t1 - t0}
    cov = None
    t_cov = 0.0
    # wrong marks the approximation did not screen can keep the least squares of every mark from
    # converging (an aerial block's held its cost for the last of its iterations, the steps not
    # shrinking): the detection starts from where it stopped too, and the result is the clean
    # solution's, converged or not
    stalled = (detecting and not opt.keep_flagged and run.status == Termination.MAX_ITERATIONS
               and run.lin is not None and np.isfinite(run.lin.cost) and not rank)
    if (result.converged or stalled) and detecting:
        t2 = time.perf_counter()
        if progress is not None:
            progress("blunders", 0.96)
        scr = blunders.detect(adj, opt)
        exclude = scr.run is not None and not opt.keep_flagged
        if exclude:  # the clean solution is the result (its reduced system and factor with it)
            adj.run = scr.run
            adj.reduced, adj.factor = prob.undamped(scr.run.lin) or (None, None)
            if stalled:
                msg = (f"converged after {run.iterations} iterations and {scr.run.iterations} without the flagged "
                       f"marks (the least squares of every mark did not converge within {opt.max_iterations})")
            result = _make_result(project, start, prob, scr.run, msg, iterations=run.iterations)
            result.unpositioned.update(scr.unpositioned)
            cov, t_cov = scr.covariance, scr.seconds_covariance
        else:
            prob.leave_out(np.zeros(len(prob.mark_idx), bool) if pre is None else pre)
            cov, t_cov = scr.covariance_ls, scr.seconds_covariance_ls
            if adj.run.lin is None:  # released by the detection: linearised again for the precision
                adj.run.lin = prob.linearise(adj.run.state)
        result.flagged = blunders.flag_entries(project, scr, result.used_marks)
        result.redundancy_numbers = scr.redundancy if exclude else scr.redundancy_ls
        result.warnings += scr.warnings
        # (a photo the approximation could not orient: the detection never saw its marks)
        result.unoriented.update(blunders.unoriented_swaps(prob, adj.run.state, result.unoriented,
                                                           result.sigma0 if np.isfinite(result.sigma0) else 1.0))
        if result.flagged:
            n_out = sum(f["excluded"] for f in result.flagged)
            result.warnings.append(f"{len(result.flagged)} marks flagged as blunders (normalised residual above "
                                   f"{opt.critical_value:g})" + (f", {n_out} left out of the solution" if n_out
                                                                 else ", kept in the solution"))
        timing["blunders"] = time.perf_counter() - t2 - t_cov
    if result.converged and opt.precision:
        t3 = time.perf_counter()
        if cov is None:
            cov = precision.covariance(prob, adj.run.lin, adj.run.state, adj.reduced, adj.factor)
        else:  # (the detection's covariance: its tests did not need the free network's inner blocks)
            precision.add_inner(prob, adj.run.lin, adj.run.state, cov)
        precision.fill(prob, cov, adj.run.state, result)
        timing["precision"] = time.perf_counter() - t3 + t_cov
    elif result.converged:
        result.scalebars = precision.scalebars(prob, adj.run.state, None, result.sigma0)
    adj.covariance = cov
    result.timing = timing
    result.adjustment = adj
    prob.forget()  # the caches are not kept in the result
    return result


def _rank_check(adj: AdjustmentState) -> str:
    """'' when the undamped reduced system is regular (its factor kept), else why not."""
    prob, lin = adj.problem, adj.run.lin
    try:
        done = prob.undamped(lin)  # the convergence test's undamped solve at this state
        adj.reduced = done[0] if done is not None else prob.reduced_system(lin, 0.0)
        msg, adj.factor = precision.rank_check(prob, adj.reduced.S, None if done is None else done[1])
    except np.linalg.LinAlgError:
        msg = "rank deficient: singular point blocks"
    weak = precision.weak_points(prob, lin)
    if weak:
        msg = (msg + "; " if msg else "rank deficient: ") + (
            "points whose rays do not intersect (nearly parallel): " + ", ".join(weak[:WEAK_POINTS_NAMED])
            + (" ..." if len(weak) > WEAK_POINTS_NAMED else ""))
    return msg or ""


def _make_result(project: Project, start: Result, prob: Problem, run: LMRun, msg: str,
                 iterations: Optional[int] = None) -> Result:
    """The result of ``run`` on ``prob`` as the problem stands (marks left out
    unused, frozen photos and points not determined)."""
    cam_params, R, X0, xyz = run.state
    P = project
    m = P.n_photos
    photo_ok = np.zeros(m, bool)
    photo_ok[prob.ph_adj] = True
    photo_ok &= ~prob.frozen_photo
    point_ok = prob.adj_pt & ~prob.frozen_point
    xyz_out = np.where(point_ok[:, None], xyz, np.nan)
    R_out = np.where(photo_ok[:, None, None], R, np.nan)
    X0_out = np.where(photo_ok[:, None], X0, np.nan)
    lin = run.lin
    live = ~prob.out
    resid = np.full((len(P.marks), 2), np.nan)
    put_rows(resid, prob.mark_idx[live], col.residuals_px(lin.v_mm[live], prob.pixel_mm[live]))
    used = np.zeros(len(P.marks), bool)
    used[prob.mark_idx[live]] = True
    red = max(prob.redundancy, 0)
    s0 = float(np.sqrt(lin.cost / red)) if red > 0 else float("nan")
    rv = resid[used]
    rms = float(np.sqrt(np.mean(rv ** 2))) if len(rv) else float("nan")
    unoriented = dict(start.unoriented)
    unoriented.update(prob.unoriented)
    unpositioned = dict(start.unpositioned)
    unpositioned.update(prob.unpositioned)
    if prob.out.any():  # what leaving the flagged marks out cost
        st = prob.st
        n_fl_ph = np.bincount(st.mk_photo[prob.out], minlength=m)
        for i in np.flatnonzero(prob.frozen_photo):
            unoriented[P.photos[i].id] = (f"{n_fl_ph[i]} of its {np.count_nonzero(st.mk_photo == i)} marks flagged "
                                          f"or unusable: too few left ({MIN_PHOTO_MARKS} needed)")
        n_fl_pt = np.bincount(st.mk_point[prob.out & ~prob.frozen_photo[st.mk_photo]], minlength=P.n_points)
        for j in np.flatnonzero(prob.frozen_point):
            unpositioned[P.point_ids[j]] = (f"{n_fl_pt[j]} of its {np.count_nonzero(st.mk_point == j)} marks "
                                            "flagged: fewer than two rays left")
    r = Result(project=P, camera_params=cam_params, R=R_out, X0=X0_out, xyz=xyz_out, photo_ok=photo_ok,
               point_ok=point_ok, method=list(start.method) if start.method else [""] * m,
               unoriented=unoriented, unpositioned=unpositioned, stage="adjustment",
               converged=bool(run.converged), iterations=int(run.iterations if iterations is None else iterations),
               message=msg,
               datum=prob.datum.description, sigma0=s0, redundancy=int(prob.redundancy), rms_px=rms,
               residuals_px=resid, used_marks=used, warnings=list(prob.warnings), status=int(run.status))
    if not run.converged:
        r.warnings.append(msg)
    return r
