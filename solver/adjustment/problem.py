"""The least-squares problem of one bundle adjustment.

:class:`Problem` holds everything fixed while the unknowns change: which
marks, photos, points and camera parameters take part, the datum
(solver/adjustment/datum.py), the weights, the structure of the normal
equations (solver/adjustment/normal.py).  Its methods are the functions the
generic Levenberg-Marquardt (solver/numerics/lm.py) is given:

* :meth:`Problem.linearise` (state -> :class:`Linearised`),
* :meth:`Problem.damped_step` (the reduced normal equations for a damping,
  solved: an ``lm.Step``),
* :meth:`Problem.update` (state + step -> new state; rotations multiplicative,
  R <- exp([d]x) R, free networks projected onto the inner-constraint datum),
* :meth:`Problem.evaluate` (state -> cost, marks behind their cameras),

and :func:`iterate` runs the iteration on it.  A state is the tuple
``(camera_params (ncam, 10), R (m, 3, 3), X0 (m, 3), xyz (n, 3))``.
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Callable, Optional

import numpy as np

from ..geometry.rotation import exp_so3
from ..numerics import lm
from ..numerics.rows import row_all, row_any
from ..project import Project
from ..result import Result
from ..sensor import camera as cm
from . import collinearity as col
from . import datum as dm
from .normal import Factor, Linearisation, Reduced, Structure

State = tuple  # (camera_params, R, X0, xyz)

#: a photo needs this many marks, a free point this many rays, to take part
MIN_PHOTO_MARKS = 3
MIN_POINT_RAYS = 2
#: rounds of pruning photos and points below those counts (each may cause the other)
PRUNE_ROUNDS = 10
#: parameters per photo (rotation increment, centre) and per point among the unknowns
PHOTO_UNKNOWNS = 6
POINT_UNKNOWNS = 3


@dataclass
class Linearised:
    """A state's residuals and the normal equations of its linearisation."""

    normal: Linearisation  # the products of the normal equations (weighted Jacobians inside)
    v_mm: np.ndarray  # (n, 2) residuals in mm, structure order
    uvw: np.ndarray  # (n, 3) camera-frame coordinates
    e: np.ndarray  # (n, 2) weighted residuals
    cost: float  # weighted sum of squares, priors and scale bars included
    g_red: np.ndarray  # right-hand side of the reduced unknowns (priors and scale bars included, fixed zero)
    extra_S: Optional[np.ndarray]  # priors and scale bars in the reduced matrix (None: nothing)
    extra_g: np.ndarray
    violations: int  # marks whose point is not in front of the camera


@dataclass
class Residuals:
    """Only the residuals of a state (what the robust reweighting needs between passes)."""

    v_mm: np.ndarray
    uvw: np.ndarray
    e: np.ndarray
    cost: float


class Problem:
    """Everything fixed during one adjustment: which marks, photos, points and
    parameters take part, the datum, the structure of the normal equations."""

    def __init__(self, project: Project, start: Result, mark_mask: Optional[np.ndarray] = None,
                 datum: Optional[str] = None, datum_points=None, mark_weights: Optional[np.ndarray] = None):
        P = project
        self.project = P
        mk = P.marks
        m, n, ncam = P.n_photos, P.n_points, len(P.cameras)
        self.warnings: list[str] = []
        used = np.ones(len(mk), bool) if mark_mask is None else np.asarray(mark_mask, bool).copy()
        used &= row_all(np.isfinite(mk.xy_px)) & (mk.sigma_px > 0)
        if len(P.cameras):  # a mark outside its photo cannot be right
            used &= cm.marks_inside(P.cameras, P.photo_camera()[mk.photo], mk.xy_px)
        photo_ok = start.photo_ok & np.all(np.isfinite(start.X0), axis=1) & np.all(np.isfinite(start.R), axis=(1, 2))
        point_ok = start.point_ok & row_all(np.isfinite(start.xyz))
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
        self.unpositioned: dict[str, str] = {}
        self.unoriented: dict[str, str] = {}
        # prune until every photo has 3 marks and every free point 2 rays
        for _ in range(PRUNE_ROUNDS):
            u = used & photo_ok[mk.photo] & point_ok[mk.point]
            rays = np.bincount(mk.point[u], minlength=n)
            bad_pt = point_ok & (rays < MIN_POINT_RAYS) & ~full_ctrl
            for j in np.flatnonzero(bad_pt & (rays == 1)):
                self.unpositioned[P.point_ids[j]] = "measured on one photo only"
            point_ok &= ~bad_pt
            u = used & photo_ok[mk.photo] & point_ok[mk.point]
            cnt = np.bincount(mk.photo[u], minlength=m)
            bad_ph = photo_ok & (cnt < MIN_PHOTO_MARKS)
            for i in np.flatnonzero(bad_ph):
                self.unoriented[P.photos[i].id] = f"only {cnt[i]} usable marks ({MIN_PHOTO_MARKS} needed)"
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
        self.rays0 = rays
        self.datum = dm.plan(P, xyz, adj_pt, datum=datum, datum_points=datum_points, use_control=use_control,
                             rays=rays)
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
        photo_col[ph] = PHOTO_UNKNOWNS * np.arange(len(ph))
        col_ = PHOTO_UNKNOWNS * len(ph)
        rpt_col = np.full(n, -1)
        rp = np.flatnonzero(red_pt)
        rpt_col[rp] = col_ + POINT_UNKNOWNS * np.arange(len(rp))
        col_ += POINT_UNKNOWNS * len(rp)
        cam_used = np.bincount(P.photo_camera()[ph], minlength=ncam) > 0
        masks = [P.cameras[q].estimated_mask() & cam_used[q] for q in range(ncam)]
        K = max(1, max((int(mq.sum()) for mq in masks), default=1))
        cam_cols = np.zeros((ncam, K), int)
        cam_sel = np.zeros((ncam, K), int)
        for q in range(ncam):
            sel = np.flatnonzero(masks[q])
            cam_sel[q, : len(sel)] = sel
            cam_cols[q, : len(sel)] = col_ + np.arange(len(sel))
            cam_cols[q, len(sel):] = -1
            col_ += len(sel)
        n_red = col_
        cam_cols[cam_cols < 0] = n_red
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
        self.obs_mm, pix = cm.marks_to_image(cams, mcam[order], mk.xy_px[idx])
        self.pixel_mm = pix
        sig = mk.sigma_px[idx] * pix
        wt = 1.0 / sig
        if mark_weights is not None:
            wt = wt * np.sqrt(np.asarray(mark_weights, float)[idx])
        self.wt = wt
        self.ph_adj = ph
        self.red_pt = red_pt
        self.e_points = self.st.e_points
        self.pt_prior_w_e = self.datum.prior_w[self.e_points]
        used_cams = np.unique(self.st.mk_cam)
        self._one_cam = int(used_cams[0]) if len(used_cams) == 1 else None
        rows = cam_sel[used_cams]
        self._one_sel = (rows[0].copy() if len(rows) and np.all(rows == rows[0]) and np.all(cam_cols[used_cams] != n_red)
                         else None)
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
        self.n_prior_obs = int(np.sum(self.datum.prior_w[adj_pt] > 0)) + len(self.datum.sb_a) + len(pr_w)
        # the weights of the least-squares problem; marks left out (blunders) get weight zero,
        # and photos, points and cameras left without enough of them are frozen (held, not adjusted)
        self.wt0 = wt
        self.out = np.zeros(len(idx), bool)
        self.frozen_photo = np.zeros(m, bool)
        self.frozen_point = np.zeros(n, bool)
        self._derive()
        # caches: the last evaluated state's residuals (a linearisation may follow), the last
        # linearised state's Jacobians (reweighting: same state, new weights), the gauge basis
        self._res = None
        self._jac = None
        self._G = None
        self._solved = None  # (lin, lam, reduced system, factor) of the last solve

    def _derive(self) -> None:
        """The arrays that follow from the fixed coordinates, the marks left out and
        what is frozen: held coordinates and reduced columns, the redundancy."""
        st = self.st
        fx = self.datum.fixed | self.datum.temp_fixed
        fx = fx | self.frozen_point[:, None]
        self.fixed_all = fx
        self.pt_fixed_e = fx[self.e_points]
        self.fixed_mark = fx[st.mk_point]  # (n, 3)
        self._fixed_any = bool(self.fixed_mark.any())
        rp = np.flatnonzero(self.red_pt)
        cols = [(st.rpt_col[rp][:, None] + np.arange(3))[fx[rp]]]
        fp = np.flatnonzero(self.frozen_photo[self.ph_adj])
        cols.append((st.photo_col[self.ph_adj[fp]][:, None] + np.arange(PHOTO_UNKNOWNS)).ravel())
        live = ~self.out
        cam_live = np.bincount(st.mk_cam[live], minlength=len(self.project.cameras)) > 0
        dead = st.cam_cols[~cam_live]
        cols.append(dead[dead != self.n_red])
        self.red_fixed = np.unique(np.concatenate(cols).astype(int))
        self.wt = self.wt0 * live
        n_obs = 2 * int(np.count_nonzero(live)) + self.n_prior_obs
        self.n_unknowns = self.n_red + 3 * st.n_e_points - int(np.sum(fx[self.e_points])) - len(self.red_fixed)
        self.redundancy = n_obs - self.n_unknowns
        self._jac = None  # the cached Jacobians hold the fixed coordinates' zero columns
        self._G = None  # the gauge points may have changed

    def leave_out(self, out: np.ndarray) -> None:
        """Weight zero for the marks ``out`` (structure order) and freeze what that
        leaves undetermined: points with fewer than MIN_POINT_RAYS rays (unless
        fully controlled), photos with fewer than MIN_PHOTO_MARKS marks, in turn;
        their other marks are then unused too.  ``leave_out(zeros)`` restores the
        full problem.  A temporary datum coordinate on a frozen point moves to
        another point."""
        st = self.st
        P = self.project
        out = np.asarray(out, bool)
        drop = out.copy()
        fixed = self.datum.fixed | (self.datum.prior_w > 0)
        full = row_all(fixed)
        for _ in range(PRUNE_ROUNDS):
            keep = ~drop
            rays = np.bincount(st.mk_point[keep], minlength=P.n_points)
            bad_pt = self.adj_pt & (rays < MIN_POINT_RAYS) & ~full
            cnt = np.bincount(st.mk_photo[keep], minlength=P.n_photos)
            bad_ph = np.zeros(P.n_photos, bool)
            bad_ph[self.ph_adj] = cnt[self.ph_adj] < MIN_PHOTO_MARKS
            new = drop | bad_pt[st.mk_point] | bad_ph[st.mk_photo]
            if np.array_equal(new, drop):
                break
            drop = new
        self.out = drop
        self.frozen_point = bad_pt
        self.frozen_photo = bad_ph
        if self.datum.inner and np.any(self.datum.temp_fixed[bad_pt]):
            pts = np.flatnonzero(self.adj_pt)
            Gp = dm.helmert(self.xyz0[pts])
            self.datum.temp_fixed = dm.temporary_datum(Gp, self.datum.free, self.datum.fixed[pts],
                                                       self.rays0[pts], pts, P.n_points, exclude=bad_pt)
        self._derive()

    # -- state -----------------------------------------------------------------------
    def per_mark(self, cam_params, R, X0, xyz):
        st = self.st
        n = len(st.mk_cam)
        # one camera: its parameters broadcast (a view), not copied to every mark
        # (np.take gathers rows 4x faster than fancy indexing does rows of 3 or 3x3)
        pp = (np.broadcast_to(cam_params[self._one_cam], (n, cam_params.shape[1])) if self._one_cam is not None
              else np.take(cam_params, st.mk_cam, axis=0))
        return (pp, np.take(R, st.mk_photo, axis=0), np.take(X0, st.mk_photo, axis=0),
                np.take(xyz, st.mk_point, axis=0))

    def extra_terms(self, cam_params, xyz, matrix: bool = True):
        """Weighted residuals of camera priors, point priors of reduced and
        eliminated points, scale bars: their cost, and their reduced-system parts
        (the matrix None without ``matrix``: a cost or a gradient alone forms no
        dense n_red x n_red array)."""
        n = self.n_red
        ci, cw, cv = self.cam_prior
        D = self.datum
        has = D.prior_w > 0
        any_x = bool(len(ci)) or bool(len(D.sb_a)) or bool((self.red_pt & row_any(has)).any())
        S = np.zeros((n, n)) if any_x and matrix else None  # None: nothing enters the reduced matrix
        g = np.zeros(n)
        cost = 0.0
        if len(ci):
            e = (cam_params[ci[:, 0], ci[:, 1]] - cv) * cw
            if S is not None:
                S[ci[:, 2], ci[:, 2]] += cw ** 2
            g[ci[:, 2]] -= cw * e
            cost += float(e @ e)
        # point priors (weighted control)
        pw = D.prior_w
        if has.any():
            dd = np.where(has, xyz - np.nan_to_num(D.prior_xyz), 0.0)
            cost += float(np.sum(pw * dd * dd))
            # reduced points' priors enter S here; eliminated ones enter U
            for j in np.flatnonzero(self.red_pt & row_any(has)):
                c0 = self.st.rpt_col[j]
                for k in range(3):
                    if has[j, k]:
                        if S is not None:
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
                    if S is not None:
                        for i2, J2 in ((ia, Ja), (ib, Jb)):
                            S[np.ix_(i1, i2)] += np.outer(J1, J2)
        return cost, S, g

    def evaluate(self, state: State) -> tuple[float, int]:
        """The cost of a state and how many marks have their point behind the camera."""
        cam_params, R, X0, xyz = state
        res = self._res
        if res is not None and res[0] is state:  # the same state again (with other weights): its residuals
            (v, uvw), (pp, Rm, X0m, Xm) = res[1], res[2]
        else:
            pp, Rm, X0m, Xm = self.per_mark(cam_params, R, X0, xyz)
            v, uvw = col.residuals(self.obs_mm, pp, Rm, X0m, Xm)
        e = v * self.wt[:, None]
        c = float(np.sum(e * e))
        behind = self._behind(uvw)
        cost = c + self.extra_terms(cam_params, xyz, matrix=False)[0]
        self._res = (state, (v, uvw), (pp, Rm, X0m, Xm), cost)  # the linearisation may follow
        return cost, behind

    def _behind(self, uvw: np.ndarray) -> int:
        """How many used marks (weight above zero) have their point behind the camera (a
        mark left out does not count: its point may be frozen where the approximation put
        it, behind the photo when its rays did not meet)."""
        return int(np.count_nonzero(~(uvw[:, 2] < 0) & (self.wt > 0)))

    def residuals(self, state: State) -> Residuals:
        """The residuals of the state :meth:`evaluate` saw last (with today's weights)."""
        key, (v, uvw), _, cost = self._res
        assert key is state
        return Residuals(v, uvw, v * self.wt[:, None], cost)

    def weighted_jacobians(self, cam_params, R, X0, xyz, wt: Optional[np.ndarray] = None):
        """Residuals v (mm), uvw, and with the weights ``wt`` (default self.wt) the
        weighted residuals e and Jacobians A (photo), B (point), C (camera), and
        A, C and B side by side in one array ACB (A, C and B are views of it)."""
        v, uvw, J = self._rows((cam_params, R, X0, xyz))
        w = (self.wt if wt is None else wt)[:, None]
        e = v * w
        # photo, camera and point columns side by side (one array, views A, C and B): the
        # per-mark products of the normal equations are then one batched product each; the
        # weighting is the one pass from the rows to the marks' layout
        ACB = np.empty((J.shape[2], 2, J.shape[1]))  # C order (a ufunc's output would copy J's row layout)
        np.multiply(J.transpose(2, 0, 1), w[:, :, None], out=ACB)
        na, nb = PHOTO_UNKNOWNS, POINT_UNKNOWNS
        return v, uvw, e, ACB[:, :, :na], ACB[:, :, -nb:], ACB[:, :, na:-nb], ACB

    def gradient(self, N: Linearisation, state: State):
        """The weighted residuals e of ``state`` and its gradient ``-J^T e`` (the
        reduced unknowns' part and the eliminated points', ``N.gradient``'s), from
        the Jacobian rows of ``state`` without forming the weighted ones."""
        v, uvw, J = self._rows(state)
        w = self.wt[:, None]
        e = v * w
        g_red, g_pt = N.gradient_rows(J, e * w, self._point_prior_gradient(state[3]))
        return e, g_red, g_pt

    def _rows(self, state: State):
        """v, uvw and the unknowns' unweighted Jacobian rows (2, 6+K+3, n) of ``state``
        (:meth:`_unknown_rows`); the same state again forms none (reweighting, or a
        linearisation after a chord step), and the residuals of the state
        :meth:`evaluate` saw last are not formed again."""
        key = tuple(state)
        last = self._jac
        if last is not None and all(a is b for a, b in zip(last[0], key)):
            return last[1]
        res = self._res
        if res is not None and all(a is b for a, b in zip(res[0], key)):
            (pp, Rm, X0m, Xm), known = res[2], res[1]
        else:
            pp, Rm, X0m, Xm = self.per_mark(*key)
            known = None
        self._res = None
        v, uvw, Jall = col.jacobian_rows(self.obs_mm, pp, Rm, X0m, Xm, known)
        J = self._unknown_rows(Jall)
        del Jall
        self._jac = (key, (v, uvw, J))
        return v, uvw, J

    def _unknown_rows(self, Jall: np.ndarray, marks: Optional[np.ndarray] = None) -> np.ndarray:
        """The rows of the unknowns (2, 6+K+3, m), unweighted: photo, the estimated
        camera parameters (a camera's unused slots zero), point (fixed coordinates
        zero), from ``col.jacobian_rows``' J (2, N_COLS, m) of every mark (``marks``
        None) or of the marks ``marks`` (structure order)."""
        st = self.st
        every = slice(None) if marks is None else marks
        c0 = col.CAMERA_COLS.start
        photo, point = np.arange(PHOTO_UNKNOWNS), np.arange(col.POINT_COLS.start, col.POINT_COLS.stop)
        if self._one_sel is not None:  # every mark's camera estimates the same parameters
            J = np.take(Jall, np.r_[photo, c0 + self._one_sel, point], axis=1)
        else:
            na, nc = PHOTO_UNKNOWNS, st.K
            J = np.empty((2, na + nc + POINT_UNKNOWNS, Jall.shape[2]))
            J[:, :na] = Jall[:, :na]
            J[:, na:na + nc] = np.take_along_axis(Jall[:, c0:col.CAMERA_COLS.stop],
                                                  st.cam_sel[st.mk_cam[every]].T[None], axis=1)
            J[:, na:na + nc] *= st.cam_valid[every].T
            J[:, na + nc:] = Jall[:, point]
        if self._fixed_any:
            J[:, -POINT_UNKNOWNS:] *= ~self.fixed_mark[every].T
        return J

    def jacobian_rows(self, state: State, marks: np.ndarray, wt: np.ndarray) -> np.ndarray:
        """The Jacobian rows (len(marks), 2, 6+K+3: photo, camera and point columns,
        as ``weighted_jacobians``' ACB) of the marks ``marks`` (structure order) at
        ``state``, weighted by ``wt`` (every mark's): a few marks' rows without
        forming everyone's."""
        cam_params, R, X0, xyz = state
        st = self.st
        ph = st.mk_photo[marks]
        _, _, Jall = col.jacobian_rows(self.obs_mm[marks], cam_params[st.mk_cam[marks]], R[ph], X0[ph],
                                       xyz[st.mk_point[marks]])
        return self._unknown_rows(Jall, marks).transpose(2, 0, 1) * wt[marks][:, None, None]

    def linearise(self, state: State) -> Linearised:
        cam_params, R, X0, xyz = state
        self._solved = None  # (the last solve's linearisation is not kept alive beside the new one)
        v, uvw, e, A, B, C, ACB = self.weighted_jacobians(cam_params, R, X0, xyz)
        pg = self._point_prior_gradient(xyz)
        lin = Linearisation(self.st, e, A, C, B, self.pt_prior_w_e if pg is not None else None, pg, self.pt_fixed_e,
                            ACB=ACB)
        cost_x, Sx, gx = self.extra_terms(cam_params, xyz)
        gf = lin.g_red[: self.n_red] + gx
        if len(self.red_fixed):
            gf[self.red_fixed] = 0.0
        return Linearised(lin, v, uvw, e, float(np.sum(e * e)) + cost_x, gf, Sx, gx,
                          self._behind(uvw))

    def _point_prior_gradient(self, xyz: np.ndarray) -> Optional[np.ndarray]:
        """-w (X - X_prior) of the eliminated points' weighted control (None: none)."""
        pw = self.pt_prior_w_e
        if not (pw > 0).any():
            return None
        pe = self.e_points
        return -pw * np.where(pw > 0, xyz[pe] - np.nan_to_num(self.datum.prior_xyz[pe]), 0.0)

    def reduced_system(self, lin: Linearised, lam: float) -> Reduced:
        """The reduced normal equations for damping ``lam`` (fixed reduced unknowns held)."""
        red = lin.normal.reduce(lam, lin.extra_S, lin.extra_g)
        S, g = red.S, red.g
        rf = self.red_fixed
        if len(rf):
            S[rf, :] = 0.0
            S[:, rf] = 0.0
            S[rf, rf] = 1.0
            g[rf] = 0.0
        return red

    def v_diag(self, lin: Linearised) -> np.ndarray:
        """Diagonal of the reduced unknowns' block of the normal matrix (the damping's scale)."""
        d = lin.normal.V_diag if lin.extra_S is None else lin.normal.V_diag + np.diag(lin.extra_S)
        if len(self.red_fixed):
            d = d.copy()
            d[self.red_fixed] = 0.0
        return d

    def damped_step(self, lin: Linearised, lam: float) -> Optional[lm.Step]:
        """The Levenberg-Marquardt step for damping ``lam``: the reduced system
        solved, the points back-substituted; None when it cannot be solved."""
        self._solved = None
        try:  # (a point block may be singular undamped: two rays that met nearly parallel)
            red = self.reduced_system(lin, lam)
            f = Factor(red.S)
        except np.linalg.LinAlgError:
            return None
        self._solved = (lin, float(lam), red, f)  # a chord step and the rank check reuse them
        return self._step(lin, f, red, red.g, lin.normal.g_pt, lin.g_red, lam, lin.cost)

    def chord_step(self, lin: Linearised, state: State) -> Optional[lm.Step]:
        """The simplified Newton (chord) step for ``state``: the normal matrix and
        factor of the last undamped solve of ``lin`` (an earlier state), the gradient
        of ``state`` (its residuals and Jacobians: a linearisation that follows reuses
        them); None when there is no such factor."""
        c = self._solved
        if c is None or c[0] is not lin or c[1] != 0.0:
            return None
        _, _, red, f = c
        cam_params, R, X0, xyz = state
        cost = self._res[3] if self._res is not None and self._res[0] is state else None
        N = lin.normal
        e, g_red, g_pt = self.gradient(N, state)
        cost_x, _, gx = self.extra_terms(cam_params, xyz, matrix=False)
        if cost is None:
            cost = float(np.sum(e * e)) + cost_x
        gf = g_red[: self.n_red] + gx
        if len(self.red_fixed):
            gf[self.red_fixed] = 0.0
        g = N.reduced_rhs(np.r_[gf, 0.0], g_pt, red.Yp, red.Yc)[: self.n_red]
        if len(self.red_fixed):
            g[self.red_fixed] = 0.0
        return self._step(lin, f, red, g, g_pt, gf, 0.0, cost)

    def _step(self, lin, f, red, g, g_pt, g_full, lam, cost) -> Optional[lm.Step]:
        """The step of factor ``f`` (of ``red``, damping ``lam``) for the reduced
        right-hand side ``g``, the points' ``g_pt`` and the full gradient ``g_full``."""
        try:
            d_red = f.solve(g)
            d_pt = lin.normal.back_substitute(d_red, red.Uinv, g_pt)
        except np.linalg.LinAlgError:
            return None
        if not (np.all(np.isfinite(d_red)) and np.all(np.isfinite(d_pt))):
            return None
        N = lin.normal
        dDd = 0.0
        if lam:
            dvd = self.v_diag(lin)
            dDd = float(np.sum(dvd * d_red ** 2)) + float(np.sum(N.U_diag * d_pt ** 2))
        dg = float(d_red @ g_full + np.sum(d_pt * g_pt))
        predicted = dg + lam * dDd
        # the convergence measure: the largest change of any estimable function in units
        # of its standard deviation, max |a^T d| / (s0 sqrt(a^T N^-1 a)) = sqrt(d^T N d) / s0
        # (Cauchy-Schwarz), and d^T N d = d^T g - lam d^T D d; the same in every datum
        s0_2 = cost / self.redundancy if self.redundancy > 0 and cost > 0 else 1.0
        size = float(np.sqrt(max(dg - lam * dDd, 0.0) / s0_2))
        return lm.Step((d_red, d_pt), predicted, size)

    def refresh(self, lin: Linearised, state: State) -> Linearised:
        """``lin`` (the normal equations of an earlier state) with the residuals, cost
        and violations of ``state`` (the state :meth:`evaluate` saw last): after the
        converged step, below the tolerance, whose normal equations would differ from
        ``lin``'s by a negligible amount."""
        if self._res is None or self._res[0] is not state:
            self.evaluate(state)
        key, (v, uvw), _, cost = self._res
        new = replace(lin, v_mm=v, uvw=uvw, e=v * self.wt[:, None], cost=cost,
                      violations=self._behind(uvw))
        if self._solved is not None and self._solved[0] is lin:
            self._solved = (new,) + self._solved[1:]
        return new

    def undamped(self, lin: Linearised):
        """(reduced system, factor) of the last undamped solve of ``lin``, if there was one."""
        c = self._solved
        if c is not None and c[0] is lin and c[1] == 0.0:
            return c[2], c[3]
        return None

    def update(self, state: State, step: lm.Step) -> State:
        """New state from the increments (reduced unknowns, eliminated points)."""
        cam_params, R, X0, xyz = state
        d_red, d_pt = step.increment
        st = self.st
        ph = self.ph_adj
        dphoto = d_red[: PHOTO_UNKNOWNS * len(ph)].reshape(-1, PHOTO_UNKNOWNS)
        dxyz = np.zeros_like(xyz)
        dxyz[self.e_points] = d_pt
        rp = np.flatnonzero(self.red_pt)
        if len(rp):
            dxyz[rp] = d_red[st.rpt_col[rp][:, None] + np.arange(3)]
        dR = dphoto[:, :3]
        dX0 = dphoto[:, 3:]
        if self.datum.inner:
            (Gp, Gc, Gr), pts = self.gauge(state)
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

    def gauge(self, state: State):
        """The Helmert (similarity) directions at ``state`` of the adjusted points,
        photo centres and rotations, and the points' indices: the null space of
        the normal equations there, renewed with the state (a basis of the start
        would not be the null space after the first steps, and projecting onto it
        would change the cost: a dishonest gain ratio)."""
        cam_params, R, X0, xyz = state
        if self._G is None or self._G[0] is not xyz:
            pts = np.flatnonzero(self.adj_pt & ~self.frozen_point)
            ph = self.ph_adj
            self._G = (xyz, dm.helmert(xyz[pts], X0[ph], R[ph]), pts)
        return self._G[1], self._G[2]

    def forget(self) -> None:
        """Drop the caches (they hold per-mark arrays of the last states)."""
        self._res = self._jac = self._solved = None


def iterate(prob: Problem, state: State, *, max_iterations: int, tolerance: float, lambda0: float,
            progress: Optional[Callable[[str, float], None]] = None, should_stop: Optional[Callable[[], bool]] = None,
            reweight: Optional[Callable[[State], bool]] = None, residuals_only: bool = False,
            gauss_newton: bool = False) -> lm.LMRun:
    """Levenberg-Marquardt on ``prob`` from ``state`` (solver/numerics/lm.py).

    ``reweight(state)``, ``gauss_newton``: see ``lm.levenberg_marquardt``.  ``residuals_only``: when
    the iterations run out, the returned ``lin`` is only the :class:`Residuals` of
    the last state (the caller changes the weights and linearises anew).  A run
    that converges with points behind their cameras is REJECTED."""
    run = lm.levenberg_marquardt(
        state, prob.linearise, prob.damped_step, prob.update, prob.evaluate,
        max_iterations=max_iterations, tolerance=tolerance, lambda0=lambda0, reweight=reweight,
        should_stop=should_stop, progress=None if progress is None else (lambda f: progress("adjustment", f)),
        last=prob.residuals if residuals_only else None, resolve=prob.chord_step, refresh=prob.refresh,
        gauss_newton=gauss_newton)
    if run.converged and run.lin.violations > 0:
        run.status = lm.Termination.REJECTED
    return run
