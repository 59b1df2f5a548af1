"""Leaving marks out of a least-squares solution (or putting them back) without
forming its normal equations again: Woodbury's identity on the factor one has.

With N the normal matrix of a base problem (its reduced system factored, its
points eliminated: solver/adjustment/normal.py; some marks may be left out of
it) and J_D the weighted Jacobian rows (two per mark) of the marks whose
status differs in the problem wanted (Sigma = +1 for a row left out, -1 for
one put back), the normal matrix wanted is N' = N - J_D^T Sigma J_D, and

    Q' = N'^-1 = Q + Z M^-1 Z^T,   Z = Q J_D^T,   M = Sigma - J_D Z

(Q = N^-1; M is regular as long as the problem wanted is).  From it, at the
cost of 2|D| solves with the factor one already has:

* a Newton step of the problem wanted: ``Q' g = Q g + Z M^-1 Z^T g`` (g its
  gradient at any state, with that state's Jacobians; the normal matrix of the
  base: a modified Newton step, exact at the base);
* the cofactors of every mark in it, ``J_a Q' J_a^T = J_a Q J_a^T + K_a M^-1
  K_a^T`` (K_a = J_a Z): a used mark's redundancy number is one minus it, a
  left-out mark's predicted residual has the cofactor one plus it.

These are the classical deletion diagnostics of a linear model (Cook and
Weisberg), here for blocks of marks and with the points eliminated; the
blunder detection (blunders.py) decides its clean set with them instead of a
new linearisation and covariance per pass.
"""
from __future__ import annotations

from typing import Optional

import numpy as np

from ..numerics import lm
from .normal import SPARSE_SEGMENTS_ABOVE, Factor, Reduced
from .problem import Linearised, Problem, State

#: the columns Z (2 per left-out mark) are formed only up to this many numbers
MAX_ELEMS = 2 ** 23
#: a small network (numpy alone) forms the point part of the cofactor corrections point by point
#: (one matrix product each) when its eliminated points have at least this many rays on average
#: (fewer, longer products than one per mark; camcal's 21 rays: 5 -> 1.5 ms per call)
POINT_PRODUCTS_RAYS = 4
#: M's inverse larger than this over M's largest element: the problem wanted is (nearly) singular
MIN_PIVOT = 1e-10


class Singular(Exception):
    """Leaving the marks out would make the normal equations singular (or too many to downdate)."""


class Deletion:
    """The normal equations of ``prob`` linearised as ``lin`` (the marks ``base_out``
    left out, the others weighted ``prob.wt0``), factored (``reduced``, ``factor``:
    its undamped reduced system), and what another set of marks left out changes
    (:meth:`prepare`).  ``J0``: every mark's weighted Jacobian rows at the base
    (weights ``prob.wt0``, the left-out marks' too; default ``lin``'s)."""

    def __init__(self, prob: Problem, lin: Linearised, reduced: Reduced, factor: Factor,
                 base_out: Optional[np.ndarray] = None, J0: Optional[np.ndarray] = None):
        self.prob, self.lin, self.red, self.f = prob, lin, reduced, factor
        st = prob.st
        self.st = st
        self.base_out = np.zeros(len(st.mk_photo), bool) if base_out is None else base_out.copy()
        self.J0 = lin.normal.ACB if J0 is None else J0
        self.n_red = prob.n_red
        self.red_fixed = prob.red_fixed.copy()
        N = lin.normal
        self.na = N.A.shape[2]
        self.L = N.A.shape[2] + N.C.shape[2]
        # every mark's Jacobian columns in the reduced vector (photo, camera; a reduced point's coordinates)
        self.idx = np.concatenate([st.pidx, st.cidx], axis=1)
        # the columns Z of the marks met so far (2 per mark, in the order met) and J Z among them
        self._pos = np.full(len(st.mk_photo), -1)
        self._Zr = np.zeros((st.n1, 0))
        self._Zp = np.zeros((st.n_e_points, 3, 0))
        self._H = np.zeros((0, 0))
        self._met = np.zeros(0, int)
        self.out = None
        self._by_photo = None  # the base's Jacobian rows in photo order (cofactors)

    # -- the columns Z = Q J_O^T ----------------------------------------------------------
    def _columns(self, marks: np.ndarray) -> np.ndarray:
        """The column indices (2 per mark) of the marks (structure order), their columns
        computed if new, and J Z among all the marks met extended."""
        new = marks[self._pos[marks] < 0]
        if len(new):
            zr, zp = self._solve_rows(new)
            self._pos[new] = len(self._met) + np.arange(len(new))
            self._met = np.r_[self._met, new]
            self._Zr = np.concatenate([self._Zr, zr], axis=1)
            self._Zp = np.concatenate([self._Zp, zp], axis=2)
            Hn = self._rows_times(new, self._Zr, self._Zp)  # J_new Z_all (2 new, 2 all)
            m0 = self._H.shape[0]
            H = np.empty((Hn.shape[1], Hn.shape[1]))
            H[:m0, :m0] = self._H
            H[m0:, :] = Hn
            H[:m0, m0:] = Hn[:, :m0].T
            self._H = H
        p = self._pos[marks]
        return np.stack([2 * p, 2 * p + 1], axis=1).ravel()

    def _solve_rows(self, marks: np.ndarray):
        """N^-1 J_m^T for the two rows of every mark m: the right-hand sides through the
        reduced system (the mark's point eliminated), back-substituted."""
        st, N = self.st, self.lin.normal
        k = len(marks)
        J = self.J0[marks]  # (k, 2, 6+K+3)
        n1 = st.n1
        R = np.zeros((n1, 2 * k))
        cols = np.arange(2 * k).reshape(k, 2)
        idx = self.idx[marks]  # (k, 6+K)
        np.add.at(R, (np.broadcast_to(idx[:, None, :], J[:, :, :self.L].shape), cols[:, :, None]),
                  J[:, :, :self.L])
        elim = marks < st.n_e
        Gp = np.zeros((st.n_e_points, 3, 2 * k))
        if elim.any():
            e = np.flatnonzero(elim)
            lp = st.mk_lp[marks[e]]
            for r in range(2):
                Gp[lp, :, cols[e, r]] = J[e, r, self.L:]
            # minus W U^-1 of the point part: Y of every mark and camera unit of the mark's point
            Jp = J[e, :, self.L:].transpose(0, 2, 1)  # (ke, 3, 2)
            a, t = _runs(st.seg_start[lp], st.seg_len[lp])
            np.add.at(R, (st.pidx[a][:, :, None], cols[e[t]][:, None, :]), -np.matmul(self.red.Yp[a], Jp[t]))
            u, t = _runs(st.pu_start[lp], st.pu_len[lp])
            np.add.at(R, (st.uidx[u][:, :, None], cols[e[t]][:, None, :]), -np.matmul(self.red.Yc[u], Jp[t]))
        red = np.flatnonzero(~elim)
        if len(red):
            ri = st.ridx[marks[red] - st.n_e]
            np.add.at(R, (np.broadcast_to(ri[:, None, :], (len(red), 2, 3)), cols[red][:, :, None]),
                      J[red, :, self.L:])
        rhs = R[: self.n_red]
        if len(self.red_fixed):
            rhs[self.red_fixed] = 0.0
        zr = self.f.solve(rhs)
        zp = N.back_substitute(zr, self.red.Uinv, Gp)
        return np.vstack([zr, np.zeros((1, 2 * k))]), zp

    # -- one set of left-out marks --------------------------------------------------------
    def fits(self, n_marks: int) -> bool:
        """Whether the columns of this many marks are within the memory bound."""
        return 2 * n_marks * (self.st.n1 + 3 * self.st.n_e_points) <= MAX_ELEMS

    def prepare(self, out: np.ndarray) -> None:
        """The problem with the marks ``out`` (structure-order mask) left out: the
        columns of the marks that differ from the base, M and its inverse.  Raises
        :class:`Singular` when that problem freezes photos or points (or changes the
        held unknowns), when M is singular, or when too many marks differ."""
        prob, st = self.prob, self.st
        if prob.frozen_photo.any() or prob.frozen_point.any() or not np.array_equal(prob.red_fixed,
                                                                                       self.red_fixed):
            raise Singular("photos or points frozen")
        diff = out != self.base_out
        marks = np.flatnonzero(diff)
        if not self.fits(len(marks) + len(self._met)):
            raise Singular("too many marks")
        c = self._columns(marks)
        H = self._H[np.ix_(c, c)]  # J_D Z (2k, 2k)
        sign = np.repeat(np.where(out[marks], 1.0, -1.0), 2)
        M = np.diag(sign) - 0.5 * (H + H.T)
        try:
            Minv = np.linalg.inv(M) if len(M) else M
        except np.linalg.LinAlgError:
            raise Singular("M singular") from None
        if len(M) and not (np.all(np.isfinite(Minv))
                           and np.abs(Minv).max() * np.abs(M).max() < 1.0 / MIN_PIVOT):
            raise Singular("M nearly singular")
        self.out, self.marks, self.Zr, self.Zp = out.copy(), marks, self._Zr[:, c], self._Zp[:, :, c]
        self.Minv = 0.5 * (Minv + Minv.T)

    def _rows_times(self, marks: np.ndarray, Xr: np.ndarray, Xp: np.ndarray) -> np.ndarray:
        """J_m X for the rows of the marks (2 len(marks), X's columns)."""
        st = self.st
        if not len(marks):
            return np.zeros((0, Xr.shape[1]))
        J = self.J0[marks]
        G = np.concatenate([Xr[self.idx[marks]], self._point_rows(marks, Xr, Xp)], axis=1)  # (k, 19, c)
        return np.matmul(J, G).reshape(2 * len(marks), -1)

    def _point_rows(self, marks: np.ndarray, Xr: np.ndarray, Xp: np.ndarray) -> np.ndarray:
        st = self.st
        out = np.empty((len(marks), 3, Xr.shape[1]))
        elim = marks < st.n_e
        out[elim] = Xp[st.mk_lp[marks[elim]]]
        if (~elim).any():
            out[~elim] = Xr[st.ridx[marks[~elim] - st.n_e]]
        return out

    def cofactors(self, q_base: np.ndarray) -> np.ndarray:
        """(n, 2): the diagonal of J Q' J^T of every mark (``q_base``: that of J Q J^T
        at the base, structure order; a used mark's redundancy numbers are 1 minus
        it, a left-out mark's predicted residual has the cofactor 1 plus it).  The
        corrections K M^-1 K^T in photo order (the base's Jacobian rows put in that
        order once): one product for the photo and camera columns of every photo's
        marks, one sparse product (the point columns of every row, 3 nonzeros) for
        their points (no gather of the points' columns per mark: 2x faster on 1e5
        marks; a small network forms them point by point, or per mark when its
        tracks are short, with numpy alone)."""
        st = self.st
        q = q_base.copy()
        c = self.Zr.shape[1]
        if not c:
            return q
        L = self.L
        Jr, elim, Bsp, Jpt, lp, red, Jred, rr = self._photo_order()
        n = len(Jr) // 2
        # with M^-1 = V diag(lam) V^T, K M^-1 K^T = (J Z V) diag(lam) (J Z V)^T: Z turned by V
        # first (its rows are few beside the marks' 2 n), no (2 n, c) x (c, c) product (JAICOV's
        # 40-50 columns: 10 -> 7 ms a call)
        lam, V = np.linalg.eigh(self.Minv)
        Zr = self.Zr @ V
        if Bsp is not None:
            Zp = np.ascontiguousarray(self.Zp).reshape(-1, c) @ V  # (the sparse product needs it contiguous)
            Kp = (Bsp @ Zp).reshape(len(elim), 2, c)
        elif isinstance(Jpt, tuple):  # a small network with long tracks: one product per point
            Js, seg, order = Jpt
            Ks = np.empty((len(Js), 2, c))
            Zp = self.Zp @ V
            for j, (s, e) in enumerate(seg):
                np.matmul(Js[2 * s:2 * e], Zp[j], out=Ks[s:e].reshape(2 * (e - s), c))
            Kp = Ks[order]
        else:  # a small network with short tracks: Z's point rows gathered per mark
            Kp = np.matmul(Jpt, (self.Zp @ V)[lp])
        if len(elim) == n:  # no reduced points: the eliminated marks are all, in order
            K = Kp
        else:
            K = np.empty((n, 2, c))  # (the reduced points' rows set below: no memset of all)
            K[elim] = Kp
            K[red] = 0.0
        for i0, i1, cols in st.photo_runs:
            K[i0:i1] += (Jr[2 * i0:2 * i1] @ Zr[cols]).reshape(i1 - i0, 2, c)
        if len(red):
            K[red] += np.matmul(Jred, Zr[rr])
        np.square(K, out=K)
        corr = (K.reshape(-1, c) @ lam).reshape(n, 2)
        for j in range(2):  # (by_photo is a permutation; column by column: 3x faster than rows of 2)
            q[st.by_photo, j] += corr[:, j]
        return q

    def _photo_order(self):
        """The base's Jacobian rows of every mark in photo order (``st.by_photo``): their
        photo and camera columns (2 n, 6+K), the positions of the marks of eliminated
        points in that order and their rows' point columns as a sparse (2 of them,
        3 n_points) matrix (3 nonzeros a row) when they are many, else as (k, 2, 3)
        with their points, the positions of the reduced points' marks, their point
        columns (k, 2, 3) and their reduced columns (formed once)."""
        if self._by_photo is None:
            st = self.st
            bp = st.by_photo
            Jbp = np.take(self.J0, bp, 0)
            is_e = bp < st.n_e
            elim, red = np.flatnonzero(is_e), np.flatnonzero(~is_e)
            lp = st.mk_lp[bp[elim]]
            ke = len(elim)
            Jpt = Jbp[elim, :, self.L:]
            Bsp = None
            if ke > SPARSE_SEGMENTS_ABOVE:  # a large network (scipy is there)
                import scipy.sparse as sp

                cols = np.broadcast_to((3 * lp)[:, None, None] + np.arange(3), (ke, 2, 3)).reshape(-1)
                Bsp = sp.csr_matrix((Jpt.reshape(-1), cols, np.arange(0, 6 * ke + 1, 3)),
                                    shape=(2 * ke, 3 * st.n_e_points))
                Jpt = lp = None
            elif ke >= POINT_PRODUCTS_RAYS * st.n_e_points:
                # the point rows in structure order (sorted by point: a point's marks contiguous),
                # each point's rows times its Z rows in one product, then put in photo order
                Js = np.ascontiguousarray(self.J0[: st.n_e, :, self.L:]).reshape(-1, 3)
                seg = list(zip(st.seg_start.tolist(), (st.seg_start + st.seg_len).tolist()))
                Jpt, lp = (Js, seg, bp[elim]), None
            Jr = np.ascontiguousarray(Jbp[:, :, :self.L]).reshape(-1, self.L)
            self._by_photo = (Jr, elim, Bsp, Jpt, lp, red, Jbp[red, :, self.L:], st.ridx[bp[red] - st.n_e])
        return self._by_photo

    def solve(self, g_red: np.ndarray, g_pt: np.ndarray):
        """Q' g (reduced part (n_red,), points (n_points, 3)) for the gradient g of the
        problem prepared (``g_red`` (n_red,), fixed unknowns zero)."""
        N = self.lin.normal
        rhs = N.reduced_rhs(np.r_[g_red, 0.0], g_pt, self.red.Yp, self.red.Yc)[: self.n_red]
        if len(self.red_fixed):
            rhs[self.red_fixed] = 0.0
        d_red = self.f.solve(rhs)
        d_pt = N.back_substitute(d_red, self.red.Uinv, g_pt)
        if len(self.marks):
            y = self.Zr[: self.n_red].T @ g_red + np.einsum("pic,pi->c", self.Zp, g_pt)
            y = self.Minv @ y
            d_red = d_red + self.Zr[: self.n_red] @ y
            d_pt = d_pt + self.Zp @ y
        return d_red, d_pt


def _runs(start: np.ndarray, length: np.ndarray):
    """The items of contiguous runs (start, length) side by side, and the run of each."""
    which = np.repeat(np.arange(len(start)), length)
    first = np.repeat(start - np.r_[0, np.cumsum(length)[:-1]], length)
    return first + np.arange(len(which)), which


def step(prob: Problem, dl: Deletion, state: State, base_jacobians: bool = False):
    """The Newton step at ``state`` of the problem as it stands (``dl`` prepared for
    its left-out marks, the weights ``prob.wt``; the gradient with the Jacobians of
    ``state``) with the normal matrix of ``dl`` (an ``lm.Step``, its size the change
    of the largest estimable function in sigmas), or None.

    ``base_jacobians``: the gradient with the base's Jacobian rows and the residuals
    of ``state`` (the state :meth:`Problem.evaluate` saw last), no Jacobians formed:
    for a step from the base's own state (the first clean pass from the
    least-squares solution), where they are that state's.  (Elsewhere its fixed
    point would differ from the solution by (J - J_0)^T e: small, but enough to
    move a mark at the critical value.)"""
    cam_params, R, X0, xyz = state
    N = dl.lin.normal
    if base_jacobians:
        e = prob.residuals(state).e
        g_red, g_pt = N.gradient(e, prob._point_prior_gradient(xyz), dl.J0)
    else:
        e, g_red, g_pt = prob.gradient(N, state)
    cost_x, _, gx = prob.extra_terms(cam_params, xyz, matrix=False)
    gf = g_red[: prob.n_red] + gx
    if len(prob.red_fixed):
        gf[prob.red_fixed] = 0.0
    try:
        d_red, d_pt = dl.solve(gf, g_pt)
    except np.linalg.LinAlgError:
        return None
    if not (np.all(np.isfinite(d_red)) and np.all(np.isfinite(d_pt))):
        return None
    dg = float(d_red @ gf + np.sum(d_pt * g_pt))
    cost = float(np.sum(e * e)) + cost_x
    s0_2 = cost / prob.redundancy if prob.redundancy > 0 and cost > 0 else 1.0
    return lm.Step((d_red, d_pt), dg, float(np.sqrt(max(dg, 0.0) / s0_2)))


def converge(prob: Problem, dl: Deletion, state: State, tolerance: float, max_steps: int,
             contraction: float = 0.5, verified: bool = False, base_jacobians: bool = False) -> Optional[tuple]:
    """Newton steps of :func:`step` from ``state`` until one is below ``tolerance``
    sigmas (taken), while each is at most ``contraction`` times the one before and
    lowers the cost: (the last state reached, its cost), the problem's residuals
    cache holding that state's (None: the first step failed).  ``verified``: the
    caller tests convergence again on a fresh linearisation, so the steps stop as
    soon as the next one is predicted below the tolerance (the last step times the
    contraction of the last two: these steps, the normal matrix of the base,
    converge linearly) rather than after taking it.  ``base_jacobians``: the steps'
    gradients with the base's Jacobians (:func:`step`)."""
    cost, behind0 = prob.evaluate(state)
    prev = np.inf
    for _ in range(max_steps):
        s = step(prob, dl, state, base_jacobians)
        if s is None or s.size > contraction * prev:
            break
        new = prob.update(state, s)
        c_new, behind = prob.evaluate(new)
        if not (np.isfinite(c_new) and behind <= behind0 and c_new <= cost * (1 + 1e-10)):
            break
        predicted = s.size * s.size / prev if verified and np.isfinite(prev) else np.inf
        state, cost, prev = new, c_new, s.size
        if s.size < tolerance or predicted < tolerance:
            return state, cost
    if not np.isfinite(prev):
        return None
    prob.evaluate(state)  # the cache holds the state returned
    return state, cost
