"""Precision of the adjusted parameters.

From the normal matrix N of the final (undamped) linearisation, with the
points eliminated (solver/normal.py):

* reduced unknowns (photos, cameras, scale-bar points): ``Q_rr = S^-1``
  (one dense inverse of the reduced matrix);
* point j: ``Q_jj = U_j^-1 + Y_j^T Q_rr Y_j`` with ``Y_j = W_j U_j^-1``: only
  the 3x3 diagonal blocks, from the rows of ``Q_rr Y_j`` at the columns of
  each of the point's units (its marks' photo columns, its camera units'
  camera columns), summed over the ordered pairs of its units with Q's blocks
  taken once per photo pair (large networks), or one dense product ``Q Y``
  (small ones); those rows give the marks' cofactors too (blunders.py) - the
  full inverse of N is never formed;
* standard deviations ``sigma0 * sqrt(diag Q)`` (a-posteriori sigma0);
* free networks (inner constraints): the covariance is S-transformed from the
  temporary minimal datum onto the minimum-trace datum,
  ``Q_ic = P Q P^T`` with ``P = I - G (Gp^T Gp)^-1 Gp^T E_p`` (G the Helmert
  null space), using ``Z = Q T^T`` (d right-hand sides through the same
  reduced system);
* correlations of the camera parameters, with a warning above 0.95;
* rank deficiency named: parameters of the near-null vectors of the reduced
  matrix (and points whose rays do not intersect), with the likely reason.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np

from . import datum as dm
from .normal import Factor, Reduced, Structure, seg_sum
from .problem import Linearised, Problem, State
from ..project import PARAM_NAMES
from ..result import Result

CORRELATION_WARNING = 0.95
ROT_NAMES = ("rotation x", "rotation y", "rotation z", "X0", "Y0", "Z0")
#: a factor's smallest (scaled) pivot below this: the reduced matrix is singular
MIN_PIVOT = 1e-12
#: reduced systems larger than this are called singular without naming the parameters
DIAGNOSE_MAX = 6000
#: eigenvalues below this times the largest span the null space (scaled matrix)
NULL_RTOL = 1e-10
#: null vectors named, parameters named per vector, and a parameter's share to be named
NAMED_NULL_VECTORS = 5
NAMED_PARAMETERS = 6
NAMED_SHARE = 0.2
#: a point block whose smallest eigenvalue is below this times its largest (scaled):
#: its rays are nearly parallel (an intersection angle below about 0.06 degrees)
WEAK_POINT_RTOL = 1e-6
#: the sparse product Q M costs this many times its flops against the pair sums
PAIRS_COST_RATIO = 20
#: elements of the dense Q M chunk of the sparse coupling (memory bound)
COUPLED_CHUNK_ELEMS = 2 ** 24


@dataclass
class Covariance:
    """Cofactor blocks (multiply by sigma0^2 for covariances), and the pieces they
    are made of that the blunder detection reuses."""

    Q: np.ndarray  # (n_red, n_red) cofactors of the reduced unknowns
    Q1: np.ndarray  # (n1, n1) Q with the sink row and column (zero)
    Qp: np.ndarray  # (n_points, 3, 3) the eliminated points' blocks
    Uinv: np.ndarray
    Yp: np.ndarray
    Yc: np.ndarray
    factor: Factor
    M: Optional[object] = None  # sparse coupling matrix (column block j: Y_j), when formed
    QY: Optional[np.ndarray] = None  # Q Y (dense elimination)
    inner: Optional[dict] = None  # inner-constraint blocks (free networks): points, photos, red_points
    R: Optional[np.ndarray] = None  # (n_e, 3, 6+K): per mark a, ((Q Y_j)[a's columns])^T, j its point


def parameter_names(prob: Problem) -> list[str]:
    P = prob.project
    names = [""] * prob.n_red
    st = prob.st
    for i in prob.ph_adj:
        for k in range(6):
            names[st.photo_col[i] + k] = f"photo {P.photos[i].id} {ROT_NAMES[k]}"
    for j in np.flatnonzero(prob.red_pt):
        for k in range(3):
            names[st.rpt_col[j] + k] = f"point {P.point_ids[j]} {'XYZ'[k]}"
    for q in range(len(P.cameras)):
        for k in range(st.K):
            c = st.cam_cols[q, k]
            if c < prob.n_red:
                names[c] = f"camera {P.cameras[q].id} {PARAM_NAMES[st.cam_sel[q, k]]}"
    return names


def rank_check(prob: Problem, S: np.ndarray, factor: Optional[Factor] = None) -> tuple[Optional[str], Optional[Factor]]:
    """(None, its factor) if the reduced matrix is regular, else (a message naming
    the parameters of its null space and why, None).  ``factor``: S's factor if
    already computed."""
    try:
        f = factor if factor is not None else Factor(S)
        if f.min_pivot > MIN_PIVOT:
            return None, f
    except np.linalg.LinAlgError:
        f = None
    return diagnose(prob, S), None


def diagnose(prob: Problem, S: np.ndarray) -> str:
    n = S.shape[0]
    if n > DIAGNOSE_MAX:
        return "the normal matrix is singular (the network is too large to name the parameters)"
    d = np.diag(S).copy()
    zero = ~(d > 0)
    names = parameter_names(prob)
    msgs = []
    if zero.any():
        msgs.append("not determined by any observation: " + ", ".join(names[i] for i in np.flatnonzero(zero)[:8]))
    d[zero] = 1.0
    s = 1 / np.sqrt(d)
    Ss = S * s[:, None] * s[None, :]
    w, V = np.linalg.eigh(Ss)
    null = np.flatnonzero(w < NULL_RTOL * max(w[-1], 1e-300))
    for k in null[:NAMED_NULL_VECTORS]:
        v = V[:, k] * s
        v /= np.abs(v).max()
        big = np.flatnonzero(np.abs(v) > NAMED_SHARE)
        big = big[np.argsort(-np.abs(v[big]))]
        who = [names[i] for i in big[:NAMED_PARAMETERS]]
        cams = [nm for nm in who if nm.startswith("camera")]
        photos = [nm for nm in who if nm.startswith("photo")]
        if cams and not photos:
            why = "these camera parameters cannot be separated from each other"
        elif cams:
            why = ("these camera parameters cannot be separated from the exterior orientation "
                   "(e.g. principal point vs. rotations without rolled photos, c vs. distance for a flat "
                   "target seen straight on): fix them or add photos with other geometry")
        else:
            why = ("the datum is not defined (position, orientation or scale is free): add control, "
                   "or solve as a free network")
        msgs.append(f"{why}: {', '.join(who)}{' ...' if len(big) > NAMED_PARAMETERS else ''}")
    if not msgs:
        msgs.append("the normal matrix is numerically singular")
    return "rank deficient: " + "; ".join(msgs)


def weak_points(prob: Problem, lin: Linearised) -> list[str]:
    """Points whose 3x3 block is (nearly) singular: their rays are (nearly) parallel."""
    U = lin.normal.U
    if not len(U):
        return []
    d = np.sqrt(np.maximum(np.einsum("nii->ni", U), 1e-300))
    Us = U / d[:, :, None] / d[:, None, :]
    ev = np.linalg.eigvalsh(Us)
    bad = np.flatnonzero(ev[:, 0] < WEAK_POINT_RTOL * ev[:, 2])
    return [prob.project.point_ids[prob.e_points[k]] for k in bad]


def coupling_matrix(st: Structure, Yp: np.ndarray, Yc: np.ndarray):
    """M (n1 x 3 n_points, sparse CSC): column block j is Y_j = W_j U_j^-1 of point j,
    so that cov(reduced, point j) = -Q M_j and Q_jj = U_j^-1 + M_j^T Q M_j."""
    import scipy.sparse as sp  # a large network only
    ne = st.n_e
    npts = st.n_e_points
    three = np.arange(3)
    r1 = np.broadcast_to(st.pidx[:ne][:, :, None], (ne, 6, 3))
    c1 = np.broadcast_to((3 * st.mk_lp)[:, None, None] + three, (ne, 6, 3))
    nu = len(st.unit_lp)
    r2 = np.broadcast_to(st.uidx[:, :, None], (nu, st.K, 3))
    c2 = np.broadcast_to((3 * st.unit_lp)[:, None, None] + three, (nu, st.K, 3))
    rows = np.concatenate([r1.ravel(), r2.ravel()])
    cols = np.concatenate([c1.ravel(), c2.ravel()])
    vals = np.concatenate([Yp.ravel(), Yc.ravel()])
    return sp.csc_matrix((vals, (rows, cols)), shape=(st.n1, 3 * npts))


def coupled_blocks(st: Structure, Q1: np.ndarray, M, want_marks: bool = False,
                   max_elems: int = COUPLED_CHUNK_ELEMS) -> tuple[np.ndarray, Optional[np.ndarray]]:
    """Point blocks M_j^T Q M_j (npts,3,3) and, with ``want_marks``, for every
    eliminated mark a the rows of Q M_j(a) at the mark's reduced columns
    (photo 6 + camera K): (n_e, 6+K, 3).  Chunked over points."""
    npts = st.n_e_points
    out = np.zeros((npts, 3, 3))
    Rm = None
    if want_marks:
        idx = np.concatenate([st.pidx[: st.n_e], st.cidx[: st.n_e]], axis=1)
        Rm = np.zeros((st.n_e, idx.shape[1], 3))
    step = max(1, max_elems // (3 * st.n1))
    for p0 in range(0, npts, step):
        p1 = min(npts, p0 + step)
        Mc = M[:, 3 * p0:3 * p1]
        QM = np.asarray((Mc.T @ Q1).T)  # (n1, 3 (p1-p0))
        co = Mc.tocoo()
        # (M^T Q M)_j[a, b] = sum_i M[i, 3j+a] QM[i, 3j+b]
        jl = co.col // 3
        a = co.col % 3
        for b in range(3):
            v = co.data * QM[co.row, 3 * jl + b]
            out[p0:p1, :, b] += np.bincount(jl * 3 + a, v, minlength=3 * (p1 - p0)).reshape(-1, 3)
        if want_marks:
            s0, s1 = st.seg_start[p0], (st.seg_start[p1] if p1 < npts else st.n_e)
            lp = st.mk_lp[s0:s1] - p0
            ix = idx[s0:s1]
            Rm[s0:s1] = QM[ix[:, :, None], 3 * lp[:, None, None] + np.arange(3)]
    return out, Rm


def use_pairs(st: Structure) -> bool:
    """Sum over the pairs of marks of each point (cost ~ pairs x 36) rather than
    the sparse product Q M (cost ~ n_red x nnz(M)), when that is cheaper."""
    pairs = len(st.pp_a) + len(st.pp_eq) + len(st.pc_a)
    nnz = 18 * st.n_e + 3 * int(np.count_nonzero(st.uidx != st.n_red))  # nonzeros of M
    return st.n_red * nnz > PAIRS_COST_RATIO * 36 * pairs


def covariance(prob: Problem, lin: Linearised, state: State, reduced: Optional[Reduced] = None,
               factor: Optional[Factor] = None, inner: bool = True) -> Covariance:
    """Cofactor matrices of the state ``state`` linearised as ``lin``: Q_rr (dense)
    and the point blocks.  ``reduced``: the undamped reduced system of ``lin`` if
    already formed; ``factor``: its factor if already computed.  ``inner``: with the
    inner-constraint blocks of a free network (:func:`add_inner`); the blunder
    detection's tests need none (a mark's cofactor does not depend on the datum)."""
    st = prob.st
    S, g, Uinv, Yp, Yc = reduced if reduced is not None else prob.reduced_system(lin, 0.0)
    f = factor if factor is not None else Factor(S)
    Q = f.inverse()
    if len(prob.red_fixed):
        Q[prob.red_fixed, :] = 0.0
        Q[:, prob.red_fixed] = 0.0
    n1 = st.n1
    Q1 = np.zeros((n1, n1))
    Q1[: st.n_red, : st.n_red] = Q
    npts = st.n_e_points
    Qp = Uinv.copy()
    M = QY = Rq = None
    ne = st.n_e
    if npts and st.dense_schur:
        # few reduced unknowns: Y dense (n1 x 3 n_points), Q Y one BLAS product
        Yd = st.dense_points(Yp, Yc)
        QY = Q1 @ Yd
        # Y_j^T (Q Y)_j: one stacked product over the points (6x faster than einsum's)
        Qp += np.matmul(Yd.reshape(n1, npts, 3).transpose(1, 2, 0), QY.reshape(n1, npts, 3).transpose(1, 0, 2))
        idx = np.concatenate([st.pidx[:ne], st.cidx[:ne]], axis=1)
        Rq = QY[idx[:, None, :], 3 * st.mk_lp[:, None, None] + np.arange(3)[None, :, None]]  # (ne, 3, L)
    elif npts:
        if use_pairs(st):
            # the rows of Q Y_j at every mark's columns, R_a = ((Q Y_j)[cols_a])^T, summed over
            # the ordered pairs (mark, unit) of each point, Q's blocks taken once per photo pair;
            # Y_j^T Q Y_j from them (and the marks' cofactors: blunders.mark_cofactors)
            g_mm, g_mc, g_cm, g_cc = st.qy_products()
            YpT = np.ascontiguousarray(Yp.transpose(0, 2, 1))
            YcT = np.ascontiguousarray(Yc.transpose(0, 2, 1))
            nu = len(st.unit_lp)
            Rp = g_mm.row_sums(Q1, YpT, ne) + g_mc.row_sums(Q1, YcT, ne)  # photo rows of each mark
            Rc = g_cm.row_sums(Q1, YpT, nu) + g_cc.row_sums(Q1, YcT, nu)  # camera rows of each unit
            Rq = np.concatenate([Rp, np.take(Rc, st.mk_unit, 0)], axis=2)  # (ne, 3, 6+K)
            extra = seg_sum(st.sum_pt, np.matmul(Rp, Yp))
            extra += seg_sum(st.sum_pu, np.matmul(Rc, Yc))
            extra = 0.5 * (extra + extra.transpose(0, 2, 1))  # Y_j^T Q Y_j, symmetric
        else:
            M = coupling_matrix(st, Yp, Yc)
            extra, _ = coupled_blocks(st, Q1, M)
        Qp += extra
    if npts:
        Qp[:, np.arange(3), np.arange(3)] *= ~prob.pt_fixed_e
    cov = Covariance(Q, Q1, Qp, Uinv, Yp, Yc, f, M, QY, R=Rq)
    if inner:
        add_inner(prob, lin, state, cov)
    return cov


def add_inner(prob: Problem, lin: Linearised, state: State, cov: Covariance) -> None:
    """The inner-constraint blocks of a free network's cofactors ``cov`` (of ``state``
    linearised as ``lin``), when the datum asks for them and ``cov`` has none yet."""
    if prob.datum.inner and cov.inner is None:
        cov.inner = _inner_transform(prob, lin, state, cov)


def _inner_transform(prob: Problem, lin: Linearised, state: State, cov: Covariance) -> dict:
    """Diagonal blocks of the inner-constraint (minimum trace) covariance."""
    cam_params, R, X0, xyz = state
    st = prob.st
    F = prob.datum.free
    d = F.shape[1]
    pts = np.flatnonzero(prob.adj_pt)
    ph = prob.ph_adj
    Gp, Gc, Gr = dm.helmert(xyz[pts], X0[ph], R[ph])
    Gp, Gc, Gr = Gp @ F, Gc @ F, Gr @ F  # (np,3,d) (m,3,d) (m,3,d)
    Gpf = Gp.reshape(-1, d)
    H = np.linalg.inv(Gpf.T @ Gpf)
    T = (Gpf @ H).reshape(len(pts), 3, d)  # rows of T^T on the point coordinates
    pos = np.full(prob.project.n_points, -1)
    pos[pts] = np.arange(len(pts))
    # Z = Q T^T: d right-hand sides through the reduced system
    Te = T[pos[prob.e_points]]  # (n_e_pts, 3, d)
    Z_e = np.zeros_like(Te)
    Z_r = np.zeros((st.n_red, d))
    n1 = st.n1
    for k in range(d):
        h = Te[:, :, k]
        hr = np.zeros(n1)
        rp = np.flatnonzero(prob.red_pt)
        if len(rp):
            hr[(st.rpt_col[rp][:, None] + np.arange(3)).ravel()] = T[pos[rp], :, k].ravel()
        rhs = hr.copy()
        hp, hu = np.take(h, st.mk_lp, 0), np.take(h, st.unit_lp, 0)
        rhs -= np.bincount(st.pidx[: st.n_e].ravel(), np.matmul(cov.Yp, hp[:, :, None])[:, :, 0].ravel(), minlength=n1)
        rhs -= np.bincount(st.uidx.ravel(), np.matmul(cov.Yc, hu[:, :, None])[:, :, 0].ravel(), minlength=n1)
        rhs = rhs[: st.n_red]
        if len(prob.red_fixed):
            rhs[prob.red_fixed] = 0.0
        zr = cov.Q @ rhs
        h_fixed = np.where(prob.pt_fixed_e, 0.0, h)
        ze = lin.normal.back_substitute(zr, cov.Uinv, h_fixed)
        ze[prob.pt_fixed_e] = 0.0
        Z_r[:, k] = zr
        Z_e[:, :, k] = ze
    # T Z (d x d)
    TZ = np.einsum("nik,nil->kl", Te, Z_e)
    if len(rp := np.flatnonzero(prob.red_pt)):
        idx = st.rpt_col[rp][:, None] + np.arange(3)
        TZ += np.einsum("nik,nil->kl", T[pos[rp]], Z_r[idx])
    out = {}
    # points (eliminated)
    Ge = Gp[pos[prob.e_points]]
    GZ = np.matmul(Ge, Z_e.transpose(0, 2, 1))
    out["points"] = cov.Qp - GZ - GZ.transpose(0, 2, 1) + Ge @ TZ @ Ge.transpose(0, 2, 1)
    # photos: rotation (Gr) and centre (Gc) rows
    Gph = np.concatenate([Gr, Gc], axis=1)  # (m_adj, 6, d)
    cols = st.photo_col[ph][:, None] + np.arange(6)
    Zph = Z_r[cols]  # (m,6,d)
    Qph = cov.Q[cols[:, :, None], cols[:, None, :]]
    GZp = np.matmul(Gph, Zph.transpose(0, 2, 1))
    out["photos"] = Qph - GZp - GZp.transpose(0, 2, 1) + Gph @ TZ @ Gph.transpose(0, 2, 1)
    if len(rp):
        idx = st.rpt_col[rp][:, None] + np.arange(3)
        Gq = Gp[pos[rp]]
        Zq = Z_r[idx]
        Qq = cov.Q[idx[:, :, None], idx[:, None, :]]
        GZq = np.matmul(Gq, Zq.transpose(0, 2, 1))
        out["red_points"] = Qq - GZq - GZq.transpose(0, 2, 1) + Gq @ TZ @ Gq.transpose(0, 2, 1)
    return out


def fill(prob: Problem, cov: Covariance, state: State, result: Result) -> None:
    """Fill the result's standard deviations, point covariances, correlations and
    the scale bars' standard deviations from the cofactors ``cov`` of ``state``."""
    s0 = result.sigma0 if np.isfinite(result.sigma0) else 1.0
    st = prob.st
    P = prob.project
    m, n = P.n_photos, P.n_points
    ph = prob.ph_adj
    cols = st.photo_col[ph][:, None] + np.arange(6)
    if cov.inner is not None:
        Qph = cov.inner["photos"]
        Qpt = cov.inner["points"]
    else:
        Qph = cov.Q[cols[:, :, None], cols[:, None, :]]
        Qpt = cov.Qp
    dph = np.sqrt(np.maximum(np.einsum("nii->ni", Qph), 0.0)) * s0
    result.angle_std = np.full((m, 3), np.nan)
    result.X0_std = np.full((m, 3), np.nan)
    result.angle_std[ph] = dph[:, :3]
    result.X0_std[ph] = dph[:, 3:]
    xs = np.full((n, 3), np.nan)
    xs[prob.e_points] = np.sqrt(np.maximum(np.einsum("nii->ni", Qpt), 0.0)) * s0
    rp = np.flatnonzero(prob.red_pt)
    if len(rp):
        if cov.inner is not None:
            Qr = cov.inner["red_points"]
        else:
            idx = st.rpt_col[rp][:, None] + np.arange(3)
            Qr = cov.Q[idx[:, :, None], idx[:, None, :]]
        xs[rp] = np.sqrt(np.maximum(np.einsum("nii->ni", Qr), 0.0)) * s0
    xs[prob.fixed_all & ~prob.datum.temp_fixed] = 0.0
    xs[~result.point_ok] = np.nan
    result.xyz_std = xs
    xc = np.full((n, 3, 3), np.nan)  # the 3x3 blocks, for error ellipsoids
    xc[prob.e_points] = Qpt * s0 ** 2
    if len(rp):
        xc[rp] = Qr * s0 ** 2
    xc[prob.fixed_all & ~prob.datum.temp_fixed] = 0.0
    xc[~result.point_ok] = np.nan
    result.xyz_cov = xc
    result.angle_std[~result.photo_ok] = np.nan
    result.X0_std[~result.photo_ok] = np.nan
    ncam = len(P.cameras)
    cstd = np.full((ncam, 10), np.nan)
    for q in range(ncam):
        ok = st.cam_cols[q] != prob.n_red
        if not ok.any():
            continue
        cc = st.cam_cols[q][ok]
        sel = st.cam_sel[q][ok]
        Qc = cov.Q[np.ix_(cc, cc)]
        sd = np.sqrt(np.maximum(np.diag(Qc), 0.0))
        cstd[q, sel] = sd * s0
        with np.errstate(invalid="ignore", divide="ignore"):
            corr = Qc / np.outer(sd, sd)
        names = [PARAM_NAMES[k] for k in sel]
        result.camera_corr[q] = (names, corr)
        iu = np.triu_indices(len(sel), 1)
        high = np.flatnonzero(np.abs(corr[iu]) > CORRELATION_WARNING)
        for h in high:
            a, b = iu[0][h], iu[1][h]
            result.warnings.append(f"camera {P.cameras[q].id}: {names[a]} and {names[b]} are correlated "
                                   f"{corr[a, b]:+.3f} (above {CORRELATION_WARNING})")
    result.camera_std = cstd
    result.scalebars = scalebars(prob, state, cov, s0)


def scalebars(prob: Problem, state: State, cov: Optional[Covariance], s0: float) -> dict:
    """The project's scale bars in the adjustment: adjusted length, its standard
    deviation (from the cofactors of both ends, their cross terms included; a
    distance is estimable in any datum that fixes the scale) and the given one.
    Keys ``"<a>-<b>"``."""
    D = prob.datum
    P = prob.project
    xyz = state[3]
    st = prob.st
    out = {}
    for k in range(len(D.sb_a)):
        if D.sb_index[k] < 0:  # the user frame's distance, not a scale bar of the project
            continue
        a, b = D.sb_a[k], D.sb_b[k]
        diff = xyz[a] - xyz[b]
        L = float(np.linalg.norm(diff))
        std = float("nan")
        if cov is not None:
            u = diff / max(L, 1e-300)
            ca, cb = st.rpt_col[a] + np.arange(3), st.rpt_col[b] + np.arange(3)
            J = np.zeros(len(cov.Q))
            J[ca] += u
            J[cb] -= u
            c = np.r_[ca, cb]
            std = s0 * float(np.sqrt(max(J[c] @ cov.Q[np.ix_(c, c)] @ J[c], 0.0)))
        g = P.scalebars
        out[f"{P.point_ids[a]}-{P.point_ids[b]}"] = {"length": L, "std": std,
                                                     "given": float(g.distance[D.sb_index[k]])}
    return out
