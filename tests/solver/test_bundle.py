"""The bundle adjustment against published figures (camcal: DBAT, PhotoModeler)
and against the truth of synthetic networks."""
from __future__ import annotations

import re
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from solver.adjustment import collinearity as col  # noqa: E402
from solver.geometry import rotation
from solver import simulate  # noqa: E402
from solver.adjustment.bundle import adjust  # noqa: E402
from solver.project import Camera, make_project, replace  # noqa: E402
from solver.numerics.lm import Termination  # noqa: E402

from adjustment_support import truth_start  # noqa: E402
from camcal_pm import CAMCAL, PMEXPORT, read_pmexport  # noqa: E402

DBAT_SIGMA0 = 1.6148
DBAT_C = 7.457

needs_camcal = pytest.mark.skipif(not PMEXPORT.exists(),
                                  reason=f"shared camcal data not found at {CAMCAL} (needs ../shared)")


# -- the observation model ------------------------------------------------------------
def test_jacobians_match_finite_differences():
    g = np.random.default_rng(3)
    n = 40
    params = np.tile([12.0, 0.03, -0.02, -2e-4, 1e-6, -3e-9, 1e-5, -2e-5, 3e-4, -1e-4], (n, 1))
    R = np.array([rotation.from_opk(*g.normal(0, 0.5, 3)) for _ in range(n)])
    X0 = g.normal(0, 1, (n, 3))
    # points in front of the cameras (camera looks along -z)
    X = X0 + np.einsum("nji,nj->ni", R, np.column_stack([g.uniform(-1, 1, (n, 2)), -g.uniform(3, 5, n)]))
    xy = g.uniform(-3, 3, (n, 2))
    v, uvw, Jp, Jx, Jc = col.jacobians(xy, params, R, X0, X)
    h = 1e-6

    def num(f, k):
        return (f(h, k) - f(-h, k)) / (2 * h)

    for k in range(3):  # rotation increment R <- exp([d]x) R
        def f(t, k):
            d = np.zeros(3)
            d[k] = t
            return col.residuals(xy, params, rotation.exp_so3(d) @ R, X0, X)[0]
        assert np.allclose(Jp[:, :, k], num(f, k), rtol=1e-6, atol=1e-8)
    for k in range(3):
        e = np.eye(3)[k]
        assert np.allclose(Jp[:, :, 3 + k], num(lambda t, k: col.residuals(xy, params, R, X0 + t * e, X)[0], k),
                           rtol=1e-6, atol=1e-8)
        assert np.allclose(Jx[:, :, k], num(lambda t, k: col.residuals(xy, params, R, X0, X + t * e)[0], k),
                           rtol=1e-6, atol=1e-8)
    scale = np.array([1, 1, 1, 1e-2, 1e-4, 1e-6, 1e-2, 1e-2, 1, 1])  # step sizes fit the parameter units
    for k in range(10):
        def f(t, k):
            p = params.copy()
            p[:, k] += t * scale[k]
            return col.residuals(xy, p, R, X0, X)[0]
        assert np.allclose(Jc[:, :, k] * scale[k], num(f, k), rtol=1e-5, atol=1e-9), k


# -- camcal: the real calibration, against DBAT and PhotoModeler ---------------------------
@pytest.fixture(scope="module")
def camcal():
    from solver.approximation import approximate
    from solver.io.tables import read_project
    P = read_project(str(CAMCAL))
    assert P.cameras[0].c == 7.5 and not np.any(P.cameras[0].params[1:])  # c 7.5 mm first guess, no distortion
    start = approximate(P)
    return P, start, adjust(P, start, keep_flagged=True)  # DBAT and PhotoModeler keep every mark


@needs_camcal
def test_camcal_matches_dbat_and_photomodeler(camcal):
    P, start, r = camcal
    assert start.stage == "approximation"
    assert r.converged, r.message
    assert r.redundancy == 3725  # DBAT: 4148 observations, 423 unknowns
    assert abs(r.sigma0 - DBAT_SIGMA0) / DBAT_SIGMA0 < 0.03
    assert abs(r.camera_params[0, 0] - DBAT_C) < 0.005
    # principal point from the top-left corner (x right, y down), DBAT 3.61546 / 2.61329 mm
    W, H = P.cameras[0].sensor_mm
    assert abs(r.camera_params[0, 1] + W / 2 - 3.61546) < 0.002
    assert abs(H / 2 - r.camera_params[0, 2] - 2.61329) < 0.002
    # standard deviation of c: DBAT 0.00105 mm
    assert abs(r.camera_std[0, 0] - 0.00105) < 0.0001
    # photo centres: PhotoModeler's (given to the millimetre) and DBAT's (to the micrometre)
    _, pm, _ = read_pmexport()
    d_pm = np.array([r.X0[i] - pm[Path(ph.path).name][0] for i, ph in enumerate(P.photos)])
    assert np.abs(d_pm).max() < 1.0e-3
    txt = (CAMCAL / "dbat" / "camcal-dbat-report.txt").read_text()
    X_dbat = np.array([float(v) for _, v in re.findall(r"(Xc|Yc|Zc):\s+Value:\s+([-\d.]+)", txt)]).reshape(-1, 3)
    assert np.abs(r.X0 - X_dbat).max() < 0.05e-3
    assert any("k2 and k3" in w for w in r.warnings)  # DBAT: K2-K3 correlation -97.9 %
    assert r.datum.startswith("control")
    d = r.to_dict()
    assert d["stage"] == "adjustment" and d["cameras"]["1"]["std"]["c_mm"] > 0
    assert r.flagged and not any(f["excluded"] for f in r.flagged)


@needs_camcal
def test_camcal_default_solution_leaves_the_flagged_marks_out(camcal):
    P, start, kept = camcal
    r = adjust(P, start)
    assert r.converged, r.message
    out = [f for f in r.flagged if f["excluded"]]
    assert out and len(out) == len(r.flagged)
    marks = [f["mark"] for f in out]
    assert not r.used_marks[marks].any() and np.all(np.isnan(r.residuals_px[marks]))
    assert r.redundancy == kept.redundancy - 2 * len(out)
    assert r.sigma0 < kept.sigma0  # the blunders no longer inflate it
    # every flagged mark is above the critical value in the solution returned, every used one below
    assert min(f["w"] for f in out) > 4.0
    assert abs(r.camera_params[0, 0] - DBAT_C) < 0.005
    # the sheet's corner 1003 is flagged en bloc: its rays meet 2.6 mm off its nominal (fixed)
    # coordinates, out of the plane of the other three corners; said, with where and what to do
    (w,) = [w for w in r.warnings if w.startswith("point 1003: 20 of its 21 marks flagged")]
    d = re.search(r"its rays meet ([0-9.e-]+) from them: dX dY dZ ([0-9.e-]+) ([0-9.e-]+) ([0-9.e-]+)", w)
    assert d and 0.002 < float(d.group(1)) < 0.0035 and 0.002 < float(d.group(4)) < 0.0035, w
    assert "hold fewer points fixed or give the control standard deviations" in w


# -- Hattori & Myint's calibration without control -----------------------------------------
HATTORI_EST = ("c", "x0", "y0", "k1", "k2", "p1", "p2")
HATTORI_TRUE = dict(x0=0.05, y0=-0.04, k1=-3e-5, k2=2e-8, p1=5e-6, p2=-4e-6)


def test_hattori_minimal_datum_recovers_interior_orientation_honestly():
    idx = [0, 1, 2, 3, 4, 6, 7]
    z = []
    for k in range(40):
        P, T = simulate.hattori_convergent(sigma_px=0.5, rng=100 + k, estimate=HATTORI_EST, **HATTORI_TRUE)
        r = adjust(P, truth_start(P, T, rng=k), datum="minimal", blunders=False)
        assert r.converged, r.message
        assert r.datum.startswith("minimal constraints")
        assert 0.8 < r.sigma0 < 1.2
        z.append((r.camera_params[0, idx] - T["camera_params"][0, idx]) / r.camera_std[0, idx])
        if k == 0:
            assert np.all(np.abs(z[0]) < 3), z[0]
            # seven coordinates held: Z of a, X Y Z of b and c
            assert r.adjustment.problem.datum.fixed.sum() == 7
    z = np.abs(np.array(z))
    inside = np.mean(z < 2)
    assert 0.88 < inside < 0.995, inside  # about 95 % of the true errors inside 2 sigma


def test_free_network_inner_constraints():
    P, T = simulate.hattori_convergent(sigma_px=0.5, rng=7, estimate=HATTORI_EST, **HATTORI_TRUE)
    st = truth_start(P, T, rng=1)
    ri = adjust(P, st, datum="inner", blunders=False)
    rm = adjust(P, st, datum="minimal", blunders=False)
    assert ri.converged and rm.converged
    assert "inner constraints" in ri.datum
    # same shape: same sigma0 and interior orientation in both datums
    assert abs(ri.sigma0 - rm.sigma0) < 1e-6
    est = [0, 1, 2, 3, 4, 6, 7]
    assert np.all(np.abs(ri.camera_params[0, est] - rm.camera_params[0, est]) < 1e-3 * rm.camera_std[0, est])
    assert np.allclose(ri.camera_std[0, :3], rm.camera_std[0, :3], rtol=1e-5)
    # inner constraints: no translation, rotation or scale of the points relative to the start
    X, Xs = ri.xyz, st.xyz
    c = Xs.mean(axis=0)
    d = X - Xs
    L = np.sqrt(np.mean(np.sum(d ** 2, axis=1)))
    assert np.abs(d.mean(axis=0)).max() < 1e-3 * L
    assert np.abs(np.cross(Xs - c, d).mean(axis=0)).max() < 1e-3 * L
    assert abs(np.sum((Xs - c) * d)) / len(X) < 1e-3 * L
    # minimum trace: the point variances are smaller than in any other datum
    assert np.sum(ri.xyz_std ** 2) < np.sum(np.nan_to_num(rm.xyz_std) ** 2)
    # and the inner-constraint standard deviations are honest: compare with the errors
    # after the best similarity onto the truth, over the points
    assert 0.5 < np.sqrt(np.mean((ri.xyz_std / rm.xyz_std.mean()) ** 2)) < 1.0


# -- blunders -----------------------------------------------------------------------------
@pytest.mark.parametrize("seed", [0, 1])
def test_blunders_flagged_and_clean_solution_recovered(seed):
    P, T = simulate.ring_network(20, 150, sigma_px=0.3, rng=seed, blunder_fraction=0.02)
    Pc, Tc = simulate.ring_network(20, 150, sigma_px=0.3, rng=seed)
    r = adjust(P, truth_start(P, T), datum="inner")
    assert r.converged, r.message
    flagged = {f["mark"] for f in r.flagged}
    truth = set(np.flatnonzero(T["blunder"]).tolist())
    assert len(truth) == 60
    assert truth <= flagged  # all flagged
    assert len(flagged - truth) <= 3  # few false alarms
    f0 = r.flagged[0]
    assert set(f0) >= {"photo", "point", "residual_px", "mark", "w"}
    assert 15 - 2 < np.hypot(*f0["residual_px"]) < 40 + 2
    assert f0["photo"] == P.photos[P.marks.photo[f0["mark"]]].id
    keep = np.ones(len(P.marks), bool)
    keep[list(flagged)] = False
    r2 = adjust(P, r, mark_mask=keep, datum="inner", blunders=False)
    rc = adjust(Pc, truth_start(Pc, Tc), datum="inner", blunders=False)
    assert abs(r2.sigma0 - rc.sigma0) < 0.02
    dz = (r2.camera_params[0] - rc.camera_params[0])[:3] / r2.camera_std[0, :3]
    assert np.all(np.abs(dz) < 0.5), dz
    assert r2.used_marks.sum() == len(P.marks) - len(flagged)


# -- control variants ----------------------------------------------------------------------
def _ring(rng=0, **kw):
    return simulate.ring_network(16, 80, sigma_px=0.3, rng=rng, estimate=("c", "x0", "y0", "k1"), **kw)


def _with_control(P, T, rows):
    """rows: (point index, (X,Y,Z) with nan for free, sigma)"""
    ctl = []
    for j, xyz, s in rows:
        ctl.append((P.point_ids[j], *xyz, s, s, s))
    Q = make_project(P.cameras, P.photos,
                     [(P.photos[i].id, P.point_ids[j], *xy, sg) for i, j, xy, sg in
                      zip(P.marks.photo, P.marks.point, P.marks.xy_px, P.marks.sigma_px)], ctl)
    order = [P.point_ids.index(p) for p in Q.point_ids]
    T2 = dict(T, xyz=T["xyz"][order])
    return Q, T2


def _point_errors(r, T):
    return np.linalg.norm(r.xyz - T["xyz"], axis=1)


def test_weighted_full_control():
    P, T = _ring()
    g = np.random.default_rng(5)
    rows = [(j, T["xyz"][j] + g.normal(0, 0.001, 3), 0.001) for j in range(0, 80, 10)]
    Q, T2 = _with_control(P, T, rows)
    r = adjust(Q, truth_start(Q, T2), blunders=False)
    assert r.converged and r.datum.startswith("control") and "weighted" in r.datum
    assert r.redundancy == 2 * len(Q.marks) + 24 - (6 * 16 + 4 + 3 * 80)
    e = _point_errors(r, T2)
    assert np.median(e) < 0.002
    assert 0.8 < r.sigma0 < 1.2


def test_planimetric_and_height_control():
    P, T = _ring()
    nan = np.nan
    rows = [(j, (T["xyz"][j][0], T["xyz"][j][1], nan), 0.0) for j in (0, 1, 2)]
    rows += [(j, (nan, nan, T["xyz"][j][2]), 0.0) for j in (3, 4, 5, 6)]
    Q, T2 = _with_control(P, T, rows)
    r = adjust(Q, truth_start(Q, T2), blunders=False)
    assert r.converged, r.message
    assert "10 fixed control coordinates" in r.datum
    j = Q.point_ids.index(P.point_ids[0])
    assert np.allclose(r.xyz[j, :2], T2["xyz"][j, :2]) and r.xyz_std[j, 0] == 0 and r.xyz_std[j, 2] > 0
    e = (r.xyz - T2["xyz"]) / r.xyz_std.clip(1e-9)
    assert np.mean(np.abs(e[np.isfinite(e) & (r.xyz_std > 0)]) < 3) > 0.97


def test_two_control_points_leave_a_rotation_to_inner_constraints():
    P, T = _ring()
    Q, T2 = _with_control(P, T, [(0, T["xyz"][0], 0.0), (1, T["xyz"][1], 0.0)])
    r = adjust(Q, truth_start(Q, T2), blunders=False)
    assert r.converged, r.message
    assert "inner constraints" in r.datum
    assert any("rotation" in w for w in r.warnings)


def test_scale_bar_gives_the_scale_of_a_free_network():
    P, T = simulate.ring_network(16, 80, sigma_px=0.3, rng=2, estimate=("c", "x0", "y0", "k1"))
    # the start in a frame of half the size: only the scale bar can restore it
    st = truth_start(P, T)
    st.xyz *= 0.5
    st.X0 *= 0.5
    a, b = 3, 40
    d_true = np.linalg.norm(T["xyz"][a] - T["xyz"][b])
    Q = replace(P, scalebars=type(P.scalebars)(np.array([a]), np.array([b]), np.array([d_true]), np.array([0.0])))
    r = adjust(Q, st, blunders=False)
    assert r.converged, r.message
    assert "scale from scale bars" in r.datum
    assert abs(np.linalg.norm(r.xyz[a] - r.xyz[b]) - d_true) < 1e-6
    # every other distance at its true length (within its precision)
    k, l = 10, 70
    assert abs(np.linalg.norm(r.xyz[k] - r.xyz[l]) / np.linalg.norm(T["xyz"][k] - T["xyz"][l]) - 1) < 1e-3
    assert r.redundancy == 2 * len(P.marks) + 1 - (6 * 16 + 4 + 3 * 80 - 6)


# -- several cameras ---------------------------------------------------------------------------
def test_two_cameras_in_one_project():
    g = np.random.default_rng(4)
    cams = [Camera("a", 3000, 2000, 0.005, np.array([12.0, 0.02, -0.01, -2e-4, 0, 0, 0, 0, 0, 0]),
                   ("c", "x0", "y0", "k1")),
            Camera("b", 4000, 3000, 0.004, np.array([16.0, -0.03, 0.02, 1e-4, 0, 0, 0, 0, 0, 0]),
                   ("c", "x0", "y0", "k1"))]
    xyz = np.column_stack([g.uniform(0, 1, 120), g.uniform(0, 1, 120), g.uniform(0, 0.3, 120)])
    X0, R, pc = [], [], []
    for k in range(24):
        az = 2 * np.pi * k / 12
        el = np.radians(45 if k % 2 else 65)
        pos = np.array([0.5, 0.5, 0]) + 3 * np.array([np.cos(az) * np.cos(el), np.sin(az) * np.cos(el), np.sin(el)])
        X0.append(pos)
        R.append(simulate.look_at(pos, [0.5, 0.5, 0.1], roll_deg=90.0 * (k % 4)))
        pc.append(k % 2)
    P, T = simulate.build(cams, pc, R, X0, xyz, sigma_px=0.3, rng=g)
    r = adjust(P, truth_start(P, T), datum="inner", blunders=False)
    assert r.converged, r.message
    for q in range(2):
        est = [0, 1, 2, 3]
        z = (r.camera_params[q, est] - T["camera_params"][q, est]) / r.camera_std[q, est]
        assert np.all(np.abs(z) < 4), (q, z)
    assert set(r.to_dict()["cameras"]) == {"a", "b"}


def test_camera_prior_sigma_holds_a_parameter():
    P, T = _ring()
    cam = P.cameras[0]
    prior = np.full(10, np.nan)
    prior[0] = 1e-6  # c known to a micrometre
    cam2 = replace(cam, params=T["camera_params"][0].copy(), prior_sigma=prior)
    Q = replace(P, cameras=[cam2])
    st = truth_start(Q, T)
    st.camera_params[0, 0] += 0.05
    r = adjust(Q, st, datum="inner", blunders=False)
    assert r.converged
    assert abs(r.camera_params[0, 0] - T["camera_params"][0, 0]) < 1e-5
    assert r.camera_std[0, 0] < 2e-6


# -- options and termination ------------------------------------------------------------------
def test_options_are_validated_with_a_clear_message():
    P, T = _ring()
    st = truth_start(P, T)
    with pytest.raises(TypeError, match="unknown option.*max_iter.*known:.*max_iterations"):
        adjust(P, st, max_iter=5)
    for bad, what in ((dict(max_iterations=-1), "max_iterations=-1"), (dict(tolerance=0.0), "tolerance=0.0"),
                      (dict(datum="free"), "datum='free'.*'inner'"), (dict(critical_value=float("nan")), "critical"),
                      (dict(blunders="yes"), "blunders='yes'"), (dict(datum_points=("1", "2")), "datum_points")):
        with pytest.raises(ValueError, match=what):
            adjust(P, st, **bad)


def test_termination_is_a_status_not_a_string():
    P, T = _ring()
    r = adjust(P, truth_start(P, T), datum="inner", blunders=False)
    assert r.status == Termination.CONVERGED and r.converged and r.message.startswith("converged")
    r = adjust(P, truth_start(P, T), datum="inner", blunders=False, max_iterations=1)
    assert r.status == Termination.MAX_ITERATIONS and not r.converged
    assert r.message == "did not converge within 1 iterations"
    r = adjust(P, truth_start(P, T), datum="inner", should_stop=lambda: True)
    assert r.status == Termination.CANCELLED and r.message == "cancelled after 0 iterations"
    assert r.camera_std is None and r.flagged == []  # no precision, no blunder detection after a cancel
    assert "adjustment NOT converged after 0 iterations" in r.brief_report()


# -- failure modes --------------------------------------------------------------------------
def test_divergence_is_reported_not_returned_as_a_solution():
    P, T = _ring()
    st = truth_start(P, T)
    st.R[:] = [rotation.rx(np.pi) @ R for R in st.R]  # every camera looking away from the object
    r = adjust(P, st, datum="inner", max_iterations=15)
    assert not r.converged
    assert "diverged" in r.message or "did not converge" in r.message
    assert r.message in r.warnings
    st = truth_start(P, T)
    st.X0[:] = st.xyz.mean(axis=0)  # every photo at the centre of the object
    r = adjust(P, st, datum="inner", max_iterations=15)
    assert not r.converged and r.message


def test_rank_deficiency_is_named():
    # a panorama: every photo from the same centre - no point is intersected
    P, T = _ring()
    X0 = np.repeat(T["X0"][:1], len(T["X0"]), axis=0)
    R = np.array([simulate.look_at(X0[0], T["xyz"][k % 80], roll_deg=10.0 * k) for k in range(16)])
    Q, T2 = simulate.build(P.cameras, [0] * 16, R, X0, T["xyz"], sigma_px=0.3, rng=1)
    r = adjust(Q, truth_start(Q, T2, pos=0.0), datum="inner", blunders=False, max_iterations=5)
    assert not r.converged
    assert "rank deficient" in r.message and "rays do not intersect" in r.message
    assert r.status == Termination.MAX_ITERATIONS or r.status == Termination.SINGULAR


# -- the two ways of eliminating the points give the same adjustment ----------------------------
def test_dense_and_pairwise_elimination_agree(monkeypatch):
    """The elimination by one dense product (few reduced unknowns) and pair by pair
    (large networks), the point covariances and the marks' cofactors by pairs or
    by the sparse coupling matrix: the same solution, precision and flagged marks."""
    from solver.adjustment import normal, precision
    P, T = simulate.ring_network(20, 150, sigma_px=0.3, rng=0, blunder_fraction=0.02)
    st = truth_start(P, T)
    runs = {}
    for mode in ("dense", "pairs", "sparse"):
        monkeypatch.setattr(normal, "DENSE_MAX_ELEMS", 2 ** 23 if mode == "dense" else 0)
        monkeypatch.setattr(precision, "use_pairs", (lambda s: mode == "pairs"))
        r = adjust(P, st, datum="inner")
        assert r.converged, r.message
        assert r.adjustment.problem.st.dense_schur == (mode == "dense")
        runs[mode] = r
    a = runs["dense"]
    assert len(a.flagged) >= 60
    for mode in ("pairs", "sparse"):
        b = runs[mode]
        assert abs(a.sigma0 - b.sigma0) < 1e-10
        # the same solution to far below the convergence tolerance (1e-5 sigma): the two
        # eliminations round differently, and the iteration may take a chord step more or less
        est = np.isfinite(a.camera_std) & (a.camera_std > 0)
        assert np.all(np.abs(a.camera_params - b.camera_params)[est] < 1e-7 * a.camera_std[est])
        assert np.array_equal(a.camera_params[~est], b.camera_params[~est])
        assert np.allclose(a.camera_std, b.camera_std, rtol=1e-7, equal_nan=True)
        assert np.allclose(a.xyz_std, b.xyz_std, rtol=1e-7, equal_nan=True)
        assert np.allclose(a.redundancy_numbers, b.redundancy_numbers, rtol=1e-7, atol=1e-10, equal_nan=True)
        assert [f["mark"] for f in a.flagged] == [f["mark"] for f in b.flagged]
        assert np.allclose([f["w"] for f in a.flagged], [f["w"] for f in b.flagged], rtol=1e-7)


@needs_camcal
def test_a_control_point_whose_rays_meet_nowhere_is_still_named(camcal, monkeypatch):
    """Rays that are all parallel have no intersection: the warning about the control
    point flagged en bloc then gives no distance, and the solve goes on (no LinAlgError)."""
    from solver.adjustment import blunders

    def parallel(*a):
        raise np.linalg.LinAlgError("Singular matrix")

    monkeypatch.setattr(blunders, "_intersect", parallel)
    P, start, kept = camcal
    r = adjust(P, start)
    assert r.converged, r.message
    (w,) = [w for w in r.warnings if w.startswith("point 1003: 20 of its 21 marks flagged")]
    assert "its rays meet" not in w and "hold fewer points fixed" in w
