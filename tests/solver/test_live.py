"""solver/live.py: the warm re-solve after one change of the marks, and the full
solve that leaves the flagged marks out (the GUI's two solves)."""
from __future__ import annotations

import numpy as np
import pytest

from solver import live, pipeline, simulate
from solver.approximation.growth import MIN_RESECT
from solver.approximation.models import MIN_PAIR
from solver.project import Marks


def test_the_rules_are_the_approximations():
    assert live.MIN_PAIR_POINTS == MIN_PAIR and live.MIN_PHOTO_MARKS == MIN_RESECT


@pytest.fixture(scope="module")
def ring():
    P, truth = simulate.ring_network(12, 40, sigma_px=0.3, rng=5, estimate=("c", "x0", "y0", "k1", "k2"))
    return P, truth, pipeline.solve(P)


def without(P, drop):
    keep = np.ones(len(P.marks), bool)
    keep[drop] = False
    return P.with_marks(P.marks.subset(keep))


def test_warm_resolve_after_a_new_mark_equals_the_converged_solution(ring):
    P, truth, full = ring
    k = 17
    before = pipeline.solve(without(P, [k]))
    r = live.resolve(P, before)
    assert r.live["start"] == "warm" and r.converged and r.iterations <= live.LIVE_ITERATIONS
    ref = live.resolve(P, before, max_iterations=100)
    assert np.max(np.abs(r.xyz - ref.xyz) / full.xyz_std) < 0.01
    assert r.xyz_std is None and r.flagged == []  # precision and blunder detection deferred


def test_a_new_point_is_intersected_and_a_new_photo_makes_it_cold(ring):
    P, truth, full = ring
    m = P.marks
    j = int(m.point[0])
    of_j = np.flatnonzero(m.point == j)
    before = pipeline.solve(without(P, of_j[1:]))
    assert not before.point_ok[j]
    r = live.resolve(without(P, of_j[2:]), before)
    assert r.live["start"] == "warm" and r.live["new_points"] == 1 and r.point_ok[j]
    # the truth is in another datum (free network): compare the point's image on a third photo
    from solver.geometry.epipolar import predict_px
    i3 = int(m.photo[of_j[2]])
    cam = P.cameras[0]
    xy, _ = predict_px(cam, r.R[i3], r.X0[i3], r.xyz[j][None], r.camera_params[0])
    assert np.hypot(*(xy[0] - m.xy_px[of_j[2]])) < 2.0
    # a photo with its marks gone, then five back: cold (the approximation orients it)
    of_0 = np.flatnonzero(m.photo == 0)
    before = pipeline.solve(without(P, of_0))
    r = live.resolve(without(P, of_0[live.MIN_PHOTO_MARKS:]), before)
    assert r.live["start"] == "cold" and "can be oriented now" in r.live["why"] and r.photo_ok[0]


def test_full_solve_leaves_the_flagged_marks_out_unless_protected(ring):
    P, truth, full = ring
    xy = P.marks.xy_px.copy()
    bad = [5, 60, 200]
    xy[bad] += [[25.0, -18.0], [0.0, 30.0], [-40.0, 0.0]]
    Pb = P.with_marks(Marks(P.marks.photo, P.marks.point, xy, P.marks.sigma_px))
    r = live.solve(Pb)
    out = {f["mark"] for f in r.flagged if f["excluded"]}
    assert set(bad) <= out and len(out) <= len(bad) + 2
    assert not r.used_marks[bad].any()
    assert r.sigma0 == pytest.approx(full.sigma0, rel=0.05)  # the clean solution
    assert all("normalised residual w" in f["reason"] for f in r.flagged)
    # the user vouches for one: it stays in, flagged
    protect = np.zeros(len(P.marks), bool)
    protect[60] = True
    r2 = live.solve(Pb, protect=protect)
    f60 = [f for f in r2.flagged if f["mark"] == 60]
    assert r2.used_marks[60] and f60 and not f60[0]["excluded"] and "kept in" in f60[0]["reason"]
    # and keep_flagged (exclude_flagged=False): every flagged mark stays in the solution
    r3 = live.solve(Pb, exclude_flagged=False)
    assert r3.used_marks[bad].all() and r3.sigma0 > 2 * full.sigma0


def test_full_solve_from_the_live_solution_skips_the_approximation(ring):
    """Solve after live marking: the adjustment starts from the live solution; the same
    sigma0 and precisions as from nothing, and flagged marks still left out."""
    P, truth, full = ring
    before = pipeline.solve(without(P, [3]))
    r = live.solve(P, previous=live.resolve(P, before))
    assert r.live["start"] == "warm" and "approximation" not in r.timing
    assert r.sigma0 == pytest.approx(full.sigma0, rel=1e-6)
    # the precision of what the free network determines (its point sigmas depend on the datum)
    assert np.allclose(r.camera_std[0, :5], full.camera_std[0, :5], rtol=1e-3)
    cold = live.solve(P)
    assert cold.live["start"] == "cold" and "approximation" in cold.timing
