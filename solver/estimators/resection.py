"""Space resection: the exterior orientation of one photo from known object
points, robust to wrong marks, for 3-D and planar point sets alike.

1. Minimal sets of three points give closed-form solutions (Grunert's
   solution of the perspective-three-point problem: the distances from the
   projection centre from a quartic, then the rotation and centre by the
   similarity of the two point triples).  All samples are solved at once
   (the quartics as batched companion-matrix eigenvalues).
2. Every solution is scored on all points; the one with most marks within
   the threshold wins (RANSAC).
3. Gauss-Newton on the collinearity equations with robust (Huber) weights
   refines it; marks beyond the threshold are reported as outliers.

Image measurements enter as reduced image vectors ``d = (x/c, y/c, -1)``
(ideal coordinates divided by c); thresholds are in the same units (mm / c).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..geometry import rotation

#: Huber's k is the threshold divided by this; beyond CUT_THRESHOLDS thresholds a mark gets no weight
HUBER_PER_THRESHOLD = 3.0
CUT_THRESHOLDS = 3


@dataclass
class Resection:
    R: np.ndarray
    X0: np.ndarray
    inliers: np.ndarray  # (n,) bool
    rms: float  # rms of the inlier residuals (reduced units)
    ok: bool
    message: str = ""


# -- closed form ----------------------------------------------------------------
def p3p_grunert(X: np.ndarray, d: np.ndarray):
    """Grunert's closed-form solution for batches of three points.

    X: (S, 3, 3) object points of each sample (rows), d: (S, 3, 3) their
    image vectors.  Returns (R (K,3,3), X0 (K,3), sample (K,)) of all real
    solutions (up to four per sample)."""
    j = d / np.linalg.norm(d, axis=2, keepdims=True)
    a2 = np.sum((X[:, 1] - X[:, 2]) ** 2, 1)
    b2 = np.sum((X[:, 0] - X[:, 2]) ** 2, 1)
    c2 = np.sum((X[:, 0] - X[:, 1]) ** 2, 1)
    ca = np.sum(j[:, 1] * j[:, 2], 1)  # cos alpha (rays 2, 3)
    cb = np.sum(j[:, 0] * j[:, 2], 1)  # cos beta (rays 1, 3)
    cg = np.sum(j[:, 0] * j[:, 1], 1)  # cos gamma (rays 1, 2)
    with np.errstate(divide="ignore", invalid="ignore"):
        e = (a2 - c2) / b2
        f = (a2 + c2) / b2
        A4 = (e - 1) ** 2 - 4 * c2 / b2 * ca ** 2
        A3 = 4 * (e * (1 - e) * cb - (1 - f) * ca * cg + 2 * c2 / b2 * ca ** 2 * cb)
        A2 = 2 * (e ** 2 - 1 + 2 * e ** 2 * cb ** 2 + 2 * (b2 - c2) / b2 * ca ** 2
                  - 4 * f * ca * cb * cg + 2 * (b2 - a2) / b2 * cg ** 2)
        A1 = 4 * (-e * (1 + e) * cb + 2 * a2 / b2 * cg ** 2 * cb - (1 - f) * ca * cg)
        A0 = (1 + e) ** 2 - 4 * a2 / b2 * cg ** 2
        coef = np.stack([A3, A2, A1, A0], 1) / A4[:, None]
    good = np.all(np.isfinite(coef), 1) & (np.abs(A4) > 1e-12)
    coef = coef[good]
    idx = np.flatnonzero(good)
    if len(idx) == 0:
        return np.zeros((0, 3, 3)), np.zeros((0, 3)), np.zeros(0, int)
    comp = np.zeros((len(idx), 4, 4))
    comp[:, 0, :] = -coef
    comp[:, 1, 0] = comp[:, 2, 1] = comp[:, 3, 2] = 1.0
    roots = np.linalg.eigvals(comp)  # (s, 4)
    real = np.abs(roots.imag) < 1e-6 * np.maximum(1, np.abs(roots.real))
    v = roots.real
    s_idx = np.repeat(idx, 4)[real.ravel()]
    v = v.ravel()[real.ravel()]
    e_, ca_, cb_, cg_ = e[s_idx], ca[s_idx], cb[s_idx], cg[s_idx]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = ((-1 + e_) * v ** 2 - 2 * e_ * cb_ * v + 1 + e_) / (2 * (cg_ - v * ca_))
        s1sq = c2[s_idx] / (1 + u ** 2 - 2 * u * cg_)
    keep = np.isfinite(u) & np.isfinite(s1sq) & (s1sq > 0) & (u > 0) & (v > 0)
    s_idx, u, v, s1sq = s_idx[keep], u[keep], v[keep], s1sq[keep]
    if len(s_idx) == 0:
        return np.zeros((0, 3, 3)), np.zeros((0, 3)), np.zeros(0, int)
    s1 = np.sqrt(s1sq)
    depth = np.stack([s1, u * s1, v * s1], 1)  # (K, 3)
    Pc = j[s_idx] * depth[:, :, None]  # points in the camera frame
    Xo = X[s_idx]
    # camera = R (object - X0): fit the rigid motion object -> camera (Arun, batched)
    mo = Xo.mean(1, keepdims=True)
    mc = Pc.mean(1, keepdims=True)
    H = np.einsum("kni,knj->kij", Xo - mo, Pc - mc)
    U, _, Vt = np.linalg.svd(H)
    D = np.sign(np.linalg.det(np.einsum("kji,klj->kil", Vt, U)))
    Vt[:, 2, :] *= D[:, None]
    R = np.einsum("kji,klj->kil", Vt, U)  # V U^T
    X0 = mo[:, 0] - np.einsum("kji,kj->ki", R, mc[:, 0])  # X0 = mo - R^T mc
    return R, X0, s_idx


def reprojection(R, X0, X, d):
    """Residuals (n,2) of image vectors d against points X for one pose, and
    whether each point is in front of the photo."""
    p = (X - X0) @ R.T
    w = p[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        proj = -p[:, :2] / w[:, None]
    return d[:, :2] - proj, w < 0


def pose_jacobian(p, w, r0, r1, r2) -> np.ndarray:
    """d(x, y)/d(omega, X0) of the normalised image point (x, y) = (p0, p1)/w
    with p = exp([omega]) R (X - X0), at omega = 0: shape (n, 2, 6).

    Rows (x y, -(1 + x^2), y, (R0 - x R2)/w) and (1 + y^2, -x y, -x,
    (R1 - y R2)/w); r0, r1, r2 are the rows of R, (3,) or per mark (n, 3)."""
    x = p[:, 0] / w
    y = p[:, 1] / w
    J = np.empty((len(w), 2, 6))
    J[:, 0, 0] = x * y
    J[:, 0, 1] = -(1 + x * x)
    J[:, 0, 2] = y
    J[:, 1, 0] = 1 + y * y
    J[:, 1, 1] = -x * y
    J[:, 1, 2] = -x
    J[:, 0, 3:] = (r0 - x[:, None] * r2) / w[:, None]
    J[:, 1, 3:] = (r1 - y[:, None] * r2) / w[:, None]
    return J


def huber_weights(rn: np.ndarray, th) -> np.ndarray:
    """Huber weights of residual lengths ``rn`` for the threshold ``th`` (per
    residual or one): 1 up to Huber's k = th / HUBER_PER_THRESHOLD, then k / rn,
    and 0 beyond CUT_THRESHOLDS thresholds."""
    k = th / HUBER_PER_THRESHOLD
    wt = np.where(rn <= k, 1.0, k / np.maximum(rn, 1e-300))
    wt[rn > CUT_THRESHOLDS * th] = 0.0
    return wt


def refine(R, X0, X, d, *, th: float, iterations: int = 10):
    """Gauss-Newton with Huber weights on the collinearity equations.

    Returns (R, X0, residuals (n,2), weights (n,))."""
    R = np.array(R, float)
    X0 = np.array(X0, float)
    n = len(X)
    for it in range(iterations):
        p = (X - X0) @ R.T
        w = p[:, 2]
        w = np.where(np.abs(w) < 1e-12, -1e-12, w)
        proj = -p[:, :2] / w[:, None]
        r = d[:, :2] - proj
        rn = np.linalg.norm(r, axis=1)
        wt = huber_weights(rn, th)
        wt[w >= 0] = 0.0  # behind the camera
        if wt.sum() < 3:
            break
        # d proj / d (omega, X0) in closed form; the normal matrix by one product
        J = pose_jacobian(p, w, R[0], R[1], R[2])
        Jf = J.reshape(2 * n, 6)
        Jw = Jf * np.repeat(wt, 2)[:, None]
        Nm = Jw.T @ Jf
        g = Jw.T @ r.reshape(-1)
        try:
            dx = np.linalg.solve(Nm + 1e-12 * np.trace(Nm) * np.eye(6), g)
        except np.linalg.LinAlgError:
            break
        R = rotation.exp_so3(dx[:3]) @ R
        X0 = X0 + dx[3:]
        if np.linalg.norm(dx[:3]) < 1e-10 and np.linalg.norm(dx[3:]) < 1e-10 * (1 + np.linalg.norm(X0)):
            break
    R = rotation.orthonormalise(R)
    r, front = reprojection(R, X0, X, d)
    rn = np.linalg.norm(r, axis=1)
    wt = huber_weights(rn, th)
    wt[~front | ~np.isfinite(rn)] = 0
    return R, X0, r, wt


def resect(X: np.ndarray, d: np.ndarray, *, th: float, rng=0, samples: int = 40, start=None,
           min_points: int = 4) -> Resection:
    """Robust space resection of one photo.

    X: (n,3) known object points (centred coordinates are best), d: (n,3)
    reduced image vectors, th: the inlier threshold (reduced units).
    start: optional (R, X0) tried besides the minimal-set solutions."""
    X = np.asarray(X, float)
    d = np.asarray(d, float)
    n = len(X)
    if n < min_points:
        return Resection(np.eye(3), np.zeros(3), np.zeros(n, bool), np.nan, False,
                         f"only {n} marks of points with known coordinates ({min_points} needed)")
    g = np.random.default_rng(rng)
    # minimal sets: spread samples (one from each third of the image by angle)
    S = samples
    idx = np.stack([g.choice(n, 3, replace=False) for _ in range(S)]) if n > 3 else np.arange(3)[None]
    Rs, X0s, _ = p3p_grunert(X[idx], d[idx])
    cands_R = list(Rs)
    cands_X0 = list(X0s)
    if start is not None:
        cands_R.append(np.asarray(start[0], float))
        cands_X0.append(np.asarray(start[1], float))
    if not cands_R:
        return Resection(np.eye(3), np.zeros(3), np.zeros(n, bool), np.nan, False,
                         "no closed-form solution (degenerate point set)")
    Rs = np.array(cands_R)
    X0s = np.array(cands_X0)
    # score all hypotheses on all points at once
    # p = R X - R X0 for every hypothesis (one matrix product)
    p = (X @ Rs.reshape(-1, 3).T).reshape(n, len(Rs), 3) - np.einsum("kij,kj->ki", Rs, X0s)[None]
    w = p[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        ex = d[:, None, 0] + p[..., 0] / w
        ey = d[:, None, 1] + p[..., 1] / w
        rn = np.sqrt(ex * ex + ey * ey).T  # (hypotheses, points)
    rn = np.where((w.T < 0) & np.isfinite(rn), rn, np.inf)
    score = np.sum(np.minimum(rn, th) ** 2, 1)  # MSAC
    order = np.argsort(score)
    best = None
    # the second-best hypothesis is refined too only when it is not the same as the best
    tops = [order[0]] + [k for k in order[1:3] if np.linalg.norm(Rs[k] - Rs[order[0]]) > 1e-2]
    for k in tops[:2]:
        R, X0, r, wt = refine(Rs[k], X0s[k], X, d, th=th)
        rn_k = np.linalg.norm(r, axis=1)
        inl = (wt > 0) & (rn_k < th)
        cost = np.sum(np.minimum(rn_k, th) ** 2)
        if best is None or cost < best[0]:
            best = (cost, R, X0, inl, rn_k)
    cost, R, X0, inl, rn = best
    ninl = int(inl.sum())
    rms = float(np.sqrt(np.mean(rn[inl] ** 2))) if ninl else np.nan
    ok = ninl >= max(min_points, int(0.5 * n))
    msg = "" if ok else f"only {ninl} of {n} marks agree with any orientation"
    return Resection(R, X0, inl, rms, ok, msg)


def refine_many(R, X0, photo, X, d, th, *, iterations: int = 10):
    """``refine`` for many photos at once: R (m,3,3), X0 (m,3) start poses,
    marks of photo[k] with object points X (n,3), image vectors d (n,3) and
    thresholds th (m,) per photo.  Each photo iterates, and stops, as it would
    alone.  Returns (R, X0, wt (n,))."""
    R = np.array(R, float)
    X0 = np.array(X0, float)
    m = len(R)
    th = np.asarray(th, float)
    live = np.ones(m, bool)
    iu, ju = np.triu_indices(6)
    photo = np.asarray(photo)
    sorted_ = bool(np.all(photo[1:] >= photo[:-1]))
    for it in range(iterations):
        if not live.any():
            break
        sel = np.flatnonzero(live[photo])
        ph = photo[sel]
        Rm = R[ph]
        p = np.einsum("nij,nj->ni", Rm, X[sel] - X0[ph])
        w = p[:, 2]
        w = np.where(np.abs(w) < 1e-12, -1e-12, w)
        r = d[sel, :2] + p[:, :2] / w[:, None]
        rn = np.sqrt(r[:, 0] ** 2 + r[:, 1] ** 2)
        wt = huber_weights(rn, th[ph])
        wt[w >= 0] = 0.0
        enough = np.bincount(ph, wt, minlength=m) >= 3
        live &= enough
        J = pose_jacobian(p, w, Rm[:, 0], Rm[:, 1], Rm[:, 2])
        Jw = J * wt[:, None, None]
        Nk = Jw[:, 0, iu] * J[:, 0, ju] + Jw[:, 1, iu] * J[:, 1, ju]  # (n, 21)
        gk = Jw[:, 0] * r[:, 0:1] + Jw[:, 1] * r[:, 1:2]  # (n, 6)
        if sorted_:  # sums per photo over runs of marks (one call)
            starts = np.flatnonzero(np.r_[True, ph[1:] != ph[:-1]])
            sums = np.add.reduceat(np.concatenate([Nk, gk], 1), starts, axis=0)
            Nt = np.zeros((m, 21))
            g = np.zeros((m, 6))
            Nt[ph[starts]], g[ph[starts]] = sums[:, :21], sums[:, 21:]
        else:
            Nt = np.column_stack([np.bincount(ph, Nk[:, q], minlength=m) for q in range(21)])
            g = np.column_stack([np.bincount(ph, gk[:, q], minlength=m) for q in range(6)])
        Nm = np.zeros((m, 6, 6))
        Nm[:, iu, ju] = Nt
        Nm[:, ju, iu] = Nt
        act = np.flatnonzero(live)
        A = Nm[act] + (1e-12 * np.trace(Nm[act], axis1=1, axis2=2))[:, None, None] * np.eye(6)
        dx = np.zeros((m, 6))
        try:
            dx[act] = np.linalg.solve(A, g[act][:, :, None])[:, :, 0]
        except np.linalg.LinAlgError:
            for a_ in act:
                try:
                    dx[a_] = np.linalg.solve(A[list(act).index(a_)], g[a_])
                except np.linalg.LinAlgError:
                    live[a_] = False
            act = np.flatnonzero(live)
        R[act] = rotation.exp_so3(dx[act, :3]) @ R[act]
        X0[act] = X0[act] + dx[act, 3:]
        conv = (np.linalg.norm(dx[:, :3], axis=1) < 1e-10) & \
            (np.linalg.norm(dx[:, 3:], axis=1) < 1e-10 * (1 + np.linalg.norm(X0, axis=1)))
        live &= ~conv
    R = rotation.orthonormalise(R)
    p = np.einsum("nij,nj->ni", R[photo], X - X0[photo])
    w = p[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        r = d[:, :2] + p[:, :2] / w[:, None]
    rn = np.linalg.norm(r, axis=1)
    wt = huber_weights(rn, th[photo])
    wt[(w >= 0) | ~np.isfinite(rn)] = 0
    return R, X0, wt
