"""Independent models of photo pairs and their connection into one global
model (Hattori & Myint, "Model connection in the global model coordinate
system").

* Which pair makes the datum model, and in which order the others follow, is
  read from the network itself: the sparse co-visibility matrix (photos x
  points) gives the number of common points of every pair without forming all
  pairs; the candidates with most common points are oriented and judged by
  the angle at which their rays intersect (a long base) and how many points
  agree.
* A model (i, j) whose photo i is already in the global model is connected by
  the rotation of photo i and a scale from the points it shares with the
  global model: ``X = X0_i + s Rm p`` with ``Rm = R_i^T M^T`` (model -> object)
  for its model points p; then ``R_j = N^T M R_i`` and ``X0_j = X0_i + s Rm B``.
  :func:`connect_by_models` does this for the photos the resection could not
  orient, in the network's frame (state.py).

Model frame of a pair (estimators.coplanarity): photo 1 at the origin, the
base ``B = (+-1, 0, 0)``; image vectors in reduced units (observations.py).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from ..estimators.coplanarity import model_points, relative_orientation
from ..estimators.resection import refine
from .observations import Observations
from .screening import adaptive_threshold
from .state import Network
from .triangulation import triangulate

#: common points a pair needs for a relative orientation
MIN_PAIR = 8
#: most points used in one relative orientation
MAX_PAIR_POINTS = 300
#: oriented partners (most common points first) tried for one photo by model connection
MAX_PARTNERS = 3
#: marks of positioned points for the check of a connected photo by resection
MIN_CHECK = 3
#: share of a pair's common points that must agree with its relative orientation (random
#: marks fit the eight of a minimal pair, never the majority of many), and of a connected
#: photo's marks of positioned points that must agree with its pose
PAIR_MAJORITY = 0.5


def covisibility(photo: np.ndarray, point: np.ndarray, n_photos: int, n_points: int) -> sp.csr_matrix:
    """Sparse (photos x points) incidence matrix of the marks (1 per mark)."""
    A = sp.csr_matrix((np.ones(len(photo), np.int32), (photo, point)), shape=(n_photos, n_points))
    A.data[:] = 1  # duplicates count once
    return A


def common_counts(A: sp.csr_matrix) -> sp.csr_matrix:
    """Sparse (photos x photos) number of common points (diagonal: points per photo)."""
    return (A @ A.T).tocsr()


def candidate_pairs(C: sp.csr_matrix, min_common: int = MIN_PAIR, limit: int = 12, allowed=None) -> list:
    """The photo pairs (i < j) with most common points, best first."""
    U = sp.triu(C, k=1).tocoo()
    keep = U.data >= min_common
    i, j, n = U.row[keep], U.col[keep], U.data[keep]
    if allowed is not None:
        ok = allowed[i] & allowed[j]
        i, j, n = i[ok], j[ok], n[ok]
    order = np.argsort(-n, kind="stable")[:limit]
    return [(int(i[k]), int(j[k]), int(n[k])) for k in order]


def pair_score(n_inliers: int, angle_rad: float) -> float:
    """How good a datum model is: many agreeing points and a wide intersection
    (the gain levels off beyond 20 degrees; 90 degrees and beyond get worse
    again as the photos see the points at grazing angles)."""
    a = np.degrees(angle_rad)
    g = min(a, 20.0) / 20.0
    if a > 60:
        g *= max(0.3, 1 - (a - 60) / 60)
    return float(n_inliers * g)


@dataclass
class Connection:
    R: np.ndarray
    X0: np.ndarray
    scale: float
    n_common: int


def connect_model(R_i, X0_i, M, N, B, model_pts, global_pts) -> Connection:
    """Connect the independent model (photo i oriented, photo j new) to the
    global model by the points both know (at least one).

    model_pts, global_pts: (k, 3) the same points in the model and the global frame."""
    Rm = R_i.T @ M.T  # model -> object
    p = np.asarray(model_pts, float) @ Rm.T
    q = np.asarray(global_pts, float) - X0_i
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.sum(q * p, 1) / np.sum(p * p, 1)
    ratio = ratio[np.isfinite(ratio) & (ratio > 0)]
    if len(ratio) == 0:
        return Connection(np.eye(3), np.zeros(3), np.nan, 0)
    s = float(np.median(ratio))
    R_j = N.T @ M @ R_i
    X0_j = X0_i + s * Rm @ B
    return Connection(R_j, X0_j, s, len(ratio))


def agrees(rep, n_common: int, th: float, px_per_red: float) -> bool:
    """Whether the best relative orientation of a pair fits: MIN_PAIR agreeing
    points, the majority of its n_common common points, and the robust rms of
    its coplanarity residuals within the threshold th (reduced units; random
    marks give the eight points of a minimal pair, never many within it).
    Else says why in ``rep.message`` (px_per_red: pixels per reduced unit)."""
    sol = rep.solutions[0]
    k = int(sol.inliers.sum())
    if k >= MIN_PAIR and k >= PAIR_MAJORITY * n_common and sol.rms <= th:
        return True
    if not rep.message:
        if sol.rms > th:
            rep.message = (f"their {n_common} common points leave coplanarity residuals of "
                           f"{sol.rms * px_per_red:.0f} px (robust rms; at most {th * px_per_red:.0f} px): "
                           f"wrong marks or point ids?")
        else:
            rep.message = (f"only {k} of their {n_common} common points agree with any relative orientation "
                           f"({max(MIN_PAIR, int(np.ceil(PAIR_MAJORITY * n_common)))} needed: wrong marks?)")
    return False


def pair_vectors(obs: Observations, use: np.ndarray, i: int, j: int, limit: int = MAX_PAIR_POINTS):
    """The common points of photos i and j and their marks on each:
    (points, marks on i, marks on j) at most ``limit`` of them (a repeatable
    random choice), then the same for all common points."""
    a = obs.on(i, use)
    b = obs.on(j, use)
    pa, ia = np.unique(obs.point[a], return_index=True)
    pb, ib = np.unique(obs.point[b], return_index=True)
    common, ca, cb = np.intersect1d(pa, pb, return_indices=True)
    ma, mb = a[ia[ca]], b[ib[cb]]
    if len(common) > limit:
        g = np.random.default_rng(len(common))
        s = np.sort(g.choice(len(common), limit, replace=False))
        return common[s], ma[s], mb[s], common, ma, mb
    return common, ma, mb, common, ma, mb


def connect_by_models(net: Network, obs: Observations, use: np.ndarray, th_red: np.ndarray,
                      C: sp.csr_matrix) -> list:
    """Photos left over: connect the independent model with the oriented
    partner of most common points (needs one known point for the scale),
    then check the pose by a resection from its positioned points.  Returns
    the photos added."""
    added = []
    Cc = C.tocsr()
    # the pose of a connected photo is checked as a resection is (growth.resect_photos): at the
    # threshold that follows the network's residuals, not the generous one of the models (a
    # photo with x and y swapped, which no resection accepts, fitted a mirrored model within it)
    th_check = adaptive_threshold(net, obs, use, th_red)
    for j in np.flatnonzero(~net.oriented):
        row = Cc.getrow(j)
        partners = row.indices[(row.data >= MIN_PAIR) & net.oriented[row.indices] & (row.indices != j)]
        if len(partners) == 0:
            continue
        counts = np.array([Cc[j, p] for p in partners])
        for i in partners[np.argsort(-counts)][:MAX_PARTNERS]:
            if (int(i), int(j)) in net.failed_pairs:
                continue
            common, ma, mb, call, maa, mba = pair_vectors(obs, use, int(i), int(j))
            if len(common) < MIN_PAIR:
                continue
            th = float(np.median(th_red[ma]))
            rep = relative_orientation(obs.d[ma], obs.d[mb], th_dy=th)
            if not rep.solutions or rep.short_base or not agrees(rep, len(common), th, 1 / obs.px_to_red[ma[0]]):
                net.failed_pairs.add((int(i), int(j)))
                continue
            sol = rep.solutions[0]
            kn = net.known[call]
            if kn.sum() < 1:
                continue
            mp = model_points(sol.M, sol.N, sol.B, obs.d[maa[kn]], obs.d[mba[kn]])
            con = connect_model(net.R[i], net.X0[i], sol.M, sol.N, sol.B, mp, net.xyz[call[kn]])
            if not np.isfinite(con.scale):
                continue
            # verify on the known points of j
            sel = obs.on(j, use & net.known[obs.point])
            if len(sel) < MIN_CHECK:  # (a scale from one or two points, unchecked: one wrong mark sets it)
                continue
            tc = float(np.median(th_check[sel]))
            R0, X00, r, wt = refine(con.R, con.X0, net.xyz[obs.point[sel]], obs.d[sel], th=tc)
            # (the Huber weights are not zero within CUT_THRESHOLDS thresholds: the marks that
            # agree are those within the threshold)
            if np.count_nonzero((wt > 0) & (np.linalg.norm(r, axis=1) <= tc)) < PAIR_MAJORITY * len(sel):
                continue
            net.R[j], net.X0[j] = R0, X00
            net.oriented[j] = True
            net.method[j] = (f"model connection: relative orientation with photo {obs.P.photos[i].id} "
                             f"(coplanarity), scale from {con.n_common} common point(s)")
            net.fail.pop(int(j), None)
            added.append(int(j))
            pts = np.unique(obs.point[obs.on(j, use)])
            triangulate(net, obs, use, th_red, points=pts)
            break
    return added
