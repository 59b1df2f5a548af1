"""Blunder detection that ends in a clean solution.

For every mark the cofactor of its residuals is ``Q_vv = I - J Q_xx J^T``
(2x2, in units of the a-priori sigma); its diagonal holds the redundancy
numbers r (how much of an error in that coordinate shows in its own residual;
they sum to the redundancy).  The normalised residual of a coordinate
(Baarda's w; Pope's tau when divided by an estimated sigma0, which is what
is reported as ``w``) is ``w = v / (sigma0 sigma sqrt(r))``; of a mark left
out of the solution, its standardised predicted residual
``v / (sigma0 sigma sqrt(1 + J Q J^T))``.  ``J Q_xx J^T`` is formed block by
block (:func:`mark_cofactors`): the reduced part from ``Q_rr``, the point part
from the point's 3x3 block and the cross terms from the mark's pairs with the
other units of its point, for every mark of the problem at once.

A single least-squares pass spreads a gross error over its neighbours
(masking and swamping), so :func:`detect` does, on the adjustment's own
problem (the structure of the normal equations is never rebuilt; left-out
marks are weights of zero, warm starts throughout):

0. the least-squares solution itself leaves out the marks the approximation
   screened (:func:`screened_start`: a mark hundreds of pixels off or swapped ids
   can keep it from converging), where that leaves their points three rays;
1. normalised residuals of the least-squares solution (its covariance: the
   precision's when nothing is found), over a robust sigma0 (1.4826 x median
   |w|, then the RMS of those within the critical value), the marks it left out
   by their standardised predicted residuals; nothing more if none exceeds the
   critical value and none was left out;
2. if the least-squares solution is visibly distorted (its sigma0 well above
   the robust one, or many marks beyond): robust reweighting (weights
   min(1, (ROBUST_C/|w|)^2)) by one Levenberg-Marquardt run that renews the
   weights after every step and stops once the marks beyond the critical value
   hardly change (a loose tolerance: the clean passes finish the job);
3. clean passes: the marks beyond the critical value left out (weight zero;
   points left with one ray and photos with fewer than three marks are frozen:
   intersected anew from the best pair of their rays or oriented anew from the
   clean network, the candidates that fit go back; photos the candidates leave
   undetermined are frozen too, also where the marks left fix them so barely
   that the left-out ones' predictions are void), one Gauss-Newton step, every
   mark tested again in that solution: used marks by their normalised residual,
   left-out ones by their standardised predicted residual; a pass bent by a
   mark that came back (its sigma0 well above the test's) leaves out only the
   marks beyond the critical value scaled by that ratio; until the set stays (at
   most CLEAN_PASSES), then the last pass converged: the solution returned;
   should marks still move then, the left-out ones that fit it (and the rays of
   a frozen point that meet again) go back in one more converged pass.

What cannot be tested is said so instead of flagged: a coordinate whose
redundancy number is below MIN_TESTABLE_REDUNDANCY, and every mark of a
point with only two rays (its two marks share one discrepancy: which of them
is wrong cannot be told).  Such a pair is left out when its rays miss each
other by more than REORIENT_SIGMAS critical values (one of them is wrong, and
it would bend the photos); a point left with rays no two of which meet is then
named (unpositioned, and why), none of its marks flagged.  Flagged marks get a
reason: a wrong point id (the mark fits another point's projection on that
photo), two ids swapped on a photo, x and y swapped on a photo (its marks fit a
resection with x and y exchanged), or a residual of so many pixels.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable, NamedTuple, Optional

import numpy as np

from ..estimators.coplanarity import reduced_vectors
from ..estimators.resection import XY_SWAP_MIN_MARKS, resect, xy_swap_reason
from ..numerics.lm import LMRun
from ..numerics.rows import put_rows, row_all, row_any, row_max, row_sum
from ..project import Project
from ..sensor import camera as cm
from . import collinearity as col
from .options import AdjustOptions
from . import deletion
from .deletion import Deletion, Singular
from .normal import Factor, Reduced
from .precision import Covariance, coupled_blocks, coupling_matrix, covariance
from .problem import Linearised, Problem, State, iterate

#: robust weights min(1, (ROBUST_C / |tau|)^2) (in units of sigma)
ROBUST_C = 2.5
#: LM iterations of the robust reweighting at most
ROBUST_ITERATIONS = 4
#: the robust weights have settled when at most this share of the marks beyond the critical
#: value (at least ROBUST_SETTLED_MIN marks) changes from one step to the next: the clean
#: passes decide the marks near the critical value
ROBUST_SETTLED_SHARE = 0.02
ROBUST_SETTLED_MIN = 2
#: the robust reweighting runs only when the least-squares solution is visibly distorted:
#: its sigma0 above this times the robust one, or this share of the marks beyond the critical value
ROBUST_TRIGGER_SIGMA = 1.2
ROBUST_TRIGGER_SHARE = 0.01
#: clean passes at most (each may take back false alarms or add marks that a larger blunder hid)
CLEAN_PASSES = 3
#: Newton steps of a clean pass after the first (the first pass's factor updated) at most, and
#: of the last one before its converging iteration
PASS_STEPS = 1
FINAL_STEPS = 8
#: the robust reweighting converges to this tolerance (sigmas of estimable functions); the clean
#: passes before the last take one Gauss-Newton step (a test needs the solution to a fraction
#: of a sigma, which one step from the previous pass gives), the last one converges
PASS_TOLERANCE = 1e-2
#: the inlier threshold of a frozen photo's resection, in critical values (its orientation
#: from the clean points alone is less precise than the adjustment's)
REORIENT_SIGMAS = 2.0
#: a refit pass whose solution has a sigma0 above this times the test's is bent by a wrong mark:
#: its test is scaled by that ratio (swamping), and no mark comes back in it
REFIT_BENT_SIGMA = 2.0
#: a refit pass's undamped step that raises the cost above this times its start's (or puts points
#: behind their photos) overshot: up to REFIT_ITERATIONS damped iterations from its start instead
REFIT_OVERSHOOT = 2.0
REFIT_ITERATIONS = 10
#: a photo whose own normal-matrix block has an eigenvalue below this times its largest is undetermined
MIN_PHOTO_EIGENVALUE = 1e-10
#: a frozen point is intersected anew from the pairs of its rays only up to this many rays
REINTERSECT_MAX_RAYS = 12
#: a mark taken back goes out again only beyond this times the critical value
RETURN_FACTOR = 1.25
#: the damping of the warm-started iterations is at least this
WARM_LAMBDA_FLOOR = 1e-12
#: a robust sigma0 from the median absolute normalised residual: 1.4826 = 1/Phi^-1(3/4)
MAD_TO_SIGMA = 1.4826
#: then renewed as the RMS of the residuals within the critical value (fixed-point steps)
TRIM_STEPS = 3
#: a coordinate with a redundancy number below this cannot be tested (its residual shows
#: almost nothing of an error in it, and dividing by sqrt(r) magnifies rounding)
MIN_TESTABLE_REDUNDANCY = 1e-3
#: a point with at least this many flagged marks, more than half of its marks, is named
SUSPECT_POINT_FLAGS = 3
#: a left-out mark whose predicted residual has a cofactor above this (in units of its own
#: variance) cannot be tested by it: the marks left leave its photo (or point) undetermined, and
#: the photo is oriented anew from the clean points (or the point intersected anew)
MAX_PREDICTION_COFACTOR = 1e6
#: a flagged mark "looks like" another point when that point's projection is this much
#: closer than the labelled one's and within the critical value times the photo's RMS
ID_RATIO = 10.0
#: the points whose ideal projection lies within this many times that radius (scaled by the
#: lens's local magnification) of a flagged mark's ideal position are projected exactly
NEAR_MARGIN = 3.0
#: (mark, point) distances formed at once in that selection at most
NEAR_CHUNK_ELEMS = 2 ** 20
#: up to this many points, every point is projected (the selection costs more than it saves)
NEAR_ALL_POINTS = 2000
#: a photo is tested for x and y swapped (estimators.resection.xy_swap_reason) when at least this
#: share of its marks is flagged
SWAP_TEST_SHARE = 0.5
#: the approximation's screened marks are left out of the least-squares solution from the start
#: only where their point keeps at least this many rays (or is fully controlled), or two when
#: the mark is off by more than this share of its image's diagonal (a gross error, swapped ids)
PRESCREEN_MIN_RAYS = 3
PRESCREEN_GROSS_SHARE = 0.05


@dataclass
class Screening:
    """The outcome of :func:`detect` (per-mark arrays indexed like the project's marks)."""

    flagged: np.ndarray  # (n_marks,) bool: flagged as blunders (left out of the clean solution)
    w: np.ndarray  # (n_marks,) normalised residual in the final solution (nan: not tested or not used)
    residual_px: np.ndarray  # (n_marks, 2) residuals in the final solution (measured - computed)
    redundancy: np.ndarray  # (n_marks, 2) redundancy numbers of the used marks in the final solution
    reasons: dict = field(default_factory=dict)  # mark -> why it is flagged
    run: Optional[LMRun] = None  # the clean solution (None: nothing flagged, the least-squares one stands)
    covariance: Optional[Covariance] = None  # of the final solution
    warnings: list = field(default_factory=list)
    passes: int = 0  # clean passes
    seconds_covariance: float = 0.0  # of the final solution's covariance (the precision's share)
    covariance_ls: Optional[Covariance] = None  # of the least-squares solution (all marks)
    redundancy_ls: Optional[np.ndarray] = None  # its redundancy numbers
    seconds_covariance_ls: float = 0.0
    unpositioned: dict = field(default_factory=dict)  # point id -> why (its rays do not meet), its marks not used


def mark_cofactors(prob: Problem, ACB: np.ndarray, cov: Covariance) -> np.ndarray:
    """(n, 2): the diagonal of the cofactors J Q_xx J^T of the adjusted observations
    (normalised by the a-priori sigmas), in structure order, from the weighted
    Jacobian rows ``ACB`` (n, 2, 6+K+3: photo, camera and point columns side by
    side).  Only the diagonal is formed: per coordinate row sums of elementwise
    products (no 2x2 products of tiny matrices)."""
    st = prob.st
    n = len(st.mk_photo)
    ne = st.n_e
    Q1 = cov.Q1
    L = ACB.shape[2] - 3
    Jr, B = ACB[:, :, :L], ACB[:, :, L:]
    # the reduced part photo by photo: every mark of a photo has the same columns
    # (its photo's and its camera's), so Q's block is taken once per photo
    Js_all = np.take(Jr, st.by_photo, 0).reshape(-1, L)
    part = np.empty(2 * n)
    for i0, i1, cols in st.photo_runs:
        Js = Js_all[2 * i0:2 * i1]
        part[2 * i0:2 * i1] = np.einsum("rl,rl->r", Js @ Q1[np.ix_(cols, cols)], Js)
    out = np.empty((n, 2))
    put_rows(out, st.by_photo, part.reshape(n, 2))
    if ne:
        if cov.R is None:  # the sparse coupling product: the rows of Q M_j at the mark's columns
            if cov.M is None:
                cov.M = coupling_matrix(st, cov.Yp, cov.Yc)
            _, Rm = coupled_blocks(st, Q1, cov.M, want_marks=True)
            cov.R = Rm.transpose(0, 2, 1)
        # the diagonal of B Q_jj B^T - (T + T^T), T = J_a (Q Y_j)[a's columns] B^T, i.e. of
        # B Q_jj B^T - 2 J_a (B R_a)^T (stacked matmuls: 1.5-2x faster than einsum's here)
        Be = B[:ne]
        out[:ne] += np.einsum("nrk,nrk->nr", np.matmul(Be, np.take(cov.Qp, st.mk_lp, 0)), Be)
        out[:ne] -= 2.0 * np.einsum("nrl,nrl->nr", np.matmul(Be, cov.R), Jr[:ne])
    rp = st.rp_marks
    if len(rp):
        idx = np.concatenate([st.pidx, st.cidx], axis=1)  # (n, 6+K)
        ridx = st.ridx
        Br = B[rp]
        Qrr = Q1[ridx[:, :, None], ridx[:, None, :]]
        Qxr = Q1[idx[rp][:, :, None], ridx[:, None, :]]
        W = 2.0 * np.matmul(Jr[rp], Qxr) + np.matmul(Br, Qrr)
        out[rp] += np.einsum("nrk,nrk->nr", W, Br)
    return out


def truncated_normal_rms(c: float) -> float:
    """sqrt(E[z^2 | |z| < c]) of a standard normal z: the RMS of the residuals kept
    within c sigma is this many sigma."""
    from math import erf, exp, pi, sqrt
    p = erf(c / sqrt(2.0))
    return sqrt(max(1.0 - 2.0 * c * exp(-c * c / 2.0) / sqrt(2.0 * pi) / p, 1e-12))


def robust_sigma(w: np.ndarray, crit: Optional[float] = None) -> float:
    """sigma0 from normalised residuals ``w`` (1 when there are none): the median
    absolute value times 1.4826; with ``crit``, then the root mean square of those
    within ``crit`` of it, renewed (a few fixed-point steps): the sigma0 a solution
    without the marks beyond the critical value would have."""
    a = np.abs(w[np.isfinite(w) & (w != 0)])
    if not len(a):
        return 1.0
    s = max(MAD_TO_SIGMA * float(np.median(a)), 1e-12)
    if crit is not None:
        for _ in range(TRIM_STEPS):
            inside = a[a < crit * s]
            if not len(inside):
                break
            s = max(float(np.sqrt(np.mean(inside ** 2)) / truncated_normal_rms(crit)), 1e-12)
    return s


def mark_statistics(prob: Problem, state: State, cov: Covariance, wt: np.ndarray, jacobians: bool = False,
                    lin: Optional[Linearised] = None):
    """For every mark of the structure at ``state`` (the problem's last
    linearisation): residuals v (mm), residuals e normalised by the a-priori
    sigma, and the diagonal q (n, 2) of the cofactor J Q J^T; with ``jacobians``
    also the Jacobian rows (n, 2, 6+K+3) weighted by ``wt``.  With ``lin`` (the
    linearisation ``cov`` was formed from, with the problem's weights as they
    stand, its residuals those of ``state``) its Jacobians: the rows of the normal
    matrix ``cov`` inverts (the redundancy numbers consistent with it); only the
    rows of the marks whose weight in ``wt`` differs (the marks left out) are
    formed, at ``state``."""
    if lin is None:
        v, uvw, e, A, B, C, ACB = prob.weighted_jacobians(*state, wt=wt)
        q = mark_cofactors(prob, ACB, cov)
        return (v, e, q, ACB) if jacobians else (v, e, q)
    v, ACB = lin.v_mm, lin.normal.ACB
    e = v * wt[:, None]
    differ = np.flatnonzero(prob.wt != wt)
    if jacobians:
        ACB = ACB.copy()  # (the rows returned are the caller's)
    kept = ACB[differ].copy()
    if len(differ):
        # those rows swapped into the linearisation's for the product and back (a copy of
        # every row for a few marks would add the rows to the peak memory)
        ACB[differ] = prob.jacobian_rows(state, differ, wt)
    try:
        q = mark_cofactors(prob, ACB, cov)
    finally:
        if not jacobians:
            ACB[differ] = kept
    return (v, e, q, ACB) if jacobians else (v, e, q)


def test_statistics(e: np.ndarray, q: np.ndarray, out_s: np.ndarray, s0: float) -> np.ndarray:
    """Per mark (structure order), the larger coordinate's |w|: used marks
    |e| / (s0 sqrt(r)), r = 1 - q their redundancy numbers (a coordinate with r
    below MIN_TESTABLE_REDUNDANCY not tested: 0), left-out marks (``out_s``) their
    standardised predicted residual |e| / (s0 sqrt(1 + q))."""
    r = np.where(out_s[:, None], 1.0 + q, 1.0 - q)
    ok = r >= MIN_TESTABLE_REDUNDANCY
    w = np.where(ok, np.abs(e) / np.sqrt(np.where(ok, r, 1.0)), 0.0)
    return row_max(w) / s0


def _testable(prob: Problem, out_s: np.ndarray) -> np.ndarray:
    """Marks (structure order) that can be tested: not on a frozen photo or point,
    and not on a free point with only two used rays (its two marks share one
    discrepancy)."""
    st = prob.st
    live = ~prob.out
    rays = np.bincount(st.mk_point[live], minlength=prob.project.n_points)
    controlled = row_any(prob.datum.fixed | (prob.datum.prior_w > 0))
    two = (rays <= 2) & ~controlled
    ok = ~two[st.mk_point] & ~prob.frozen_point[st.mk_point] & ~prob.frozen_photo[st.mk_photo]
    # a left-out mark of a point that keeps exactly two rays is tested by its prediction
    ok |= out_s & (rays[st.mk_point] >= 2) & ~prob.frozen_point[st.mk_point] & ~prob.frozen_photo[st.mk_photo]
    return ok


def detect(adj, opt: AdjustOptions) -> Screening:
    """Flag blunders of the least-squares solution ``adj`` (a bundle.AdjustmentState:
    problem, run, covariance or factor); see the module docstring.  The problem is
    left as the clean solution has it (``prob.leave_out``); the caller restores it
    with ``prob.leave_out(zeros)`` when it returns the least-squares solution."""
    prob, run = adj.problem, adj.run
    P = prob.project
    st = prob.st
    n_marks = len(P.marks)
    crit = float(opt.critical_value)
    # the marks the least-squares solution left out (the approximation's screened ones: screened_start)
    out0 = prob.out.copy()
    t = time.perf_counter()
    cov = adj.covariance or covariance(prob, run.lin, run.state, adj.reduced, adj.factor, inner=False)
    t_cov = time.perf_counter() - t
    wt0 = prob.wt0
    # the least-squares solution's own linearisation (the rows of the marks it left out formed at
    # their weights wt0, and kept as the clean passes' base rows)
    v, e, q, *J0 = mark_statistics(prob, run.state, cov, wt0, jacobians=bool(out0.any()), lin=run.lin)
    J0 = J0[0] if J0 else None
    testable = _testable(prob, out0)
    used = testable & ~out0
    r0 = np.clip(1.0 - q, 0.0, 1.0)
    s_rob = robust_sigma(np.where(r0 >= MIN_TESTABLE_REDUNDANCY, e / np.sqrt(np.maximum(r0, 1e-300)), 0.0)[used],
                         crit)
    tau = np.where(testable, test_statistics(e, q, out0, 1.0) / s_rob, 0.0)
    s0_ls = _sigma0(prob, run.lin.cost)
    out = _screening(prob, v, e, q, out0, testable, s0_ls, cov, None, n_marks)
    out.seconds_covariance = out.seconds_covariance_ls = t_cov
    out.covariance_ls, out.redundancy_ls = cov, out.redundancy
    cand = (testable & (tau > crit)) | (out0 & ~testable) | _unmet_pairs(prob, e, out0, s_rob, crit)
    if not cand.any() and not out0.any():
        out.warnings += _two_ray_notes(prob, testable, out0)
        return out
    if not opt.keep_flagged:
        # the clean solution's covariance is the one returned: the least-squares one has served
        # its tests and is not kept beside the clean passes' (should no clean solution be
        # reached, the precision forms it again: bundle.adjust)
        out.covariance = out.covariance_ls = cov = None
    state = run.state
    # warm starts: the clean passes start from the damping the adjustment ended with
    lm_opt = dict(opt.lm(), lambda0=min(opt.lambda0, max(run.lam, WARM_LAMBDA_FLOOR)))
    if (s0_ls > ROBUST_TRIGGER_SIGMA * s_rob
            or np.count_nonzero(cand & ~out0) > ROBUST_TRIGGER_SHARE * np.count_nonzero(used)):
        # robust reweighting from the least-squares solution (redundancy numbers of that solution;
        # the marks it left out stay out)
        sq_r = np.sqrt(np.maximum(np.where(out0[:, None], 1.0 + q, r0), MIN_TESTABLE_REDUNDANCY))
        state = _robust(prob, run.state, opt.lm(), tau, sq_r, testable, crit, out0)  # new weights: cold damping
        wc = np.abs(_residuals(prob, state)[1]) / sq_r
        cand = (testable & (row_max(wc) / robust_sigma(wc[used], crit) > crit)) | (out0 & ~testable)
    base = None
    if state is run.state and adj.reduced is not None and adj.factor is not None:
        base = _Base(run.lin, adj.reduced, adj.factor, q, out0, J0)
    J0 = None

    def release():
        # the clean solution will be linearised: the least-squares linearisation, reduced system
        # and factor are not kept beside it (bundle.adjust forms them again should the
        # least-squares solution be returned after all)
        nonlocal base
        base = None
        run.lin = None
        adj.reduced = adj.factor = None

    passes = _clean_passes(prob, state, lm_opt, cand, crit, base, None if opt.keep_flagged else release)
    if passes is None:  # no clean solution: the candidates on the least-squares solution
        prob.leave_out(out0)
        out.flagged[prob.mark_idx] = cand | out0
        out.warnings.append("the solution without the flagged marks did not converge: they are kept")
        out.warnings += _two_ray_notes(prob, testable, out0)
        out.reasons = {int(prob.mark_idx[k]): "normalised residual above the critical value in the robust "
                       "solution" for k in np.flatnonzero(cand)}
        out.reasons.update({int(prob.mark_idx[k]): "screened by the approximation, left out of the least-squares "
                            "solution" for k in np.flatnonzero(out0 & ~cand)})
        return out
    cp = passes
    # marks left out that fit the converged clean solution go back, once: where the passes ran out
    # while marks still moved, those whose standardised predicted residual is within the critical
    # value; the rays of a point left out that meet again (a pair left out in a bent solution)
    fit = np.zeros_like(cp.out)
    if cp.unsettled:
        fit = cp.out & cp.testable & (test_statistics(cp.e, cp.q, cp.out, cp.s0) < crit)
    state = cp.run.state
    if prob.frozen_point.any():
        meet, _, state = _reintersect_frozen(prob, state, cp.out, cp.s0, crit)
        fit |= meet
    if fit.any():
        cp = _converged_pass(prob, state, lm_opt, cp.out & ~fit, cp.s0, cp.passes, crit) or cp
        prob.leave_out(cp.out)
    res = _screening(prob, cp.v, cp.e, cp.q, cp.out, cp.testable, cp.s0, cp.cov, cp.run, n_marks)
    res.passes, res.seconds_covariance = cp.passes, cp.seconds_covariance
    res.covariance_ls, res.redundancy_ls, res.seconds_covariance_ls = out.covariance, out.redundancy, \
        out.seconds_covariance
    res.warnings = out.warnings + _two_ray_notes(prob, cp.testable, cp.out)
    if cp.unsettled:
        res.warnings.append(f"the blunder detection did not settle within {CLEAN_PASSES} passes: "
                            f"{cp.unsettled} marks are near the critical value")
    res.reasons = _reasons(prob, cp.run.state, res, cp.out, cp.s0, crit)
    extra = res.flagged[prob.mark_idx] & ~cp.out
    if extra.any():  # the reasons flag more (every mark of a photo with x and y swapped): leave them out too
        cp2 = _converged_pass(prob, cp.run.state, lm_opt, cp.out | extra, cp.s0, cp.passes, crit)
        if cp2 is None:
            prob.leave_out(cp.out)
        else:
            reasons, warnings = res.reasons, res.warnings
            res = _screening(prob, cp2.v, cp2.e, cp2.q, cp2.out, cp2.testable, cp2.s0, cp2.cov, cp2.run, n_marks)
            res.passes, res.seconds_covariance = cp2.passes, cp2.seconds_covariance
            res.covariance_ls, res.redundancy_ls, res.seconds_covariance_ls = out.covariance, out.redundancy, \
                out.seconds_covariance
            res.reasons, res.warnings = reasons, warnings
            cp = cp2
    unmet = _rays_apart(prob, cp.run.state, cp.s0, crit)
    for j, why in unmet.items():
        # (no mark of such a point can be told wrong: none is flagged, the point is said to be left out)
        on = prob.mark_idx[prob.st.mk_point == j]
        res.flagged[on] = False
        for k in on:
            res.reasons.pop(int(k), None)
        res.unpositioned[P.point_ids[j]] = why
    _suspect_points(prob, cp.run.state, res, cp.out & ~np.isin(prob.st.mk_point, list(unmet)))
    return res


def _converged_pass(prob: Problem, state: State, lm_opt: dict, out: np.ndarray, s0: float, passes: int,
                    crit: float):
    """The solution with the marks ``out`` (structure order) left out, converged, and
    its statistics (a :class:`_Pass`, with the marks its test would still move; None
    when it does not converge: the problem then has ``out`` left out)."""
    prob.leave_out(out)
    try:
        cl = iterate(prob, state, **lm_opt)
        if not cl.converged:
            return None
        t = time.perf_counter()
        cov = covariance(prob, cl.lin, cl.state, *(prob.undamped(cl.lin) or ()), inner=False)
        t_cov = time.perf_counter() - t
        v, e, q = mark_statistics(prob, cl.state, cov, prob.wt0, lin=cl.lin)
    except np.linalg.LinAlgError:
        return None
    moved = int(np.count_nonzero(_retest(prob, e, q, out, np.zeros_like(out), s0, crit) != out))
    return _Pass(out, cl, cov, v, e, q, s0, _testable(prob, out), t_cov, passes + 1, moved)


class _Pass(NamedTuple):
    """The last (converged) clean pass: the marks left out, the solution and its statistics."""

    out: np.ndarray
    run: LMRun
    cov: Covariance
    v: np.ndarray
    e: np.ndarray
    q: np.ndarray
    s0: float
    testable: np.ndarray
    seconds_covariance: float
    passes: int
    unsettled: int  # marks the final test would still move (0: settled)


class _Base(NamedTuple):
    """A factored least-squares solution the clean passes may start from: its
    linearisation, undamped reduced system and factor, its marks' cofactors
    (the diagonal of J Q J^T, structure order), the marks it left out and every
    mark's weighted Jacobian rows (None: the linearisation's, nothing left out)."""

    lin: Linearised
    reduced: Reduced
    factor: Factor
    q: np.ndarray
    out: np.ndarray
    J0: Optional[np.ndarray] = None


def _clean_passes(prob: Problem, state: State, lm_opt: dict, cand: np.ndarray, crit: float,
                  base: Optional[_Base] = None, release: Optional[Callable[[], None]] = None):
    """The clean passes (module docstring, 3): leave the candidates out, adjust,
    test every mark again, until the set stays.  The first pass changes the
    least-squares solution's factor (``base``, when the candidates come straight
    from it) by Woodbury's identity for the candidates left out and takes one
    Newton step with it; without a base (after the robust reweighting) it
    linearises the problem without the candidates, forms its covariance and takes
    one Gauss-Newton step (a test needs the residuals to a fraction of a sigma).
    The passes after it change that problem by Woodbury's identity (deletion.py: the
    marks that go out or come back, no new linearisation or covariance), take one
    Newton step with it and test with its cofactors; the set that stays is
    converged fully and tested once more with its own covariance (the precision
    of the solution returned).  The test's sigma0 is the first clean solution's,
    held for the re-tests (a sigma0 that drops as marks go out would flag ever
    more marks near the critical value); a mark taken back goes out again only
    beyond RETURN_FACTOR times the critical value (no cycles).  A set that
    freezes photos or points (or an update that is singular) continues with
    :func:`_refit_passes`.  ``release()``: called before the converged set's own
    linearisation (the base is not needed from there on).  None when no converged
    clean solution was reached."""
    wt0 = prob.wt0
    back = np.zeros_like(cand)
    dl = None
    if base is not None:  # the least-squares solution's factor
        dl = Deletion(prob, base.lin, base.reduced, base.factor, base_out=base.out, J0=base.J0)
    prob.leave_out(cand)
    if prob.frozen_photo.any() or prob.frozen_point.any():
        return _refit_passes(prob, state, lm_opt, cand, crit, None, back, 0)
    if dl is not None:  # the first pass by the update of that factor
        got = None
        if dl.fits(np.count_nonzero(cand != base.out)):
            try:
                dl.prepare(cand)
                # its state is the base's: the base's Jacobians are that state's (no new ones formed)
                got = deletion.converge(prob, dl, state, PASS_TOLERANCE, PASS_STEPS, base_jacobians=True)
            except Singular:
                pass
        if got is None:
            dl = None
        else:
            state, cost = got
            q_base = base.q
            q = dl.cofactors(q_base)
    if dl is None:
        try:  # the first pass, and the base of the updates
            lin = prob.linearise(state)
            step = prob.damped_step(lin, 0.0)  # its factor serves the covariance
            if step is None:  # (a photo the candidates leave undetermined: frozen there)
                return _refit_passes(prob, state, lm_opt, cand, crit, None, back, 0)
            red, fac = prob.undamped(lin)
            cov = covariance(prob, lin, state, red, fac, inner=False)
            _, _, q_base, J0 = mark_statistics(prob, state, cov, wt0, jacobians=True)
        except np.linalg.LinAlgError:
            return _refit_passes(prob, state, lm_opt, cand, crit, None, back, 0)
        dl = Deletion(prob, lin, red, fac, base_out=cand, J0=J0)
        new_state = prob.update(state, step)
        cost, behind = prob.evaluate(new_state)
        if not np.isfinite(cost) or behind > lin.violations:
            return None
        state = new_state
        q = q_base
    e = prob._res[1][0] * wt0[:, None]
    s0_test = _sigma0(prob, cost)
    k = 1
    while True:
        new = _retest(prob, e, q, cand, back, s0_test, crit)
        back |= cand & ~new
        done = np.array_equal(new, cand)
        cand = new
        prob.leave_out(cand)
        try:
            dl.prepare(cand)
        except Singular:
            return _refit_passes(prob, state, lm_opt, cand, crit, s0_test, back, k)
        if done or k >= CLEAN_PASSES:
            break
        got = deletion.converge(prob, dl, state, PASS_TOLERANCE, PASS_STEPS)
        if got is None:
            return _refit_passes(prob, state, lm_opt, cand, crit, s0_test, back, k)
        state, cost = got
        e = prob._res[1][0] * wt0[:, None]  # the residuals of the state (normalised by the a-priori sigmas)
        q = dl.cofactors(q_base)
        k += 1
    # converged with this set: Newton steps of the update to the tolerance, then the iteration
    # from there (a linearisation and a solve: the precision's factor)
    state = (deletion.converge(prob, dl, state, lm_opt["tolerance"], FINAL_STEPS, verified=True) or (state,))[0]
    dl = base = None  # (its columns and row copies are not alive beside the new linearisation and covariance)
    if release is not None:
        release()
    try:
        cl = iterate(prob, state, **lm_opt, gauss_newton=True)
        if not cl.converged:
            return None
        t = time.perf_counter()
        cov = covariance(prob, cl.lin, cl.state, *(prob.undamped(cl.lin) or ()), inner=False)
        t_cov = time.perf_counter() - t
        v, e, q = mark_statistics(prob, cl.state, cov, wt0, lin=cl.lin)
    except np.linalg.LinAlgError:
        return None
    new = _retest(prob, e, q, cand, back, s0_test, crit)
    return _Pass(cand, cl, cov, v, e, q, s0_test, _testable(prob, cand), t_cov, k + 1,
                 int(np.count_nonzero(new != cand)))


def _retest(prob: Problem, e: np.ndarray, q: np.ndarray, cand: np.ndarray, back: np.ndarray, s0: float,
            crit: float, ok: Optional[np.ndarray] = None, tau: Optional[np.ndarray] = None) -> np.ndarray:
    """The marks beyond the critical value with ``cand`` left out (a mark taken back
    goes out again only beyond RETURN_FACTOR times it); untestable candidates stay out,
    and so does every mark of a photo or point they leave undetermined
    (:func:`_undetermined`) and both of a pair of rays that miss each other
    (:func:`_unmet_pairs`).  ``ok``, ``tau``: the testable marks and the test
    statistics, when the caller has them (formed here otherwise)."""
    ok = _testable(prob, cand) if ok is None else ok
    tau = test_statistics(e, q, cand, s0) if tau is None else tau
    return (ok & (tau > np.where(back & ~cand, crit * RETURN_FACTOR, crit))) | (cand & ~ok) | \
        _undetermined(prob, q, cand) | _unmet_pairs(prob, e, cand, s0, crit)


def _unmet_pairs(prob: Problem, e: np.ndarray, cand: np.ndarray, s0: float, crit: float) -> np.ndarray:
    """Both marks of every free point left with two rays (``cand`` left out) that
    miss each other by more than REORIENT_SIGMAS critical values (a residual ``e``,
    normalised by the a-priori sigma, over ``s0``): which of them is wrong cannot be
    told, but one is, and it would bend the photos; the point is left unpositioned
    (a frozen point is intersected anew only from rays that meet within that bound:
    _reintersect_frozen).  Structure order."""
    st = prob.st
    live = ~cand
    rays = np.bincount(st.mk_point[live], minlength=prob.project.n_points)
    controlled = row_any(prob.datum.fixed | (prob.datum.prior_w > 0))
    pair = (rays == 2) & ~controlled & ~prob.frozen_point
    z = row_max(np.abs(e)) / max(s0, 1e-12)
    bad = np.zeros(prob.project.n_points, bool)
    bad[st.mk_point[live & pair[st.mk_point] & (z > REORIENT_SIGMAS * crit)]] = True
    return live & bad[st.mk_point]


def _undetermined(prob: Problem, q: np.ndarray, cand: np.ndarray) -> np.ndarray:
    """Left-out marks (``cand``) whose predicted residual has a cofactor above
    MAX_PREDICTION_COFACTOR, and the marks of the photos (or points) that leaves
    undetermined: a photo whose marks left fix it barely (three on two-ray points)
    predicts anything for the others, which would all come back.  The photo is
    meant where the mark's point keeps two rays, else the point; all their marks
    go out, so that they are frozen and oriented (intersected) anew from the clean
    network (structure order)."""
    st = prob.st
    lost = cand & (row_max(q) > MAX_PREDICTION_COFACTOR)
    if not lost.any():
        return lost
    P = prob.project
    rays = np.bincount(st.mk_point[~cand], minlength=P.n_points)
    i, j = st.mk_photo[lost], st.mk_point[lost]
    by_photo = rays[j] >= 2
    ph = np.zeros(P.n_photos, bool)
    pt = np.zeros(P.n_points, bool)
    ph[i[by_photo]] = True
    pt[j[~by_photo]] = True
    return lost | ph[st.mk_photo] | pt[st.mk_point]


def _refit_passes(prob: Problem, state: State, lm_opt: dict, cand: np.ndarray, crit: float,
                  s0_test: Optional[float], back: np.ndarray, k0: int):
    """The clean passes of a set that freezes photos or points (a photo or a point
    the candidates leave undetermined): each pass linearises the problem without
    the candidates, forms its covariance and takes one Gauss-Newton step (a test
    needs the residuals to a fraction of a sigma), the last converges fully.
    Photos and points left undetermined are oriented or intersected anew from the
    clean network and the candidates that fit go back.  None when no converged
    clean solution was reached."""
    wt0 = prob.wt0
    final = False
    last = max(CLEAN_PASSES, k0 + 1)  # the converging pass (at least one pass of this kind before it)
    retried = False
    k = k0
    while k <= last:
        prob.leave_out(cand)
        if np.count_nonzero(~prob.frozen_photo[prob.ph_adj]) < 2 or not np.any(prob.adj_pt & ~prob.frozen_point):
            return None  # (the candidates leave no network)
        try:
            if final:  # converged: the solution returned
                cl = iterate(prob, state, **lm_opt)
                if not cl.converged:
                    return None
                t = time.perf_counter()
                cov = covariance(prob, cl.lin, cl.state, inner=False)
                t_cov = time.perf_counter() - t
                v, e, q = mark_statistics(prob, cl.state, cov, wt0, lin=cl.lin)
                cost = cl.lin.cost
                state = cl.state
            else:  # one Gauss-Newton step, tested with the cofactors of its start
                lin = prob.linearise(state)
                step = prob.damped_step(lin, 0.0)  # its factor serves the covariance
                if step is None:
                    weak = _undetermined_photos(prob, lin) & ~prob.frozen_photo
                    if not weak.any() or retried:
                        return None
                    # a photo the candidates left with too few marks to determine it (three on two-ray
                    # points): frozen like one left with fewer than three, oriented anew below
                    retried = True
                    cand = cand | weak[prob.st.mk_photo]
                    continue
                cov = covariance(prob, lin, state, *(prob.undamped(lin) or ()), inner=False)
                _, _, q = mark_statistics(prob, state, cov, wt0)
                new_state = prob.update(state, step)
                cost, behind = prob.evaluate(new_state)
                if not (np.isfinite(cost) and behind <= lin.violations and cost <= REFIT_OVERSHOOT * lin.cost):
                    # the undamped step overshot (a state far from the clean solution, after a robust
                    # reweighting that followed wrong marks): damped iterations from the pass's start
                    more = iterate(prob, state, **dict(lm_opt, max_iterations=REFIT_ITERATIONS))
                    cost, behind = more.lin.cost, more.lin.violations
                    if not (np.isfinite(cost) and behind <= lin.violations and cost <= lin.cost):
                        return None
                    new_state = more.state
                state = new_state
                v, e = _residuals(prob, state)
        except np.linalg.LinAlgError:
            return None
        s0 = s0_test = _sigma0(prob, cost) if s0_test is None else s0_test
        ok = _testable(prob, cand)
        tau = test_statistics(e, q, cand, s0)
        new = _retest(prob, e, q, cand, back, s0, crit, ok, tau)
        bent = _sigma0(prob, cost) / s0
        if not final and bent > REFIT_BENT_SIGMA:
            # a mark put back (or a photo oriented anew) bent the solution: it swamps the others,
            # so only the marks beyond the critical value scaled by the bent solution's sigma0 go
            # out, and none comes back, until a pass is clean again
            new = cand | (ok & ~cand & (tau > crit * bent))
        if final:
            return _Pass(cand, cl, cov, v, e, q, s0, ok, t_cov, k + 1, int(np.count_nonzero(new != cand)))
        if prob.frozen_photo.any():
            # a photo the candidates left with too few marks: oriented anew from the clean
            # points, the candidates that fit that orientation go back
            fits, state = _reorient_frozen(prob, state, new, s0, crit)
            new &= ~fits
        if prob.frozen_point.any():
            # a point the candidates left with one ray: the candidate that agrees best with
            # its other rays goes back (a swamped good mark of a three-ray point)
            fits, misfits, state = _reintersect_frozen(prob, state, new, s0, crit)
            new = (new & ~fits) | misfits
        back |= cand & ~new
        final = np.array_equal(new, cand) or k >= last - 1  # then converge fully with this set
        cand = new
        k += 1
    return None


def _undetermined_photos(prob: Problem, lin: Linearised) -> np.ndarray:
    """Photos (bool, n_photos) whose own block of the undamped reduced normal matrix
    (the photo alone adjusted, everything else held, the points eliminated) is
    singular (Jacobi-scaled, smallest eigenvalue below MIN_PHOTO_EIGENVALUE of the
    largest): their marks left do not determine them."""
    st = prob.st
    out = np.zeros(prob.project.n_photos, bool)
    try:
        S = prob.reduced_system(lin, 0.0).S
    except np.linalg.LinAlgError:
        return out
    ph = prob.ph_adj
    cols = st.photo_col[ph][:, None] + np.arange(6)
    B = S[cols[:, :, None], cols[:, None, :]]  # (m, 6, 6)
    d = 1.0 / np.sqrt(np.maximum(np.einsum("nii->ni", B), 1e-300))
    ev = np.linalg.eigvalsh(B * d[:, :, None] * d[:, None, :])
    out[ph] = ev[:, 0] < MIN_PHOTO_EIGENVALUE * ev[:, -1]
    return out


def screened_start(prob: Problem, screened: list, state: State) -> Optional[np.ndarray]:
    """The marks (structure order) the least-squares solution leaves out from the
    start: those the approximation screened out (``Result.screened``: a wrong
    mark hundreds of pixels off, swapped point ids, bends a least-squares
    solution so far that it may not converge, or not to a state the detection
    can recover from).  The detection tests them by their predicted residuals
    and puts back those that fit.  Left in are the screened marks of a photo
    with most of its marks screened (x and y swapped: the detection names the
    photo), and, the largest residuals at ``state`` first, those that would leave
    a point that is not fully controlled with fewer than PRESCREEN_MIN_RAYS rays
    (the approximation cannot tell which rays of a short track are wrong as well
    as the adjustment can; a point needs three to be tested) unless they are off
    by more than PRESCREEN_GROSS_SHARE of the image diagonal, or leave a photo or
    point undetermined; a point every mark of which is that far off is left out
    whole (no two of its rays meet: which are wrong cannot be told).  None: none."""
    if not screened:
        return None
    P = prob.project
    st = prob.st
    pos = np.full(len(P.marks), -1)
    pos[prob.mark_idx] = np.arange(len(prob.mark_idx))
    k = pos[np.array([int(f["mark"]) for f in screened], int)]
    k = k[k >= 0]
    if not len(k):
        return None
    n_ph = np.bincount(st.mk_photo, minlength=P.n_photos)
    many = np.bincount(st.mk_photo[k], minlength=P.n_photos) > SWAP_TEST_SHARE * n_ph
    k = k[~many[st.mk_photo[k]]]
    pp, Rm, X0m, Xm = prob.per_mark(*state)
    v, uvw = col.residuals(prob.obs_mm[k], pp[k], Rm[k], X0m[k], Xm[k])
    size = np.hypot(v[:, 0], v[:, 1]) / prob.pixel_mm[k]  # px
    # (a mark whose point lies behind its photo is off by any amount)
    size = np.where(np.isfinite(size) & (uvw[:, 2] < 0), size, np.inf)
    order = np.argsort(-size, kind="stable")
    k, size = k[order], size[order]
    diag = np.array([np.hypot(c.width_px, c.height_px) for c in P.cameras])[st.mk_cam[k]]
    rays = np.bincount(st.mk_point, minlength=P.n_points)
    full = row_all(prob.datum.fixed | (prob.datum.prior_w > 0))
    gross = size > PRESCREEN_GROSS_SHARE * diag
    # a point none of whose rays fits (every mark screened, gross): no two of them meet, so none
    # can be trusted (two of three marks clicked on the wrong spot); it is left unpositioned
    lost = np.bincount(st.mk_point[k[gross]], minlength=P.n_points) == rays
    out = np.zeros(len(prob.mark_idx), bool)
    for m, g in zip(k, gross):  # (a few marks)
        j = st.mk_point[m]
        if full[j] or lost[j] or rays[j] > PRESCREEN_MIN_RAYS or (g and rays[j] > 2):
            out[m] = True
            rays[j] -= 1
    for _ in range(3):
        if not out.any():
            return None
        prob.leave_out(out)
        frozen = prob.frozen_photo[st.mk_photo] | (prob.frozen_point & ~lost)[st.mk_point]
        if not frozen.any():
            return out
        out &= ~frozen
    prob.leave_out(np.zeros_like(out))
    return None


def flag_entries(project: Project, scr: Screening, used: np.ndarray) -> list:
    """The result's ``flagged`` list: per flagged mark its photo, point, mark index,
    residual (px, measured minus computed) and normalised residual w in the final
    solution, the reason, and whether the returned solution leaves it out (not
    in ``used``, the solution's marks); the largest w first."""
    P = project
    out = []
    for k in np.flatnonzero(scr.flagged):
        v = scr.residual_px[k]
        out.append({"photo": P.photos[P.marks.photo[k]].id, "point": P.point_ids[P.marks.point[k]], "mark": int(k),
                    "residual_px": [float(v[0]), float(v[1])], "w": float(scr.w[k]),
                    "reason": scr.reasons.get(int(k), ""), "excluded": not bool(used[k])})
    out.sort(key=lambda f: -f["w"] if np.isfinite(f["w"]) else 0.0)
    return out


def _reorient_frozen(prob: Problem, state: State, cand: np.ndarray, s0: float, crit: float):
    """For every frozen photo with candidate marks: a robust resection from the
    positioned points of the state; returns the candidates (structure order)
    that agree with it, and the state with the photo at that orientation."""
    P = prob.project
    st = prob.st
    cam_params, R, X0, xyz = state
    fits = np.zeros_like(cand)
    pos_ok = prob.adj_pt & ~prob.frozen_point
    R, X0 = R.copy(), X0.copy()
    for i in np.flatnonzero(prob.frozen_photo):
        on = np.flatnonzero((st.mk_photo == i) & pos_ok[st.mk_point])
        if not cand[on].any() or len(on) < 4:
            continue
        q = P.photos[i].camera
        cam = P.cameras[q]
        c = float(cam_params[q, cm.C])
        ideal = cm.undistort(prob.obs_mm[on], cam_params[q])
        d = np.column_stack([ideal / c, -np.ones(len(on))])
        sigma = float(np.median(1.0 / prob.wt0[on])) * max(s0, 1e-12)  # mm
        X = xyz[st.mk_point[on]]
        centre = X.mean(axis=0)
        # (its pose before it was frozen is tried too: from a near-planar object the minimal sets
        # may find the mirror pose that fits the points of the plane alone)
        res = resect(X - centre, d, th=REORIENT_SIGMAS * crit * sigma / c, rng=0, start=(R[i], X0[i] - centre))
        if not res.ok:
            continue
        fits[on[res.inliers & cand[on]]] = True
        R[i], X0[i] = res.R, res.X0 + centre
    return fits, (cam_params, R, X0, xyz)


def _reintersect_frozen(prob: Problem, state: State, cand: np.ndarray, s0: float, crit: float):
    """For every frozen point with candidate marks: the rays that agree on one
    intersection, every pair of its rays (on photos not frozen) tried: the pair
    whose intersection most of the point's rays fit (within REORIENT_SIGMAS
    critical values), of those the one they fit best (every ray of a short track
    may be a candidate after a robust reweighting that followed the wrong ray);
    returns the candidates (structure order) that fit it, the other marks that do
    not, and the state with the points at the intersections of the rays that fit."""
    P = prob.project
    st = prob.st
    cam_params, R, X0, xyz = state
    fits = np.zeros_like(cand)
    misfits = np.zeros_like(cand)
    xyz = xyz.copy()
    ok_ph = ~prob.frozen_photo
    pp, Rm, X0m, _ = prob.per_mark(cam_params, R, X0, xyz)
    for j in np.flatnonzero(prob.frozen_point):
        on = np.flatnonzero((st.mk_point == j) & ok_ph[st.mk_photo])
        if not cand[on].any() or not 2 <= len(on) <= REINTERSECT_MAX_RAYS:
            continue
        best = _best_pair(prob, state, on, (pp, Rm, X0m), s0, crit)
        if best is not None:
            sel = on[best]
            fits[sel[cand[sel]]] = True
            misfits[on[~best]] = True  # (a ray outside the hypothesis goes out, if it was not)
            xyz[j] = _intersect(prob, state, sel)
    return fits, misfits & ~cand, (cam_params, R, X0, xyz)


def _best_pair(prob: Problem, state: State, on: np.ndarray, per_mark: tuple, s0: float, crit: float):
    """The rays (mask over the marks ``on`` of one point, structure order) that fit
    the intersection of a pair of them within REORIENT_SIGMAS critical values (in
    front of their photos), every pair tried: the pair most rays fit, of those the
    one they fit best; None when no pair meets.  ``per_mark``: the problem's
    per-mark (pp, Rm, X0m) of ``state``."""
    pp, Rm, X0m = per_mark
    best = None
    for a, b in zip(*np.triu_indices(len(on), 1)):
        X = _intersect(prob, state, on[[a, b]])
        v, uvw = col.residuals(prob.obs_mm[on], pp[on], Rm[on], X0m[on], np.broadcast_to(X, (len(on), 3)))
        z = row_max(np.abs(v) * prob.wt0[on][:, None]) / max(s0, 1e-12)
        ok = (z < REORIENT_SIGMAS * crit) & (uvw[:, 2] < 0)
        if ok[a] and ok[b]:
            score = (int(np.count_nonzero(ok)), -float(np.sum(z[ok] ** 2)))
            if best is None or score > best[0]:
                best = (score, ok)
    return None if best is None else best[1]


def _rays_apart(prob: Problem, state: State, s0: float, crit: float) -> dict:
    """The points left out of the clean solution (frozen) with at least two rays on
    oriented photos, no two of which meet (_best_pair): point -> why.  Which of
    their marks are wrong cannot be told (a point of two rays that miss each
    other, or of three with two wrong), so none is flagged: the point is said to
    be left out, and why."""
    st = prob.st
    out = {}
    frozen = np.flatnonzero(prob.frozen_point)
    if not len(frozen):
        return out
    per_mark = prob.per_mark(*state)[:3]
    ok_ph = ~prob.frozen_photo
    for j in frozen:
        on = np.flatnonzero((st.mk_point == j) & ok_ph[st.mk_photo])
        if not 2 <= len(on) <= REINTERSECT_MAX_RAYS or _best_pair(prob, state, on, per_mark, s0, crit) is not None:
            continue
        X = _intersect(prob, state, on)
        v, _ = col.residuals(prob.obs_mm[on], per_mark[0][on], per_mark[1][on], per_mark[2][on],
                             np.broadcast_to(X, (len(on), 3)))
        px = float(np.max(np.hypot(v[:, 0], v[:, 1]) / prob.pixel_mm[on]))
        out[int(j)] = (f"its {len(on)} rays do not meet (no two of them within {REORIENT_SIGMAS * crit:g} sigma; "
                       f"{px:.1f} px off their best intersection): some of its marks are wrong, which cannot be "
                       "told; its marks are not used")
    return out


def _intersect(prob: Problem, state: State, sel: np.ndarray) -> np.ndarray:
    """The point closest (least squares) to the rays of the marks ``sel`` (structure order)."""
    cam_params, R, X0, xyz = state
    st = prob.st
    ph = st.mk_photo[sel]
    p = cam_params[st.mk_cam[sel]]
    ideal = np.stack([cm.undistort(prob.obs_mm[k], p[t]) for t, k in enumerate(sel)])
    d = np.column_stack([ideal, -p[:, cm.C]])  # camera frame (looking along -z)
    u = np.einsum("nji,nj->ni", R[ph], d)
    u /= np.linalg.norm(u, axis=1)[:, None]
    A = np.eye(3)[None] - u[:, :, None] * u[:, None, :]
    return np.linalg.solve(A.sum(axis=0), np.einsum("nij,nj->i", A, X0[ph]))


def _sigma0(prob: Problem, cost: float) -> float:
    s0 = float(np.sqrt(cost / prob.redundancy)) if prob.redundancy > 0 else float("nan")
    return s0 if np.isfinite(s0) and s0 > 0 else 1.0


def _residuals(prob: Problem, state: State):
    """Residuals v (mm) and, with the problem's base weights, e of every structure mark."""
    pp, Rm, X0m, Xm = prob.per_mark(*state)
    v, _ = col.residuals(prob.obs_mm, pp, Rm, X0m, Xm)
    return v, v * prob.wt0[:, None]


def _screening(prob: Problem, v, e, q, out_s, ok, s0, cov, run, n_marks) -> Screening:
    tau = test_statistics(e, q, out_s, s0)
    w = np.full(n_marks, np.nan)
    w[prob.mark_idx] = np.where(ok, tau, np.nan)
    res_px = np.full((n_marks, 2), np.nan)
    put_rows(res_px, prob.mark_idx, col.residuals_px(v, prob.pixel_mm))
    red = np.full((n_marks, 2), np.nan)
    used = ~prob.out
    put_rows(red, prob.mark_idx[used], np.clip(1.0 - q[used], 0.0, 1.0))
    flagged = np.zeros(n_marks, bool)
    flagged[prob.mark_idx] = out_s
    return Screening(flagged, w, res_px, red, {}, run, cov)


def _robust(prob: Problem, state: State, lm_opt: dict, tau: np.ndarray, sq_r: np.ndarray,
            testable: np.ndarray, crit: float, out: Optional[np.ndarray] = None) -> State:
    """Robust reweighting on the same problem, warm-started from the least-squares
    solution: weights min(1, (ROBUST_C / tau)^2), tau the normalised residuals
    (redundancy numbers of the least-squares solution) over a robust sigma0,
    renewed after every accepted step of one LM run, which converges once the
    weights have settled.  ``out``: marks left out (weight zero throughout).
    Returns the state."""
    wt0 = prob.wt0
    wt_in = prob.wt.copy()  # (the marks left out: zero)
    live = testable if out is None else testable & ~out
    weights = np.minimum(1.0, (ROBUST_C / np.maximum(tau, 1e-12)) ** 2)
    flagged = [live & (tau > crit)]

    def reweight(st_: State) -> bool:
        v = prob._res[1][0]  # the residuals of the accepted state (prob.evaluate saw it last)
        wc = np.abs(v * wt0[:, None]) / sq_r  # per coordinate
        t_ = row_max(wc) / robust_sigma(wc[live], crit)
        new = np.minimum(1.0, (ROBUST_C / np.maximum(t_, 1e-12)) ** 2)
        fl = live & (t_ > crit)
        changed = int(np.count_nonzero(fl != flagged[0]))
        moving = changed > max(ROBUST_SETTLED_MIN, ROBUST_SETTLED_SHARE * np.count_nonzero(fl))
        weights[:] = new
        flagged[0] = fl
        prob.wt = wt_in * np.sqrt(weights)
        return moving

    prob.wt = wt_in * np.sqrt(weights)
    try:
        # only the state is used: no linearisation after the last step
        rr = iterate(prob, state, **dict(lm_opt, max_iterations=ROBUST_ITERATIONS,
                                         tolerance=max(lm_opt["tolerance"], PASS_TOLERANCE)), reweight=reweight,
                     residuals_only=True)
    finally:
        prob.wt = wt_in
    return rr.state


def _two_ray_notes(prob: Problem, testable: np.ndarray, out_s: np.ndarray) -> list:
    """Points whose marks cannot be tested because they have only two rays."""
    st = prob.st
    live = ~prob.out
    rays = np.bincount(st.mk_point[live], minlength=prob.project.n_points)
    controlled = row_any(prob.datum.fixed | (prob.datum.prior_w > 0))
    two = np.flatnonzero((rays == 2) & ~controlled & prob.adj_pt & ~prob.frozen_point)
    if not len(two):
        return []
    ids = [prob.project.point_ids[j] for j in two[:10]]
    return [f"{len(two)} points have only two rays ({', '.join(ids)}{' ...' if len(two) > 10 else ''}): "
            "their marks have no redundancy to be tested for blunders by"]


def _reasons(prob: Problem, state: State, res: Screening, flagged_s: np.ndarray, s0: float, crit: float) -> dict:
    """Why each flagged mark is flagged: wrong or swapped point ids, x and y
    swapped on its photo, or simply its residual."""
    P = prob.project
    mk = P.marks
    st = prob.st
    idx = prob.mark_idx[flagged_s]
    reasons = {}
    for k in idx:
        v = res.residual_px[k]
        w = res.w[k]
        reasons[int(k)] = (f"residual {np.hypot(*v):.1f} px" + (f", w {w:.1f} > {crit:g}" if np.isfinite(w) else "")
                           if np.all(np.isfinite(v)) else "not tested")
    cam_params, R, X0, xyz = state
    pos_ok = prob.adj_pt & ~prob.frozen_point
    looks = {}
    photos = np.unique(mk.photo[idx])
    rms = _photo_rms(prob, res)
    pts = np.flatnonzero(pos_ok)
    jobs, marks = [], []
    n_on_photo = np.bincount(mk.photo[prob.mark_idx], minlength=P.n_photos)
    for i in photos:
        ks = idx[mk.photo[idx] == i]
        n_on = int(n_on_photo[i])
        if len(ks) >= max(3, SWAP_TEST_SHARE * n_on):
            why = _xy_swapped(prob, state, i, s0)
            if why:
                # every mark of the photo is wrong: all flagged (those the candidates left unused too)
                for k in prob.mark_idx[st.mk_photo == i]:
                    reasons[int(k)] = why
                    res.flagged[k] = True
                continue
        if prob.frozen_photo[i]:
            continue
        own = np.searchsorted(pts, mk.point[ks])
        own = np.where((own < len(pts)) & (pts[np.minimum(own, len(pts) - 1)] == mk.point[ks]), own, -1)
        jobs.append((i, mk.xy_px[ks], own, crit * max(rms[i], 0.5)))
        marks.append(ks)
    for (_, _, _, radius), ks, (best, d_best, d_own) in zip(jobs, marks, _nearest_projections(P, state, xyz[pts],
                                                                                               jobs)):
        for t, k in enumerate(ks):
            if best[t] >= 0 and pts[best[t]] != mk.point[k] and d_best[t] * ID_RATIO < d_own[t] \
                    and d_best[t] < radius:
                looks[int(k)] = int(pts[best[t]])
    for k, q in looks.items():
        p = int(mk.point[k])
        i = mk.photo[k]
        other = [k2 for k2, q2 in looks.items() if q2 == p and mk.point[k2] == q and mk.photo[k2] == i]
        if other:
            reasons[k] = (f"point ids {P.point_ids[min(p, q)]} and {P.point_ids[max(p, q)]} swapped on photo "
                          f"{P.photos[i].id}")
        else:
            reasons[k] = f"wrong point id? the mark lies where point {P.point_ids[q]} is seen ({reasons[k]})"
    return reasons


def _nearest_projections(P: Project, state: State, X: np.ndarray, jobs: list) -> list:
    """For every job (photo i, marks ``xy_px`` (m, 2) on it, the index into X of
    each mark's own point (-1: none), a radius in px): the point of ``X`` whose
    (distorted) projection lies nearest to each mark when one lies within the
    radius (index into X, else -1), its distance (px) and the distance of the
    mark's own point (inf: none).  Only the points whose ideal projection lies
    within NEAR_MARGIN times the radius (scaled by the lens's local magnification)
    of a mark's ideal position go through the distortion's iteration (no other can
    be within the radius; every point when there are few), those of the photos of
    one camera together."""
    cam_params, R, X0, _ = state
    sels, ideals = [], []
    for i, xy_px, own, radius_px in jobs:
        q = P.photos[i].camera
        cam, p = P.cameras[q], cam_params[q]
        uvw = (X - X0[i]) @ R[i].T
        with np.errstate(divide="ignore", invalid="ignore"):
            ideal = -p[cm.C] * uvw[:, :2] / uvw[:, 2:3]
        if len(X) <= NEAR_ALL_POINTS:
            sels.append(np.arange(len(X)))
            ideals.append(ideal)
            continue
        mm = cm.pixel_to_image(xy_px, cam)
        g = cm.correction_gradient(mm[:, 0] - p[cm.X0], mm[:, 1] - p[cm.Y0], p)  # d ideal / d measured
        reach = NEAR_MARGIN * radius_px * cam.pixel_mm * np.linalg.norm(g, ord=2, axis=(1, 2))
        at = cm.undistort(mm, p)
        near = np.zeros(len(X), bool)
        step = max(1, NEAR_CHUNK_ELEMS // max(len(X), 1))
        with np.errstate(invalid="ignore"):
            for t0 in range(0, len(xy_px), step):
                d = np.linalg.norm(ideal[None, :, :] - at[t0:t0 + step, None, :], axis=2)
                near |= np.any(d < reach[t0:t0 + step, None], axis=0)
        near[own[own >= 0]] = True
        sels.append(np.flatnonzero(near))
        ideals.append(ideal[sels[-1]])
    qs = np.array([P.photos[job[0]].camera for job in jobs], int)
    pxs = [None] * len(jobs)
    for q in np.unique(qs):
        mine = np.flatnonzero(qs == q)
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            px = cm.image_to_pixel(cm.distort(np.concatenate([ideals[k] for k in mine]), cam_params[q]),
                                   P.cameras[q])
        for k, part in zip(mine, np.split(px, np.cumsum([len(ideals[k]) for k in mine])[:-1])):
            pxs[k] = part
    out = []
    for (i, xy_px, own, radius_px), sel, px in zip(jobs, sels, pxs):
        m = len(xy_px)
        best, d_best, d_own = np.full(m, -1), np.full(m, np.inf), np.full(m, np.inf)
        if len(sel):
            with np.errstate(invalid="ignore", over="ignore"):
                d = np.linalg.norm(px[None, :, :] - xy_px[:, None, :], axis=2)  # (m, len(sel))
            d = np.where(np.isfinite(d), d, np.inf)
            j = np.argmin(d, axis=1)
            dj = d[np.arange(m), j]
            hit = dj < radius_px
            best[hit], d_best[hit] = sel[j[hit]], dj[hit]
            has = own >= 0
            d_own[has] = d[np.flatnonzero(has), np.searchsorted(sel, own[has])]
        out.append((best, d_best, d_own))
    return out


def _photo_rms(prob: Problem, res: Screening) -> np.ndarray:
    P = prob.project
    used = np.zeros(len(P.marks), bool)
    used[prob.mark_idx[~prob.out]] = True
    sq = res.residual_px ** 2
    r2 = np.where(used, row_sum(np.where(np.isnan(sq), 0.0, sq)), 0.0)
    n = np.bincount(P.marks.photo[used], minlength=P.n_photos)
    s = np.bincount(P.marks.photo, r2, minlength=P.n_photos)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.sqrt(s / np.maximum(2 * n, 1))


def _xy_swapped(prob: Problem, state: State, i: int, s0: float) -> str:
    """A reason if the marks of photo i fit one orientation (a resection from the
    adjusted points) with x and y exchanged much better than as given
    (estimators.resection.xy_swap_reason)."""
    P = prob.project
    mk = P.marks
    cam_params, R, X0, xyz = state
    q = P.photos[i].camera
    cam = P.cameras[q]
    pos_ok = prob.adj_pt & ~prob.frozen_point
    sel = np.flatnonzero((mk.photo == i) & pos_ok[mk.point] & np.all(np.isfinite(mk.xy_px), axis=1))
    if len(sel) < XY_SWAP_MIN_MARKS:
        return ""
    c = float(cam_params[q, cm.C])
    sigma = np.median(mk.sigma_px[sel]) * cam.pixel_mm * max(s0, 1.0)
    th = max(10.0 * sigma, 2.0 * cam.pixel_mm) / c

    def vectors(xy_px):
        return reduced_vectors(cm.undistort(cm.pixel_to_image(xy_px, cam), cam_params[q]), c)

    return xy_swap_reason(P.photos[i].id, xyz[mk.point[sel]], vectors(mk.xy_px[sel]), vectors(mk.xy_px[sel][:, ::-1]),
                          th)


def unoriented_swaps(prob: Problem, state: State, unoriented: dict, s0: float) -> dict:
    """The photos left unoriented (``unoriented``: photo id -> why) whose marks fit
    one orientation from the adjusted points with x and y exchanged: photo id -> that
    reason, the reason before it (the approximation could not orient the photo, so
    the detection never saw its marks)."""
    out = {}
    for i, ph in enumerate(prob.project.photos):
        if ph.id in unoriented and not unoriented[ph.id].startswith("x and y swapped"):
            why = _xy_swapped(prob, state, i, s0)
            if why:
                out[ph.id] = f"{why}; {unoriented[ph.id]}"
    return out


def _suspect_points(prob: Problem, state: State, res: Screening, flagged_s: np.ndarray) -> None:
    """A point most of whose marks are flagged: its control coordinates (or identity)
    are suspect.  A control point's fixed coordinates are compared with where all its
    rays meet in the solution ``state``: fixed control the photos disagree with (a
    calibration sheet's nominal corners on a sheet that is not flat: which corner is
    off the others' plane cannot be told) passes its misfit on to the other control
    points' marks, and a few wrong marks more can tip theirs over too."""
    P = prob.project
    st = prob.st
    nfl = np.bincount(st.mk_point[flagged_s], minlength=P.n_points)
    nus = np.bincount(st.mk_point, minlength=P.n_points)
    C = P.control
    for j in np.flatnonzero((nfl >= SUSPECT_POINT_FLAGS) & (nfl > nus / 2)):
        msg = f"point {P.point_ids[j]}: {nfl[j]} of its {nus[j]} marks flagged; "
        rows = np.flatnonzero(C.point == j)
        if not len(rows):
            res.warnings.append(msg + "it may be two different targets")
            continue
        k = int(rows[0])
        held = np.isfinite(C.xyz[k]) & ~(C.sigma[k] > 0)
        msg += "its control coordinates may be wrong"
        if held.any():
            on = np.flatnonzero((st.mk_point == j) & ~prob.frozen_photo[st.mk_photo])  # (all its rays, flagged too)
            try:  # (rays that are all parallel meet nowhere: then no distance is given)
                dx = np.where(held, _intersect(prob, state, on) - C.xyz[k], 0.0) if len(on) >= 2 else None
            except np.linalg.LinAlgError:
                dx = None
            if dx is not None and np.all(np.isfinite(dx)):
                msg += (f" (its rays meet {np.linalg.norm(dx):.3g} from them: dX dY dZ "
                        f"{dx[0]:.3g} {dx[1]:.3g} {dx[2]:.3g})")
            msg += (": held fixed, control the photos disagree with bends the solution; check them, or hold "
                    "fewer points fixed or give the control standard deviations")
        res.warnings.append(msg)
