"""Automatic approximations of every photo and point, with or without control
(Hattori & Myint 1995, made robust and fast for large networks).

The procedure
-------------
1. The marks are checked (non-finite, outside the image, marked twice) and
   turned into reduced image vectors ``(x/c, y/c, -1)`` through the camera's
   given parameters (c from the camera table; unknown distortion is 0).
2. A start:
   * with control, photos that see six or more control points are oriented
     directly in the object frame (Bopp & Krauss's exact DLT when solver.dlt
     is there, else a robust resection from the control); two or more of them
     make the start;
   * otherwise the datum model: the photo pairs with most common points (from
     the sparse co-visibility matrix) are oriented by the linear coplanarity
     condition and the strict relative orientation (solver.coplanarity,
     solver.relative); the one with most agreeing points and the widest
     intersection wins (solver.models).  A planar scene leaves two
     solutions: each is grown by a few photos and the better one kept.
3. Growth: the photos that see most of the points already intersected are
   oriented by robust space resection (solver.resection), their points
   intersected (solver.intersection), until no photo is left that sees
   enough known points.  A photo that fails is connected through the
   independent model with an oriented partner (coplanarity + scale from the
   common points, solver.models) when it can be.
4. Refinement: whenever the number of oriented photos has doubled, and at
   the end, a few Levenberg-Marquardt steps on all photos and points at once
   (interior fixed, Huber weights, the points eliminated: the reduced camera
   system, on a thinned set of points) remove the drift a chain of
   resections leaves in large blocks; the working threshold follows the
   network's residuals.  The radial distortion of cameras that estimate k1
   gets a first value from the residuals; marks whose residuals stay far
   beyond the rest are screened out and reported (both marks of a two-ray
   point whose rays miss each other).
5. The frame (solver.frame): control, else the user frame, else a stated
   arbitrary frame.
"""
from __future__ import annotations

import time

import numpy as np

from ..sensor import camera as cm
from ..geometry import rotation
from ..estimators.coplanarity import reduced_vectors, relative_orientation, model_points
from ..geometry.intersection import intersect, rays
from .models import candidate_pairs, common_counts, connect_model, covisibility, pair_score
from ..project import PARAM_INDEX, Project
from ..estimators.resection import refine, refine_many, resect
from ..result import Result, empty_result

#: marks of known points a photo needs for a resection
MIN_RESECT = 5
#: common points a pair needs for a relative orientation
MIN_PAIR = 8
#: smallest angle of intersection (deg) for a point to count as positioned
MIN_ANGLE_DEG = 1.0
#: the generous residual threshold while growing, as a fraction of the image diagonal
GROW_FRACTION = 0.02
#: the least screening threshold, as a fraction of the image diagonal, for a
#: camera with known distortion and for one whose distortion is still unknown
KNOWN_DISTORTION_FLOOR = 0.001
UNKNOWN_DISTORTION_FLOOR = 0.01
#: polish the whole network whenever the number of oriented photos has grown by this factor
POLISH_GROWTH = 2.0
#: points per photo (at least) that the polish of a large network works on
POLISH_POINTS = 120
#: most rays of one point that the polish works on
POLISH_RAYS = 16
#: most points used in one relative orientation
MAX_PAIR_POINTS = 300


class _Net:
    """The state of the growing network (model or object frame)."""

    def __init__(self, m, n):
        self.R = np.tile(np.eye(3), (m, 1, 1))
        self.X0 = np.zeros((m, 3))
        self.oriented = np.zeros(m, bool)
        self.xyz = np.full((n, 3), np.nan)
        self.known = np.zeros(n, bool)
        self.angle = np.zeros(n)
        self.ray_ok = None  # per mark: used in the last intersection
        self.method = [""] * m
        self.fail = {}  # photo -> (known count at the failed attempt, message)
        self.polished = 0  # photos oriented at the last polish
        self.lam = 1e-3  # Levenberg-Marquardt damping of the last polish

    def copy(self):
        o = _Net.__new__(_Net)
        for k, v in self.__dict__.items():
            o.__dict__[k] = v.copy() if hasattr(v, "copy") else v
        o.method = list(self.method)
        o.fail = dict(self.fail)
        return o


class _Marks:
    """Checked marks as reduced image vectors, with thresholds per mark."""

    def __init__(self, project: Project, params: np.ndarray):
        P = project
        mk = P.marks
        self.P = P
        self.photo = np.asarray(mk.photo, int)
        self.point = np.asarray(mk.point, int)
        self.xy = np.asarray(mk.xy_px, float).reshape(-1, 2)
        n = len(self.photo)
        self.valid = np.ones(n, bool)
        self.reason = {}  # mark index -> why it was dropped before any solution
        cam_of_photo = P.photo_camera() if P.n_photos else np.zeros(0, int)
        bad_ref = (self.photo < 0) | (self.photo >= P.n_photos) | (self.point < 0) | (self.point >= P.n_points)
        for k in np.flatnonzero(bad_ref):
            self.reason[int(k)] = "refers to a photo or point that does not exist"
        self.valid &= ~bad_ref
        self.cam = np.zeros(n, int)
        self.cam[self.valid] = cam_of_photo[self.photo[self.valid]]
        fin = np.all(np.isfinite(self.xy), 1)
        for k in np.flatnonzero(self.valid & ~fin):
            self.reason[int(k)] = "coordinates are not numbers"
        self.valid &= fin
        # outside the image (a pixel of tolerance)
        W = np.array([c.width_px for c in P.cameras], float)
        H = np.array([c.height_px for c in P.cameras], float)
        with np.errstate(invalid="ignore"):
            out = self.valid & ((self.xy[:, 0] < -1) | (self.xy[:, 1] < -1) | (self.xy[:, 0] > W[self.cam] + 1)
                                | (self.xy[:, 1] > H[self.cam] + 1))
        for k in np.flatnonzero(out):
            self.reason[int(k)] = "outside the image"
        self.valid &= ~out
        # marked twice on one photo
        v = np.flatnonzero(self.valid)
        key = self.photo[v].astype(np.int64) * max(P.n_points, 1) + self.point[v]
        order = np.argsort(key, kind="stable")
        ks = key[order]
        dup_start = np.flatnonzero(np.diff(ks) == 0)
        if len(dup_start):
            groups = {}
            for a in dup_start:
                groups.setdefault(ks[a], set()).update((v[order[a]], v[order[a + 1]]))
            for _, idx in groups.items():
                idx = sorted(idx)
                spread = np.ptp(self.xy[idx], axis=0).max()
                if spread <= 1.0:
                    for k in idx[1:]:
                        self.reason[int(k)] = "marked twice on the photo (the same place; one kept)"
                        self.valid[k] = False
                else:
                    for k in idx:
                        self.reason[int(k)] = f"marked twice on the photo, {spread:.0f} px apart"
                        self.valid[k] = False
        self.diag_px = np.array([np.hypot(c.width_px, c.height_px) for c in P.cameras], float)
        # the marks of each photo (indices), for per-photo work without scanning all marks
        ph = np.where(self.valid, self.photo, -1)
        order = np.argsort(ph, kind="stable")
        bounds = np.searchsorted(ph[order], np.arange(P.n_photos + 1))
        self._of_photo = [order[bounds[i]:bounds[i + 1]] for i in range(P.n_photos)]
        self.set_params(params)

    def on(self, i, mask=None):
        """Indices of the (valid) marks of photo i, optionally where mask (per mark) holds."""
        idx = self._of_photo[i]
        return idx if mask is None else idx[mask[idx]]

    def set_params(self, params):
        """Reduced image vectors through the camera parameters (ncam, 10)."""
        self.params = np.array(params, float)
        n = len(self.photo)
        self.d = np.full((n, 3), np.nan)
        self.ideal = np.full((n, 2), np.nan)
        self.th = np.zeros(n)
        for k, cam in enumerate(self.P.cameras):
            sel = self.valid & (self.cam == k)
            if not sel.any():
                continue
            p = self.params[k]
            ideal = cm.undistort(cm.pixel_to_image(self.xy[sel], cam), p)
            self.ideal[sel] = ideal
            self.d[sel] = reduced_vectors(ideal, p[0])
            # px -> reduced units
            self.th[sel] = cam.pixel_mm / p[0]
        self.px_to_red = self.th.copy()
        # the least threshold (reduced units): larger where the distortion is still unknown
        unknown = np.array([("k1" in c.estimate) and not np.any(self.params[k, 3:6])
                            for k, c in enumerate(self.P.cameras)], bool)
        frac = np.where(unknown, UNKNOWN_DISTORTION_FLOOR, KNOWN_DISTORTION_FLOOR)
        self.floor_px = np.maximum(3.0, frac[self.cam] * self.diag_px[self.cam]) if len(self.cam) else np.zeros(0)
        self.floor_red = self.floor_px * self.px_to_red


def _adaptive_threshold(net: _Net, mk: _Marks, use, th_max):
    """The working threshold (reduced units, per mark): ten robust standard
    deviations of the residuals of the network so far, at least the floor
    (3 px, or a fraction of the image diagonal that is larger for a camera of
    unknown distortion), at most th_max."""
    live = np.flatnonzero(use & net.oriented[mk.photo] & net.known[mk.point])
    if len(live) < 20:
        return th_max
    r, front = _residuals_red(net, mk, live)
    e_px = np.linalg.norm(r, axis=1) / mk.px_to_red[live]
    sig = float(np.median(e_px[front])) / 1.177 if front.any() else np.inf
    return np.clip(10 * sig * mk.px_to_red, mk.floor_red, th_max)


def _residuals_red(net: _Net, mk: _Marks, idx):
    """Residuals (k,2) in reduced units, and in-front flags, of marks idx."""
    R = net.R[mk.photo[idx]]
    X = net.xyz[mk.point[idx]] - net.X0[mk.photo[idx]]
    p = np.einsum("nij,nj->ni", R, X)
    with np.errstate(divide="ignore", invalid="ignore"):
        proj = -p[:, :2] / p[:, 2:3]
    return mk.d[idx, :2] - proj, p[:, 2] < 0


def _triangulate(net: _Net, mk: _Marks, use: np.ndarray, th_red: np.ndarray, points=None, passes: int = 3):
    """Intersect (points or all) from the usable marks of oriented photos,
    dropping the worst ray of a point while it exceeds the threshold (each
    pass re-intersects only the points that lost a ray)."""
    n_points = mk.P.n_points
    sel = use & net.oriented[mk.photo]
    if points is not None:
        want = np.zeros(n_points, bool)
        want[points] = True
        sel &= want[mk.point]
    idx = np.flatnonzero(sel)
    if len(idx) == 0:
        return
    idx = idx[np.argsort(mk.point[idx], kind="stable")]  # grouped by point
    u = rays(net.R[mk.photo[idx]], mk.d[idx])
    C = net.X0[mk.photo[idx]]
    pt = mk.point[idx]
    starts = np.flatnonzero(np.r_[True, pt[1:] != pt[:-1]])
    w = np.ones(len(idx))
    xyz, nr, ang = intersect(pt, C, u, n_points, weights=w)
    redo = np.ones(len(idx), bool)  # rays of the points to check in this pass
    for it in range(passes):
        sub = np.flatnonzero(redo)
        tmp = _Net.__new__(_Net)
        tmp.R, tmp.X0, tmp.xyz = net.R, net.X0, xyz
        r, front = _residuals_red(tmp, mk, idx[sub])
        e = np.full(len(idx), -1.0)
        es = np.linalg.norm(r, axis=1) / th_red[idx[sub]]
        es[~front | ~np.isfinite(es)] = np.inf
        e[sub] = es
        e[w == 0] = -1
        worst = np.maximum.reduceat(e, starts)
        gmax = np.repeat(worst, np.diff(np.r_[starts, len(idx)]))
        drop = (e == gmax) & (e > 1.0)
        if not drop.any():
            break
        w[drop] = 0.0
        hit = np.zeros(n_points, bool)
        hit[pt[drop]] = True
        redo = hit[pt]
        ridx = np.flatnonzero(redo)
        x2, n2, a2 = intersect(pt[ridx], C[ridx], u[ridx], n_points, weights=w[ridx])
        hp = np.flatnonzero(hit)
        xyz[hp], nr[hp], ang[hp] = x2[hp], n2[hp], a2[hp]
    ok = (nr >= 2) & np.all(np.isfinite(xyz), 1) & (ang >= np.radians(MIN_ANGLE_DEG))
    touched = pt[starts]
    net.known[touched] = ok[touched]
    net.xyz[touched] = np.nan
    net.xyz[touched[ok[touched]]] = xyz[touched[ok[touched]]]
    net.angle[touched] = ang[touched]
    if net.ray_ok is None:
        net.ray_ok = np.zeros(len(mk.photo), bool)
    net.ray_ok[idx] = w > 0


def _resect_photo(net: _Net, mk: _Marks, use, i, th_red, start=None, rng=0, min_share=0.5):
    sel = mk.on(i, use & net.known[mk.point])
    if len(sel) < MIN_RESECT:
        return None, sel, f"sees only {len(sel)} points positioned from other photos ({MIN_RESECT} needed)"
    th = float(np.median(th_red[sel]))
    r = resect(net.xyz[mk.point[sel]], mk.d[sel], th=th, start=start, rng=rng, min_points=MIN_RESECT)
    if not r.ok:
        return None, sel, r.message
    if r.inliers.sum() < min_share * len(sel):
        return None, sel, (f"only {int(r.inliers.sum())} of its {len(sel)} marks of positioned points agree "
                           f"with any orientation (wrong marks or a wrong camera?)")
    return r, sel, ""


def _pair_vectors(mk: _Marks, use, i, j, limit=MAX_PAIR_POINTS):
    a = mk.on(i, use)
    b = mk.on(j, use)
    pa, ia = np.unique(mk.point[a], return_index=True)
    pb, ib = np.unique(mk.point[b], return_index=True)
    common, ca, cb = np.intersect1d(pa, pb, return_indices=True)
    ma, mb = a[ia[ca]], b[ib[cb]]
    if len(common) > limit:
        g = np.random.default_rng(len(common))
        s = np.sort(g.choice(len(common), limit, replace=False))
        return common[s], ma[s], mb[s], common, ma, mb
    return common, ma, mb, common, ma, mb


def _seed_pair(net: _Net, mk: _Marks, use, th_red, i, j, sol):
    net.R[i] = sol.M.T
    net.X0[i] = 0.0
    net.R[j] = sol.N.T
    net.X0[j] = sol.B
    net.oriented[[i, j]] = True
    net.method[i] = net.method[j] = "relative orientation (linear coplanarity + strict), datum model"
    _triangulate(net, mk, use, th_red)


def _grow(net: _Net, mk: _Marks, use, th_max, limit=None, progress=None, total=1, polish=True):
    """Orient photos by resection from the known points until none is left (or
    limit).  A resection that leaves many marks out waits until the photo sees
    more known points; at the end it is accepted with a weaker majority."""
    m = mk.P.n_photos
    added = 0
    rounds = 0
    th_red = _adaptive_threshold(net, mk, use, th_max)
    min_share = 0.75
    while True:
        rounds += 1
        kmask = use & net.known[mk.point] & ~net.oriented[mk.photo]
        cnt = np.bincount(mk.photo[kmask], minlength=m)
        last = np.array([net.fail.get(i, (0, ""))[0] for i in range(m)])
        elig = (~net.oriented) & (cnt >= MIN_RESECT) & (cnt >= np.maximum(1.25 * last, last + 3))
        if not elig.any():
            if min_share > 0.5 and net.fail:
                # the last photos: polish, then accept a weaker majority of agreeing marks
                min_share = 0.5
                net.fail = {}
                if polish:
                    _polish(net, mk, use, th_red, iterations=2)
                    th_red = _adaptive_threshold(net, mk, use, th_max)
                continue
            break
        cand = np.flatnonzero(elig)
        best = cnt[cand].max()
        batch = cand[cnt[cand] >= 0.5 * best]
        batch = batch[np.argsort(-cnt[batch])]
        if limit is not None:
            batch = batch[: max(0, limit - added)]
            if len(batch) == 0:
                break
        new = []
        for i in batch:
            r, sel, msg = _resect_photo(net, mk, use, int(i), th_red, min_share=min_share)
            if r is None:
                net.fail[int(i)] = (int(cnt[i]), msg)
                continue
            net.R[i], net.X0[i] = r.R, r.X0
            net.oriented[i] = True
            net.method[i] = "resection (P3P RANSAC + refinement)"
            net.fail.pop(int(i), None)
            new.append(int(i))
        if new:
            added += len(new)
            pts = np.unique(mk.point[use & np.isin(mk.photo, new)])
            _triangulate(net, mk, use, th_red, points=pts)
            n_or = int(net.oriented.sum())
            if polish and n_or >= 4 and n_or >= POLISH_GROWTH * net.polished:
                _polish(net, mk, use, th_red, iterations=2)
                net.polished = n_or
                th_red = _adaptive_threshold(net, mk, use, th_max)
                net.fail = {}  # what failed may work in the polished network
            if progress:
                progress("approximation", 0.2 + 0.5 * net.oriented.sum() / max(total, 1))
    return added


def _connect_by_models(net: _Net, mk: _Marks, use, th_red, C):
    """Photos left over: connect the independent model with the oriented
    partner of most common points (needs one known point for the scale)."""
    m = mk.P.n_photos
    added = []
    Cc = C.tocsr()
    for j in np.flatnonzero(~net.oriented):
        row = Cc.getrow(j)
        partners = row.indices[(row.data >= MIN_PAIR) & net.oriented[row.indices] & (row.indices != j)]
        if len(partners) == 0:
            continue
        counts = np.array([Cc[j, p] for p in partners])
        for i in partners[np.argsort(-counts)][:3]:
            common, ma, mb, call, maa, mba = _pair_vectors(mk, use, int(i), int(j))
            if len(common) < MIN_PAIR:
                continue
            th = float(np.median(th_red[ma]))
            rep = relative_orientation(mk.d[ma], mk.d[mb], th_dy=th)
            if not rep.solutions or rep.short_base:
                continue
            sol = rep.solutions[0]
            kn = net.known[call]
            if kn.sum() < 1:
                continue
            mp = model_points(sol.M, sol.N, sol.B, mk.d[maa[kn]], mk.d[mba[kn]])
            con = connect_model(net.R[i], net.X0[i], sol.M, sol.N, sol.B, mp, net.xyz[call[kn]])
            if not np.isfinite(con.scale):
                continue
            # verify on the known points of j
            sel = mk.on(j, use & net.known[mk.point])
            R0, X00 = con.R, con.X0
            if len(sel) >= 3:
                R0, X00, r, wt = refine(con.R, con.X0, net.xyz[mk.point[sel]], mk.d[sel], th=th)
            net.R[j], net.X0[j] = R0, X00
            net.oriented[j] = True
            net.method[j] = (f"model connection: relative orientation with photo {mk.P.photos[i].id} "
                             f"(coplanarity), scale from {con.n_common} common point(s)")
            net.fail.pop(int(j), None)
            added.append(int(j))
            pts = np.unique(mk.point[mk.on(j, use)])
            _triangulate(net, mk, use, th_red, points=pts)
            break
    return added


def _refine_poses(net: _Net, mk: _Marks, use, th_red, iterations: int = 5):
    """Resection of every oriented photo from its current pose with all its
    marks of known points (after a polish on a thinned set), then intersection."""
    usable = use & net.known[mk.point]
    m = mk.P.n_photos
    cnt = np.bincount(mk.photo[usable], minlength=m)
    photos = np.flatnonzero(net.oriented & (cnt >= 3))
    if len(photos):
        idx = np.concatenate([mk.on(i, usable) for i in photos])
        th = np.array([float(np.median(th_red[mk.on(i, usable)])) for i in photos])
        loc = np.searchsorted(photos, mk.photo[idx])
        R, X0, wt = refine_many(net.R[photos], net.X0[photos], loc, net.xyz[mk.point[idx]], mk.d[idx], th,
                                iterations=iterations)
        ok = (np.bincount(loc, wt > 0, minlength=len(photos)) >= 3) & np.all(np.isfinite(R), (1, 2)) \
            & np.all(np.isfinite(X0), 1)
        net.R[photos[ok]], net.X0[photos[ok]] = R[ok], X0[ok]
    _triangulate(net, mk, use, th_red)


def _robust_cost(net: _Net, mk: _Marks, use, th_red):
    """Huber cost (reduced units) of the live marks, and what the linearisation needs."""
    live = np.flatnonzero(use & net.oriented[mk.photo] & net.known[mk.point])
    ph, pt = mk.photo[live], mk.point[live]
    R = net.R[ph]
    p = np.einsum("nij,nj->ni", R, net.xyz[pt] - net.X0[ph])
    w = p[:, 2]
    good = w < 0
    w = np.where(good, w, -1.0)
    r = mk.d[live, :2] + p[:, :2] / w[:, None]  # d - (-p/w)
    rn = np.linalg.norm(r, axis=1)
    th = th_red[live]
    k = th / 3.0
    wt = np.where(rn <= k, 1.0, k / np.maximum(rn, 1e-300))
    wt[(rn > 3 * th) | ~good] = 0.0
    cost = float(np.sum(np.where(wt > 0, np.where(rn <= k, rn ** 2, 2 * k * rn - k * k), 0.0)))
    return cost, (live, ph, pt, R, p, w, r, wt)


def _thin(net: _Net, mk: _Marks, use, per_photo: int = POLISH_POINTS):
    """Marks of a subset of the known points in which every oriented photo
    keeps up to ``per_photo`` points, those with most rays first (they tie
    the network together); all marks of a chosen point are kept."""
    live = np.flatnonzero(use & net.oriented[mk.photo] & net.known[mk.point])
    if len(live) == 0:
        return use
    rays = np.bincount(mk.point[live], minlength=mk.P.n_points)
    g = np.random.default_rng(7)
    prio = rays + g.random(mk.P.n_points)
    ph = mk.photo[live]
    order = np.lexsort((-prio[mk.point[live]], ph))
    phs = ph[order]
    first = np.searchsorted(phs, phs, side="left")
    rank = np.arange(len(order)) - first
    chosen = np.zeros(mk.P.n_points, bool)
    chosen[mk.point[live[order[rank < per_photo]]]] = True
    keep = use & chosen[mk.point]
    # points seen on very many photos (a dense calibration network) keep a random
    # sample of their rays: the reduced system grows with the square of the rays
    many = np.flatnonzero(keep & (rays[mk.point] > POLISH_RAYS))
    if len(many):
        pr = g.random(len(many))
        o2 = np.lexsort((pr, mk.point[many]))
        pts = mk.point[many][o2]
        first2 = np.searchsorted(pts, pts, side="left")
        keep[many[o2[(np.arange(len(o2)) - first2) >= POLISH_RAYS]]] = False
    return keep


def _block_csr(rows, cols, n_rows, n_cols, a, b):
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


def _polish(net: _Net, mk: _Marks, use, th_red, iterations: int = 3):
    """A few Levenberg-Marquardt steps on all oriented photos and known points
    at once (interior orientation fixed, Huber weights): removes the drift a
    long chain of resections leaves in large blocks.

    The points are eliminated (the reduced camera system, Schur complement)
    and the free datum is held by the damping."""
    import scipy.sparse as sp
    import scipy.sparse.linalg as spl

    cams = np.flatnonzero(net.oriented)
    if len(cams) < 2:
        return
    lam = net.lam
    full_use = use
    use = _thin(net, mk, use)
    thinned = int(use.sum()) < int(full_use.sum())
    for it in range(iterations):
        cost0, lin = _robust_cost(net, mk, use, th_red)
        live, ph, pt, R, p, w, r, wt = lin
        sel = wt > 0
        live, ph, pt, R, p, w, r, wt = live[sel], ph[sel], pt[sel], R[sel], p[sel], w[sel], r[sel], wt[sel]
        n = len(live)
        if n < 10:
            return
        # proj = -(p0, p1)/w; with x = p0/w, y = p1/w:
        #   d proj / d X    = (-R[0] + x R[2]) / w,  (-R[1] + y R[2]) / w
        #   d proj / d omega = (x y, -(1 + x^2), y),  (1 + y^2, -x y, -x)   (p' = p + omega x p)
        #   d proj / d X0   = -d proj / d X
        x = p[:, 0] / w
        y = p[:, 1] / w
        Jx = np.empty((n, 2, 3))
        Jx[:, 0] = (x[:, None] * R[:, 2] - R[:, 0]) / w[:, None]
        Jx[:, 1] = (y[:, None] * R[:, 2] - R[:, 1]) / w[:, None]
        Jc = np.empty((n, 2, 6))
        Jc[:, 0, 0], Jc[:, 0, 1], Jc[:, 0, 2] = x * y, -(1 + x * x), y
        Jc[:, 1, 0], Jc[:, 1, 1], Jc[:, 1, 2] = 1 + y * y, -x * y, -x
        Jc[:, :, 3:] = -Jx
        # r = d - proj; linearised r - J delta: normal equations (J^T W J) delta = J^T W r
        ci = np.searchsorted(cams, ph)
        pts, pj = np.unique(pt, return_inverse=True)
        mc, npt = len(cams), len(pts)
        Wc = Jc * wt[:, None, None]
        Wx = Jx * wt[:, None, None]
        WcT = Wc.transpose(0, 2, 1)
        Uk = (WcT @ Jc).reshape(n, 36)
        iu = np.flatnonzero(np.triu(np.ones((6, 6), bool)).ravel())
        U0 = np.zeros((mc, 36))
        for q in iu:
            U0[:, q] = np.bincount(ci, Uk[:, q], minlength=mc)
        U0 = U0.reshape(mc, 6, 6)
        U0 = np.triu(U0) + np.swapaxes(np.triu(U0, 1), 1, 2)
        Vk = (Wx.transpose(0, 2, 1) @ Jx).reshape(n, 9)
        V0 = np.column_stack([np.bincount(pj, Vk[:, q], minlength=npt) for q in range(9)]).reshape(npt, 3, 3)
        Wk = WcT @ Jx  # (n,6,3)
        gck = (WcT @ r[:, :, None])[:, :, 0]
        gxk = (Wx.transpose(0, 2, 1) @ r[:, :, None])[:, :, 0]
        gc = np.column_stack([np.bincount(ci, gck[:, q], minlength=mc) for q in range(6)])
        gx = np.column_stack([np.bincount(pj, gxk[:, q], minlength=npt) for q in range(3)])
        # sparse (6 mc x 3 npt) pattern of the camera-point blocks, one 6x3 block per mark
        # CSR structures of the (6 mc x 3 npt) camera-point blocks (one 6x3 block per
        # mark) and of their transpose, shared by W and Y
        perm, indices, indptr = _block_csr(ci, pj, mc, npt, 6, 3)
        permT, indicesT, indptrT = _block_csr(pj, ci, npt, mc, 3, 6)

        def csr(vals):
            return sp.csr_matrix((vals.ravel()[perm], indices, indptr), shape=(6 * mc, 3 * npt))

        Wsp = csr(Wk)
        WspT = sp.csr_matrix((np.swapaxes(Wk, 1, 2).ravel()[permT], indicesT, indptrT), shape=(3 * npt, 6 * mc))
        dU = np.einsum("nii->ni", U0)
        dV = np.einsum("nii->ni", V0)
        dense = 6 * mc * 3 * npt <= 4_000_000 and mc <= 400
        saved = (net.R.copy(), net.X0.copy(), net.xyz.copy())
        accepted = False
        for _ in range(6):
            U = U0 + (lam * dU + 1e-12 * (dU.max() + 1e-30))[:, :, None] * np.eye(6)
            V = V0 + (lam * dV + 1e-12 * (dV.max(1, keepdims=True) + 1e-30))[:, :, None] * np.eye(3)
            Vinv = np.linalg.inv(V)
            Y = Wk @ Vinv[pj]  # (n,6,3)
            Ysp = csr(Y)
            e6r, e6c = np.repeat(np.arange(6), 6), np.tile(np.arange(6), 6)
            Usp = sp.csr_matrix((U.reshape(-1), ((np.arange(mc)[:, None] * 6 + e6r).ravel(),
                                                  (np.arange(mc)[:, None] * 6 + e6c).ravel())),
                                shape=(6 * mc, 6 * mc))
            rhs = gc.ravel() - Ysp @ gx.ravel()
            try:
                if dense:  # a small network: the reduced system as a dense matrix (BLAS)
                    S = Usp.toarray() - Ysp.toarray() @ WspT.toarray()
                    dc = np.linalg.solve(S, rhs).reshape(mc, 6)
                else:
                    S = Usp - Ysp @ WspT  # symmetric: its CSR is the CSC the solver wants
                    S = sp.csc_matrix((S.data, S.indices, S.indptr), shape=S.shape)
                    dc = spl.spsolve(S, rhs).reshape(mc, 6)
            except Exception:
                dc = np.full((mc, 6), np.nan)
            if np.all(np.isfinite(dc)):
                t = gx.ravel() - Wsp.T @ dc.ravel()
                dx = (Vinv @ t.reshape(npt, 3, 1))[:, :, 0]
                net.R[cams] = rotation.orthonormalise(
                    np.einsum("nij,njk->nik", rotation.exp_so3(dc[:, :3]), saved[0][cams]))
                net.X0[cams] = saved[1][cams] + dc[:, 3:]
                net.xyz[pts] = saved[2][pts] + dx
                cost1, _ = _robust_cost(net, mk, use, th_red)
                if cost1 < cost0:
                    accepted = True
                    lam = max(lam / 5, 1e-7)
                    break
            net.R, net.X0, net.xyz = (a_.copy() for a_ in saved)
            lam *= 10
        net.lam = lam
        if not accepted or cost1 > (1 - 1e-3) * cost0:
            break
    if thinned:  # the points left out follow the polished photos
        rest = np.flatnonzero(net.known & ~np.isin(np.arange(mk.P.n_points), np.unique(mk.point[use])))
        if len(rest):
            _triangulate(net, mk, full_use, th_red, points=rest)


def _fit_radial(net: _Net, mk: _Marks, use, inl):
    """First values of k1, k2 for cameras that estimate them, from the
    residuals of the oriented network (linear least squares).  Returns new params."""
    params = mk.params.copy()
    changed = False
    for k, cam in enumerate(mk.P.cameras):
        names = [nm for nm in ("k1", "k2") if nm in cam.estimate]
        if not names:
            continue
        sel = np.flatnonzero(inl & (mk.cam == k) & net.oriented[mk.photo] & net.known[mk.point])
        if len(sel) < 20:
            continue
        p = params[k]
        c = p[0]
        Rm = net.R[mk.photo[sel]]
        q = np.einsum("nij,nj->ni", Rm, net.xyz[mk.point[sel]] - net.X0[mk.photo[sel]])
        pred = -c * q[:, :2] / q[:, 2:3]  # ideal (mm)
        meas = cm.pixel_to_image(mk.xy[sel], cam)
        xb = meas[:, 0] - p[PARAM_INDEX["x0"]]
        yb = meas[:, 1] - p[PARAM_INDEX["y0"]]
        dx, dy = cm.correction(xb, yb, p)
        resid = np.concatenate([pred[:, 0] - (xb + dx), pred[:, 1] - (yb + dy)])
        r2 = xb * xb + yb * yb
        cols = {"k1": np.concatenate([xb * r2, yb * r2]), "k2": np.concatenate([xb * r2 ** 2, yb * r2 ** 2])}
        A = np.column_stack([cols[nm] for nm in names])
        # scale columns for conditioning
        sc = np.linalg.norm(A, axis=0)
        sc[sc == 0] = 1
        sol, *_ = np.linalg.lstsq(A / sc, resid, rcond=None)
        sol /= sc
        new = resid - A @ sol
        if np.sqrt(np.mean(new ** 2)) < 0.8 * np.sqrt(np.mean(resid ** 2)):
            for nm, v in zip(names, sol):
                params[k, PARAM_INDEX[nm]] += v
            changed = True
    return params, changed


def _choose_datum(mk, use, th_red, C, allowed, warnings):
    """Orient the candidate pairs and keep the best datum model."""
    pairs = candidate_pairs(C, MIN_PAIR, limit=10, allowed=allowed)
    best = None
    report = {}
    tried = 0
    for i, j, n in pairs:
        if best is not None and n < 0.3 * best[0] / 1.0 and tried >= 3:
            break
        common, ma, mb, *_ = _pair_vectors(mk, use, i, j)
        if len(common) < MIN_PAIR:
            continue
        tried += 1
        th = float(np.median(th_red[ma]))
        rep = relative_orientation(mk.d[ma], mk.d[mb], th_dy=th)
        report[(i, j)] = rep
        if not rep.solutions or rep.short_base:
            continue
        sol = rep.solutions[0]
        score = pair_score(int(sol.inliers.sum()), sol.angle, rep.near_planar)
        if best is None or score > best[0]:
            best = (score, i, j, rep)
        # a wide, well-filled pair ends the search early
        if tried >= 6 or (best[0] >= 0.5 * n and tried >= 2):
            break
    return best, report


def approximate(project: Project, *, progress=None) -> Result:
    """Approximations of every photo and point of the project (see the module docstring).

    progress(stage, fraction): optional callback.
    Returns a Result with stage "approximation"."""
    t_start = time.perf_counter()
    P = project
    res = empty_result(P)
    res.stage = "approximation"
    m, n = P.n_photos, P.n_points
    warnings = []
    if progress:
        progress("approximation", 0.0)
    params = np.array([c.params for c in P.cameras], float).reshape(-1, 10)
    mk = _Marks(P, params)
    screened = {k: why for k, why in mk.reason.items()}
    use = mk.valid.copy()
    # thresholds (reduced units): generous while growing
    th_grow = GROW_FRACTION * mk.diag_px[mk.cam] * mk.px_to_red

    net = _Net(m, n)
    A = covisibility(mk.photo[use], mk.point[use], m, n)
    C = common_counts(A)
    offset = np.zeros(3)
    in_object_frame = False

    # -- start by control (DLT or resection from control points) -----------------
    ctrl_seed = _control_start(net, mk, use, th_grow, warnings)
    if ctrl_seed is not None:
        in_object_frame = True
        offset = ctrl_seed
        _triangulate(net, mk, use, th_grow)
    if progress:
        progress("approximation", 0.1)

    datum = None
    if not in_object_frame:
        best, report = _choose_datum(mk, use, th_grow, C, None, warnings)
        if best is None:
            msgs = [f"photos {P.photos[i].id}-{P.photos[j].id}: {rep.message}" for (i, j), rep in report.items()
                    if rep.message]
            res.message = ("no pair of photos gives a model (8 common points and a base are needed)"
                           + (": " + "; ".join(msgs[:3]) if msgs else ""))
            _fill_reasons(res, net, mk, use, screened, C, res.message)
            res.warnings = warnings
            res.timing = {"approximation": time.perf_counter() - t_start}
            return res
        score, i, j, rep = best
        sols = rep.solutions[:2]
        if len(sols) > 1 and m > 2:
            # planar two-fold ambiguity: let a few more photos decide
            trials = []
            for sol in sols:
                t = _Net(m, n)
                _seed_pair(t, mk, use, th_grow, i, j, sol)
                _grow(t, mk, use, th_grow, limit=3)
                trials.append((_rms(t, mk, use), t, sol))
            trials.sort(key=lambda x: x[0])
            net = trials[0][1]
        else:
            _seed_pair(net, mk, use, th_grow, i, j, sols[0])
        datum = (i, j, rep)
        if rep.near_planar:
            warnings.append(f"the datum model (photos {P.photos[i].id}, {P.photos[j].id}) is near-planar: "
                            "its orientation came from a search of the near-null space of the coplanarity "
                            "condition")
    if progress:
        progress("approximation", 0.2)

    # -- growth ---------------------------------------------------------------------
    _polish(net, mk, use, th_grow, iterations=3)
    for _ in range(5):
        _grow(net, mk, use, th_grow, progress=progress, total=m)
        if net.oriented.all():
            break
        added = _connect_by_models(net, mk, use, th_grow, C)
        if not added:
            break
    if progress:
        progress("approximation", 0.75)

    # -- refinement, distortion, screening -------------------------------------------------
    th_work = _adaptive_threshold(net, mk, use, th_grow)
    _polish(net, mk, use, th_work, iterations=6)
    th_work = _adaptive_threshold(net, mk, use, th_grow)
    _triangulate(net, mk, use, th_work)
    inl = use & _inliers(net, mk, use, th_work)
    new_params, changed = _fit_radial(net, mk, use, inl)
    if changed:
        mk.set_params(new_params)
        th_grow = GROW_FRACTION * mk.diag_px[mk.cam] * mk.px_to_red
        th_work = _adaptive_threshold(net, mk, use, th_grow)
        _polish(net, mk, use, th_work, iterations=4)
        _triangulate(net, mk, use, th_work)
        # the marks left out while growing may fit now
        _grow(net, mk, use, th_grow)
    th_fin = _final_threshold(net, mk, use, th_grow)
    _triangulate(net, mk, use, th_fin)
    _polish(net, mk, use, th_fin, iterations=2)
    _refine_poses(net, mk, use, th_fin)
    r, front = _residuals_red(net, mk, np.arange(len(mk.photo)))
    e = np.linalg.norm(r, axis=1)
    live = use & net.oriented[mk.photo] & net.known[mk.point]
    bad = live & ((e > th_fin) | ~front)
    for k in np.flatnonzero(bad):
        screened[int(k)] = (f"residual {e[k] / mk.px_to_red[k]:.1f} px, far beyond the others "
                            f"(threshold {th_fin[k] / mk.px_to_red[k]:.1f} px): probably a wrong mark")
    if bad.any():
        use = use & ~bad
        _triangulate(net, mk, use, th_fin)
        _polish(net, mk, use, th_fin, iterations=2)
        _refine_poses(net, mk, use, th_fin)
    # points of two rays that miss each other: one of the two marks is wrong
    for k, why in _disagreeing_pairs(net, mk, use, th_fin).items():
        screened[k] = why
        use[k] = False
    if progress:
        progress("approximation", 0.9)

    # -- frame ------------------------------------------------------------------------------
    from . import frame as fr

    if in_object_frame:
        net.X0 += offset
        net.xyz += offset
        s, Rf, t = 1.0, np.eye(3), np.zeros(3)
        got = fr.from_control(P, net.xyz, net.known)
        if got is not None:
            s, Rf, t, sentence, rms = got
            res.datum = sentence + "; start: photos oriented from the control"
        else:
            res.datum = "object frame of the control (photos oriented from the control)"
    else:
        got = fr.from_control(P, net.xyz, net.known)
        if got is not None:
            s, Rf, t, sentence, rms = got
            res.datum = sentence
        else:
            if len(P.control):
                warnings.append(f"the control ({len(P.control)} points) does not fix the frame: fewer than "
                                "seven controlled coordinates are positioned (e.g. three full points, or two "
                                "planimetric and three height points); the frame below is used instead")
            uf = fr.from_user_frame(P, net.xyz, net.known)
            i, j, _ = datum
            base = float(np.linalg.norm(net.X0[j] - net.X0[i])) or 1.0
            if uf is not None:
                Rf, o, s, sentence = uf
                if Rf is None or o is None:  # what the user frame leaves open comes from the arbitrary frame
                    Ra, oa, _ = fr.arbitrary_frame(net.xyz, net.known, net.R[i], net.X0, net.oriented,
                                                   P.photos[i].id, P.photos[j].id, 1.0)
                    if Rf is None:
                        Rf = Ra
                        sentence += (f"; axes arbitrary (those of photo {P.photos[i].id}, or Z normal to the "
                                     "plane of a planar object)")
                    if o is None:
                        o = oa
                        sentence += "; origin at the centroid of the points"
                if s is None:
                    s = 1.0 / base
                    sentence += f"; scale: distance of photos {P.photos[i].id}-{P.photos[j].id} = 1 unit"
                t = -s * Rf @ o
                res.datum = sentence
            else:
                Rf, o, sentence = fr.arbitrary_frame(net.xyz, net.known, net.R[i], net.X0, net.oriented,
                                                     P.photos[i].id, P.photos[j].id, 1.0)
                s_bar, nb = fr.scale_from_bars(P, net.xyz, net.known)
                if s_bar is not None:
                    s = s_bar
                    sentence = sentence.split("; scale:")[0].rsplit(", scale:", 1)[0] + f", scale by {nb} scale bar(s)"
                else:
                    s = 1.0 / base
                t = -s * Rf @ o
                res.datum = sentence
    net.xyz = s * net.xyz @ Rf.T + t
    net.X0 = s * net.X0 @ Rf.T + t
    net.R = net.R @ Rf.T

    # -- DLT for photos left over that see enough control ------------------------------------
    if len(P.control) and not net.oriented.all():
        _dlt_fallback(net, mk, use, th_fin, warnings)

    # -- result ---------------------------------------------------------------------------------
    res.camera_params = mk.params.copy()
    res.R[net.oriented] = net.R[net.oriented]
    res.X0[net.oriented] = net.X0[net.oriented]
    res.photo_ok = net.oriented.copy()
    res.point_ok = net.known.copy()
    res.xyz[net.known] = net.xyz[net.known]
    res.method = list(net.method)
    used = use & net.oriented[mk.photo] & net.known[mk.point]
    res.used_marks = used
    resid = np.full((len(mk.photo), 2), np.nan)
    for k, cam in enumerate(P.cameras):
        sel = np.flatnonzero(used & (mk.cam == k))
        for i in np.unique(mk.photo[sel]):
            s_i = sel[mk.photo[sel] == i]
            px = cm.project_to_pixel(cam, net.R[i], net.X0[i], net.xyz[mk.point[s_i]], res.camera_params[k])
            resid[s_i] = mk.xy[s_i] - px
    res.residuals_px = resid
    rr = resid[used]
    res.rms_px = float(np.sqrt(np.mean(rr ** 2))) if len(rr) else float("nan")
    res.screened = [{"photo": P.photos[mk.photo[k]].id if 0 <= mk.photo[k] < m else str(mk.photo[k]),
                     "point": P.point_ids[mk.point[k]] if 0 <= mk.point[k] < n else str(mk.point[k]),
                     "mark": int(k), "reason": why} for k, why in sorted(screened.items())]
    _fill_reasons(res, net, mk, use, screened, C, "")
    res.warnings = warnings
    n_ok = int(net.oriented.sum())
    res.converged = n_ok >= 2 or (n_ok >= 1 and len(P.control) > 0)
    res.message = (f"approximation: {n_ok} of {m} photos oriented, {int(net.known.sum())} of {n} points "
                   f"positioned, {len(res.screened)} marks screened out")
    res.timing = {"approximation": time.perf_counter() - t_start}
    if progress:
        progress("approximation", 1.0)
    return res


def _disagreeing_pairs(net, mk, use, th):
    """Marks of unpositioned points seen on exactly two oriented photos whose
    rays miss each other by more than the threshold: {mark: reason}."""
    sel = use & net.oriented[mk.photo] & ~net.known[mk.point]
    nray = np.bincount(mk.point[sel], minlength=mk.P.n_points)
    sel &= nray[mk.point] == 2
    idx = np.flatnonzero(sel)
    if len(idx) == 0:
        return {}
    idx = idx[np.argsort(mk.point[idx], kind="stable")]  # the two marks of a point side by side
    u = rays(net.R[mk.photo[idx]], mk.d[idx])
    xyz, nr, ang = intersect(mk.point[idx], net.X0[mk.photo[idx]], u, mk.P.n_points)
    tmp = _Net.__new__(_Net)
    tmp.R, tmp.X0, tmp.xyz = net.R, net.X0, xyz
    r, front = _residuals_red(tmp, mk, idx)
    e = np.linalg.norm(r, axis=1) / th[idx]
    e = np.where(front & np.isfinite(e), e, np.inf)
    a, b = idx[0::2], idx[1::2]
    ea, eb = e[0::2], e[1::2]
    pt = mk.point[a]
    wide = ang[pt] >= np.radians(MIN_ANGLE_DEG)
    bad = wide & (np.maximum(ea, eb) > 1.0)
    out = {}
    for ka, kb, j, x in zip(a[bad], b[bad], pt[bad], np.maximum(ea, eb)[bad]):
        miss = x * th[ka] / mk.px_to_red[ka] * 2
        for k, other in ((ka, kb), (kb, ka)):
            out[int(k)] = (f"point {mk.P.point_ids[j]} is seen on two photos whose rays miss each other "
                           f"(about {miss:.0f} px): this mark or the one on photo "
                           f"{mk.P.photos[mk.photo[other]].id} is wrong")
    return out


def _rms(net, mk, use):
    live = np.flatnonzero(use & net.oriented[mk.photo] & net.known[mk.point])
    if len(live) == 0:
        return np.inf
    r, _ = _residuals_red(net, mk, live)
    e = np.linalg.norm(r, axis=1) / mk.px_to_red[live]
    return float(np.median(e)) * (1 + 1.0 / max(1, net.oriented.sum()))


def _inliers(net, mk, use, th):
    r, front = _residuals_red(net, mk, np.arange(len(mk.photo)))
    e = np.linalg.norm(r, axis=1)
    with np.errstate(invalid="ignore"):
        return front & (e < th) & net.oriented[mk.photo] & net.known[mk.point]


def _final_threshold(net, mk, use, th_grow):
    """Screening threshold per mark: 6 robust standard deviations of the
    residuals of its photo (at least 3 px, at most the growth threshold)."""
    live = use & net.oriented[mk.photo] & net.known[mk.point]
    r, front = _residuals_red(net, mk, np.arange(len(mk.photo)))
    e_px = np.linalg.norm(r, axis=1) / np.where(mk.px_to_red > 0, mk.px_to_red, 1)
    m = mk.P.n_photos
    med = np.zeros(m)
    for i in np.unique(mk.photo[live]):
        ei = e_px[mk.on(i, live)]
        med[i] = np.median(ei) if len(ei) else 0
    glob = np.median(e_px[live]) if live.any() else 0
    # rms-like scale of a 2-D residual from its median norm (Rayleigh: median = 1.177 sigma)
    sig = np.maximum(med, glob) / 1.177
    # a camera whose distortion is to be estimated but given as 0 leaves its
    # distortion in the residuals: screen only what lies far beyond that
    floor = mk.floor_px
    sig_mark = np.maximum(6 * sig[np.clip(mk.photo, 0, m - 1)], floor)
    sigma_px = np.asarray(mk.P.marks.sigma_px, float)
    sigma_px = np.where(np.isfinite(sigma_px), sigma_px, 0)
    sig_mark = np.maximum(sig_mark, 6 * sigma_px)
    return np.minimum(sig_mark * mk.px_to_red, th_grow)


def _control_start(net, mk, use, th, warnings):
    """Orient photos that see >= 6 full control points in the object frame.
    Returns the offset (centroid of the control) when two or more were oriented, else None."""
    P = mk.P
    Cn = P.control
    if len(Cn) == 0:
        return None
    full = np.all(np.isfinite(Cn.xyz), 1)
    if full.sum() < 4:
        return None
    cxyz = np.full((P.n_points, 3), np.nan)
    cxyz[Cn.point[full]] = Cn.xyz[full]
    offset = np.nanmean(Cn.xyz[full], 0)
    has = np.all(np.isfinite(cxyz), 1)
    sel_all = use & has[mk.point]
    cnt = np.bincount(mk.photo[sel_all], minlength=P.n_photos)
    cand = np.flatnonzero(cnt >= 6)
    if len(cand) < 2:
        return None
    oriented = []
    dist = {}  # camera -> distortion first values of its photos (Okamoto)
    for i in cand:
        sel = mk.on(i, sel_all)
        X = cxyz[mk.point[sel]] - offset
        how, R, X0, par = _orient_from_control(X, mk, sel, float(np.median(th[sel])), P.photos[i].id)
        if R is None:
            continue
        net.R[i], net.X0[i] = R, X0
        net.method[i] = how
        oriented.append(int(i))
        if par is not None:
            dist.setdefault(int(mk.cam[sel[0]]), []).append(par)
    if len(oriented) < 2:
        for i in oriented:
            net.method[i] = ""
        return None
    net.oriented[oriented] = True
    if dist:  # the camera's first distortion values: the median over its photos
        params = mk.params.copy()
        for k, pars in dist.items():
            params[k, 3:8] = np.median(np.array(pars)[:, 3:8], axis=0)
        mk.set_params(params)
    return offset


def _orient_from_control(X, mk, sel, th, photo_id):
    """(method, R, X0) of one photo from control points (centred coordinates),
    by the exact DLT when solver.dlt exists and the points are not coplanar,
    checked against (and else replaced by) the robust resection."""
    r = resect(X, mk.d[sel], th=th, min_points=4)
    cand = []
    if r.ok:
        cand.append((r.rms, "resection from control points (P3P RANSAC + refinement)", r.R, r.X0, r.inliers))
    try:
        from ..estimators import dlt
    except ImportError:
        dlt = None
    if dlt is not None:
        ideal = mk.ideal[sel]
        c = mk.params[mk.cam[sel[0]], 0]
        inl = r.inliers if r.ok and r.inliers.sum() >= 6 else np.ones(len(sel), bool)
        try:
            if dlt.flatness(X[inl]) > dlt.WEAK_FLATNESS:
                o = dlt.exact_dlt(X[inl], ideal[inl], kind="interior", interior=(c, 0.0, 0.0), photo=photo_id)
                how = "dlt (Bopp & Krauss, exact, 5 constraints: known interior orientation)"
            else:
                o = dlt.orient_planar(X[inl], ideal[inl], interior=(c, 0.0, 0.0), photo=photo_id)
                how = "dlt (plane homography, known interior orientation)"
            Rd, X0d = np.asarray(o["R"], float), np.asarray(o["X0"], float)
            from ..estimators.resection import reprojection
            rr, front = reprojection(Rd, X0d, X, mk.d[sel])
            en = np.linalg.norm(rr, axis=1)
            ok = front & (en < th)
            if ok.sum() >= max(6, 0.5 * len(sel)):
                cand.append((float(np.sqrt(np.mean(en[ok] ** 2))) * 0.999, how, Rd, X0d, ok))
        except (dlt.DLTError, ValueError, np.linalg.LinAlgError, KeyError):
            pass
    if not cand:
        return None, None, None, None
    # the DLT is preferred unless the resection fits clearly better
    cand.sort(key=lambda c_: c_[0])
    dl = [c_ for c_ in cand if c_[1].startswith("dlt")]
    pick = dl[0] if dl and dl[0][0] <= 1.5 * cand[0][0] else cand[0]
    if dlt is not None:
        oka = _okamoto(dlt, X, mk, sel, pick, photo_id)
        if oka is not None:
            return oka
    return pick[1], pick[2], pick[3], None


#: control points (full, not coplanar) a photo needs for Okamoto's DLT with distortion
MIN_OKAMOTO = 8


def _okamoto(dlt, X, mk, sel, pick, photo_id):
    """Okamoto's DLT with the distortion terms the camera estimates, for a
    photo that sees >= MIN_OKAMOTO non-coplanar control points, while the
    camera's distortion is still unknown (all 0) and c, x0, y0 are the given
    ones (Bopp & Krauss's five constraints).  Returns (method, R, X0,
    params) when it fits the agreeing marks clearly better than the pose
    ``pick`` without distortion, else None."""
    k = int(mk.cam[sel[0]])
    cam = mk.P.cameras[k]
    p = mk.params[k]
    names = tuple(nm for nm in dlt.DISTORTION_NAMES if nm in cam.estimate)
    inl = pick[4]
    if not names or np.any(p[3:8]) or inl.sum() < MIN_OKAMOTO:
        return None
    Xi = X[inl]
    if dlt.flatness(Xi) <= dlt.WEAK_FLATNESS:
        return None
    while names and inl.sum() < max(6, -(-(11 + len(names)) // 2)) + 1:
        names = names[:-1]
    if not names:
        return None
    xy_mm = cm.pixel_to_image(mk.xy[sel[inl]], cam)
    try:
        o = dlt.orient_photo(Xi, xy_mm, interior=(p[0], p[1], p[2]), distortion=names, photo=photo_id)
    except (dlt.DLTError, ValueError, np.linalg.LinAlgError):
        return None
    from ..estimators.resection import reprojection
    rr, _ = reprojection(pick[2], pick[3], Xi, mk.d[sel[inl]])
    plain_mm = float(np.sqrt(np.mean(np.sum(rr ** 2, 1) / 2))) * p[0]
    if not np.isfinite(o["rms_mm"]) or o["rms_mm"] >= 0.8 * plain_mm:
        return None
    how = f"dlt (Okamoto, with distortion {' '.join(names)}; Bopp & Krauss, 5 constraints: known interior)"
    params = p.copy()
    for nm in names:
        params[PARAM_INDEX[nm]] = o["params"][PARAM_INDEX[nm]]
    return how, np.asarray(o["R"], float), np.asarray(o["X0"], float), params


def _dlt_fallback(net, mk, use, th, warnings):
    """Photos still unoriented that see >= 6 control points: orient them by the DLT (object frame)."""
    P = mk.P
    Cn = P.control
    full = np.all(np.isfinite(Cn.xyz), 1)
    if full.sum() < 4:
        return
    cxyz = np.full((P.n_points, 3), np.nan)
    cxyz[Cn.point[full]] = Cn.xyz[full]
    has = np.all(np.isfinite(cxyz), 1)
    offset = np.nanmean(Cn.xyz[full], 0)
    for i in np.flatnonzero(~net.oriented):
        sel = mk.on(i, use & has[mk.point])
        if len(sel) < 6:
            continue
        how, R, X0, _ = _orient_from_control(cxyz[mk.point[sel]] - offset, mk, sel, float(np.median(th[sel])),
                                             P.photos[i].id)
        if R is None:
            continue
        net.R[i], net.X0[i] = R, X0 + offset
        net.oriented[i] = True
        net.method[i] = how
        net.fail.pop(int(i), None)


def _fill_reasons(res: Result, net: _Net, mk: _Marks, use, screened, C, general: str):
    P = mk.P
    m, n = P.n_photos, P.n_points
    nm = np.bincount(mk.photo[use], minlength=m) if m else np.zeros(0, int)
    scr = np.array(sorted(screened), int)
    scr_ok = scr[(mk.photo[scr] >= 0) & (mk.photo[scr] < m) & (mk.point[scr] >= 0) & (mk.point[scr] < n)] \
        if len(scr) else scr
    nbad_photo = np.bincount(mk.photo[scr_ok], minlength=m) if m else np.zeros(0, int)
    nbad_point = np.bincount(mk.point[scr_ok], minlength=n) if n else np.zeros(0, int)
    kn_photo = np.bincount(mk.photo[use & net.known[mk.point]], minlength=m) if m else np.zeros(0, int)
    rowmax = np.zeros(m)
    if m:
        Co = C.tocsr().copy()
        Co.setdiag(0)
        Co.eliminate_zeros()
        if Co.nnz:
            rowmax = Co.max(axis=1).toarray().ravel()
    for i in range(m):
        if net.oriented[i]:
            continue
        if nm[i] == 0:
            why = "no usable marks"
            if nbad_photo[i]:
                why += f" ({nbad_photo[i]} marks screened out)"
        elif nm[i] < MIN_RESECT:
            why = f"too few marks: {nm[i]} ({MIN_RESECT} or more needed, 8 to pair with another photo)"
        elif i in net.fail:
            why = net.fail[i][1]
        elif rowmax[i] == 0:
            why = f"none of its {nm[i]} points is seen on another photo"
        elif general and not net.oriented.any():
            why = general
        elif kn_photo[i] < MIN_RESECT:
            why = (f"only {kn_photo[i]} of its {nm[i]} points are positioned from the oriented photos "
                   f"({MIN_RESECT} needed), and no model with an oriented photo could be connected")
        else:
            why = general or "could not be oriented (degenerate geometry)"
        res.unoriented[P.photos[i].id] = why
    rays_all = np.bincount(mk.point[use], minlength=n)
    rays_or = np.bincount(mk.point[use & net.oriented[mk.photo]], minlength=n)
    first_photo = np.full(n, -1)
    uk = np.flatnonzero(use)
    first_photo[mk.point[uk[::-1]]] = mk.photo[uk[::-1]]
    for j in np.flatnonzero(~net.known):
        if rays_all[j] == 0:
            why = "all its marks were screened out" if nbad_point[j] else "not marked on any photo"
        elif rays_all[j] == 1:
            why = f"seen on only one photo ({P.photos[first_photo[j]].id})"
        elif rays_or[j] < 2:
            why = f"seen on {rays_all[j]} photos, but only {rays_or[j]} of them could be oriented"
        elif net.angle[j] < np.radians(MIN_ANGLE_DEG):
            why = f"its rays intersect at {np.degrees(net.angle[j]):.2f} deg (too narrow to position it)"
        else:
            why = "its rays do not agree (wrong marks?)"
        res.unpositioned[P.point_ids[j]] = why
