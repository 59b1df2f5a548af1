"""The polish: a few Levenberg-Marquardt steps on the whole network at once.

A chain of resections leaves drift in a large block; the polish removes it
by adjusting all oriented photos and positioned points together, in the
network's frame (state.py) and in reduced units: the residual of a mark is
``d - proj`` with ``proj = -(p0, p1) / p2``, ``p = R (X - X0)``; a photo's
unknowns are a small rotation (left-multiplied, ``R <- exp([w]) R``) and its
centre, a point's its three coordinates, and a camera's the principal
distance and leading radial terms it estimates (lens.py; the other interior
terms stay fixed).  The weights are Huber's
(estimators.resection.huber_weights), the free datum is held by the damping.

The points are eliminated (the reduced camera system, a Schur complement of
6x6 photo blocks, :class:`ReducedCameraSystem`), solved densely for a small
network and as a sparse system otherwise.  On a large network the polish
works on a thinned set of points (:func:`thin`) and the points left out are
intersected again afterwards.

This is deliberately not the bundle adjustment's machinery
(adjustment/normal.py): a few interior terms at most, no weights from
sigmas, no datum, sparse camera blocks, and a fixed damping schedule; it
shares the pose Jacobian and the Huber weights with the resection.
"""
from __future__ import annotations

import numpy as np

from ..estimators.resection import huber_weights, pose_jacobian
from ..geometry import rotation
from .lens import interior_unknowns
from .observations import Observations
from .screening import RAYLEIGH_MEDIAN
from .state import Network
from .triangulation import triangulate

#: points per photo (at least) that the polish of a large network works on
POLISH_POINTS = 120
#: most rays of one point that the polish works on
POLISH_RAYS = 16
#: seed of the random choice among equally good points and rays (results repeat run to run)
THIN_SEED = 7
#: fewest weighted marks for a polish step
MIN_MARKS = 10
#: damping: tries per iteration, factor down after a good step, up after a bad one, its floor
TRIES = 6
LAMBDA_DOWN = 5
LAMBDA_UP = 10
LAMBDA_MIN = 1e-7
#: stop when an iteration lowers the robust cost by less than this share
MIN_DECREASE = 1e-3
#: relative regularisation of the diagonal (keeps the free-datum system solvable)
TIKHONOV = 1e-12
#: the reduced system is solved densely up to this many elements of the photo x point
#: block matrix and this many photos
DENSE_MAX_ELEMS = 4_000_000
DENSE_MAX_PHOTOS = 400


def robust_cost(net: Network, obs: Observations, use: np.ndarray, th_red: np.ndarray):
    """Huber cost (reduced units) of the live marks, and what the linearisation needs:
    (cost, (live, photo, point, R, p, w, r, wt))."""
    live = np.flatnonzero(net.live(obs, use))
    ph, pt = obs.photo[live], obs.point[live]
    R = net.R[ph]
    p = np.einsum("nij,nj->ni", R, net.xyz[pt] - net.X0[ph])
    w = p[:, 2]
    good = w < 0
    w = np.where(good, w, -1.0)
    r = obs.d[live, :2] + p[:, :2] / w[:, None]  # d - (-p/w)
    rn = np.linalg.norm(r, axis=1)
    th = th_red[live]
    wt = huber_weights(rn, th)
    wt[~good] = 0.0
    k = th / 3.0
    cost = float(np.sum(np.where(wt > 0, np.where(rn <= k, rn ** 2, 2 * k * rn - k * k), 0.0)))
    return cost, (live, ph, pt, R, p, w, r, wt)


def robust_sd(r: np.ndarray, wt: np.ndarray) -> float:
    """The robust standard deviation (reduced units) of the weighted residuals r (n, 2)."""
    rn = np.linalg.norm(r, axis=1)
    return float(np.median(rn[wt > 0])) / RAYLEIGH_MEDIAN if np.any(wt > 0) else 0.0


def stated_sd(obs: Observations, live: np.ndarray) -> float:
    """The marks' stated standard deviation (median, reduced units; 1 px where none is stated)."""
    sig = np.asarray(obs.P.marks.sigma_px, float)[live]
    sig = np.where(np.isfinite(sig) & (sig > 0), sig, 1.0)
    return float(np.median(sig * obs.px_to_red[live])) if len(live) else 0.0


def thin(net: Network, obs: Observations, use: np.ndarray, per_photo: int = POLISH_POINTS) -> np.ndarray:
    """Marks of a subset of the known points in which every oriented photo
    keeps up to ``per_photo`` points, those with most rays first (they tie
    the network together); all marks of a chosen point are kept, except that
    a point seen on very many photos keeps POLISH_RAYS of them at random."""
    live = np.flatnonzero(net.live(obs, use))
    if len(live) == 0:
        return use
    rays = np.bincount(obs.point[live], minlength=obs.P.n_points)
    g = np.random.default_rng(THIN_SEED)
    prio = rays + g.random(obs.P.n_points)
    ph = obs.photo[live]
    order = np.lexsort((-prio[obs.point[live]], ph))
    phs = ph[order]
    first = np.searchsorted(phs, phs, side="left")
    rank = np.arange(len(order)) - first
    chosen = np.zeros(obs.P.n_points, bool)
    chosen[obs.point[live[order[rank < per_photo]]]] = True
    keep = use & chosen[obs.point]
    # points seen on very many photos (a dense calibration network) keep a random
    # sample of their rays: the reduced system grows with the square of the rays
    many = np.flatnonzero(keep & (rays[obs.point] > POLISH_RAYS))
    if len(many):
        pr = g.random(len(many))
        o2 = np.lexsort((pr, obs.point[many]))
        pts = obs.point[many][o2]
        first2 = np.searchsorted(pts, pts, side="left")
        keep[many[o2[(np.arange(len(o2)) - first2) >= POLISH_RAYS]]] = False
    return keep


def block_csr(rows: np.ndarray, cols: np.ndarray, n_rows: int, a: int, b: int):
    """CSR layout of a sparse matrix of a x b blocks, one block per mark at
    block row ``rows[k]``, block column ``cols[k]`` (no two marks share a
    block).  Returns (perm, indices, indptr): the CSR data is
    ``blocks.reshape(-1)[perm]`` for blocks of shape (n, a, b)."""
    order = np.lexsort((cols, rows))
    counts = np.bincount(rows, minlength=n_rows)
    starts = np.concatenate([[0], np.cumsum(counts)])
    n = len(rows)
    rank = np.empty(n, np.int64)
    rank[order] = np.arange(n) - starts[rows[order]]  # place of each mark within its block row
    k = counts[rows]  # marks in the block row of each mark
    base = starts[rows] * a * b  # first entry of the block row
    ia = np.arange(a)[None, :, None]
    ib = np.arange(b)[None, None, :]
    pos = (base[:, None, None] + ia * (k[:, None, None] * b) + rank[:, None, None] * b + ib).ravel()
    perm = np.empty(n * a * b, np.int64)
    indices = np.empty(n * a * b, np.int32)
    perm[pos] = (np.arange(n)[:, None, None] * (a * b) + ia * b + ib).ravel()
    indices[pos] = np.broadcast_to(cols[:, None, None] * b + ib, (n, a, b)).ravel()
    row_len = np.repeat(counts * b, a)
    indptr = np.concatenate([[0], np.cumsum(row_len)]).astype(np.int64)
    return perm, indices, indptr


class ReducedCameraSystem:
    """The normal equations ``(J^T W J) delta = J^T W r`` of per-mark photo
    Jacobians Jc (n, 2, 6) and point Jacobians Jx (n, 2, 3), Huber weights wt
    and residuals r (n, 2), with the points eliminated:

        S = U - W V^-1 W^T,  S dc = gc - W V^-1 gx,  dx = V^-1 (gx - W^T dc)

    U (6x6 per photo) and V (3x3 per point) block diagonal, W one 6x3 block
    per mark.  ``ci``, ``pj``: the photo and point (local indices) of each mark.

    With interior unknowns (Ji (n, 2, Q), lens.InteriorUnknowns) the reduced
    system gets a border of Q rows and columns (dense: Q is a few per
    camera), and a prior of weight ``prior_w`` (Q,) at the offsets
    ``prior_off`` (Q,) from its centre."""

    def __init__(self, Jc, Jx, wt, r, ci, pj, mc: int, npt: int, Ji=None, prior_w=None, prior_off=None):
        import scipy.sparse as sp

        n = len(wt)
        self.mc, self.npt, self.pj, self.ci = mc, npt, pj, ci
        Wc = Jc * wt[:, None, None]
        Wx = Jx * wt[:, None, None]
        WcT = Wc.transpose(0, 2, 1)
        Uk = (WcT @ Jc).reshape(n, 36)
        iu = np.flatnonzero(np.triu(np.ones((6, 6), bool)).ravel())
        U0 = np.zeros((mc, 36))
        for q in iu:
            U0[:, q] = np.bincount(ci, Uk[:, q], minlength=mc)
        U0 = U0.reshape(mc, 6, 6)
        self.U0 = np.triu(U0) + np.swapaxes(np.triu(U0, 1), 1, 2)
        Vk = (Wx.transpose(0, 2, 1) @ Jx).reshape(n, 9)
        self.V0 = np.column_stack([np.bincount(pj, Vk[:, q], minlength=npt) for q in range(9)]).reshape(npt, 3, 3)
        self.Wk = WcT @ Jx  # (n,6,3)
        gck = (WcT @ r[:, :, None])[:, :, 0]
        gxk = (Wx.transpose(0, 2, 1) @ r[:, :, None])[:, :, 0]
        self.gc = np.column_stack([np.bincount(ci, gck[:, q], minlength=mc) for q in range(6)])
        self.gx = np.column_stack([np.bincount(pj, gxk[:, q], minlength=npt) for q in range(3)])
        # CSR structures of the (6 mc x 3 npt) photo-point blocks (one 6x3 block per
        # mark) and of their transpose, shared by W and Y = W V^-1
        self.perm, self.indices, self.indptr = block_csr(ci, pj, mc, 6, 3)
        permT, indicesT, indptrT = block_csr(pj, ci, npt, 3, 6)
        self.Wsp = self.csr(self.Wk)
        self.WspT = sp.csr_matrix((np.swapaxes(self.Wk, 1, 2).ravel()[permT], indicesT, indptrT),
                                  shape=(3 * npt, 6 * mc))
        self.dU = np.einsum("nii->ni", self.U0)
        self.dV = np.einsum("nii->ni", self.V0)
        self.dense = 6 * mc * 3 * npt <= DENSE_MAX_ELEMS and mc <= DENSE_MAX_PHOTOS
        self.Q = 0 if Ji is None else Ji.shape[2]
        if self.Q:
            Q = self.Q
            WiT = (Ji * wt[:, None, None]).transpose(0, 2, 1)  # (n,Q,2)
            Upik = (WcT @ Ji).reshape(n, 6 * Q)
            self.Upi = np.column_stack([np.bincount(ci, Upik[:, q], minlength=mc)
                                        for q in range(6 * Q)]).reshape(mc, 6, Q)
            self.Uii = np.einsum("nqa,nab->qb", WiT, Ji)
            Wik = (WiT @ Jx).reshape(n, 3 * Q)
            self.Wi = np.column_stack([np.bincount(pj, Wik[:, q], minlength=npt)
                                       for q in range(3 * Q)]).reshape(npt, Q, 3)
            self.gi = np.einsum("nqa,na->q", WiT, r) - prior_w * prior_off
            self.prior_w = prior_w
            self.dUi = np.diag(self.Uii).copy()

    def csr(self, blocks: np.ndarray):
        """The (6 mc x 3 npt) sparse matrix of per-mark 6x3 blocks."""
        import scipy.sparse as sp

        return sp.csr_matrix((blocks.ravel()[self.perm], self.indices, self.indptr),
                             shape=(6 * self.mc, 3 * self.npt))

    def solve(self, lam: float):
        """The increments (dc (mc, 6), dx (npt, 3), di (Q,)) for the damping lam
        (Levenberg-Marquardt on the diagonal), or None when the system cannot be solved."""
        import scipy.sparse as sp
        import scipy.sparse.linalg as spl

        mc, npt = self.mc, self.npt
        Vinv, Y, Ysp, Usp, rhs = self._reduce(lam)
        if self.Q:
            return self._solve_bordered(lam, Vinv, Y, Ysp, Usp, rhs)
        try:
            if self.dense:  # a small network: the reduced system as a dense matrix (BLAS)
                S = Usp.toarray() - Ysp.toarray() @ self.WspT.toarray()
                dc = np.linalg.solve(S, rhs).reshape(mc, 6)
            else:
                S = Usp - Ysp @ self.WspT  # symmetric: its CSR is the CSC the solver wants
                S = sp.csc_matrix((S.data, S.indices, S.indptr), shape=S.shape)
                dc = spl.spsolve(S, rhs).reshape(mc, 6)
        except Exception:
            return None
        if not np.all(np.isfinite(dc)):
            return None
        t = self.gx.ravel() - self.Wsp.T @ dc.ravel()
        dx = (Vinv @ t.reshape(npt, 3, 1))[:, :, 0]
        return dc, dx, np.zeros(0)

    def _reduce(self, lam: float):
        """The damped blocks and the poses' part of the reduced system:
        (V^-1, Y = W V^-1 per mark, Y sparse, U sparse, right-hand side)."""
        import scipy.sparse as sp

        mc, dU, dV = self.mc, self.dU, self.dV
        U = self.U0 + (lam * dU + TIKHONOV * (dU.max() + 1e-30))[:, :, None] * np.eye(6)
        V = self.V0 + (lam * dV + TIKHONOV * (dV.max(1, keepdims=True) + 1e-30))[:, :, None] * np.eye(3)
        Vinv = np.linalg.inv(V)
        Y = self.Wk @ Vinv[self.pj]  # (n,6,3)
        Ysp = self.csr(Y)
        e6r, e6c = np.repeat(np.arange(6), 6), np.tile(np.arange(6), 6)
        Usp = sp.csr_matrix((U.reshape(-1), ((np.arange(mc)[:, None] * 6 + e6r).ravel(),
                                              (np.arange(mc)[:, None] * 6 + e6c).ravel())),
                            shape=(6 * mc, 6 * mc))
        rhs = self.gc.ravel() - Ysp @ self.gx.ravel()
        return Vinv, Y, Ysp, Usp, rhs

    def _bordered(self, lam, Vinv, Y, Ysp, Usp, rhs):
        """The reduced system with the interior border (dense or sparse) and its
        right-hand side."""
        import scipy.sparse as sp

        mc, Q = self.mc, self.Q
        Wi, pj = self.Wi, self.pj
        Ui = self.Uii + np.diag(lam * self.dUi + TIKHONOV * (self.dUi.max() + 1e-30) + self.prior_w)
        # S_pi = U_pi - sum over marks Y_k Wi_j^T;  S_ii = U_ii - sum over points Wi_j V_j^-1 Wi_j^T
        YW = (Y @ Wi[pj].transpose(0, 2, 1)).reshape(-1, 6 * Q)
        Spi = self.Upi - np.column_stack([np.bincount(self.ci, YW[:, q], minlength=mc)
                                          for q in range(6 * Q)]).reshape(mc, 6, Q)
        Zi = Wi @ Vinv  # (npt, Q, 3)
        Sii = Ui - np.einsum("jqa,jpa->qp", Zi, Wi)
        rhs_i = self.gi - np.einsum("jqa,ja->q", Zi, self.gx)
        Spi = Spi.reshape(6 * mc, Q)
        b = np.concatenate([rhs, rhs_i])
        if self.dense:
            Spp = Usp.toarray() - Ysp.toarray() @ self.WspT.toarray()
            return np.block([[Spp, Spi], [Spi.T, Sii]]), b
        Spp = Usp - Ysp @ self.WspT
        return sp.bmat([[Spp, sp.csr_matrix(Spi)], [sp.csr_matrix(Spi.T), sp.csr_matrix(Sii)]], format="csc"), b

    def _solve_any(self, S, b):
        import scipy.sparse.linalg as spl

        return np.linalg.solve(S, b) if self.dense else spl.spsolve(S, b)

    def _solve_bordered(self, lam, Vinv, Y, Ysp, Usp, rhs):
        """solve() with the interior border."""
        mc, npt = self.mc, self.npt
        try:
            sol = self._solve_any(*self._bordered(lam, Vinv, Y, Ysp, Usp, rhs))
        except Exception:
            return None
        if not np.all(np.isfinite(sol)):
            return None
        dc, di = sol[:6 * mc].reshape(mc, 6), sol[6 * mc:]
        t = self.gx - (self.Wsp.T @ dc.ravel()).reshape(npt, 3) - np.einsum("jqa,q->ja", self.Wi, di)
        dx = (Vinv @ t[:, :, None])[:, :, 0]
        return dc, dx, di

    def interior_cofactors(self) -> np.ndarray | None:
        """(Q, Q) block of the inverse of the undamped system at the interior
        terms (their cofactors: times the marks' variance, their covariance);
        None when it cannot be solved."""
        try:
            S, _ = self._bordered(0.0, *self._reduce(0.0))
            E = np.zeros((S.shape[0], self.Q))
            E[-self.Q:] = np.eye(self.Q)
            X = np.asarray(self._solve_any(S, E)).reshape(S.shape[0], self.Q)[-self.Q:]
        except Exception:
            return None
        return X if np.all(np.isfinite(X)) else None


def polish(net: Network, obs: Observations, use: np.ndarray, th_red: np.ndarray, iterations: int = 3,
           with_interior: bool = True) -> None:
    """A few Levenberg-Marquardt steps on all oriented photos and known points
    at once (Huber weights): removes the drift a long chain of resections
    leaves in large blocks.  With ``with_interior`` the principal distance
    and the leading radial terms of the cameras that estimate them and have
    enough oriented photos are estimated too (lens.py; obs is reduced again
    through them).  Updates net (and obs) in place; the damping
    ``net.lam`` carries over to the next polish."""
    cams = np.flatnonzero(net.oriented)
    if len(cams) < 2:
        return
    lam = net.lam
    full_use = use
    use = thin(net, obs, use)
    thinned = int(use.sum()) < int(full_use.sum())
    interior = interior_unknowns(net, obs, use) if with_interior else None
    judge = None  # the key of the judgement of the interior terms still to be made
    if interior is not None:
        judge = (int(net.oriented.sum()), tuple(zip(interior.cam.tolist(), interior.param.tolist())))
        if net.interior_judged is not None and net.interior_judged[0] == judge:
            interior, judge = interior.subset(net.interior_judged[1]), None
    for it in range(iterations):
        cost0, lin = robust_cost(net, obs, use, th_red)
        live, ph, pt, R, p, w, r, wt = lin
        sel = wt > 0
        live, ph, pt, R, p, w, r, wt = live[sel], ph[sel], pt[sel], R[sel], p[sel], w[sel], r[sel], wt[sel]
        if len(live) < MIN_MARKS:
            return
        # r = d - proj, proj = -(p0, p1)/w: d proj/d(omega, X0) is the pose Jacobian of (p0, p1)/w
        # with the sign turned, d proj/d X = -d proj/d X0
        Jc = pose_jacobian(p, w, R[:, 0], R[:, 1], R[:, 2])
        Jx = -Jc[:, :, 3:]
        ci = np.searchsorted(cams, ph)
        pts, pj = np.unique(pt, return_inverse=True)
        system = None
        while interior is not None:
            sd_marks = robust_sd(r, wt)
            prior_w, off = (sd_marks / interior.sigma) ** 2, interior.offsets(obs.params)
            system = ReducedCameraSystem(Jc, Jx, wt, r, ci, pj, len(cams), len(pts),
                                         interior.jacobian(obs, live), prior_w, off)
            if judge is None:
                break
            # the terms the network's geometry determines, judged once for a set of oriented photos
            keep = interior.determined(system.interior_cofactors(), stated_sd(obs, live))
            net.interior_judged = (judge, keep)
            judge = None
            if not keep.all():
                interior = interior.subset(keep)
        if interior is None:
            system = ReducedCameraSystem(Jc, Jx, wt, r, ci, pj, len(cams), len(pts))
        else:
            cost0 += float(np.sum(prior_w * off ** 2))
        saved = (net.R.copy(), net.X0.copy(), net.xyz.copy())
        params0 = obs.params
        accepted = False
        for _ in range(TRIES):
            step = system.solve(lam)
            if step is not None:
                dc, dx, di = step
                net.R[cams] = rotation.orthonormalise(
                    np.einsum("nij,njk->nik", rotation.exp_so3(dc[:, :3]), saved[0][cams]))
                net.X0[cams] = saved[1][cams] + dc[:, 3:]
                net.xyz[pts] = saved[2][pts] + dx
                if interior is not None:
                    obs.set_params(interior.apply(params0, di))
                cost1, _ = robust_cost(net, obs, use, th_red)
                if interior is not None:
                    cost1 += float(np.sum(prior_w * (off + di) ** 2))
                if cost1 < cost0:
                    accepted = True
                    lam = max(lam / LAMBDA_DOWN, LAMBDA_MIN)
                    break
            net.R, net.X0, net.xyz = (a_.copy() for a_ in saved)
            if interior is not None:
                obs.set_params(params0)
            lam *= LAMBDA_UP
        net.lam = lam
        if not accepted or cost1 > (1 - MIN_DECREASE) * cost0:
            break
    if thinned:  # the points left out follow the polished photos
        rest = np.flatnonzero(net.known & ~np.isin(np.arange(obs.P.n_points), np.unique(obs.point[use])))
        if len(rest):
            triangulate(net, obs, use=full_use, th_red=th_red, points=rest)
