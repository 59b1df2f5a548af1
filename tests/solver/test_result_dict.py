"""Result.from_dict is the inverse of Result.to_dict (through JSON text too)."""
from __future__ import annotations

import json

import numpy as np
import pytest

from solver.result import Result


@pytest.fixture(scope="module")
def solved(sample_dir):
    from solver.io.tables import read_project
    from solver.pipeline import solve
    P = read_project(sample_dir)
    return P, solve(P)


def _same(a, b):
    return np.array_equal(np.asarray(a, float), np.asarray(b, float), equal_nan=True)


def test_round_trip_of_a_solve(solved):
    P, r = solved
    d = r.to_dict()
    text = json.dumps(d, allow_nan=False)
    back = Result.from_dict(json.loads(text), P, residuals_px=r.residuals_px, used_marks=r.used_marks)
    assert json.dumps(back.to_dict(), allow_nan=False) == text
    for name in ("camera_params", "R", "X0", "xyz", "camera_std", "X0_std", "xyz_std"):
        a, b = getattr(r, name), getattr(back, name)
        ok = r.photo_ok if name in ("R", "X0", "X0_std") else r.point_ok if name.startswith("xyz") else slice(None)
        assert _same(a[ok], b[ok]), name  # bit for bit where the result is defined
    assert np.array_equal(back.photo_ok, r.photo_ok) and np.array_equal(back.point_ok, r.point_ok)
    assert back.method == r.method and back.flagged.__len__() == len(r.flagged)
    for k in r.camera_corr:
        assert back.camera_corr[k][0] == list(r.camera_corr[k][0])
        assert _same(back.camera_corr[k][1], r.camera_corr[k][1])
    assert (back.stage, back.converged, back.iterations, back.datum, back.redundancy) == \
        (r.stage, r.converged, r.iterations, r.datum, r.redundancy)
    assert back.sigma0 == r.sigma0 and back.rms_px == r.rms_px


def test_without_the_residuals_only_the_derived_figures_differ(solved):
    P, r = solved
    d = r.to_dict()
    e = Result.from_dict(d, P).to_dict()
    for pid in d["photos"]:
        assert e["photos"][pid].pop("rms_px") is None
        d["photos"][pid].pop("rms_px")
    for pid in d["points"]:
        e["points"][pid].pop("rays")
        d["points"][pid].pop("rays")
    assert e == d


def test_a_result_with_nothing_oriented():
    from solver import simulate
    from solver.result import empty_result
    P, _ = simulate.ring_network(4, 12, rng=1)
    r = empty_result(P)
    r.unoriented = {P.photos[0].id: "too few marks"}
    r.flagged = [{"photo": P.photos[0].id, "point": P.point_ids[0], "residual_px": np.array([np.nan, 2.0]),
                  "mark": 0, "w": 5.0}]
    back = Result.from_dict(json.loads(json.dumps(r.to_dict())), P)
    assert not back.photo_ok.any() and not back.point_ok.any()
    assert back.unoriented == r.unoriented
    assert _same(back.flagged[0]["residual_px"], [np.nan, 2.0]) and back.flagged[0]["w"] == 5.0
    assert back.to_dict() == r.to_dict()
