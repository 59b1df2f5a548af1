"""The datum (solver/adjustment/datum.py): each kind fixes what it says and
nothing else; the inner constraints keep the solution where the start was
(no translation, rotation or scale of the points) with the shape of any other
datum."""
from __future__ import annotations

import numpy as np
import pytest

from solver import simulate
from solver.adjustment import datum as dm
from solver.adjustment.bundle import adjust
from solver.geometry.similarity import similarity_transform
from solver.project import UserFrame, replace

from adjustment_support import truth_start


@pytest.fixture(scope="module")
def ring():
    return simulate.ring_network(10, 50, sigma_px=0.3, rng=21, estimate=("c", "x0", "y0", "k1"))


def _with_control(P, T, pts, sigma=0.0):
    return replace(P, control=type(P.control)(np.array(pts), T["xyz"][pts], np.full((len(pts), 3), sigma)))


def test_minimal_datum_holds_seven_coordinates_at_their_start(ring):
    P, T = ring
    st = truth_start(P, T, rng=1)
    a, b, c = 3, 17, 40
    r = adjust(P, st, datum="minimal", datum_points=(P.point_ids[a], P.point_ids[b], P.point_ids[c]),
               blunders=False)
    assert r.converged, r.message
    D = r.adjustment.problem.datum
    expect = np.zeros_like(D.fixed)
    expect[a, 2] = True
    expect[[b, c]] = True
    assert np.array_equal(D.fixed, expect) and not D.inner and not D.temp_fixed.any()
    assert np.array_equal(r.xyz[expect], st.xyz[expect])  # exactly the start values
    moved = np.abs(r.xyz - st.xyz)[~expect]
    assert np.median(moved) > 1e-3  # everything else was adjusted (start 1 cm off)
    assert f"Z of {P.point_ids[a]}" in r.datum and r.xyz_std[b].max() == 0 and r.xyz_std[a, 2] == 0
    assert r.xyz_std[a, 0] > 0


def test_fixed_control_holds_the_control_values(ring):
    P, T = ring
    pts = [0, 12, 30]
    Q = _with_control(P, T, pts)
    r = adjust(Q, truth_start(Q, T, rng=2), blunders=False)
    assert r.converged, r.message
    D = r.adjustment.problem.datum
    assert D.kind == "control" and not D.inner and D.fixed.sum() == 9
    assert np.array_equal(r.xyz[pts], T["xyz"][pts])
    assert r.datum == "control: 9 fixed control coordinates"
    # the frame is the truth's: the other points land on their true positions
    assert np.median(np.linalg.norm(r.xyz - T["xyz"], axis=1)) < 1e-3


def test_two_control_points_leave_the_rotation_about_their_line(ring):
    P, T = ring
    a, b = 4, 33
    Q = _with_control(P, T, [a, b])
    D = dm.plan(Q, T["xyz"].copy(), np.ones(Q.n_points, bool))
    assert D.kind == "control+inner" and D.free.shape == (7, 1)
    f = D.free[:, 0]
    # neither point moves along the free direction ...
    Gp = dm.helmert(T["xyz"])[[a, b]]
    assert np.abs(Gp @ f).max() < 1e-9
    # ... a rotation about the line a-b, without scale
    axis = T["xyz"][b] - T["xyz"][a]
    w = f[3:6]
    assert abs(f[6]) < 1e-9 and np.linalg.norm(np.cross(w, axis)) < 1e-9 * np.linalg.norm(w) * np.linalg.norm(axis)
    assert any("rotation" in x for x in D.warnings)
    # the temporary minimal datum pins that one direction with one coordinate
    assert D.temp_fixed.sum() == 1


def test_inner_constraints_keep_the_start_frame_and_the_shape(ring):
    P, T = ring
    st = truth_start(P, T, rng=3, pts=0.02)
    ri = adjust(P, st, datum="inner", blunders=False)
    rm = adjust(P, st, datum="minimal", blunders=False)
    assert ri.converged and rm.converged
    # the Helmert projection of the change from the start is zero: no translation,
    # rotation or scale of the points as a whole (to the second order of the change)
    G = dm.helmert(st.xyz).reshape(-1, 7)
    d = (ri.xyz - st.xyz).ravel()
    t = np.linalg.lstsq(G, d, rcond=None)[0]
    assert np.linalg.norm(G @ t) < 2e-3 * np.linalg.norm(d)
    # the same shape as the minimal datum's solution: one similarity apart
    s, R, tt = similarity_transform(rm.xyz, ri.xyz)
    moved = s * rm.xyz @ R.T + tt
    assert np.abs(moved - ri.xyz).max() < 1e-7
    assert ri.sigma0 == pytest.approx(rm.sigma0, rel=1e-9)


def test_user_frame_fixes_origin_axis_and_plane(ring):
    P, T = ring
    o, x, p = 2, 20, 41
    Q = replace(P, frame=UserFrame(origin=o, x_axis=x, plane=p, distance_a=o, distance_b=x,
                                   distance=float(np.linalg.norm(T["xyz"][x] - T["xyz"][o]))))
    st = truth_start(Q, T, rng=4)
    r = adjust(Q, st, blunders=False)
    assert r.converged, r.message
    D = r.adjustment.problem.datum
    assert D.kind == "user frame"
    assert np.array_equal(np.flatnonzero(D.fixed.ravel()), [3 * o, 3 * o + 1, 3 * o + 2, 3 * x + 1, 3 * x + 2,
                                                            3 * p + 2])
    assert np.array_equal(r.xyz[D.fixed], st.xyz[D.fixed])
    # the scale from the distance
    assert np.linalg.norm(r.xyz[x] - r.xyz[o]) == pytest.approx(Q.frame.distance, rel=1e-7)
