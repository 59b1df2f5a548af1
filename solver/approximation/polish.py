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

from ..estimators.resection import huber_weights, pose_jacobian, run_grams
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
#: the reduced system is solved densely (Cholesky) up to this many photos, else as a sparse matrix
DENSE_MAX_PHOTOS = 400
#: a dense system whose photo x point incidence has at most PRODUCT_MAX_CELLS cells is reduced
#: by one matrix product over the whole incidence when that product, 216 photos^2 points
#: multiplications, costs less than summing the blocks per pair of marks of one point, each pair
#: counted as PAIR_COST multiplications of the product (measured: a close, strong network such as
#: camcal, jaicov or a ring, where the per-pair products are many and short)
PRODUCT_MAX_CELLS = 100_000
PAIR_COST = 20_000
#: dense systems up to this many unknowns are solved by numpy's LU: at that size Cholesky saves
#: nothing, and a small network's approximation then needs no scipy.linalg (its import costs
#: 0.05-0.2 s, more than camcal's whole polish)
SMALL_DENSE = 300


def robust_cost(net: Network, obs: Observations, use: np.ndarray, th_red: np.ndarray):
    """Huber cost (reduced units) of the live marks, and what the linearisation needs:
    (cost, (live, photo, point, R, p, w, r, wt))."""
    live = np.flatnonzero(net.live(obs, use))
    ph, pt = obs.photo[live], obs.point[live]
    R = np.take(net.R, ph, 0)  # (np.take: rows gathered 4x faster than by fancy indexing)
    p = np.einsum("nij,nj->ni", R, np.take(net.xyz, pt, 0) - np.take(net.X0, ph, 0))
    w = p[:, 2]
    good = w < 0
    w = np.where(good, w, -1.0)
    r = np.take(obs.d, live, 0)[:, :2] + p[:, :2] / w[:, None]  # d - (-p/w)
    rn = np.sqrt(r[:, 0] * r[:, 0] + r[:, 1] * r[:, 1])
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
    # by photo, then most rays first (one float key: prio < rays + 1 <= its bound)
    order = np.argsort(ph * (float(rays.max()) + 2.0) - prio[obs.point[live]], kind="stable")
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
        o2 = np.argsort(obs.point[many] + pr, kind="stable")  # by point, then at random
        pts = obs.point[many][o2]
        first2 = np.searchsorted(pts, pts, side="left")
        keep[many[o2[(np.arange(len(o2)) - first2) >= POLISH_RAYS]]] = False
    return keep


class Grouping:
    """The marks grouped by an index (photo or point): the stable order that
    sorts them, the start of each non-empty group in it and its index value."""

    def __init__(self, index: np.ndarray, size: int):
        self.size = size
        self.index = np.asarray(index, np.int64)
        self.order = np.argsort(index, kind="stable")
        s = index[self.order]
        self.starts = np.flatnonzero(np.r_[True, s[1:] != s[:-1]]) if len(s) else np.zeros(0, np.int64)
        self.present = s[self.starts]
        self.bounds = np.r_[self.starts, len(s)]
        self.sorted = bool(np.all(self.order == np.arange(len(s))))

    def sum(self, values: np.ndarray) -> np.ndarray:
        """Per group (size, ...): the sum of the marks' values (n, ...), in one
        bincount over the flattened (group, element) index."""
        q = int(np.prod(values.shape[1:]))
        flat = (self.index[:, None] * q + np.arange(q)).ravel()
        return np.bincount(flat, values.reshape(-1), minlength=self.size * q).reshape((self.size,) + values.shape[1:])

    def gram(self, A: np.ndarray, B: np.ndarray) -> np.ndarray:
        """Per group (size, p, q): ``sum_k A_k^T B_k`` of its marks (run_grams)."""
        out = np.zeros((self.size, A.shape[2], B.shape[2]))
        if len(self.order):
            if not self.sorted:
                A, B = A[self.order], B[self.order]
            out[self.present] = run_grams(A, B, self.bounds)
        return out


def point_pairs(ci: np.ndarray, pj: np.ndarray):
    """Every pair of marks (a, b) of one point with photo ci[a] before ci[b] (a
    point is marked once per photo): (a, b) grouped by their photo pair, the
    bounds of each photo pair's run, and its photos (ka, kb)."""
    order = np.lexsort((ci, pj))  # by point, then photo
    p = pj[order]
    starts = np.flatnonzero(np.r_[True, p[1:] != p[:-1]]) if len(p) else np.zeros(0, np.int64)
    count = np.diff(np.r_[starts, len(p)])
    rank = np.arange(len(p)) - np.repeat(starts, count)
    partners = np.repeat(count, count) - 1 - rank  # the later marks of the same point
    first = np.concatenate([[0], np.cumsum(partners)])
    total = int(first[-1])
    pa = np.repeat(np.arange(len(p)), partners)
    pb = pa + 1 + (np.arange(total) - np.repeat(first[:-1], partners))
    a, b = order[pa], order[pb]
    key = ci[a].astype(np.int64) * (int(ci.max()) + 1 if len(ci) else 1) + ci[b]
    o = np.argsort(key, kind="stable")
    a, b, key = a[o], b[o], key[o]
    run = np.flatnonzero(np.r_[True, key[1:] != key[:-1]]) if total else np.zeros(0, np.int64)
    return a, b, np.r_[run, total], ci[a[run]], ci[b[run]]


class Layout:
    """What a reduced camera system of marks at photos ci and points pj (local
    indices) needs of their arrangement alone (it is the same for every
    iteration of one polish): the marks ordered by photo, their groupings by
    photo and point, and the pairs of marks of one point (point_pairs)."""

    def __init__(self, ci: np.ndarray, pj: np.ndarray, mc: int, npt: int):
        self.order = np.argsort(ci, kind="stable")  # the marks by photo: a photo's marks are one slice
        #: the marks come by photo already (a project that lists its marks photo by photo): no reordering
        self.identity = bool(np.all(self.order == np.arange(len(ci))))
        self.ci, self.pj = (ci, pj) if self.identity else (ci[self.order], pj[self.order])
        self.by_photo, self.by_point = Grouping(self.ci, mc), Grouping(self.pj, npt)
        # one product over the photo x point incidence, or per photo pair (point_pairs)
        rays = np.bincount(pj, minlength=npt)
        self.product = mc <= DENSE_MAX_PHOTOS and mc * npt <= PRODUCT_MAX_CELLS \
            and 216 * mc * mc * npt < PAIR_COST * float(np.sum(rays * (rays - 1) / 2))
        self.pairs = None if self.product else point_pairs(self.ci, self.pj)


class ReducedCameraSystem:
    """The normal equations ``(J^T W J) delta = J^T W r`` of per-mark photo
    Jacobians Jc (n, 2, 6) and point Jacobians Jx (n, 2, 3), Huber weights wt
    and residuals r (n, 2), with the points eliminated:

        S = U - W V^-1 W^T,  S dc = gc - W V^-1 gx,  dx = V^-1 (gx - W^T dc)

    U (6x6 per photo) and V (3x3 per point) block diagonal, W one 6x3 block
    per mark.  ``ci``, ``pj``: the photo and point (local indices) of each mark.
    The 6x6 blocks of S are summed from the marks (its diagonal) and from every
    pair of marks of one point (the blocks off it: one per pair of photos that
    share points), by one BLAS product per photo and per pair of photos; S is
    factored densely (Cholesky) for up to DENSE_MAX_PHOTOS photos, else as a
    sparse matrix.

    With interior unknowns (Ji (n, 2, Q), lens.InteriorUnknowns) the reduced
    system gets a border of Q rows and columns (dense: Q is a few per
    camera), and a prior of weight ``prior_w`` (Q,) at the offsets
    ``prior_off`` (Q,) from its centre."""

    def __init__(self, Jc, Jx, wt, r, ci, pj, mc: int, npt: int, Ji=None, prior_w=None, prior_off=None,
                 layout: "Layout | None" = None):
        lay = layout if layout is not None else Layout(ci, pj, mc, npt)
        o = lay.order
        if not lay.identity:
            Jc, Jx, wt, r = Jc[o], Jx[o], wt[o], r[o]
        self.mc, self.npt, self.pj, self.ci = mc, npt, lay.pj, lay.ci
        self.by_photo, self.by_point, self.pairs = lay.by_photo, lay.by_point, lay.pairs
        self.product = lay.product
        Wc = Jc * wt[:, None, None]
        Wx = Jx * wt[:, None, None]
        self.Q = Q = 0 if Ji is None else Ji.shape[2]
        if Q and not lay.identity:
            Ji = Ji[o]
        # per photo, one product: [U | U_pi | g_c] = Wc^T [Jc | Ji | r]
        G = self.by_photo.gram(Wc, np.concatenate([Jc] + ([Ji] if Q else []) + [r[:, :, None]], axis=2))
        U0 = G[:, :, :6]
        self.U0 = 0.5 * (U0 + U0.transpose(0, 2, 1))
        self.gc = G[:, :, -1]
        # per point, one sum: [V | g_x | W_i^T] = Wx^T [Jx | r | Ji]
        P_ = self.by_point.sum(Wx.transpose(0, 2, 1) @ np.concatenate([Jx, r[:, :, None]] + ([Ji] if Q else []),
                                                                      axis=2))
        V0 = P_[:, :, :3]
        self.V0 = 0.5 * (V0 + V0.transpose(0, 2, 1))
        self.gx = P_[:, :, 3]
        self.Wt = Jx.transpose(0, 2, 1) @ Wc  # (n,3,6): W^T per mark
        self.dU = np.einsum("nii->ni", self.U0)
        self.dV = np.einsum("nii->ni", self.V0)
        self.dense = mc <= DENSE_MAX_PHOTOS
        if Q:
            Wi = Ji * wt[:, None, None]  # (n,2,Q)
            self.Upi = G[:, :, 6:6 + Q]  # (mc,6,Q)
            Wi2 = Wi.reshape(-1, Q)  # (2n, Q): the interior sums as BLAS products over all mark rows
            self.Uii = Wi2.T @ Ji.reshape(-1, Q)
            self.Wi = P_[:, :, 4:].transpose(0, 2, 1)  # (npt,Q,3)
            self.gi = Wi2.T @ r.reshape(-1) - prior_w * prior_off
            self.prior_w = prior_w
            self.dUi = np.diag(self.Uii).copy()
            # per mark [Wi_j^T] beside W^T, for the reduced system's border
            self.WtB = np.concatenate([self.Wt, self.Wi[self.pj].transpose(0, 2, 1)], axis=2)
        else:
            self.WtB = self.Wt
        if self.product:
            # [W | g_x | Wi^T] over the whole photo x point incidence (3 npt rows): the same at every
            # damping; the reduction is then Y^T of it, Y (3 npt, 6 mc) the W V^-1 at the damping
            B = np.zeros((npt, 3, mc, 6))
            B[self.pj, :, self.ci, :] = self.Wt
            self.B = np.concatenate([B.reshape(3 * npt, 6 * mc), self.gx.reshape(-1, 1)]
                                    + ([self.Wi.transpose(0, 2, 1).reshape(3 * npt, Q)] if Q else []), axis=1)

    def _system(self, lam: float):
        """The reduced (and bordered) system at the damping lam (Levenberg-Marquardt
        on the diagonal): (S, right-hand side, V^-1)."""
        mc, dU, dV = self.mc, self.dU, self.dV
        U = self.U0 + (lam * dU + TIKHONOV * (dU.max() + 1e-30))[:, :, None] * np.eye(6)
        V = self.V0 + (lam * dV + TIKHONOV * (dV.max(1, keepdims=True) + 1e-30))[:, :, None] * np.eye(3)
        Vinv = np.linalg.inv(V)
        Yt = Vinv[self.pj] @ self.Wt  # (n,3,6): (W V^-1)^T per mark
        Q, n6, k = self.Q, 6 * mc, np.arange(mc)
        if self.product:
            # all blocks at once: Y^T [W | g_x | Wi^T] over the photo x point incidence
            Y = np.zeros((self.npt, 3, mc, 6))
            Y[self.pj, :, self.ci, :] = Yt
            M = Y.reshape(-1, n6).T @ self.B
            S4 = -M[:, :n6].reshape(mc, 6, mc, 6)  # symmetric to rounding (Cholesky reads one half)
            S4[k, :, k, :] += U
            rhs = self.gc - M[:, n6].reshape(mc, 6)
            YWi = M[:, n6 + 1:].reshape(mc, 6, Q)
        else:
            # per photo, one product: Y [W^T | Wi^T | g_x]; per pair of photos one more
            G = self.by_photo.gram(Yt, np.concatenate([self.WtB, self.gx[self.pj][:, :, None]], axis=2))
            diag = U - G[:, :, :6]
            rhs = self.gc - G[:, :, -1]
            YWi = G[:, :, 6:6 + Q]
            a, b, bounds, ka, kb = self.pairs
            off = -run_grams(Yt[a], self.Wt[b], bounds) if len(a) else np.zeros((0, 6, 6))
        if Q:
            Ui = self.Uii + np.diag(lam * self.dUi + TIKHONOV * (self.dUi.max() + 1e-30) + self.prior_w)
            # S_pi = U_pi - sum over marks Y_k Wi_j^T;  S_ii = U_ii - sum over points Wi_j V_j^-1 Wi_j^T
            Spi = self.Upi - YWi
            Zi = self.Wi @ Vinv  # (npt, Q, 3)
            Sii = Ui - np.tensordot(Zi, self.Wi, axes=([0, 2], [0, 2]))
            rhs_i = self.gi - np.tensordot(Zi, self.gx, axes=([0, 2], [0, 1]))
        b_all = np.concatenate([rhs.ravel(), rhs_i]) if Q else rhs.ravel()
        if self.dense:
            if not self.product:
                S4 = np.zeros((mc, 6, mc, 6))
                S4[k, :, k, :] = diag
                S4[ka, :, kb, :] = off
                S4[kb, :, ka, :] = off.transpose(0, 2, 1)
            if not Q:
                return S4.reshape(n6, n6), b_all, Vinv
            S = np.empty((n6 + Q, n6 + Q))
            S[:n6, :n6] = S4.reshape(n6, n6)
            S[:n6, n6:] = Spi.reshape(n6, Q)
            S[n6:, :n6] = S[:n6, n6:].T
            S[n6:, n6:] = Sii
            return S, b_all, Vinv
        import scipy.sparse as sp

        e6r, e6c = np.repeat(np.arange(6), 6), np.tile(np.arange(6), 6)
        bi = np.concatenate([np.arange(mc), ka, kb])
        bj = np.concatenate([np.arange(mc), kb, ka])
        vals = np.concatenate([diag, off, off.transpose(0, 2, 1)]).reshape(-1)
        Spp = sp.csr_matrix((vals, ((bi[:, None] * 6 + e6r).ravel(), (bj[:, None] * 6 + e6c).ravel())),
                            shape=(n6, n6))
        if Q:
            Spi = Spi.reshape(n6, Q)
            return sp.bmat([[Spp, sp.csr_matrix(Spi)], [sp.csr_matrix(Spi.T), sp.csr_matrix(Sii)]],
                           format="csc"), b_all, Vinv
        return Spp.tocsc(), b_all, Vinv

    def _solve_any(self, S, b):
        """S x = b: LU for a small dense system, Cholesky (LU where it fails) for a larger one,
        SuperLU for the sparse one."""
        if not self.dense:
            import scipy.sparse.linalg as spl

            return spl.spsolve(S, b)
        if S.shape[0] <= SMALL_DENSE:
            return np.linalg.solve(S, b)
        import scipy.linalg as sl

        try:
            return sl.cho_solve(sl.cho_factor(S, check_finite=False), b, check_finite=False)
        except np.linalg.LinAlgError:
            return np.linalg.solve(S, b)

    def solve(self, lam: float):
        """The increments (dc (mc, 6), dx (npt, 3), di (Q,)) for the damping lam
        (Levenberg-Marquardt on the diagonal), or None when the system cannot be solved."""
        mc, npt = self.mc, self.npt
        try:
            S, b, Vinv = self._system(lam)
            sol = np.asarray(self._solve_any(S, b))
        except Exception:
            return None
        if not np.all(np.isfinite(sol)):
            return None
        dc, di = sol[:6 * mc].reshape(mc, 6), sol[6 * mc:]
        t = self.gx - self.by_point.sum((self.Wt @ dc[self.ci][:, :, None])[:, :, 0])
        if self.Q:
            t = t - np.einsum("jqa,q->ja", self.Wi, di)
        dx = (Vinv @ t[:, :, None])[:, :, 0]
        return dc, dx, di

    def interior_cofactors(self) -> np.ndarray | None:
        """(Q, Q) block of the inverse of the undamped system at the interior
        terms (their cofactors: times the marks' variance, their covariance);
        None when it cannot be solved."""
        try:
            S, _, _ = self._system(0.0)
            E = np.zeros((S.shape[0], self.Q))
            E[-self.Q:] = np.eye(self.Q)
            X = np.asarray(self._solve_any(S, E)).reshape(S.shape[0], self.Q)[-self.Q:]
        except Exception:
            return None
        return X if np.all(np.isfinite(X)) else None


def polish(net: Network, obs: Observations, use: np.ndarray, th_red: np.ndarray, iterations: int = 3,
           with_interior: bool = True, per_photo: int = POLISH_POINTS) -> bool:
    """A few Levenberg-Marquardt steps on all oriented photos and known points
    at once (Huber weights): removes the drift a long chain of resections
    leaves in large blocks.  With ``with_interior`` the principal distance
    and the leading radial terms of the cameras that estimate them and have
    enough oriented photos are estimated too (lens.py; obs is reduced again
    through them).  ``per_photo``: the points per photo it works on (thin).  Updates net (and obs) in place; the damping
    ``net.lam`` carries over to the next polish.  Returns whether it converged:
    its last accepted step lowered the robust cost by less than MIN_DECREASE."""
    cams = np.flatnonzero(net.oriented)
    if len(cams) < 2:
        return False
    lam = net.lam
    full_use = use
    use = thin(net, obs, use, per_photo)
    thinned = int(use.sum()) < int(full_use.sum())
    interior = interior_unknowns(net, obs, use) if with_interior else None
    judge = None  # the key of the judgement of the interior terms still to be made
    if interior is not None:
        judge = (int(net.oriented.sum()), tuple(zip(interior.cam.tolist(), interior.param.tolist())))
        if net.interior_judged is not None:
            (n_before, terms_before), keep = net.interior_judged
            # the same network, or one grown from a network that determined every term (more
            # photos determine the terms at least as well): the judgement holds
            if (n_before, terms_before) == judge or (terms_before == judge[1] and keep.all()
                                                     and judge[0] >= n_before):
                interior, judge = interior.subset(keep), None
    # the marks, photos and points of the polish (the same in every iteration: a mark that loses
    # its weight stays, with weight 0), and the layout of their reduced system
    live = np.flatnonzero(net.live(obs, use))
    ci = np.searchsorted(cams, obs.photo[live])
    pts, pj = np.unique(obs.point[live], return_inverse=True)
    layout = Layout(ci, pj, len(cams), len(pts))
    params_in = obs.params
    carried = None  # the cost and linearisation at the state the last accepted step reached
    converged = False
    for it in range(iterations):
        cost0, lin = carried if carried is not None else robust_cost(net, obs, use, th_red)
        carried = None
        _, ph, pt, R, p, w, r, wt = lin
        if np.count_nonzero(wt) < MIN_MARKS:
            break
        # r = d - proj, proj = -(p0, p1)/w: d proj/d(omega, X0) is the pose Jacobian of (p0, p1)/w
        # with the sign turned, d proj/d X = -d proj/d X0
        Jc = pose_jacobian(p, w, R[:, 0], R[:, 1], R[:, 2])
        Jx = -Jc[:, :, 3:]
        system = None
        while interior is not None:
            on = wt > 0
            sd_marks = robust_sd(r, wt)
            prior_w, off = (sd_marks / interior.sigma) ** 2, interior.offsets(obs.params)
            system = ReducedCameraSystem(Jc, Jx, wt, r, ci, pj, len(cams), len(pts),
                                         interior.jacobian(obs, live), prior_w, off, layout=layout)
            if judge is None:
                break
            # the terms the network's geometry determines, judged once for a set of oriented photos
            keep = interior.determined(system.interior_cofactors(), stated_sd(obs, live[on]))
            net.interior_judged = (judge, keep)
            judge = None
            if not keep.all():
                interior = interior.subset(keep)
        if interior is None:
            system = ReducedCameraSystem(Jc, Jx, wt, r, ci, pj, len(cams), len(pts), layout=layout)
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
                    obs.set_params(interior.apply(params0, di), only=live)
                cost1, lin1 = robust_cost(net, obs, use, th_red)
                at_step = (cost1, lin1)
                if interior is not None:
                    cost1 += float(np.sum(prior_w * (off + di) ** 2))
                if cost1 < cost0:
                    accepted, carried = True, at_step
                    lam = max(lam / LAMBDA_DOWN, LAMBDA_MIN)
                    break
            net.R, net.X0, net.xyz = (a_.copy() for a_ in saved)
            if interior is not None:
                obs.set_params(params0, only=live)
            lam *= LAMBDA_UP
        net.lam = lam
        if not accepted or cost1 > (1 - MIN_DECREASE) * cost0:
            converged = accepted
            break
    if not np.array_equal(obs.params, params_in):  # all marks through the new interior
        obs.set_params(obs.params)
    if thinned:  # the points left out follow the polished photos
        rest = np.flatnonzero(net.known & ~np.isin(np.arange(obs.P.n_points), np.unique(obs.point[use])))
        if len(rest):
            triangulate(net, obs, use=full_use, th_red=th_red, points=rest)
    return converged
