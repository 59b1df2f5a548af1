"""Self-calibrating bundle adjustment.

``adjust(project, start)`` refines every oriented photo (R, X0), every
positioned point and the estimated parameters of every camera
(``Camera.estimate``, any subset of c x0 y0 k1 k2 k3 p1 p2 b1 b2, optional
a-priori values and sigmas ``Camera.prior_sigma``) so that the weighted sum of
squared mark residuals (plus control, scale bar and camera prior terms) is
least.

* Observation model: the correction form of project-tables.md, residual in
  the image plane of the measured point (solver/collinearity.py); this is
  DBAT's residual and reproduces its sigma0 on the camcal project.
* Solution: Levenberg-Marquardt (Marquardt's diagonal damping of the full
  normal matrix, Nielsen's damping update) with analytic Jacobians; each step
  solves the reduced normal equations after eliminating the 3x3 point blocks
  (solver/normal.py), Jacobi-scaled and Cholesky-factored.  Rotation updates
  are multiplicative (R <- exp([d]x) R), so no angle is ever singular.
* Convergence: when no parameter changes by more than ``tolerance`` times its
  (conditional) standard deviation, or the cost stops decreasing (relative
  1e-12).  Divergence (damping beyond 1e10, no convergence within
  ``max_iterations``, points behind their cameras, non-finite values) stops
  the iteration and is reported: ``converged`` False and ``message`` saying
  why, with the last consistent state (never a half-updated one).
* Datum: solver/datum.py; statistics: solver/precision.py; blunders:
  solver/blunders.py.
"""
from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from ..sensor import camera as cm
from . import collinearity as col
from . import datum as dm
from . import precision
from .normal import Factor, Linearisation, Structure
from ..project import PARAM_NAMES
from ..result import Result
from ..geometry.rotation import exp_so3

DEFAULTS = dict(max_iterations=50, tolerance=1e-5, lambda0=1e-6, precision=True, blunders=True,
                datum=None, datum_points=None, critical_value=4.0, mark_weights=None)


class Problem:
    """Everything fixed during one adjustment: which marks, photos, points and
    parameters take part, the datum, the structure of the normal equations."""

    def __init__(self, project, start: Result, mark_mask=None, datum=None, datum_points=None,
                 mark_weights=None):
        P = project
        self.project = P
        mk = P.marks
        m, n, ncam = P.n_photos, P.n_points, len(P.cameras)
        self.warnings = []
        used = np.ones(len(mk), bool) if mark_mask is None else np.asarray(mark_mask, bool).copy()
        used &= np.all(np.isfinite(mk.xy_px), axis=1) & (mk.sigma_px > 0)
        photo_ok = start.photo_ok & np.all(np.isfinite(start.X0), axis=1) & np.all(np.isfinite(start.R), axis=(1, 2))
        point_ok = start.point_ok & np.all(np.isfinite(start.xyz), axis=1)
        xyz = start.xyz.copy()
        use_control = datum not in ("inner", "minimal")
        if not use_control and len(P.control):
            self.warnings.append(f"datum {datum!r}: the control points are not used")
        C = P.control if use_control else None
        # control points with coordinates known but no approximation: take the control values
        full_ctrl = np.zeros(n, bool)
        if C is not None and len(C):
            fc = np.all(np.isfinite(C.xyz), axis=1)
            full_ctrl[C.point[fc]] = True
            miss = fc & ~point_ok[C.point]
            xyz[C.point[miss]] = C.xyz[miss]
            point_ok[C.point[miss]] = True
        self.unpositioned = {}
        self.unoriented = {}
        # prune until every photo has 3 marks and every free point 2 rays
        for _ in range(10):
            u = used & photo_ok[mk.photo] & point_ok[mk.point]
            rays = np.bincount(mk.point[u], minlength=n)
            bad_pt = point_ok & (rays < 2) & ~full_ctrl
            for j in np.flatnonzero(bad_pt & (rays == 1)):
                self.unpositioned[P.point_ids[j]] = "measured on one photo only"
            point_ok &= ~bad_pt
            u = used & photo_ok[mk.photo] & point_ok[mk.point]
            cnt = np.bincount(mk.photo[u], minlength=m)
            bad_ph = photo_ok & (cnt < 3)
            for i in np.flatnonzero(bad_ph):
                self.unoriented[P.photos[i].id] = f"only {cnt[i]} usable marks (3 needed)"
            photo_ok &= ~bad_ph
            if not bad_pt.any() and not bad_ph.any():
                break
        used &= photo_ok[mk.photo] & point_ok[mk.point]
        self.used = used
        rays = np.bincount(mk.point[used], minlength=n)
        adj_pt = point_ok & (rays > 0)
        self.photo_ok, self.point_ok = photo_ok, point_ok
        self.adj_pt = adj_pt
        # datum
        self.datum = dm.plan(P, xyz, adj_pt, datum=datum, datum_points=datum_points, use_control=use_control)
        self.warnings += self.datum.warnings
        self.xyz0 = xyz
        # reduced points: scale bar ends
        red_pt = np.zeros(n, bool)
        red_pt[self.datum.sb_a] = True
        red_pt[self.datum.sb_b] = True
        red_pt &= adj_pt
        # layout of the reduced unknowns: photos, reduced points, cameras
        photo_col = np.full(m, -1)
        ph = np.flatnonzero(photo_ok & (np.bincount(mk.photo[used], minlength=m) > 0))
        photo_col[ph] = 6 * np.arange(len(ph))
        col_ = 6 * len(ph)
        rpt_col = np.full(n, -1)
        rp = np.flatnonzero(red_pt)
        rpt_col[rp] = col_ + 3 * np.arange(len(rp))
        col_ += 3 * len(rp)
        cam_used = np.bincount(P.photo_camera()[ph], minlength=ncam) > 0
        masks = [P.cameras[q].estimated_mask() & cam_used[q] for q in range(ncam)]
        K = max(1, max((int(mq.sum()) for mq in masks), default=1))
        cam_cols = np.zeros((ncam, K), int)
        cam_sel = np.zeros((ncam, K), int)
        starts = []
        for q in range(ncam):
            sel = np.flatnonzero(masks[q])
            starts.append(col_)
            cam_sel[q, : len(sel)] = sel
            cam_cols[q, : len(sel)] = col_ + np.arange(len(sel))
            cam_cols[q, len(sel):] = -1
            col_ += len(sel)
        n_red = col_
        cam_cols[cam_cols < 0] = n_red
        self.cam_masks = masks
        self.n_red = n_red
        # mark order: eliminated points sorted by (point, camera, photo), then reduced points
        idx = np.flatnonzero(used)
        camof = P.photo_camera()
        mcam = camof[mk.photo[idx]]
        isred = red_pt[mk.point[idx]]
        order = np.lexsort((mk.photo[idx], mcam, mk.point[idx], isred))
        idx = idx[order]
        self.mark_idx = idx
        n_e = int(np.sum(~red_pt[mk.point[idx]]))
        self.st = Structure(n_red, photo_col, cam_cols, cam_sel, rpt_col, mk.photo[idx], mk.point[idx],
                            camof[mk.photo[idx]], n_e)
        # observations in mm and weights
        cams = P.cameras
        pix = np.array([c.pixel_mm for c in cams])[mcam[order]]
        wpx = np.array([c.width_px for c in cams], float)[mcam[order]]
        hpx = np.array([c.height_px for c in cams], float)[mcam[order]]
        xy = mk.xy_px[idx]
        self.obs_mm = np.stack([(xy[:, 0] - wpx / 2) * pix, (hpx / 2 - xy[:, 1]) * pix], axis=-1)
        self.pixel_mm = pix
        sig = mk.sigma_px[idx] * pix
        wt = 1.0 / sig
        if mark_weights is not None:
            wt = wt * np.sqrt(np.asarray(mark_weights, float)[idx])
        self.wt = wt
        self.ph_adj = ph
        self.red_pt = red_pt
        self.e_points = self.st.e_points
        fx = self.datum.fixed | self.datum.temp_fixed
        self.fixed_all = fx
        self.pt_fixed_e = fx[self.e_points]
        self.pt_prior_w_e = self.datum.prior_w[self.e_points]
        self.fixed_mark = fx[self.st.mk_point]  # (n, 3)
        self._fixed_any = bool(self.fixed_mark.any())
        used_cams = np.unique(self.st.mk_cam)
        self._one_cam = int(used_cams[0]) if len(used_cams) == 1 else None
        rows = cam_sel[used_cams]
        self._one_sel = (rows[0].copy() if len(rows) and np.all(rows == rows[0]) and np.all(cam_cols[used_cams] != n_red)
                         else None)
        rfix = []
        for j in rp:
            for k in range(3):
                if fx[j, k]:
                    rfix.append(rpt_col[j] + k)
        self.red_fixed = np.array(rfix, int)
        # camera priors
        pr_idx, pr_w, pr_val = [], [], []
        for q in range(ncam):
            ps = cams[q].prior_sigma
            if ps is None:
                continue
            for k, pidx in enumerate(cam_sel[q]):
                if cam_cols[q, k] == n_red:
                    continue
                sgm = ps[pidx]
                if np.isfinite(sgm) and sgm > 0:
                    pr_idx.append((q, pidx, cam_cols[q, k]))
                    pr_w.append(1.0 / sgm)
                    pr_val.append(cams[q].params[pidx])
        self.cam_prior = (np.array(pr_idx, int).reshape(-1, 3), np.array(pr_w), np.array(pr_val))
        # the Helmert directions (inner constraints)
        self.n_obs = 2 * len(idx) + int(np.sum(self.datum.prior_w[adj_pt] > 0)) + len(self.datum.sb_a) + len(pr_w)
        n_unknowns = n_red + 3 * self.st.n_e_points - int(np.sum(fx[self.e_points])) - len(self.red_fixed)
        self.n_unknowns = n_unknowns
        self.redundancy = self.n_obs - n_unknowns

    # -- state -----------------------------------------------------------------------
    def per_mark(self, cam_params, R, X0, xyz):
        st = self.st
        n = len(st.mk_cam)
        # one camera: its parameters broadcast (a view), not copied to every mark
        pp = (np.broadcast_to(cam_params[self._one_cam], (n, cam_params.shape[1])) if self._one_cam is not None
              else cam_params[st.mk_cam])
        return (pp, R[st.mk_photo], X0[st.mk_photo], xyz[st.mk_point])

    def extra_terms(self, cam_params, xyz):
        """Weighted residuals of camera priors, point priors of reduced and
        eliminated points, scale bars: their cost, and their reduced-system parts."""
        n = self.n_red
        ci, cw, cv = self.cam_prior
        D = self.datum
        has = D.prior_w > 0
        any_x = bool(len(ci)) or bool(len(D.sb_a)) or bool((self.red_pt & has.any(axis=1)).any())
        S = np.zeros((n, n)) if any_x else None  # None: nothing enters the reduced matrix
        g = np.zeros(n)
        cost = 0.0
        if len(ci):
            e = (cam_params[ci[:, 0], ci[:, 1]] - cv) * cw
            S[ci[:, 2], ci[:, 2]] += cw ** 2
            g[ci[:, 2]] -= cw * e
            cost += float(e @ e)
        D = self.datum
        # point priors (weighted control)
        pw = D.prior_w
        has = pw > 0
        if has.any():
            dd = np.where(has, xyz - np.nan_to_num(D.prior_xyz), 0.0)
            cost += float(np.sum(pw * dd * dd))
            # reduced points' priors enter S here; eliminated ones enter U
            for j in np.flatnonzero(self.red_pt & has.any(axis=1)):
                c0 = self.st.rpt_col[j]
                for k in range(3):
                    if has[j, k]:
                        S[c0 + k, c0 + k] += pw[j, k]
                        g[c0 + k] -= pw[j, k] * dd[j, k]
        if len(D.sb_a):
            e, J = dm.scalebar_terms(D, xyz)
            cost += float(e @ e)
            ca, cb = self.st.rpt_col[D.sb_a], self.st.rpt_col[D.sb_b]
            for k in range(len(e)):
                ia, ib = ca[k] + np.arange(3), cb[k] + np.arange(3)
                Ja = J[k] * ~self.fixed_all[D.sb_a[k]]
                Jb = -J[k] * ~self.fixed_all[D.sb_b[k]]
                for i1, J1 in ((ia, Ja), (ib, Jb)):
                    g[i1] -= J1 * e[k]
                    for i2, J2 in ((ia, Ja), (ib, Jb)):
                        S[np.ix_(i1, i2)] += np.outer(J1, J2)
        return cost, S, g

    def cost(self, cam_params, R, X0, xyz):
        pp, Rm, X0m, Xm = self.per_mark(cam_params, R, X0, xyz)
        v, uvw = col.residuals(self.obs_mm, pp, Rm, X0m, Xm)
        self._res = ((cam_params, R, X0, xyz), (v, uvw), (pp, Rm, X0m, Xm))  # the linearisation may follow
        e = v * self.wt[:, None]
        c = float(np.sum(e * e))
        behind = int(np.sum(~(uvw[:, 2] < 0)))
        return c + self.extra_terms(cam_params, xyz)[0], behind

    def weighted_jacobians(self, cam_params, R, X0, xyz, wt=None):
        """Residuals v (mm), uvw, and with the weights ``wt`` (default self.wt) the
        weighted residuals e and Jacobians A (photo), B (point), C (camera)."""
        st = self.st
        key = (cam_params, R, X0, xyz)
        last = getattr(self, "_jac", None)
        if last is not None and all(a is b for a, b in zip(last[0], key)):
            v, uvw, Jp, Jx, Jc = last[1]  # the same state again (reweighting): same Jacobians
        else:
            res = getattr(self, "_res", None)
            if res is not None and all(a is b for a, b in zip(res[0], key)):
                (pp, Rm, X0m, Xm), known = res[2], res[1]
            else:
                pp, Rm, X0m, Xm = self.per_mark(cam_params, R, X0, xyz)
                known = None
            self._res = None
            v, uvw, Jp, Jx, Jc = col.jacobians(self.obs_mm, pp, Rm, X0m, Xm, known)
            if self._fixed_any:
                Jx *= ~self.fixed_mark[:, None, :]
            if self._one_sel is not None:  # every mark's camera estimates the same parameters
                Jc = Jc[:, :, self._one_sel]
            else:
                Jc = np.take_along_axis(Jc, st.cam_sel[st.mk_cam][:, None, :], axis=2)
                Jc *= st.cam_valid[:, None, :]
            self._jac = (key, (v, uvw, Jp, Jx, Jc))
        w = (self.wt if wt is None else wt)[:, None]
        e = v * w
        w3 = w[:, :, None]
        # photo and camera columns side by side (one array, views A and C): the
        # direct part of the normal matrix takes them photo by photo in one gather
        AC = np.empty(Jp.shape[:2] + (Jp.shape[2] + Jc.shape[2],))
        np.multiply(Jp, w3, out=AC[:, :, :Jp.shape[2]])
        np.multiply(Jc, w3, out=AC[:, :, Jp.shape[2]:])
        self._AC = AC
        return v, uvw, e, AC[:, :, :Jp.shape[2]], Jx * w3, AC[:, :, Jp.shape[2]:]

    def linearise(self, cam_params, R, X0, xyz):
        st = self.st
        v, uvw, e, A, B, C = self.weighted_jacobians(cam_params, R, X0, xyz)
        D = self.datum
        pw = self.pt_prior_w_e
        pg = None
        if (pw > 0).any():
            pe = self.e_points
            dd = np.where(pw > 0, xyz[pe] - np.nan_to_num(D.prior_xyz[pe]), 0.0)
            pg = -pw * dd
        lin = Linearisation(st, e, A, C, B, pw if pg is not None else None, pg, self.pt_fixed_e, AC=self._AC)
        self._AC = None
        cost_x, Sx, gx = self.extra_terms(cam_params, xyz)
        lin.extra_S, lin.extra_g = Sx, gx
        gf = lin.g_red[: self.n_red] + gx
        if len(self.red_fixed):
            gf[self.red_fixed] = 0.0
        lin.g_full_red = gf
        lin.cost = float(np.sum(e * e)) + cost_x
        lin.v_mm = v
        lin.uvw = uvw
        lin.A, lin.B, lin.C = A, B, C
        return lin

    def reduced_system(self, lin, lam):
        S, g, Uinv, Yp, Yc = lin.reduce(lam, lin.extra_S, lin.extra_g)
        rf = self.red_fixed
        if len(rf):
            S[rf, :] = 0.0
            S[:, rf] = 0.0
            S[rf, rf] = 1.0
            g[rf] = 0.0
        return S, g, Uinv, Yp, Yc

    def apply(self, state, d_red, d_pt):
        """New state from the increments (d_red: reduced unknowns, d_pt: eliminated points)."""
        cam_params, R, X0, xyz = state
        st = self.st
        ph = self.ph_adj
        dphoto = d_red[: 6 * len(ph)].reshape(-1, 6)
        dxyz = np.zeros_like(xyz)
        dxyz[self.e_points] = d_pt
        rp = np.flatnonzero(self.red_pt)
        if len(rp):
            dxyz[rp] = d_red[st.rpt_col[rp][:, None] + np.arange(3)]
        dR = dphoto[:, :3]
        dX0 = dphoto[:, 3:]
        if self.datum.inner:
            if not hasattr(self, "_G"):
                pts = np.flatnonzero(self.adj_pt)
                self._G = dm.helmert(xyz[pts], X0[ph], R[ph])
                self._G_pts = pts
            Gp, Gc, Gr = self._G
            pts = self._G_pts
            a, b, c = dm.project_step(self.datum, Gp, Gc, Gr, dxyz[pts], dX0, dR)
            dxyz[pts], dX0, dR = a, b, c
        R2 = R.copy()
        R2[ph] = exp_so3(dR) @ R[ph]
        X02 = X0.copy()
        X02[ph] = X0[ph] + dX0
        cp = cam_params.copy()
        for q in range(cp.shape[0]):
            ok = st.cam_cols[q] != self.n_red
            cp[q, st.cam_sel[q][ok]] += d_red[st.cam_cols[q][ok]]
        return cp, R2, X02, xyz + dxyz


def adjust(project, start: Result, *, progress=None, should_stop=None, mark_mask=None, **options) -> Result:
    """Bundle adjustment of ``project`` from the approximations in ``start``.

    Options (see DEFAULTS): max_iterations, tolerance (largest change in units
    of its standard deviation at convergence), lambda0 (initial damping),
    datum (None = from the control, else "inner", "minimal", "control"),
    datum_points ((a, b, c) ids for "minimal"), precision (compute standard
    deviations), blunders (flag marks by data snooping / robust reweighting),
    critical_value (of the normalised residuals), mark_weights (per mark
    factor on the weights, used by robust reweighting).
    Returns a Result with stage "adjustment".
    """
    opt = {**DEFAULTS, **options}
    unknown = set(options) - set(DEFAULTS)
    if unknown:
        raise TypeError(f"adjust: unknown option(s) {', '.join(sorted(unknown))}")
    t0 = time.perf_counter()
    prob = Problem(project, start, mark_mask, opt["datum"], opt["datum_points"], opt["mark_weights"])
    state = (start.camera_params.copy(), start.R.copy(), start.X0.copy(), prob.xyz0.copy())
    res = _iterate(prob, state, opt, progress, should_stop)
    factor = None
    if not res.message.startswith("cancelled"):
        try:
            red0 = prob.reduced_system(res.lin, 0.0)
            res.red0 = (res.lin,) + red0  # reused by the precision
            msg, factor = precision.rank_check(prob, red0[0])
        except np.linalg.LinAlgError:
            msg = "rank deficient: singular point blocks"
        weak = precision.weak_points(prob, res.lin)
        if weak:
            msg = (msg + "; " if msg else "rank deficient: ") + (
                "points whose rays do not intersect (nearly parallel): " + ", ".join(weak[:10])
                + (" ..." if len(weak) > 10 else ""))
        if msg:
            res.message = msg if res.converged else f"{res.message}; {msg}"
            res.converged = False
    t1 = time.perf_counter()
    result = _make_result(project, start, prob, res)
    result.timing = {"adjustment": t1 - t0}
    result._problem, result._run = prob, res  # for blunder detection and diagnostics
    if result.converged and opt["precision"]:
        t2 = time.perf_counter()
        res.cov = precision.compute(prob, res, result, factor)
        result.timing["precision"] = time.perf_counter() - t2
    if result.converged and opt["blunders"] and opt["mark_weights"] is None:
        from . import blunders
        t3 = time.perf_counter()
        blunders.detect(project, start, prob, res, result, opt, mark_mask)
        result.timing["blunders"] = time.perf_counter() - t3
    prob._jac = prob._res = None  # the caches are not kept in the result
    return result


class _Run:
    pass


def _iterate(prob, state, opt, progress, should_stop, reweight=None, residuals_only=False):
    """Levenberg-Marquardt from ``state``.  ``reweight(state)``, if given, is called
    after every accepted step (iteratively reweighted least squares: it may change
    ``prob.wt``) and returns True while the weights still change; the iteration
    converges only once they have settled.  ``residuals_only``: when the
    iterations run out, the returned ``lin`` holds only the weighted residuals
    ``e`` of the last state (no normal equations: the caller changes the weights
    and linearises anew, the Jacobians are formed then)."""
    out = _Run()
    out.converged = False
    out.message = ""
    lam = float(opt["lambda0"])
    nu = 2.0
    tol = float(opt["tolerance"])
    maxit = int(opt["max_iterations"])
    lin = prob.linearise(*state)
    if not np.isfinite(lin.cost):
        out.state, out.lin, out.iterations = state, lin, 0
        out.message = "the start gives non-finite residuals (a point at a photo's centre?)"
        return out
    behind0 = int(np.sum(~(lin.uvw[:, 2] < 0)))
    it = 0
    cost0 = lin.cost
    out.first_cost = cost0
    while it < maxit:
        if should_stop is not None and should_stop():
            out.message = f"cancelled after {it} iterations"
            break
        it += 1
        accepted = False
        while True:
            S, g, Uinv, Yp, Yc = prob.reduced_system(lin, lam)
            try:
                fac = Factor(S)
                d_red = fac.solve(g)
                d_pt = lin.back_substitute(d_red, Uinv)
                ok = np.all(np.isfinite(d_red)) and np.all(np.isfinite(d_pt))
            except np.linalg.LinAlgError:
                ok = False
            if ok:
                new = prob.apply(state, d_red, d_pt)
                c_new, behind = prob.cost(*new)
                # predicted decrease of the linear model
                dvd = prob_vdiag(prob, lin)
                pred = float(d_red @ (lin.g_full_red) + np.sum(d_pt * lin.g_pt)) + lam * (
                    float(np.sum(dvd * d_red ** 2)) + float(np.sum(lin.U_diag * d_pt ** 2)))
                dvd = prob_vdiag(prob, lin)
                step_sig = max(float(np.max(np.abs(d_red) * np.sqrt(dvd), initial=0.0)),
                               float(np.max(np.abs(d_pt) * np.sqrt(lin.U_diag), initial=0.0)))
                tiny = step_sig < tol and np.isfinite(c_new) and c_new <= lin.cost * (1 + 1e-10)
                if tiny or (np.isfinite(c_new) and behind <= behind0 and c_new < lin.cost):
                    rho = (lin.cost - c_new) / max(pred, 1e-300)
                    lam *= max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3)
                    nu = 2.0
                    accepted = True
                    break
            lam = max(lam, 1e-9) * nu
            nu *= 2.0
            if lam > 1e10:
                break
        if not accepted:
            out.message = (f"diverged: no step reduces the residuals any more (damping {lam:.1e}) after "
                           f"{it} iterations; the approximations may be wrong")
            break
        # convergence test: changes in units of conditional standard deviations
        rel = (lin.cost - c_new) / max(lin.cost, 1e-300)
        state = new
        moving = reweight(state) if reweight is not None else False
        if residuals_only and it >= maxit and not moving and not (step_sig < tol or 0 <= rel < 1e-12):
            v, uvw = prob._res[1]  # the residuals of ``new``, from prob.cost
            lin = _Run()
            lin.e, lin.uvw, lin.v_mm, lin.cost = v * prob.wt[:, None], uvw, v, c_new
            out.message = f"did not converge within {maxit} iterations"
            break
        lin = prob.linearise(*state)
        if progress is not None:
            progress("adjustment", min(0.95, it / maxit))
        if not moving and (step_sig < tol or 0 <= rel < 1e-12):
            out.converged = True
            out.message = f"converged after {it} iterations"
            break
    else:
        out.message = f"did not converge within {maxit} iterations"
    out.state, out.lin, out.iterations = state, lin, it
    behind = int(np.sum(~(lin.uvw[:, 2] < 0)))
    if out.converged and behind > 0:
        out.converged = False
        out.message = f"diverged: {behind} marks have their point behind the camera"
    return out


def prob_vdiag(prob, lin):
    d = lin.V_diag if lin.extra_S is None else lin.V_diag + np.diag(lin.extra_S)
    if len(prob.red_fixed):
        d = d.copy()
        d[prob.red_fixed] = 0.0
    return d


def _make_result(project, start, prob, run) -> Result:
    cam_params, R, X0, xyz = run.state
    P = project
    m, n = P.n_photos, P.n_points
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
               converged=bool(run.converged), iterations=int(run.iterations), message=run.message,
               datum=prob.datum.description, sigma0=s0, redundancy=int(prob.redundancy), rms_px=rms,
               residuals_px=resid, used_marks=used, warnings=list(prob.warnings))
    if not run.converged:
        r.warnings.append(run.message)
    return r
