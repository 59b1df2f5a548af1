"""Blunder detection: normalised residuals with redundancy numbers, robust
reweighting, and a clean least-squares pass.

For every used mark the cofactor of its residuals is
``Q_vv = I - J Q_xx J^T`` (2x2, in units of the a-priori sigma); its diagonal
holds the redundancy numbers r (how much of an error in that coordinate shows
in its own residual; they sum to the redundancy).  The normalised residual of
a coordinate (Baarda's w, or Pope's tau when divided by an estimated sigma0)
is ``w = v / (sigma * sqrt(r))``.  ``J Q_xx J^T`` is formed block by block:
the reduced part from ``Q_rr``, the point part from the point's 3x3 block and
the cross terms from the mark's pairs with the other units of its point.

A single least-squares pass spreads a gross error over its neighbours
(masking and swamping), so :func:`detect` does:

1. normalised residuals of the least-squares solution, scaled by a robust
   sigma0 (1.4826 x median |w|); nothing more if none exceeds the critical value;
2. robust reweighting (weights min(1, (2.5/|w|)^2), up to five passes of three iterations)
   from that solution;
3. a clean least-squares pass without the marks whose robust |w| exceeds the
   critical value, then a final check: excluded marks whose standardised
   predicted residual ``v / (sigma0 sigma sqrt(1 + J Q J^T))`` falls below the
   critical value are taken back (false alarms), used marks that now exceed it
   are added.

All of it runs on the adjustment's own problem: the reweighting and the left-out
marks are weights on the per-mark weight array (zero for a mark left out), the
structure of the normal equations is never rebuilt, the Jacobians of a state are
reused when only the weights change, and the residuals' cofactors of used and
left-out marks alike come from one vectorised :func:`mark_cofactors`.  Only when
leaving the candidates out would leave a point with fewer than two rays or a
photo with fewer than three marks is the clean pass a new adjustment.

The flagged marks are reported with the residual against the clean solution
(the size of the blunder, in pixels, measured minus computed), so the solution
returned by ``adjust`` still uses every mark; ``pipeline.solve(drop_flagged=True)``
(or ``adjust(mark_mask=...)``) solves again without them.
"""
from __future__ import annotations

from dataclasses import replace
from typing import Callable, NamedTuple, Optional

import numpy as np

from ..project import Project
from ..result import Result
from ..sensor import camera as cm
from . import collinearity as col
from .normal import rows_first
from .precision import Covariance, coupled_blocks, coupling_matrix, covariance, use_pairs
from .problem import MIN_PHOTO_MARKS, MIN_POINT_RAYS, Linearised, Problem, State, iterate

#: robust weights min(1, (ROBUST_C / |tau|)^2) (Huber-like, in units of sigma)
ROBUST_C = 2.5
#: robust passes at most, and LM iterations per pass
ROBUST_PASSES = 5
ROBUST_ITERATIONS = 3
#: the robust weights have settled when none changes by more than this
ROBUST_WEIGHT_ATOL = 1e-3
#: clean passes at most (each may take back false alarms or add new blunders)
CLEAN_PASSES = 2
#: a robust sigma0 from the median absolute normalised residual: 1.4826 = 1/Phi^-1(3/4)
MAD_TO_SIGMA = 1.4826
#: redundancy numbers are floored at this (a mark with none cannot be tested)
MIN_REDUNDANCY = 1e-12
#: a point with at least this many flagged marks, more than half of its marks, is named
SUSPECT_POINT_FLAGS = 3


class Jacobians(NamedTuple):
    """Weighted Jacobians of marks (structure order): photo, point, camera."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray


def mark_cofactors(prob: Problem, jac: Jacobians, cov: Covariance) -> np.ndarray:
    """(n_used, 2, 2) cofactors J Q_xx J^T of the adjusted observations
    (normalised by the a-priori sigmas), in structure order."""
    st = prob.st
    n = len(st.mk_photo)
    ne = st.n_e
    A, B, C = jac.A, jac.B, jac.C
    Q1 = cov.Q1
    Jr = np.concatenate([A, C], axis=2)  # (n, 2, 6+K)
    idx = np.concatenate([st.pidx, st.cidx], axis=1)  # (n, 6+K)
    out = np.empty((n, 2, 2))
    # the reduced part photo by photo: every mark of a photo has the same columns
    # (its photo's and its camera's), so Q's block is taken once per photo
    L = Jr.shape[2]
    Js_all = np.take(Jr, st.by_photo, 0)
    part = np.empty((n, 2, 2))
    for i0, i1, cols in st.photo_runs:
        Js = Js_all[i0:i1]
        H = Js.reshape(-1, L) @ Q1[np.ix_(cols, cols)]
        part[i0:i1] = np.matmul(H.reshape(-1, 2, L), Js.transpose(0, 2, 1))
    out[st.by_photo] = part
    if ne:
        if cov.QY is not None:  # rows of Q M_j at the mark's reduced columns, from Q Y
            Rm = cov.QY[idx[:ne][:, :, None], 3 * st.mk_lp[:, None, None] + np.arange(3)]
            Kx = Jr[:ne] @ Rm  # (ne, 2, 3)
        elif use_pairs(st):
            # Kx_a = J_a sum_b Q[a's columns, b's columns] Y_b over the units b of a's point,
            # Q's block taken once per photo pair
            JrT = rows_first(Jr[:ne].transpose(0, 2, 1))  # (L, ne, 2)
            Ypt, Yct = rows_first(cov.Yp), rows_first(cov.Yc)
            own = np.arange(ne)
            g_eq, g_ab, g_ba, g_pc = st.cofactor_products()
            Kx = g_eq.block_sums(Q1, JrT, Ypt, own, ne, False)
            Kx += g_ab.block_sums(Q1, JrT, Ypt, own, ne, False)
            Kx += g_ba.block_sums(Q1, JrT, Ypt, own, ne, False)
            Kx += g_pc.block_sums(Q1, JrT, Yct, own, ne, False)
        else:
            if cov.M is None:
                cov.M = coupling_matrix(st, cov.Yp, cov.Yc)
            _, Rm = coupled_blocks(st, Q1, cov.M, want_marks=True)
            Kx = Jr[:ne] @ Rm  # (ne, 2, 3)
        Be = B[:ne]
        T2 = Kx @ Be.transpose(0, 2, 1)
        out[:ne] += -(T2 + T2.transpose(0, 2, 1)) + Be @ cov.Qp[st.mk_lp] @ Be.transpose(0, 2, 1)
    rp = st.rp_marks
    if len(rp):
        ridx = st.ridx
        Br = B[rp]
        Qrr = Q1[ridx[:, :, None], ridx[:, None, :]]
        Qxr = Q1[idx[rp][:, :, None], ridx[:, None, :]]
        T2 = Jr[rp] @ Qxr @ Br.transpose(0, 2, 1)
        out[rp] += T2 + T2.transpose(0, 2, 1) + Br @ Qrr @ Br.transpose(0, 2, 1)
    return out


def _jacobians(lin: Linearised) -> Jacobians:
    return Jacobians(lin.normal.A, lin.normal.B, lin.normal.C)


def normalised_residuals(prob: Problem, lin: Linearised, cov: Covariance) -> tuple[np.ndarray, np.ndarray]:
    """Normalised residuals w (n_used, 2) in units of the a-priori sigma and the
    redundancy numbers r (n_used, 2), in structure order."""
    JQJ = mark_cofactors(prob, _jacobians(lin), cov)
    r = 1.0 - np.stack([JQJ[:, 0, 0], JQJ[:, 1, 1]], axis=1)
    r = np.clip(r, MIN_REDUNDANCY, 1.0)
    return lin.e / np.sqrt(r), r


def robust_sigma(w: np.ndarray) -> float:
    """sigma0 from the median absolute normalised residual (1 when there is none)."""
    a = np.abs(w[np.isfinite(w)])
    return max(MAD_TO_SIGMA * float(np.median(a)), 1e-12) if len(a) else 1.0


def detect(project: Project, start: Result, adj, result: Result, readjust: Callable[..., Result]) -> None:
    """Flag blunders (see the module docstring); fills result.flagged,
    result.redundancy_numbers and warnings.  ``adj``: the adjustment's
    ``bundle.AdjustmentState``; ``readjust(project, start, mark_mask=..., **options)``:
    a new adjustment (``bundle.adjust``), for the clean pass when leaving marks
    out changes which points and photos can be adjusted."""
    prob, run, opt = adj.problem, adj.run, adj.options
    crit = float(opt.critical_value)
    cov = adj.covariance or covariance(prob, run.lin, run.state, adj.reduced, adj.factor)
    w, r = normalised_residuals(prob, run.lin, cov)
    result.redundancy_numbers = _to_marks(prob, r, len(project.marks))
    tau = np.max(np.abs(w), axis=1) / robust_sigma(w)
    if not np.any(tau > crit):
        result.flagged = []
        return
    n_marks = len(project.marks)
    base = result.used_marks.copy()
    wt0 = prob.wt.copy()
    try:
        state, tau = _robust(prob, run.state, opt, wt0, np.sqrt(r), tau)
        cand = np.zeros(n_marks, bool)
        cand[prob.mark_idx] = tau > crit
        found = _clean_in_place(project, prob, opt, wt0, state, cand, crit)
    finally:
        prob.wt = wt0
    if found is None:  # leaving the marks out changes the network: solve it anew
        found = _clean_rebuilt(project, result, prob, state, opt, base, cand, crit, readjust)
    cand, tau_all, res_px = found
    P = project
    result.flagged = [{"photo": P.photos[P.marks.photo[k]].id, "point": P.point_ids[P.marks.point[k]],
                       "residual_px": [float(res_px[k, 0]), float(res_px[k, 1])], "mark": int(k),
                       "w": float(tau_all[k])} for k in np.flatnonzero(cand)]
    result.flagged.sort(key=lambda f: -f["w"])
    # a point most of whose marks are flagged: its control coordinates (or identity) are suspect
    nfl = np.bincount(P.marks.point[cand], minlength=P.n_points)
    nus = np.bincount(P.marks.point[base], minlength=P.n_points)
    ctrl = set(P.control.point.tolist())
    for j in np.flatnonzero((nfl >= SUSPECT_POINT_FLAGS) & (nfl > nus / 2)):
        what = "its control coordinates may be wrong" if j in ctrl else "it may be two different targets"
        result.warnings.append(f"point {P.point_ids[j]}: {nfl[j]} of its {nus[j]} marks flagged; {what}")
    result.warnings.append(f"{len(result.flagged)} marks flagged as blunders (normalised residual above {crit})")


def _robust(prob: Problem, state: State, opt, wt0: np.ndarray, sq_r: np.ndarray,
            tau: np.ndarray) -> tuple[State, np.ndarray]:
    """Robust reweighting on the same problem (no new structure), warm-started
    from the least-squares solution: weights min(1, (ROBUST_C / tau)^2), tau the
    normalised residuals (redundancy numbers of the least-squares solution) over
    a robust sigma0, renewed after every ROBUST_ITERATIONS LM iterations, at most
    ROBUST_PASSES times.  Returns the state and the final tau (structure order)."""
    weights = np.ones(len(tau))
    ropt = dict(opt.lm(), max_iterations=ROBUST_ITERATIONS)
    down = None
    for _ in range(ROBUST_PASSES):
        new_w = np.minimum(1.0, (ROBUST_C / np.maximum(tau, 1e-12)) ** 2)
        if np.max(np.abs(new_w - weights)) < ROBUST_WEIGHT_ATOL:
            break
        new_down = new_w < 1.0
        if down is not None and np.array_equal(new_down, down):
            break  # the same marks down-weighted twice in a row: the weights have settled
        down = new_down
        weights = new_w
        prob.wt = wt0 * np.sqrt(weights)
        rr = iterate(prob, state, **ropt, residuals_only=True)
        state = rr.state
        wu = rr.lin.e / np.sqrt(weights)[:, None] / sq_r  # unweighted normalised residuals
        tau = np.max(np.abs(wu), axis=1) / robust_sigma(wu)
    return state, tau


def _residuals_mm(prob: Problem, state: State) -> tuple[np.ndarray, np.ndarray]:
    pp, Rm, X0m, Xm = prob.per_mark(*state)
    return col.residuals(prob.obs_mm, pp, Rm, X0m, Xm)


def _clean_in_place(project: Project, prob: Problem, opt, wt0: np.ndarray, state: State, cand: np.ndarray,
                    crit: float):
    """The clean least-squares pass on the same problem, the candidates weighted
    zero (no new structure), warm-started, and the final check (see the module
    docstring).  None when leaving the candidates out would leave a point with
    fewer than two rays or a photo with fewer than three marks (the network must
    then be set up anew)."""
    n_marks = len(project.marks)
    out_s = cand[prob.mark_idx]
    found = None
    for _ in range(CLEAN_PASSES):
        if not _still_determined(prob, ~out_s):
            return None
        prob.wt = wt0 * ~out_s
        cl = iterate(prob, state, **opt.lm())
        if not cl.converged:
            break
        state = cl.state
        red = prob.redundancy - 2 * int(out_s.sum())
        s0 = float(np.sqrt(cl.lin.cost / red)) if red > 0 else float("nan")
        s0 = s0 if np.isfinite(s0) else 1.0
        e, q, v_mm = _mark_terms(prob, cl.state, covariance(prob, cl.lin, cl.state), wt0)
        found = (e, q, v_mm, s0)
        new_out = _tau(e, q, out_s, s0) > crit
        if np.array_equal(new_out, out_s):
            break
        out_s = new_out
    cand = np.zeros(n_marks, bool)
    cand[prob.mark_idx] = out_s
    tau_all = np.zeros(n_marks)
    res_px = np.full((n_marks, 2), np.nan)
    if found is None:  # the clean pass failed: the robust candidates, residuals of the robust state
        v_mm, _ = _residuals_mm(prob, state)
    else:
        e, q, v_mm, s0 = found
        tau_all[prob.mark_idx] = _tau(e, q, out_s, s0)
    res_px[prob.mark_idx] = col.residuals_px(v_mm, prob.pixel_mm)
    return cand, tau_all, res_px


def _mark_terms(prob: Problem, state: State, cov: Covariance, wt0: np.ndarray):
    """For every mark of the structure at ``state``: normalised residuals e (a-priori
    sigma), the diagonal q (n, 2) of its cofactor J Q J^T (Q of the clean solution)
    and the residuals (mm)."""
    v, uvw, e, A, B, C, _ = prob.weighted_jacobians(*state, wt=wt0)
    JQJ = mark_cofactors(prob, Jacobians(A, B, C), cov)
    return e, np.stack([JQJ[:, 0, 0], JQJ[:, 1, 1]], axis=1), v


def _tau(e: np.ndarray, q: np.ndarray, out_s: np.ndarray, s0: float) -> np.ndarray:
    """Standardised residuals, the larger coordinate: used marks v / (s0 sigma sqrt(r)),
    r = 1 - q their redundancy numbers; marks left out (``out_s``) their predicted
    residual v / (s0 sigma sqrt(1 + q))."""
    r = np.where(out_s[:, None], 1.0 + q, np.clip(1.0 - q, MIN_REDUNDANCY, 1.0))
    return np.max(np.abs(e) / np.sqrt(r), axis=1) / s0


def _still_determined(prob: Problem, keep_s: np.ndarray) -> bool:
    st = prob.st
    rays = np.bincount(st.mk_point[keep_s], minlength=prob.project.n_points)
    pts = np.unique(st.mk_point)
    full = np.all(prob.fixed_all[pts], axis=1) | np.all(prob.datum.prior_w[pts] > 0, axis=1)
    if np.any((rays[pts] < MIN_POINT_RAYS) & ~full):
        return False
    cnt = np.bincount(st.mk_photo[keep_s], minlength=prob.project.n_photos)
    return not np.any(cnt[prob.ph_adj] < MIN_PHOTO_MARKS)


def _clean_rebuilt(project: Project, result: Result, prob: Problem, state: State, opt, base: np.ndarray,
                   cand: np.ndarray, crit: float, readjust: Callable[..., Result]):
    """The clean pass by new adjustments without the candidates (when leaving them
    out changes which points and photos can be adjusted)."""
    n_marks = len(project.marks)
    sub = dict(max_iterations=opt.max_iterations, tolerance=opt.tolerance, lambda0=opt.lambda0, datum=opt.datum,
               datum_points=opt.datum_points, critical_value=opt.critical_value)
    cur = _with_state(result, state)
    for _ in range(CLEAN_PASSES):
        keep = base & ~cand
        clean = readjust(project, cur, mark_mask=keep, precision=True, blunders=False, **sub)
        if not clean.converged:
            break
        ca = clean.adjustment
        wc, rc = normalised_residuals(ca.problem, ca.run.lin, ca.covariance)
        s0 = clean.sigma0 if np.isfinite(clean.sigma0) else 1.0
        t_used = np.zeros(n_marks)
        t_used[ca.problem.mark_idx] = np.max(np.abs(wc), axis=1) / s0
        t_out = _predicted_tau(project, clean, cand, s0)
        new_cand = (cand & (t_out > crit)) | (keep & (t_used > crit))
        cur = clean
        if np.array_equal(new_cand, cand):
            break
        cand = new_cand
    tau_all = np.zeros(n_marks)
    if cur is not result and cur.adjustment is not None:
        ca = cur.adjustment
        wc, _ = normalised_residuals(ca.problem, ca.run.lin, ca.covariance)
        s0 = cur.sigma0
        tau_all[ca.problem.mark_idx] = np.max(np.abs(wc), axis=1) / s0
        tau_all = np.where(cand, _predicted_tau(project, cur, cand, s0), tau_all)
    return cand, tau_all, _residuals_px(project, cur, cand)


def _with_state(result: Result, state: State) -> Result:
    """A shallow copy of ``result`` holding another state (for starting and evaluating)."""
    cam_params, R, X0, xyz = state
    ok_ph = result.photo_ok
    return replace(result, camera_params=cam_params.copy(), R=np.where(ok_ph[:, None, None], R, np.nan),
                   X0=np.where(ok_ph[:, None], X0, np.nan),
                   xyz=np.where(result.point_ok[:, None], xyz, np.nan), flagged=[], warnings=[], adjustment=None)


def _to_marks(prob: Problem, a: np.ndarray, n_marks: int) -> np.ndarray:
    out = np.full((n_marks,) + a.shape[1:], np.nan)
    out[prob.mark_idx] = a
    return out


def _obs_terms(project: Project, res: Result, marks: np.ndarray):
    """Residuals v (mm) and Jacobians of the given marks against a result's state,
    their pixel pitch and sigma (mm)."""
    P = project
    mk = P.marks
    camof = P.photo_camera()[mk.photo[marks]]
    obs, pix = cm.marks_to_image(P.cameras, camof, mk.xy_px[marks])
    ph = mk.photo[marks]
    pt = mk.point[marks]
    out = col.jacobians(obs, res.camera_params[camof], res.R[ph], res.X0[ph], res.xyz[pt])
    return out, pix, mk.sigma_px[marks] * pix


def _residuals_px(project: Project, res: Result, mask: np.ndarray) -> np.ndarray:
    out = np.full((len(project.marks), 2), np.nan)
    idx = np.flatnonzero(mask)
    if len(idx):
        (v, *_), pix, _ = _obs_terms(project, res, idx)
        out[idx] = col.residuals_px(v, pix)
    return out


def _predicted_tau(project: Project, clean: Result, mask: np.ndarray, s0: float) -> np.ndarray:
    """Standardised predicted residuals of marks left out of ``clean``:
    v / (s0 sigma sqrt(1 + J Q J^T)), the larger coordinate."""
    out = np.zeros(len(project.marks))
    idx = np.flatnonzero(mask)
    if not len(idx):
        return out
    prob, cov = clean.adjustment.problem, clean.adjustment.covariance
    st = prob.st
    ok = clean.photo_ok[project.marks.photo[idx]] & clean.point_ok[project.marks.point[idx]]
    (v, uvw, Jp, Jx, Jc), pix, sig = _obs_terms(project, clean, idx)
    e = v / sig[:, None]
    # J Q J^T of the left-out marks: photo, camera and point blocks of Q (cross terms
    # between the point and the reduced unknowns through the point's units)
    qd = np.ones((len(idx), 2))
    mk = project.marks
    camof = project.photo_camera()[mk.photo[idx]]
    pos = np.full(project.n_points, -1)
    pos[prob.e_points] = np.arange(len(prob.e_points))
    for t, k in enumerate(idx):
        if not ok[t]:
            continue
        i, j, q = mk.photo[k], mk.point[k], camof[t]
        cols = list(st.photo_col[i] + np.arange(6))
        Jr = [Jp[t] / sig[t]]
        ccols = st.cam_cols[q]
        valid = ccols != prob.n_red
        cols += list(ccols[valid])
        Jr.append(Jc[t][:, st.cam_sel[q][valid]] / sig[t])
        Jr = np.concatenate(Jr, axis=1)
        cols = np.array(cols)
        Jx_t = Jx[t] / sig[t] * ~prob.fixed_all[j]
        if prob.red_pt[j]:
            rc = st.rpt_col[j] + np.arange(3)
            cols = np.r_[cols, rc]
            Jr = np.concatenate([Jr, Jx_t], axis=1)
            JQJ = Jr @ cov.Q[np.ix_(cols, cols)] @ Jr.T
        elif pos[j] >= 0:
            lp = pos[j]
            # the point's units: its marks (photo blocks) and camera units
            a = np.arange(st.seg_start[lp], st.seg_start[lp] + st.seg_len[lp])
            u = np.arange(st.pu_start[lp], st.pu_start[lp] + st.pu_len[lp])
            ucols = np.concatenate([st.pidx[a].ravel(), st.uidx[u].ravel()])
            Yj = np.concatenate([cov.Yp[a].reshape(-1, 3), cov.Yc[u].reshape(-1, 3)])
            okc = ucols != prob.n_red
            ucols, Yj = ucols[okc], Yj[okc]
            Qxp = -cov.Q[np.ix_(cols, ucols)] @ Yj  # cov(reduced of the mark, point)
            JQJ = Jr @ cov.Q[np.ix_(cols, cols)] @ Jr.T + Jx_t @ cov.Qp[lp] @ Jx_t.T
            T2 = Jr @ Qxp @ Jx_t.T
            JQJ += T2 + T2.T
        else:
            continue
        qd[t] = 1.0 + np.diag(JQJ)
    out[idx] = np.max(np.abs(e) / np.sqrt(qd), axis=1) / s0
    out[idx[~ok]] = np.inf
    return out
