"""The geometry of referencing: which detected target is which point.

Pure functions over arrays (no project, no solve):

* :func:`match_predictions`: detected targets on one photo against the
  predicted images of known points: a pair is taken only when it is
  unambiguous (each is the other's nearest, the prediction lies within the
  gate and within the target's radius, and the next candidates on both sides
  are at least ``1 / RATIO`` times further away).
* :func:`epipolar_points`: new points from free targets that agree on three or
  more oriented photos: for pairs of photos, targets near each other's
  epipolar planes are intersected, the point is projected into every other
  photo and counted where a free target lies within the tolerance; the
  candidates are taken in the order of their support, each target used once,
  and a target claimed by two different candidates of equal support is left
  free (ambiguous), as is a photo where two targets lie within twice the
  tolerance of the point.
* :func:`point_normals`: the plane of each circular target from the two
  possible normals of its ellipse on every photo (the true one is common to
  all photos, the false ones scatter).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from ..geometry import intersection
from ..project import Camera
from ..sensor import camera as cm

#: the nearest candidate must be this fraction of the distance to the next (both ways)
RATIO = 0.5
#: a new point needs targets on this many photos
MIN_VIEWS = 3
#: smallest angle between two rays that make a new point
MIN_ANGLE_DEG = 2.0
#: each photo is paired with this many others (the nearest with a useful angle) for new points
PARTNERS = 8
#: two disagreeing candidates claiming a target: the weaker is a ghost when it has this many views fewer;
#: else both are dropped
SUPPORT_MARGIN = 2


@dataclass
class View:
    """One oriented photo: its camera, orientation and free targets."""

    camera: Camera
    params: np.ndarray  # (10,) camera parameters
    R: np.ndarray  # (3, 3)
    X0: np.ndarray  # (3,)
    xy_px: np.ndarray  # (n, 2) free targets
    tol_px: float  # how far a target may lie from where a point projects

    def __post_init__(self):
        # the targets freed of distortion, in pixels (ideal mm / pixel size): points are compared
        # with them through the pinhole alone (distortion changes distances by a few per cent only)
        ideal = cm.undistort(cm.pixel_to_image(self.xy_px, self.camera), self.params)
        self.ideal_px = ideal / self.camera.pixel_mm
        self.rays = intersection.rays(self.R, np.column_stack([ideal, np.full(len(ideal), -self.params[cm.C])]))
        self.tree = cKDTree(self.ideal_px) if len(ideal) else None
        # a target with another one within twice the tolerance: which is which cannot be told here
        self.crowded = np.zeros(len(ideal), bool)
        if len(ideal) > 1:
            d, _ = self.tree.query(self.ideal_px, k=2)
            self.crowded = d[:, 1] <= 2 * self.tol_px

    @property
    def focal_px(self) -> float:
        return float(self.params[cm.C] / self.camera.pixel_mm)

    def project(self, xyz: np.ndarray):
        """Ideal image positions (k, 2) in pixels of points, and whether each is in front."""
        uvw = cm.camera_coordinates(self.R, self.X0, xyz)
        front = uvw[:, 2] < 0
        with np.errstate(divide="ignore", invalid="ignore"):
            xy = -self.focal_px * uvw[:, :2] / uvw[:, 2:3]
        return np.where(front[:, None], xy, np.nan), front


def match_predictions(pred_xy: np.ndarray, det_xy: np.ndarray, det_radius: np.ndarray, gate_px) -> tuple:
    """Unambiguous (prediction index, target index) pairs (arrays) on one photo."""
    k, n = len(pred_xy), len(det_xy)
    if k == 0 or n == 0:
        return np.zeros(0, int), np.zeros(0, int)
    dk = min(2, n)
    d, i = cKDTree(det_xy).query(pred_xy, k=dk)
    d, i = d.reshape(k, dk), i.reshape(k, dk)
    d1, i1 = d[:, 0], i[:, 0]
    d2 = d[:, 1] if dk == 2 else np.full(k, np.inf)
    pk = min(2, k)
    e, j = cKDTree(pred_xy).query(det_xy[i1], k=pk)
    e, j = e.reshape(k, pk), j.reshape(k, pk)
    e2 = e[:, 1] if pk == 2 else np.full(k, np.inf)
    ok = ((j[:, 0] == np.arange(k)) & (d1 <= np.broadcast_to(gate_px, (k,))) & (d1 <= det_radius[i1])
          & (d1 <= RATIO * d2) & (d1 <= RATIO * e2))
    return np.flatnonzero(ok), i1[ok]


def _partners(views: list) -> list:
    """Pairs (a, b), a < b, of photos for new points: each photo with its PARTNERS nearest
    (by centre distance) with an angle between the viewing directions of at least 2 * MIN_ANGLE_DEG."""
    m = len(views)
    C = np.array([v.X0 for v in views])
    axis = np.array([v.R[2] for v in views])  # camera +z in the object frame (the camera looks along -z)
    dist = np.linalg.norm(C[:, None] - C[None], axis=2)
    cosang = np.clip(axis @ axis.T, -1, 1)
    useful = np.degrees(np.arccos(cosang)) >= 2 * MIN_ANGLE_DEG
    np.fill_diagonal(useful, False)
    pairs = set()
    for a in range(m):
        cand = np.flatnonzero(useful[a])
        for b in cand[np.argsort(dist[a, cand])][:PARTNERS]:
            pairs.add((min(a, b), max(a, b)))
    return sorted(pairs)


def epipolar_points(views: list) -> tuple:
    """New points from free targets of oriented photos (see the module docstring).

    Returns ``(xyz (q, 3), members (q, m) int)``: every new point and, per view,
    the index of its target (-1 where it has none)."""
    m = len(views)
    if m < MIN_VIEWS:
        return np.zeros((0, 3)), np.zeros((0, m), int)
    cands = []
    for a, b in _partners(views):
        ua, ub = views[a].rays, views[b].rays
        if len(ua) == 0 or len(ub) == 0:
            continue
        base = views[b].X0 - views[a].X0
        nrm = np.cross(base, ua)
        nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-300)
        off = np.abs(nrm @ ub.T) * views[b].focal_px  # px from the epipolar line (small angles)
        off[views[a].crowded] = np.inf
        off[:, views[b].crowded] = np.inf
        ia, ib = np.nonzero(off <= views[b].tol_px)
        if len(ia) == 0:
            continue
        X, ok = _closest_points(views[a].X0, ua[ia], views[b].X0, ub[ib])
        if not ok.any():
            continue
        cands.append(_support(views, X[ok], {a: ia[ok], b: ib[ok]}))
    if not cands:
        return np.zeros((0, 3)), np.zeros((0, m), int)
    members = np.unique(np.concatenate(cands), axis=0)  # the same point from several pairs once
    members = _resolve(members[(members >= 0).sum(1) >= MIN_VIEWS])
    if len(members) == 0:
        return np.zeros((0, 3)), np.zeros((0, m), int)
    xyz, members = _intersect_and_check(views, members)
    return xyz, members


def _closest_points(Ca, ua, Cb, ub):
    """Midpoints of the closest approach of rays (Ca + s ua, Cb + t ub) and a flag
    for pairs in front of both cameras that cut at MIN_ANGLE_DEG or more."""
    w0 = Ca - Cb
    b = np.sum(ua * ub, axis=1)
    d = ua @ w0
    e = ub @ w0
    den = 1.0 - b * b
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (b * e - d) / den
        t = (e - b * d) / den
    X = 0.5 * (Ca + s[:, None] * ua + Cb + t[:, None] * ub)
    ok = (s > 0) & (t > 0) & (den >= np.sin(np.radians(MIN_ANGLE_DEG)) ** 2) & np.isfinite(X).all(1)
    return X, ok


def _support(views, X, fixed: dict) -> np.ndarray:
    """(q, m) the target of each candidate point on every view (-1: none within tolerance)."""
    q, m = len(X), len(views)
    out = np.full((q, m), -1)
    for i, v in enumerate(views):
        if i in fixed:
            out[:, i] = fixed[i]
            continue
        if v.tree is None:
            continue
        xy, front = v.project(X)
        if not front.any():
            continue
        nn = min(2, len(v.xy_px))
        d, k = v.tree.query(xy[front], k=nn)
        d, k = d.reshape(-1, nn), k.reshape(-1, nn)
        second = d[:, 1] if nn == 2 else np.full(len(d), np.inf)
        hit = (d[:, 0] <= v.tol_px) & (second > 2 * v.tol_px)  # a second target as near: cannot tell which
        col = np.full(q, -1)
        col[np.flatnonzero(front)[hit]] = k[hit, 0]
        out[:, i] = col
    return out


def _resolve(members: np.ndarray) -> np.ndarray:
    """Points from candidates, taken in the order of their support: a candidate
    that shares targets with one point taken and agrees with it (the same target
    on every photo where both have one) adds its other targets to it; one that
    disagrees is a ghost when that point has SUPPORT_MARGIN views more, else
    nobody can tell which is right and the point is dropped; a candidate
    touching two points is a ghost."""
    support = (members >= 0).sum(1)
    order = np.argsort(-support, kind="stable")
    m = members.shape[1]
    owner = [dict() for _ in range(m)]  # target -> index of the point that has it
    points, strength, doubtful = [], [], set()
    for c in order:
        row = members[c]
        views = np.flatnonzero(row >= 0)
        hit = {owner[i][row[i]] for i in views if row[i] in owner[i]}
        if not hit:
            points.append(row.copy())
            strength.append(support[c])
            for i in views:
                owner[i][row[i]] = len(points) - 1
            continue
        if len(hit) > 1:
            continue
        p = hit.pop()
        pt = points[p]
        both = views[pt[views] >= 0]
        if np.all(pt[both] == row[both]):
            for i in views[pt[views] < 0]:
                if row[i] not in owner[i]:
                    pt[i] = row[i]
                    owner[i][row[i]] = p
            continue
        if strength[p] - support[c] < SUPPORT_MARGIN:
            doubtful.add(p)
    keep = [p for p in range(len(points)) if p not in doubtful]
    return np.array([points[p] for p in keep], int).reshape(-1, m)


def _intersect_and_check(views, members):
    """Intersect every candidate from all its targets; drop the targets that
    project further than the tolerance from it and candidates left with fewer
    than MIN_VIEWS views."""
    q, m = members.shape
    for _ in range(2):
        pt, ph = np.nonzero(members >= 0)
        if len(pt) == 0:
            return np.zeros((0, 3)), np.zeros((0, m), int)
        C = np.array([views[i].X0 for i in ph])
        u = np.empty((len(pt), 3))
        for i in np.unique(ph):
            sel = ph == i
            u[sel] = views[i].rays[members[pt[sel], i]]
        xyz, _, _ = intersection.intersect(pt, C, u, q)
        for i in range(m):
            rows = np.flatnonzero(members[:, i] >= 0)
            if len(rows) == 0:
                continue
            v = views[i]
            xy, front = v.project(xyz[rows])
            d = np.linalg.norm(xy - v.ideal_px[members[rows, i]], axis=1)
            members[rows[~(front & (d <= v.tol_px))], i] = -1
        good = ((members >= 0).sum(1) >= MIN_VIEWS) & np.isfinite(xyz).all(1)
        members, xyz = members[good], xyz[good]
        q = len(members)
    return xyz, members


def point_normals(point: np.ndarray, normals_obj: np.ndarray, n_points: int) -> np.ndarray:
    """The plane normal (n_points, 3) of every point from the two candidate normals
    (k, 2, 3) (object frame) of each of its k images (nan for points without
    images): the dominant direction of all candidates' outer products picks, on
    every image, the candidate nearer to it; the dominant direction of those is
    the normal."""
    ok = np.isfinite(normals_obj).all((1, 2))
    point, cand = point[ok], normals_obj[ok]

    def dominant(vectors):  # (k, c, 3) -> per point the dominant direction of all their outer products
        outer = np.einsum("kci,kcj->kij", vectors, vectors).reshape(-1, 9)
        S = np.stack([np.bincount(point, outer[:, e], n_points) for e in range(9)], -1).reshape(n_points, 3, 3)
        lam, V = np.linalg.eigh(S)
        out = V[:, :, 2]
        out[lam[:, 2] <= 0] = np.nan
        return out

    first = dominant(cand)
    near = np.argmax(np.abs(np.einsum("kci,ki->kc", cand, np.nan_to_num(first[point]))), axis=1)
    return dominant(cand[np.arange(len(cand)), near][:, None, :])
