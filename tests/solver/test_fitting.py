"""Least-squares plane and cylinder fits and the rectangle of three corners
(solver/geometry/fitting.py) against known surfaces, and their standard
deviations against the spread of noise redraws."""
from __future__ import annotations

import numpy as np
import pytest

from solver.geometry import fitting

RNG = 11


def _plane_points(g, n, noise, normal=(0.2, -0.3, 1.0), offset=0.4, uv_seed=3):
    """Points of a plane at fixed in-plane positions (``uv_seed``), the noise along the normal from g."""
    nrm = np.asarray(normal, float) / np.linalg.norm(normal)
    E = fitting._perp_basis(nrm)
    uv = np.random.default_rng(uv_seed).uniform(-1, 1, (n, 2)) * [2.0, 0.7]
    x = uv @ E + offset * nrm + np.outer(g.normal(0, noise, n), nrm)
    return x, nrm


def test_plane_through_exact_points_and_its_sign():
    x = np.array([[0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1.0]])
    p = fitting.fit_plane(x)
    np.testing.assert_allclose(p.normal, [0, 0, 1], atol=1e-15)
    assert p.offset == pytest.approx(1.0) and np.max(np.abs(p.residuals)) < 1e-15
    # counter-clockwise seen from below: the winding normal points down
    assert fitting.fit_plane(x[::-1], up="winding").normal[2] == pytest.approx(-1.0)
    assert fitting.fit_plane(x, up=(0, 0, -1)).normal[2] == pytest.approx(-1.0)
    assert np.isnan(fitting.fit_plane(x[:3]).sigma)  # three points: no redundancy
    np.testing.assert_allclose(p.project([[0.3, 0.2, 5.0]]), [[0.3, 0.2, 1.0]])


def test_plane_sigma_worst_point_and_parameter_stds_match_the_spread():
    g = np.random.default_rng(RNG)
    noise = 0.002
    x, nrm = _plane_points(g, 400, noise)
    x[17] += 0.05 * nrm  # one point off the plane
    p = fitting.fit_plane(x)
    assert p.worst == 17
    clean = fitting.fit_plane(np.delete(x, 17, axis=0))
    assert clean.sigma == pytest.approx(noise, rel=0.1)
    # the parameter standard deviations against 300 redraws of the noise (same in-plane positions)
    ref = fitting.fit_plane(_plane_points(g, 40, noise)[0])
    centre = _plane_points(g, 40, 0.0)[0].mean(axis=0)  # the true centroid
    offs, tilts = [], []
    for _ in range(300):
        f = fitting.fit_plane(_plane_points(g, 40, noise)[0])
        offs.append(f.distance(centre))  # the plane's error along its normal at the centroid
        tilts.append([f.normal @ ref.axes[0], f.normal @ ref.axes[1]])  # the normal's tilt toward each axis
    assert np.std(offs, ddof=1) == pytest.approx(ref.offset_std, rel=0.15)
    np.testing.assert_allclose(np.std(tilts, axis=0, ddof=1), ref.tilt_std, rtol=0.15)


def test_plane_errors():
    with pytest.raises(fitting.FitError, match="at least 3"):
        fitting.fit_plane(np.zeros((2, 3)))
    with pytest.raises(fitting.FitError, match="one line"):
        fitting.fit_plane([[0, 0, 0], [1, 1, 1], [2, 2, 2], [3, 3, 3.0]])


def _cylinder_points(g, n, noise, axis, point, radius, arc=np.pi):
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    E = fitting._perp_basis(a)
    t = g.uniform(0, arc, n)
    h = g.uniform(-0.5, 1.0, n)
    radial = np.outer(np.cos(t), E[0]) + np.outer(np.sin(t), E[1])
    return np.asarray(point) + np.outer(h, a) + (radius + g.normal(0, noise, n))[:, None] * radial, a


def test_cylinder_recovers_axis_and_radius_with_consistent_stds():
    g = np.random.default_rng(RNG)
    x, a = _cylinder_points(g, 300, 0.001, (1, 0.4, 0.3), (0.2, -0.1, 0.5), 0.35, arc=2.0)
    c = fitting.fit_cylinder(x)
    assert c.radius == pytest.approx(0.35, abs=4 * c.radius_std)
    assert np.degrees(np.arccos(abs(c.axis @ a))) < np.degrees(4 * c.axis_std) + 1e-9
    assert c.sigma == pytest.approx(0.001, rel=0.15)
    # the axis point lies on the true axis
    d = c.point - np.array([0.2, -0.1, 0.5])
    assert np.linalg.norm(d - (d @ a) * a) < 0.01
    # radius std against 40 redraws (the axis guessed from the first fit: one start each)
    radii = [fitting.fit_cylinder(_cylinder_points(np.random.default_rng(s), 300, 0.001, (1, 0.4, 0.3),
                                                   (0.2, -0.1, 0.5), 0.35, arc=2.0)[0], axis=c.axis).radius
             for s in range(40)]
    assert np.std(radii, ddof=1) == pytest.approx(c.radius_std, rel=0.3)
    with pytest.raises(fitting.FitError, match="at least 5"):
        fitting.fit_cylinder(x[:4])


def test_rectangle_from_three_corners():
    r = fitting.rectangle_from_corners([0, 0, 0], [2, 0, 0], [2.3, 1, 0.0])
    np.testing.assert_allclose(r, [[0, 0, 0], [2, 0, 0], [2, 1, 0], [0, 1, 0]])
    g = np.random.default_rng(RNG)
    a, b, c = g.normal(size=(3, 3))
    r = fitting.rectangle_from_corners(a, b, c)
    sides = np.roll(r, -1, axis=0) - r
    for k in range(4):
        assert abs(sides[k] @ sides[(k + 1) % 4]) < 1e-12
    assert fitting.fit_plane(np.r_[r, [c]]).sigma < 1e-12  # c lies in the rectangle's plane
    with pytest.raises(fitting.FitError, match="line"):
        fitting.rectangle_from_corners([0, 0, 0], [1, 0, 0], [3, 0, 0])
