"""The state of the growing network: poses of the oriented photos and the
positions of the intersected points, in one frame.

The frame is the *model frame* of the datum pair (its first photo at the
origin with the identity rotation, the base of length 1) when the network
starts from a relative orientation, or the *object frame shifted to the
centroid of the control* when it starts from photos oriented by the control.
The poses follow project.py: ``R`` turns object-frame vectors into the camera
frame, ``X0`` is the projection centre, so point X is seen along
``R (X - X0)``.  Residuals are in reduced units (observations.py).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from .observations import Observations

#: smallest angle of intersection (deg) for a point to count as positioned
MIN_ANGLE_DEG = 1.0
#: damping of the first Levenberg-Marquardt step of the polish
LAMBDA0 = 1e-3


@dataclass
class Network:
    """Poses (m photos), points (n) and the bookkeeping of the growth."""

    R: np.ndarray  # (m, 3, 3)
    X0: np.ndarray  # (m, 3)
    oriented: np.ndarray  # (m,) bool
    xyz: np.ndarray  # (n, 3), nan where not known
    known: np.ndarray  # (n,) bool: positioned (two rays or more, wide enough)
    angle: np.ndarray  # (n,) effective angle of intersection (rad)
    method: list  # per photo: how it was oriented
    #: photo -> (marks of known points at the failed attempt, why it failed)
    fail: dict = field(default_factory=dict)
    #: photo pairs (i, j) whose relative orientation gave no model (not tried again)
    failed_pairs: set = field(default_factory=set)
    #: the polish's last judgement of the interior terms: ((oriented photos, terms), which it estimates)
    interior_judged: Optional[tuple] = None
    polished: int = 0  # photos oriented at the last polish
    lam: float = LAMBDA0  # Levenberg-Marquardt damping of the last polish

    @classmethod
    def empty(cls, m: int, n: int) -> "Network":
        return cls(np.tile(np.eye(3), (m, 1, 1)), np.zeros((m, 3)), np.zeros(m, bool), np.full((n, 3), np.nan),
                   np.zeros(n, bool), np.zeros(n), [""] * m)

    def live(self, obs: Observations, use: np.ndarray) -> np.ndarray:
        """Per mark: usable, on an oriented photo, of a positioned point."""
        return use & self.oriented[obs.photo] & self.known[obs.point]

    def residuals(self, obs: Observations, idx: np.ndarray, xyz: np.ndarray | None = None):
        """Residuals (k, 2) in reduced units, and in-front flags, of marks idx
        (with the points ``xyz`` instead of the network's when given)."""
        return residuals(obs, self.R, self.X0, self.xyz if xyz is None else xyz, idx)


def residuals(obs: Observations, R: np.ndarray, X0: np.ndarray, xyz: np.ndarray, idx: np.ndarray):
    """Measured minus computed reduced image coordinates (k, 2) of marks idx,
    and whether each point lies in front of its photo."""
    ph = obs.photo[idx]  # (rows gathered by np.take: 4x faster than fancy indexing for rows of 3 or 3x3)
    Rk = np.take(R, ph, 0)
    X = np.take(xyz, obs.point[idx], 0) - np.take(X0, ph, 0)
    p = np.einsum("nij,nj->ni", Rk, X)
    with np.errstate(divide="ignore", invalid="ignore"):
        proj = -p[:, :2] / p[:, 2:3]
    return np.take(obs.d, idx, 0)[:, :2] - proj, p[:, 2] < 0
