"""Space resection: the exterior orientation of one photo from known object
points, robust to wrong marks, for 3-D and planar point sets alike.

1. Minimal sets of three points give closed-form solutions (Grunert's
   solution of the perspective-three-point problem: the distances from the
   projection centre from a quartic, then the rotation and centre by the
   similarity of the two point triples).  All samples are solved at once
   (the quartics as batched companion-matrix eigenvalues).
2. Every solution is scored on all points; the one with most marks within
   the threshold wins (RANSAC; adaptive: a photo whose first few minimal
   sets already make an all-inlier one nearly sure draws no more).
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
#: minimal sets (of three points) drawn per photo
SAMPLES = 40
#: a photo is said to have x and y swapped when at least this share of its marks (of at least
#: XY_SWAP_MIN_MARKS) fits one orientation with x and y exchanged, with at most half the outliers
#: of the marks as given (a flat target's mirror image fits three quarters of them)
XY_SWAP_FIT_SHARE = 0.8
XY_SWAP_MIN_MARKS = 6
#: adaptive RANSAC: the first FIRST_SAMPLES of them are solved and scored first; a photo whose
#: best hypothesis then shows an inlier share that makes an all-inlier triple among them
#: nearly sure (a miss less likely than MISS_CHANCE) needs no more, the others get the rest.
#: The share is bounded from below by the MSAC score (every outlier scores th^2).  40 samples
#: find an all-inlier triple at a share of 0.5 with the same confidence (0.995)
FIRST_SAMPLES = 12
MISS_CHANCE = 0.005
#: the hypotheses of a photo are scored on at most this many of its marks (a random choice)
SCORE_POINTS = 128
#: preemptive scoring: every hypothesis on this many of the scoring marks first, then the
#: PREEMPT_KEEP best of each photo on all of them
PREEMPT_POINTS = 24
PREEMPT_KEEP = 8
#: the best hypotheses are refined on at most this many marks of the photo (a random choice),
#: until a step turns the photo by less than REFINE_TOL (rad), or until no element of the
#: step exceeds REFINE_PRECISION of its standard deviation: the growth polishes after it (with
#: unmodelled distortion Gauss-Newton converges only linearly, by some 0.3 per step: camcal's
#: photos took all 10 steps to 1e-8 rad, their last seven below a hundredth of a sigma)
REFINE_POINTS = 200
REFINE_TOL = 1e-8
REFINE_PRECISION = 0.1
#: the next best hypothesis (another minimum, e.g. the mirror solution of a flat point set) is
#: refined too only for photos whose best one leaves more than this share of their marks beyond
#: the threshold: where it leaves fewer, the second converged to the same pose (camcal, roma,
#: grid-200, ring36: the refined costs of the two agreed to 0.1 % wherever the second won)
SECOND_BEYOND = 0.1
#: runs of at least this many marks get their normal matrix by one BLAS product (run_grams)
BLAS_RUN = 8
#: hypotheses x scoring points evaluated at once (bounds the memory)
SCORE_CHUNK = 400_000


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
    # camera = R (object - X0): the rigid motion object -> camera.  The two triangles are
    # congruent (the depths solve the distances exactly), so the rotation is that of their
    # frames (first side, normal, their cross product), R = Fc^T Fo (no SVD)
    Fo, Fc = _triangle_frame(Xo), _triangle_frame(Pc)
    R = np.einsum("kji,kjl->kil", Fc, Fo)
    mo = Xo.mean(1)
    X0 = mo - np.einsum("kji,kj->ki", R, Pc.mean(1))  # X0 = mo - R^T mc
    return R, X0, s_idx


def _triangle_frame(P: np.ndarray) -> np.ndarray:
    """Orthonormal frames (k, 3, 3) of triangles P (k, 3, 3) (rows: the unit first
    side, the unit normal's cross product with it, the unit normal)."""
    e1 = P[:, 1] - P[:, 0]
    e3 = np.cross(e1, P[:, 2] - P[:, 0])
    with np.errstate(divide="ignore", invalid="ignore"):
        e1 = e1 / np.linalg.norm(e1, axis=1, keepdims=True)
        e3 = e3 / np.linalg.norm(e3, axis=1, keepdims=True)
    return np.stack([e1, np.cross(e3, e1), e3], 1)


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


def resect(X: np.ndarray, d: np.ndarray, *, th: float, rng=0, samples: int = SAMPLES, start=None,
           min_points: int = 4) -> Resection:
    """Robust space resection of one photo.

    X: (n,3) known object points (centred coordinates are best), d: (n,3)
    reduced image vectors, th: the inlier threshold (reduced units).
    start: optional (R, X0) tried besides the minimal-set solutions."""
    X = np.asarray(X, float)
    return resect_many(X, d, np.zeros(len(X), int), np.array([th], float), rng=rng, samples=samples,
                       min_points=min_points, starts=None if start is None else [start])[0]


def sample_triples(n: np.ndarray, samples: int, g: np.random.Generator) -> np.ndarray:
    """For each of m sets of n[i] >= 3 elements, ``samples`` triples of distinct
    indices (m, samples, 3), uniform (the second and third draws skip the
    indices drawn before them)."""
    n = np.asarray(n, np.int64)[:, None]
    u = g.random((len(n), samples, 3))
    i0 = (u[..., 0] * n).astype(np.int64)
    i1 = (u[..., 1] * (n - 1)).astype(np.int64)
    i1 += i1 >= i0
    lo, hi = np.minimum(i0, i1), np.maximum(i0, i1)
    i2 = (u[..., 2] * (n - 2)).astype(np.int64)
    i2 += i2 >= lo
    i2 += i2 >= hi
    return np.stack([i0, i1, i2], -1)


def _msac_scores(Rs, X0s, hyp_photo, Xp, dp, valid, th):
    """MSAC score of every hypothesis (Rs, X0s) of photo hyp_photo on that photo's
    scoring points Xp, dp (m, K, 3), valid (m, K): the sum of min(residual, th)^2,
    a point behind the photo counting as th.  Chunked to bound the memory."""
    H = len(Rs)
    K = Xp.shape[1]
    score = np.empty(H)
    t = np.einsum("kij,kj->ki", Rs, X0s)
    step = max(1, SCORE_CHUNK // max(K, 1))
    cols = [np.ascontiguousarray(a) for a in (Xp[..., 0], Xp[..., 1], Xp[..., 2], dp[..., 0], dp[..., 1])]
    for a in range(0, H, step):
        sl = slice(a, min(H, a + step))
        ph = hyp_photo[sl]
        x, y, z, dx, dy = (c[ph] for c in cols)
        R = Rs[sl, :, :, None]
        T = t[sl, :, None]
        w = R[:, 2, 0] * x + R[:, 2, 1] * y + R[:, 2, 2] * z - T[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            iw = 1.0 / w
            ex = dx + (R[:, 0, 0] * x + R[:, 0, 1] * y + R[:, 0, 2] * z - T[:, 0]) * iw
            ey = dy + (R[:, 1, 0] * x + R[:, 1, 1] * y + R[:, 1, 2] * z - T[:, 1]) * iw
            e2 = ex * ex + ey * ey
        t2 = th[ph][:, None] ** 2
        e2 = np.where((w < 0) & (e2 < t2) & valid[ph], e2, t2)
        score[sl] = np.sum(e2, 1) - t2[:, 0] * np.sum(~valid[ph], 1)
    return score


def _preemptive_msac(Rs, X0s, hyp, Xg, dg, valid, th):
    """Preemptive MSAC (_msac_scores): every hypothesis on the first PREEMPT_POINTS
    scoring points, the best PREEMPT_KEEP of each photo on all of them (the
    others score inf)."""
    if Xg.shape[1] <= PREEMPT_POINTS:
        return _msac_scores(Rs, X0s, hyp, Xg, dg, valid, th)
    score = _msac_scores(Rs, X0s, hyp, Xg[:, :PREEMPT_POINTS], dg[:, :PREEMPT_POINTS], valid[:, :PREEMPT_POINTS], th)
    o = np.lexsort((score, hyp))
    rank = np.arange(len(o)) - np.searchsorted(hyp[o], hyp[o])
    top = o[rank < PREEMPT_KEEP]
    score[:] = np.inf
    score[top] = _msac_scores(Rs[top], X0s[top], hyp[top], Xg, dg, valid, th)
    return score


def resect_many(X: np.ndarray, d: np.ndarray, photo: np.ndarray, th: np.ndarray, *, rng=0,
                samples: int = SAMPLES, min_points: int = 4, starts=None) -> list:
    """Robust space resection of m photos at once: the marks k of photo[k]
    (0 .. m-1) with known object points X (n,3) and reduced image vectors d
    (n,3); th (m,) the inlier threshold of each photo (reduced units);
    starts: optional list of m (R, X0) or None, tried besides the minimal sets.
    Returns a Resection per photo (module docstring: minimal sets of three by
    Grunert's solution, all of all photos solved at once, FIRST_SAMPLES of
    them first and the rest only where needed, scored on up to SCORE_POINTS
    marks of the photo (MSAC), the best one (and the next where the best
    leaves many marks out) refined by robust Gauss-Newton, all photos at once)."""
    X = np.asarray(X, float)
    d = np.asarray(d, float)
    photo = np.asarray(photo, np.int64)
    th = np.asarray(th, float)
    m = len(th)
    out: list = [None] * m
    order = np.argsort(photo, kind="stable")
    bounds = np.searchsorted(photo[order], np.arange(m + 1))
    count = np.diff(bounds)
    for i in np.flatnonzero(count < min_points):
        out[i] = Resection(np.eye(3), np.zeros(3), np.zeros(count[i], bool), np.nan, False,
                           f"only {count[i]} marks of points with known coordinates ({min_points} needed)")
    act = np.flatnonzero(count >= max(min_points, 3))
    if len(act):
        g = np.random.default_rng(rng)
        nact = count[act]
        loc = sample_triples(nact, samples, g)
        loc[nact == 3] = np.arange(3)  # three points: the one triple
        idx = order[bounds[act][:, None, None] + loc]  # (photos, samples, 3)
        # scoring points of each photo, in a random order: all of them, or SCORE_POINTS
        K = int(min(nact.max(), SCORE_POINTS))
        nmax = int(nact.max())
        pick = np.argsort(g.random((len(act), nmax)) + (np.arange(nmax)[None, :] >= nact[:, None]), axis=1)[:, :K]
        valid = pick < nact[:, None]
        gi = order[np.minimum(bounds[act][:, None] + pick, len(order) - 1)] if len(order) else pick
        Xg, dg = X[gi], d[gi]
        # the first samples of every photo (and the given starts), scored on all scoring points
        n1 = min(samples, FIRST_SAMPLES)
        Rs, X0s, s_idx = p3p_grunert(X[idx[:, :n1].reshape(-1, 3)], d[idx[:, :n1].reshape(-1, 3)])
        hyp = s_idx // n1  # index into act
        if starts is not None:
            extra = [(k, s_) for k, s_ in enumerate(starts[i] for i in act) if s_ is not None]
            if extra:
                Rs = np.concatenate([Rs, np.array([np.asarray(s_[0], float) for _, s_ in extra])])
                X0s = np.concatenate([X0s, np.array([np.asarray(s_[1], float) for _, s_ in extra])])
                hyp = np.concatenate([hyp, np.array([k for k, _ in extra], np.int64)])
        score = _preemptive_msac(Rs, X0s, hyp, Xg, dg, valid, th[act])
        # the photos not yet sure of an all-inlier triple: the rest of their samples
        best_score = np.full(len(act), np.inf)
        np.minimum.at(best_score, hyp, score)
        share = np.clip(1.0 - best_score / (th[act] ** 2 * valid.sum(1)), 0.0, 1.0)
        more = np.flatnonzero((1.0 - share ** 3) ** n1 > MISS_CHANCE)
        if n1 < samples and len(more):
            rest = idx[more, n1:].reshape(-1, 3)
            R2, X02, s2 = p3p_grunert(X[rest], d[rest])
            h2 = more[s2 // (samples - n1)]
            sc2 = _preemptive_msac(R2, X02, h2, Xg, dg, valid, th[act])
            Rs, X0s = np.concatenate([Rs, R2]), np.concatenate([X0s, X02])
            hyp, score = np.concatenate([hyp, h2]), np.concatenate([score, sc2])
        # per photo the best hypothesis, and the next of the two after it that is not the same
        o = np.lexsort((score, hyp))
        hs = hyp[o]
        first = np.searchsorted(hs, np.arange(len(act)))
        last = np.searchsorted(hs, np.arange(len(act)), side="right")
        has = last > first
        best = np.full(len(act), -1)
        best[has] = o[first[has]]
        second = np.full(len(act), -1)
        for off in (1, 2):
            nxt = first + off
            c_ = has & (second < 0) & (nxt < last)
            k2 = o[np.minimum(nxt, len(o) - 1)]
            differs = np.linalg.norm((Rs[k2] - Rs[np.maximum(best, 0)]).reshape(-1, 9), axis=1) > 1e-2
            second[c_ & differs] = k2[c_ & differs]
        sel = np.concatenate([order[bounds[a_]:bounds[a_ + 1]] for a_ in act])
        local = np.repeat(np.arange(len(act)), nact)
        # the refinement works on up to REFINE_POINTS marks of each photo (a random choice)
        rank = np.empty(len(sel), np.int64)
        first_m = np.repeat(np.r_[0, np.cumsum(nact)[:-1]], nact)
        o2 = np.argsort(local + g.random(len(sel)), kind="stable")  # by photo, then at random
        rank[o2] = np.arange(len(sel)) - first_m
        sub = rank < REFINE_POINTS
        costs, poses = [], []
        for cand in (best, second):
            ok_ = cand >= 0
            if poses:  # the second only where the best one's pose leaves many marks beyond the threshold
                beyond = np.bincount(local, poses[0][2] >= th[act][local], minlength=len(act))
                ok_ &= beyond > SECOND_BEYOND * nact
            if not ok_.any():
                continue
            on = ok_[local] & sub
            k_ = np.flatnonzero(ok_)
            Rf = np.full((len(act), 3, 3), np.nan)
            X0f = np.full((len(act), 3), np.nan)
            Rf[k_], X0f[k_], _ = refine_many(Rs[cand[k_]], X0s[cand[k_]], np.searchsorted(k_, local[on]),
                                             X[sel[on]], d[sel[on]], th[act[k_]], tol=REFINE_TOL,
                                             precision=REFINE_PRECISION)
            # judged on all marks of the photo
            p = np.einsum("nij,nj->ni", Rf[local], X[sel] - X0f[local])
            with np.errstate(divide="ignore", invalid="ignore"):
                r = d[sel, :2] + p[:, :2] / p[:, 2:3]
                rn = np.sqrt(r[:, 0] ** 2 + r[:, 1] ** 2)
            rn = np.where(p[:, 2] < 0, rn, np.inf)
            rn[~np.isfinite(rn)] = np.inf
            costs.append(np.where(ok_, np.bincount(local, np.minimum(rn, th[act][local]) ** 2,
                                                   minlength=len(act)), np.inf))
            poses.append((Rf, X0f, rn))
        if costs:
            pick = np.argmin(np.array(costs), axis=0)
        for k, i in enumerate(act):
            n_i = int(count[i])
            if not costs or not np.isfinite(costs[pick[k]][k]):
                out[i] = Resection(np.eye(3), np.zeros(3), np.zeros(n_i, bool), np.nan, False,
                                   "no closed-form solution (degenerate point set)")
                continue
            Rf, X0f, rn_all = poses[pick[k]]
            rn = rn_all[local == k]  # the photo's marks in their given order
            wt = huber_weights(rn, th[i])
            inl = (wt > 0) & (rn < th[i])
            ninl = int(inl.sum())
            rms = float(np.sqrt(np.mean(rn[inl] ** 2))) if ninl else np.nan
            ok = ninl >= max(min_points, int(0.5 * n_i))
            msg = "" if ok else f"only {ninl} of {n_i} marks agree with any orientation"
            out[i] = Resection(Rf[k], X0f[k], inl, rms, ok, msg)
    return out


def run_grams(A: np.ndarray, B: np.ndarray, bounds: np.ndarray) -> np.ndarray:
    """For consecutive runs of marks (run r: marks bounds[r] to bounds[r+1]) the
    sums ``sum_k A_k^T B_k`` of A (n, a, p) and B (n, a, q): (runs, p, q).  The
    normal matrices of many photos (or photo pairs) at once: one BLAS product
    per run of BLAS_RUN marks or more, the short runs by per-mark products
    summed in one bincount."""
    n, a_ = A.shape[:2]
    p, q = A.shape[2], B.shape[2]
    bounds = np.asarray(bounds)
    runs = len(bounds) - 1
    out = np.empty((runs, p, q))
    length = np.diff(bounds)
    long_ = np.flatnonzero(length >= BLAS_RUN)
    if len(long_):
        A2 = np.ascontiguousarray(A).reshape(n * a_, p)
        B2 = np.ascontiguousarray(B).reshape(n * a_, q)
        b = bounds * a_
        for r in long_:
            out[r] = A2[b[r]:b[r + 1]].T @ B2[b[r]:b[r + 1]]
    if len(long_) < runs:
        short = np.flatnonzero(length < BLAS_RUN)
        run_of = np.repeat(np.arange(runs), length)
        marks = np.flatnonzero(length[run_of] < BLAS_RUN)
        prod = (np.swapaxes(A[marks], 1, 2) @ B[marks]).reshape(len(marks), p * q)
        flat = (run_of[marks][:, None] * (p * q) + np.arange(p * q)).ravel()
        sums = np.bincount(flat, prod.ravel(), minlength=runs * p * q).reshape(runs, p, q)
        out[short] = sums[short]
    return out


def _below_precision(dx: np.ndarray, A: np.ndarray, wrr: np.ndarray, n_marks: np.ndarray,
                     share: float) -> np.ndarray:
    """Per photo: whether every element of its step dx (k, 6) is below ``share``
    times its standard deviation, ``s0 sqrt((A^-1)_ii)`` with A (k, 6, 6) the
    weighted normal matrix and ``s0^2 = sum w r^2 / (2 n - 6)`` from the weighted
    squared residuals wrr (k,) of its n_marks (k,) weighted marks."""
    dof = np.maximum(2 * n_marks - 6, 1)
    s0 = np.sqrt(wrr / dof)
    try:
        cof = np.einsum("kii->ki", np.linalg.inv(A))
    except np.linalg.LinAlgError:
        return np.zeros(len(dx), bool)
    with np.errstate(invalid="ignore"):
        return np.all(np.abs(dx) < share * s0[:, None] * np.sqrt(np.maximum(cof, 0.0)), axis=1)


def refine_many(R, X0, photo, X, d, th, *, iterations: int = 10, tol: float = 1e-10, precision: float = 0.0):
    """``refine`` for many photos at once: R (m,3,3), X0 (m,3) start poses,
    marks of photo[k] with object points X (n,3), image vectors d (n,3) and
    thresholds th (m,) per photo.  Each photo iterates, and stops, as it would
    alone: when its step turns it by less than tol (rad) and moves it by less
    than tol times its distance from the origin, or (``precision`` > 0) when
    no element of its step exceeds ``precision`` times that element's
    standard deviation (from the weighted residuals and the normal matrix).
    Returns (R, X0, wt (n,))."""
    R = np.array(R, float)
    X0 = np.array(X0, float)
    m = len(R)
    th = np.asarray(th, float)
    photo = np.asarray(photo)
    order = np.argsort(photo, kind="stable")  # a photo's marks are one run
    # the marks of the photos still iterating (ph, Xs, ds): cut down only when a photo stops
    ph, Xs, ds = photo[order], X[order], d[order, :2]
    live = np.ones(m, bool)
    for it in range(iterations):
        if not live.any():
            break
        keep = live[ph]
        if not keep.all():
            ph, Xs, ds = ph[keep], Xs[keep], ds[keep]
        Rm = R[ph]
        p = np.einsum("nij,nj->ni", Rm, Xs - X0[ph])
        w = p[:, 2]
        w = np.where(np.abs(w) < 1e-12, -1e-12, w)
        r = ds + p[:, :2] / w[:, None]
        rn = np.sqrt(r[:, 0] ** 2 + r[:, 1] ** 2)
        wt = huber_weights(rn, th[ph])
        wt[w >= 0] = 0.0
        live &= np.bincount(ph, wt, minlength=m) >= 3
        J = pose_jacobian(p, w, Rm[:, 0], Rm[:, 1], Rm[:, 2])
        Jw = J * wt[:, None, None]
        starts = np.flatnonzero(np.r_[True, ph[1:] != ph[:-1]])
        bounds = np.r_[starts, len(ph)]
        # per photo, one product: [N | g] = Jw^T [J | r]
        Ng = np.zeros((m, 6, 7))
        Ng[ph[starts]] = run_grams(Jw, np.concatenate([J, r[:, :, None]], axis=2), bounds)
        Nm, g = Ng[:, :, :6], Ng[:, :, 6]
        act = np.flatnonzero(live)
        A = Nm[act] + (1e-12 * np.trace(Nm[act], axis1=1, axis2=2))[:, None, None] * np.eye(6)
        dx = np.zeros((m, 6))
        solved = act
        try:
            dx[act] = np.linalg.solve(A, g[act][:, :, None])[:, :, 0]
        except np.linalg.LinAlgError:
            solved = act[:0]
            for k, a_ in enumerate(act):
                try:
                    dx[a_] = np.linalg.solve(A[k], g[a_])
                except np.linalg.LinAlgError:
                    live[a_] = False
            act = np.flatnonzero(live)
        R[act] = rotation.exp_so3(dx[act, :3]) @ R[act]
        X0[act] = X0[act] + dx[act, 3:]
        conv = (np.linalg.norm(dx[:, :3], axis=1) < tol) & \
            (np.linalg.norm(dx[:, 3:], axis=1) < tol * (1 + np.linalg.norm(X0, axis=1)))
        if precision > 0 and len(solved):
            conv[solved] |= _below_precision(dx[solved], A, np.bincount(ph, wt * (rn * rn), minlength=m)[solved],
                                             np.bincount(ph, wt > 0, minlength=m)[solved], precision)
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


def xy_swap_reason(photo_id: str, X: np.ndarray, d_given: np.ndarray, d_swapped: np.ndarray, th: float) -> str:
    """Why photo ``photo_id`` looks like x and y swapped ("" when it does not): its
    marks' reduced vectors as given (``d_given``) and with x and y exchanged
    (``d_swapped``), of the object points ``X``, each resected robustly at the
    threshold ``th``; named when the exchanged ones fit one orientation with at
    least XY_SWAP_FIT_SHARE of the marks and at most half the outliers."""
    if len(X) < XY_SWAP_MIN_MARKS:
        return ""
    Xc = X - X.mean(axis=0)
    given = resect(Xc, d_given, th=th, rng=0)
    swapped = resect(Xc, d_swapped, th=th, rng=0)
    share_g = float(np.mean(given.inliers))
    share_s = float(np.mean(swapped.inliers))
    if swapped.ok and share_s >= XY_SWAP_FIT_SHARE and share_s > share_g and 1 - share_s <= 0.5 * (1 - share_g):
        return (f"x and y swapped on photo {photo_id}? its marks fit one orientation with x and y exchanged "
                f"({int(swapped.inliers.sum())} of {len(X)}), as given only {int(given.inliers.sum())}")
    return ""
