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
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp


def covisibility(photo: np.ndarray, point: np.ndarray, n_photos: int, n_points: int) -> sp.csr_matrix:
    """Sparse (photos x points) incidence matrix of the marks (1 per mark)."""
    A = sp.csr_matrix((np.ones(len(photo), np.int32), (photo, point)), shape=(n_photos, n_points))
    A.data[:] = 1  # duplicates count once
    return A


def common_counts(A: sp.csr_matrix) -> sp.csr_matrix:
    """Sparse (photos x photos) number of common points (diagonal: points per photo)."""
    return (A @ A.T).tocsr()


def candidate_pairs(C: sp.csr_matrix, min_common: int = 8, limit: int = 12, allowed=None) -> list:
    """The photo pairs (i < j) with most common points, best first."""
    U = sp.triu(C, k=1).tocoo()
    keep = U.data >= min_common
    i, j, n = U.row[keep], U.col[keep], U.data[keep]
    if allowed is not None:
        ok = allowed[i] & allowed[j]
        i, j, n = i[ok], j[ok], n[ok]
    order = np.argsort(-n, kind="stable")[:limit]
    return [(int(i[k]), int(j[k]), int(n[k])) for k in order]


def pair_score(n_inliers: int, angle_rad: float, near_planar: bool = False) -> float:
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
