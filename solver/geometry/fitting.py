"""Least-squares fits of simple surfaces through object points: a plane, a
cylinder, and the rectangle of three corners (facades, boxes).

Every fit minimises the sum of squared orthogonal distances of the points from
the surface, and returns with its parameters:

* the signed residual of every point (its orthogonal distance, in object units,
  positive on the side the normal points to / outside the cylinder),
* ``sigma``: the standard deviation of a point's distance from the surface,
  ``sqrt(sum r^2 / (n - u))`` with u the surface's parameters (3 for a plane,
  5 for a cylinder): how flat / round the points are,
* the worst point (largest |residual|),
* the standard deviations of the parameters from that sigma (the points taken
  as equally precise and uncorrelated along the normal): the plane's offset at
  the centroid and its two tilts, the cylinder's radius and axis.

Frames and units: the object frame of solver/project.py; angles in radians.
Everything is plain numpy on (n, 3) arrays.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: parameters of a plane (offset and two tilts) and of a cylinder (radius, 2 axis
#: position, 2 axis direction): what the residuals' degrees of freedom lose
PLANE_PARAMETERS = 3
CYLINDER_PARAMETERS = 5
#: points spread along their second direction less than this times the first: collinear
COLLINEAR_RTOL = 1e-9
#: the cylinder's least squares stops when the cost changes less than this (relative)
CYLINDER_FTOL = 1e-14
#: evaluations per guessed axis at most (a good guess converges in a few; a wrong one wanders)
CYLINDER_MAX_NFEV = 100


class FitError(ValueError):
    """The points cannot determine the surface (too few, collinear, ...)."""


@dataclass
class PlaneFit:
    """The plane ``normal . x = offset`` (unit normal) through ``centroid``."""

    normal: np.ndarray  # (3,) unit normal (sign: see fit_plane)
    offset: float  # normal . x on the plane
    centroid: np.ndarray  # (3,) the points' mean (lies on the plane)
    residuals: np.ndarray  # (n,) signed distances of the points
    sigma: float  # std of a point's distance (nan for 3 points: no redundancy)
    worst: int  # index of the point with the largest |residual|
    offset_std: float  # std of the plane's position along the normal at the centroid
    tilt_std: np.ndarray  # (2,) std of the normal's tilts (radians) about the plane's axes
    axes: np.ndarray  # (2, 3) the in-plane directions of largest and smallest spread

    def distance(self, xyz) -> np.ndarray:
        """Signed distances of points (n, 3) (or one point (3,)) from the plane."""
        return np.asarray(xyz, float) @ self.normal - self.offset

    def project(self, xyz) -> np.ndarray:
        """The points moved onto the plane along its normal."""
        x = np.asarray(xyz, float)
        return x - np.multiply.outer(self.distance(x), self.normal)


@dataclass
class CylinderFit:
    """The cylinder of radius ``radius`` about the line ``point + t axis``."""

    point: np.ndarray  # (3,) on the axis, nearest to the points' centroid
    axis: np.ndarray  # (3,) unit direction
    radius: float
    residuals: np.ndarray  # (n,) distance from the axis minus the radius
    sigma: float
    worst: int
    radius_std: float
    axis_std: float  # std of the axis direction (radians, the larger of its two tilts)
    length: tuple  # (t_min, t_max): the points' extent along the axis from ``point``


def _spread(xyz: np.ndarray):
    c = xyz.mean(axis=0)
    d = xyz - c
    _, s, Vt = np.linalg.svd(d, full_matrices=False)
    return c, d, s, Vt


def fit_plane(xyz, *, up=None) -> PlaneFit:
    """The least-squares plane (orthogonal distances) through three or more points.

    The normal is the direction of least spread; its sign is chosen so that it
    points along ``up`` (a vector; default: the positive object axis closest to
    the normal), or, with ``up="winding"``, so that the points (the corners of a
    face, in order) run counter-clockwise seen from the normal's side.  Raises FitError for
    fewer than three points or collinear points."""
    x = np.asarray(xyz, float).reshape(-1, 3)
    n = len(x)
    if n < 3:
        raise FitError(f"a plane needs at least 3 points ({n} given)")
    c, d, s, Vt = _spread(x)
    if s[1] <= COLLINEAR_RTOL * max(s[0], 1e-300):
        raise FitError("the points are (nearly) on one line: no plane through them")
    normal = Vt[2].copy()
    if isinstance(up, str) and up == "winding":  # Newell's normal of the loop of points
        ref = np.sum(np.cross(x - c, np.roll(x, -1, axis=0) - c), axis=0)
    elif up is not None:
        ref = np.asarray(up, float)
    else:  # along the object axis the normal is closest to
        ref = np.eye(3)[int(np.argmax(np.abs(normal)))]
    if float(normal @ ref) < 0:
        normal = -normal
    r = d @ normal
    dof = n - PLANE_PARAMETERS
    sigma = float(np.sqrt(np.sum(r * r) / dof)) if dof > 0 else float("nan")
    # parameters (offset at the centroid, tilts about the two in-plane axes): the model
    # r_i = dz + a u_i + b v_i with (u, v) the in-plane coordinates; their normal matrix
    # is diagonal about the centroid, diag(n, sum u^2, sum v^2) = diag(n, s0^2, s1^2)
    offset_std = sigma / np.sqrt(n)
    tilt_std = sigma / np.maximum(s[:2], 1e-300)
    return PlaneFit(normal, float(normal @ c), c, r, sigma, int(np.argmax(np.abs(r))), float(offset_std),
                    tilt_std, Vt[:2].copy())


def _perp_basis(a: np.ndarray) -> np.ndarray:
    """(2, 3): two unit vectors perpendicular to the unit vector a and to each other."""
    t = np.eye(3)[int(np.argmin(np.abs(a)))]
    e1 = np.cross(a, t)
    e1 /= np.linalg.norm(e1)
    return np.stack([e1, np.cross(a, e1)])


def _circle_2d(uv: np.ndarray):
    """Kasa's algebraic circle fit: centre (2,), radius."""
    A = np.column_stack([2 * uv, np.ones(len(uv))])
    b = np.sum(uv * uv, axis=1)
    sol, *_ = np.linalg.lstsq(A, b, rcond=None)
    cen = sol[:2]
    r2 = sol[2] + cen @ cen
    return cen, float(np.sqrt(max(r2, 0.0)))


def _cylinder_frame(z, q0, E, a0, r0):
    """The cylinder of the minimal parameters z = (shift of the axis across itself (2),
    tilt of the axis (2), change of radius) about a reference (q0, a0, r0), E (2, 3)
    spanning the plane across a0: (point, unit axis, radius)."""
    q = q0 + z[0] * E[0] + z[1] * E[1]
    a = a0 + z[2] * E[0] + z[3] * E[1]
    return q, a / np.linalg.norm(a), r0 + z[4]


def _cylinder_residuals(z, x, q0, E, a0, r0):
    """Distances of the points x from the axis minus the radius."""
    q, a, r = _cylinder_frame(z, q0, E, a0, r0)
    d = x - q
    return np.linalg.norm(d - np.outer(d @ a, a), axis=1) - r


def _cylinder_jacobian(z, x, q0, E, a0, r0):
    """The analytic Jacobian (n, 5) of :func:`_cylinder_residuals`."""
    q, a, r = _cylinder_frame(z, q0, E, a0, r0)
    d = x - q
    t = d @ a
    perp = d - np.outer(t, a)
    u = perp / np.maximum(np.linalg.norm(perp, axis=1), 1e-300)[:, None]  # unit radial directions
    na = np.linalg.norm(a0 + z[2] * E[0] + z[3] * E[1])
    g = -(t[:, None] * u) @ ((np.eye(3) - np.outer(a, a)) / na)  # d rho / d (unnormalised axis)
    return np.column_stack([-u @ E[0], -u @ E[1], g @ E[0], g @ E[1], -np.ones(len(x))])


def fit_cylinder(xyz, *, axis=None) -> CylinderFit:
    """The least-squares cylinder (orthogonal distances) through five or more points.

    ``axis``: a first guess of the axis direction (default: each of the points'
    principal directions is tried, the best fit kept).  Levenberg-Marquardt
    (scipy's least_squares, analytic Jacobian) on a minimal parametrisation:
    the axis shifted across itself, tilted, and the radius."""
    from scipy.optimize import least_squares  # (here: the add-on loads this module at start)

    x = np.asarray(xyz, float).reshape(-1, 3)
    n = len(x)
    if n < CYLINDER_PARAMETERS:
        raise FitError(f"a cylinder needs at least {CYLINDER_PARAMETERS} points ({n} given)")
    c, _, s, Vt = _spread(x)
    if s[1] <= COLLINEAR_RTOL * max(s[0], 1e-300):
        raise FitError("the points are (nearly) on one line: no cylinder through them")
    guesses = [np.asarray(axis, float) / np.linalg.norm(axis)] if axis is not None else list(Vt)
    best = None
    for a0 in guesses:
        E = _perp_basis(a0)
        cen, r0 = _circle_2d((x - c) @ E.T)  # the circle across the guessed axis
        ref = (c + cen @ E, E, a0, max(r0, 1e-9))
        fit = least_squares(_cylinder_residuals, np.zeros(5), jac=_cylinder_jacobian, args=(x, *ref),
                            method="lm", ftol=CYLINDER_FTOL, xtol=CYLINDER_FTOL, max_nfev=CYLINDER_MAX_NFEV)
        if best is None or fit.cost < best[0].cost:
            best = (fit, ref)
    fit, ref = best
    q, a, r = _cylinder_frame(fit.x, *ref)
    # the same cylinder about its own axis: residuals, and the Jacobian of the standard deviations
    q0 = q + ((c - q) @ a) * a  # the axis point nearest the centroid
    args = (x, q0, _perp_basis(a), a, r)
    res = _cylinder_residuals(np.zeros(5), *args)
    J = _cylinder_jacobian(np.zeros(5), *args)
    if r < 0:
        r, res = -r, -res  # (the same cylinder)
    dof = n - CYLINDER_PARAMETERS
    sigma = float(np.sqrt(np.sum(res * res) / dof)) if dof > 0 else float("nan")
    try:
        sd = sigma * np.sqrt(np.maximum(np.diag(np.linalg.inv(J.T @ J)), 0.0))
    except np.linalg.LinAlgError:
        sd = np.full(5, np.nan)
    t = (x - q0) @ a
    return CylinderFit(q0, a, float(r), res, sigma, int(np.argmax(np.abs(res))), float(sd[4]),
                       float(max(sd[2], sd[3])), (float(t.min()), float(t.max())))


def rectangle_from_corners(a, b, c) -> np.ndarray:
    """The rectangle (4, 3) with the corners a, b and the side through c: a and b
    span one side, c lies on the opposite side (any point of it: its component
    along a-b is dropped, so the rectangle is exactly right-angled), in the order
    a, b, c', d' (a closed loop).  Raises FitError when c lies on the line a-b."""
    a, b, c = (np.asarray(v, float).reshape(3) for v in (a, b, c))
    e = b - a
    L = float(np.linalg.norm(e))
    if L == 0:
        raise FitError("the first two corners coincide")
    e /= L
    w = (c - b) - ((c - b) @ e) * e
    if np.linalg.norm(w) <= COLLINEAR_RTOL * L:
        raise FitError("the third corner lies on the line of the first two")
    return np.stack([a, b, b + w, a + w])
