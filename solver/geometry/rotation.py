"""Rotation matrices and their angles.

``R`` turns object-frame vectors into the camera frame (see project.py).
Angles follow the photogrammetric convention omega-phi-kappa about the object
x, y, z axes: ``R = Rz(kappa) Ry(phi) Rx(omega)`` acting on object vectors,
i.e. ``R = R_kappa R_phi R_omega`` with the passive (frame) rotations below.
The switched order (phi-omega-kappa about y, x, z) of Hattori & Myint is
offered so that a photo looking horizontally (phi near 90 degrees) is not
singular in its reported angles.
"""
from __future__ import annotations

import numpy as np


def rx(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, s], [0, -s, c]])


def ry(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, -s], [0, 1, 0], [s, 0, c]])


def rz(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, s, 0], [-s, c, 0], [0, 0, 1]])


def from_opk(omega, phi, kappa) -> np.ndarray:
    """R = Rz(kappa) Ry(phi) Rx(omega) (frame rotations, radians)."""
    return rz(kappa) @ ry(phi) @ rx(omega)


def to_opk(R: np.ndarray):
    """Inverse of from_opk: (omega, phi, kappa) in radians; singular at phi = +-90 deg.

    The last row of R is (sin phi, -cos phi sin omega, cos phi cos omega) and the
    first column (cos kappa cos phi, -sin kappa cos phi, sin phi)."""
    phi = np.arcsin(np.clip(R[2, 0], -1.0, 1.0))
    omega = np.arctan2(-R[2, 1], R[2, 2])
    kappa = np.arctan2(-R[1, 0], R[0, 0])
    return float(omega), float(phi), float(kappa)


def to_pok(R: np.ndarray):
    """The switched order (phi, omega, kappa) of R = Rz(kappa) Rx(omega) Ry(phi),
    in radians; singular at omega = +-90 deg.

    The last row of R is (cos omega sin phi, -sin omega, cos omega cos phi) and the
    second column (sin kappa cos omega, cos kappa cos omega, -sin omega)."""
    omega = np.arcsin(np.clip(-R[2, 1], -1.0, 1.0))
    phi = np.arctan2(R[2, 0], R[2, 2])
    kappa = np.arctan2(R[0, 1], R[1, 1])
    return float(phi), float(omega), float(kappa)


def angles(R: np.ndarray) -> dict:
    """Reporting angles in degrees, in whichever order is far from its singularity."""
    om, ph, ka = to_opk(R)
    if abs(np.degrees(ph)) < 75:
        return {"order": "omega-phi-kappa", "omega": np.degrees(om), "phi": np.degrees(ph), "kappa": np.degrees(ka)}
    ph, om, ka = to_pok(R)
    return {"order": "phi-omega-kappa", "phi": np.degrees(ph), "omega": np.degrees(om), "kappa": np.degrees(ka)}


# -- small-rotation parametrisation used by the adjustments ----------------------
def skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrices of vectors v (..., 3)."""
    v = np.asarray(v, float)
    z = np.zeros(v.shape[:-1])
    return np.stack([np.stack([z, -v[..., 2], v[..., 1]], -1),
                     np.stack([v[..., 2], z, -v[..., 0]], -1),
                     np.stack([-v[..., 1], v[..., 0], z], -1)], -2)


def exp_so3(w: np.ndarray) -> np.ndarray:
    """Rodrigues: rotation matrices exp([w]x) for rotation vectors w (..., 3)."""
    w = np.asarray(w, float)
    th = np.linalg.norm(w, axis=-1)[..., None, None]
    K = skew(w)
    small = th < 1e-12
    ths = np.where(small, 1.0, th)
    a = np.where(small, 1.0, np.sin(ths) / ths)
    b = np.where(small, 0.5, (1 - np.cos(ths)) / ths ** 2)
    return np.eye(3) + a * K + b * (K @ K)


def log_so3(R: np.ndarray) -> np.ndarray:
    """Inverse of exp_so3 for one rotation matrix: its rotation vector (3,),
    of length the angle of rotation in radians (below pi)."""
    c = np.clip((np.trace(R) - 1) / 2, -1, 1)
    th = np.arccos(c)
    if th < 1e-12:
        return np.zeros(3)
    return th / (2 * np.sin(th)) * np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])


def orthonormalise(R: np.ndarray) -> np.ndarray:
    """Nearest rotation matrix (SVD), for each of (..., 3, 3)."""
    U, _, Vt = np.linalg.svd(np.asarray(R, float))
    d = np.sign(np.linalg.det(U @ Vt))
    U[..., :, 2] *= d[..., None]
    return U @ Vt
