"""The DLT family (solver.estimators.dlt) against synthetic truth.

Bopp & Krauss (1978) publish no reproducible numerical example (their Table 1
gives computing times on a CYBER 174 only), and Okamoto (1982) is purely
theoretical; so every figure here is checked against a synthetic truth made
through solver.sensor.camera / solver.simulate, and the point counts against the
counts the papers state (6 points for the linear start, 8 for the DLT with
k1 k2 k3 p1 p2).
"""
from dataclasses import replace

import numpy as np
import pytest

from solver.sensor import camera as cm
from solver.estimators import dlt
from solver.geometry import rotation
from solver import simulate
from solver.project import PARAM_INDEX, Control

NO_DIST = dict(k1=0.0, k2=0.0, p1=0.0, p2=0.0)


def angle_deg(Ra, Rb):
    return simulate.angle_deg(Ra, Rb)


def ring_photo(sigma_px=0.0, planar=False, n_points=60, rng=1, photo=0, **camera_params):
    """One photo of simulate.ring_network (c = 12 mm, 3000 x 2000 px of 5 um, 3 m away)."""
    proj, truth = simulate.ring_network(n_photos=4, n_points=n_points, planar=planar, sigma_px=sigma_px,
                                        rng=rng, **camera_params)
    sel = proj.marks.photo == photo
    cam = proj.cameras[0]
    xy = cm.pixel_to_image(proj.marks.xy_px[sel], cam)
    return truth["xyz"][proj.marks.point[sel]], xy, truth["R"][photo], truth["X0"][photo], cam


def filled_photo(sigma_px=0.0, rng=0, n=150, **camera_params):
    """A 3-D field that fills the 15 x 10 mm frame (radii up to 8.3 mm) of the
    ring network's camera, so that k1 = -2e-4 /mm^2 shows (about 2 px rms)."""
    g = np.random.default_rng(rng)
    xyz = np.column_stack([g.uniform(-0.8, 0.8, n), g.uniform(-0.55, 0.55, n), g.uniform(0, 0.5, n)])
    params = {"k1": -2e-4, **camera_params}
    cam = simulate.default_camera(width_px=3000, height_px=2000, pixel_mm=0.005, c=12.0, **params)
    X0 = np.array([[0.3, -0.2, 1.6]])
    R = simulate.look_at(X0[0], np.array([0, 0, 0.2]), up=(0, 1, 0), roll_deg=5)[None]
    proj, truth = simulate.build([cam], [0], R, X0, xyz, sigma_px=sigma_px, rng=g)
    xy = cm.pixel_to_image(proj.marks.xy_px, cam)
    return truth["xyz"][proj.marks.point], xy, R[0], X0[0], cam


# -- the projection matrix and its decomposition ------------------------------------
def test_decompose_inverts_compose_with_affinity_and_either_sign():
    R = rotation.from_opk(0.3, -1.2, 2.5)
    X0 = np.array([4.0, -2.0, 7.0])
    P = dlt.compose(R, X0, 35.0, 0.12, -0.07, b1=2e-3, b2=-1e-3)
    for sign in (1.0, -3.0):
        o = dlt.decompose(sign * P)
        assert np.allclose(o["R"], R, atol=1e-12)
        assert np.allclose(o["X0"], X0, atol=1e-12)
        assert np.allclose([o["c"], o["x0"], o["y0"], o["b1"], o["b2"]], [35.0, 0.12, -0.07, 2e-3, -1e-3],
                           atol=1e-12)
    # the projection through P is the collinearity of solver.sensor.camera with b1, b2
    X = np.array([[1.0, 2.0, -3.0], [0.0, 0.5, 1.0]])
    p = np.zeros(10)
    p[[0, 1, 2, 8, 9]] = 35.0, 0.12, -0.07, 2e-3, -1e-3
    assert np.allclose(dlt.project(P, X), cm.distort(cm.project_ideal(R, X0, X, 35.0), p), atol=1e-12)


def test_constraints_vanish_exactly_for_a_metric_camera_and_have_true_jacobian():
    R = rotation.from_opk(0.1, 0.2, 0.3)
    L = dlt.coefficients(dlt.compose(R, [1.0, 2.0, 10.0], 20.0, 0.5, -0.3))
    g, G = dlt.constraints(L, "interior", (20.0, 0.5, -0.3))
    assert np.all(np.abs(g) < 1e-12 * np.abs(L).max() ** 4)
    Lb = dlt.coefficients(dlt.compose(R, [1.0, 2.0, 10.0], 20.0, 0.5, -0.3, b1=1e-3))
    Ls = dlt.coefficients(dlt.compose(R, [1.0, 2.0, 10.0], 20.0, 0.5, -0.3, b2=1e-3))
    g_b, _ = dlt.constraints(Lb, "calibration")
    g_s, _ = dlt.constraints(Ls, "calibration")
    assert abs(g_b[0]) < 1e-12 and abs(g_b[1]) > 1e-6  # a scale difference breaks only "equal scale"
    assert abs(g_s[0]) > 1e-6  # a shear breaks "orthogonality"
    rng = np.random.default_rng(0)
    Lr = L + rng.normal(0, 1e-3, 11)
    g0, G0 = dlt.constraints(Lr, "interior", (20.0, 0.5, -0.3))
    h = 1e-7
    num = np.array([(dlt.constraints(Lr + h * e, "interior", (20.0, 0.5, -0.3))[0] - g0) / h
                    for e in np.eye(11)]).T
    assert np.allclose(G0, num, rtol=1e-4, atol=1e-6 * np.abs(G0).max())


# -- exact recovery without noise ---------------------------------------------------
@pytest.mark.parametrize("constraints", ["calibration", "skew", "none"])
def test_exact_recovery_without_noise(constraints):
    b1 = 0.0 if constraints == "calibration" else 1.5e-3
    b2 = -8e-4 if constraints == "none" else 0.0
    xyz, xy, R, X0, cam = ring_photo(**NO_DIST, b1=b1, b2=b2)
    o = dlt.orient_photo(xyz, xy, constraints=constraints, photo="1")
    assert o["converged"]
    assert np.abs(o["R"] - R).max() < 1e-8
    assert np.abs(o["X0"] - X0).max() < 1e-8
    assert np.abs(o["params"] - cam.params).max() < 1e-8
    assert o["rms_mm"] < 1e-10
    assert o["method"].startswith("dlt (Bopp & Krauss")
    assert {"R", "X0", "c", "x0", "y0", "params", "rms_mm", "method"} <= set(o)


def test_known_interior_five_constraints():
    xyz, xy, R, X0, cam = ring_photo(**NO_DIST)
    o = dlt.orient_photo(xyz, xy, interior=cam.params[:3])
    assert o["method"] == "dlt (Bopp & Krauss, 5 constraints, known interior)"
    assert np.abs(o["R"] - R).max() < 1e-8 and np.abs(o["X0"] - X0).max() < 1e-8
    # with noise the known interior is held exactly and the pose is far better than a calibration's
    xyz, xy, R, X0, cam = ring_photo(sigma_px=0.3, rng=2, **NO_DIST)
    known = dlt.orient_photo(xyz, xy, interior=(cam.c, 0.02, -0.03))
    free = dlt.orient_photo(xyz, xy)
    o = dlt.decompose(known["P"])
    assert abs(o["c"] - 12.0) < 1e-8 and abs(o["x0"] - 0.02) < 1e-8 and abs(o["y0"] + 0.03) < 1e-8
    assert abs(o["b1"]) < 1e-8 and abs(o["b2"]) < 1e-8
    assert angle_deg(known["R"], R) < 0.1 and np.linalg.norm(known["X0"] - X0) < 0.005
    assert angle_deg(free["R"], R) > 2 * angle_deg(known["R"], R)


def test_known_interior_with_known_distortion_corrects_the_marks():
    xyz, xy, R, X0, cam = ring_photo()  # k1, k2, p1, p2 and a principal point offset
    o = dlt.orient_photo(xyz, xy, interior=cam.params)
    assert np.abs(o["R"] - R).max() < 1e-8 and np.abs(o["X0"] - X0).max() < 1e-8
    assert o["rms_mm"] < 1e-10 and np.array_equal(o["params"], cam.params)


# -- noisy recovery ---------------------------------------------------------------------
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_noisy_calibration_within_sensible_bounds(seed):
    """One photo, 60 points with 0.3 m relief at 3 m, 0.3 px noise: the c/distance
    correlation of a single photo leaves c within a few tenths of a mm."""
    xyz, xy, R, X0, cam = ring_photo(sigma_px=0.3, rng=seed, **NO_DIST)
    o = dlt.orient_photo(xyz, xy)
    assert o["converged"]
    assert angle_deg(o["R"], R) < 1.0
    assert np.linalg.norm(o["X0"] - X0) < 0.06
    assert abs(o["c"] - 12.0) < 0.3 and abs(o["x0"] - 0.02) < 0.1 and abs(o["y0"] + 0.03) < 0.1
    noise_mm = 0.3 * cam.pixel_mm
    assert 0.7 * noise_mm < o["rms_mm"] < 1.3 * noise_mm
    # the constraints hold in the result: no shear, equal scales
    d = dlt.decompose(o["P"])
    assert abs(d["b1"]) < 1e-9 and abs(d["b2"]) < 1e-9
    # and the adjustment beats the linear start in the image
    lin = dlt.linear_dlt(xyz, xy)
    assert o["rms_mm"] <= np.sqrt(np.mean((dlt.project(lin, xyz) - xy) ** 2)) * 1.05


# -- Okamoto: distortion the 11 coefficients cannot absorb ------------------------------------
def test_okamoto_recovers_k1_where_the_plain_dlt_cannot():
    xyz, xy, R, X0, cam = filled_photo()
    plain = dlt.orient_photo(xyz, xy)
    assert plain["rms_mm"] / cam.pixel_mm > 1.5  # about 2 px of unmodelled distortion
    assert abs(plain["c"] - 12.0) > 0.01
    o = dlt.orient_photo(xyz, xy, distortion=("k1",))
    assert o["method"] == "dlt (Okamoto, k1; Bopp & Krauss, 2 constraints)"
    assert abs(o["params"][PARAM_INDEX["k1"]] + 2e-4) < 1e-12
    assert np.abs(o["R"] - R).max() < 1e-8 and np.abs(o["X0"] - X0).max() < 1e-8
    assert abs(o["c"] - 12.0) < 1e-8


def test_okamoto_all_terms_exact_and_noisy_k1():
    terms = dict(k1=-2e-4, k2=3e-7, k3=-1e-9, p1=2e-5, p2=-1e-5)
    xyz, xy, R, X0, cam = filled_photo(x0=0.03, y0=-0.02, **terms)
    o = dlt.orient_photo(xyz, xy, distortion=True)
    assert np.abs(o["params"] - cam.params).max() < 1e-9
    assert np.abs(o["X0"] - X0).max() < 1e-8
    # the unconstrained form absorbs an affinity as well (the 11 coefficients + 5 terms)
    xyz, xy, R, X0, cam = filled_photo(b1=1e-3, b2=-5e-4, **terms)
    ok = dlt.okamoto_dlt(xyz, xy)
    assert ok["converged"] and np.abs(ok["params"] - cam.params).max() < 1e-9
    # with 0.3 px of noise k1 comes within 3 % and the image residuals fall to the noise
    xyz, xy, R, X0, cam = filled_photo(sigma_px=0.3, rng=4)
    o = dlt.orient_photo(xyz, xy, distortion=("k1",))
    assert abs(o["params"][PARAM_INDEX["k1"]] / -2e-4 - 1) < 0.03
    assert o["rms_mm"] < 1.2 * 0.3 * cam.pixel_mm
    assert angle_deg(o["R"], R) < 0.05 and np.linalg.norm(o["X0"] - X0) < 2e-3


def test_ten_parameter_camera_different_scales():
    xyz, xy, R, X0, cam = filled_photo(b1=2e-3, k1=0.0)
    o = dlt.orient_photo(xyz, xy, constraints="skew")
    assert o["method"] == "dlt (Bopp & Krauss, 10 parameters, 1 constraint)"
    assert abs(o["params"][PARAM_INDEX["b1"]] - 2e-3) < 1e-10 and o["params"][PARAM_INDEX["b2"]] == 0
    # the 9-parameter camera cannot fit it
    assert dlt.orient_photo(xyz, xy)["rms_mm"] > 10 * o["rms_mm"] + 1e-4


# -- large (map) coordinates ------------------------------------------------------------------
def test_map_coordinates_of_a_million_metres():
    proj, truth = simulate.aerial_block(2, 3, sigma_px=0.0)
    cam = proj.cameras[0]
    assert truth["xyz"][:, 1].min() > 4.9e6
    for i in range(2):
        sel = proj.marks.photo == i
        xyz = truth["xyz"][proj.marks.point[sel]]
        xy = cm.pixel_to_image(proj.marks.xy_px[sel], cam)
        o = dlt.orient_photo(xyz, xy, photo=proj.photos[i].id)
        # 600 m flying height: 1e-7 m is 2e-10 of the distance
        assert np.abs(o["X0"] - truth["X0"][i]).max() < 1e-6
        assert np.abs(o["R"] - truth["R"][i]).max() < 1e-9
        assert abs(o["c"] - 50.0) < 1e-7
    # the close-range photo moved to (5e5, 5e6): same answer
    xyz, xy, R, X0, cam = ring_photo(**NO_DIST)
    off = np.array([5e5, 5e6, 250.0])
    o = dlt.orient_photo(xyz + off, xy)
    assert np.abs(o["X0"] - (X0 + off)).max() < 1e-6 and np.abs(o["R"] - R).max() < 1e-8
    assert abs(o["c"] - 12.0) < 1e-6


# -- bad input: clear errors naming the photo ---------------------------------------------------
def test_too_few_points_name_the_photo():
    xyz, xy, R, X0, cam = ring_photo(**NO_DIST)
    with pytest.raises(dlt.DLTError, match=r"photo 'IMG_7'.*5 control point.*at least 6"):
        dlt.orient_photo(xyz[:5], xy[:5], photo="IMG_7")
    with pytest.raises(dlt.DLTError, match=r"photo 'IMG_7'.*7 control point.*distortion k1 k2 k3 p1 p2 needs at least 8"):
        dlt.orient_photo(xyz[:7], xy[:7], photo="IMG_7", distortion=True)
    o = dlt.orient_photo(xyz[:6], xy[:6], photo="IMG_7")  # six are enough
    assert np.abs(o["X0"] - X0).max() < 1e-8
    with pytest.raises(dlt.DLTError, match="non-finite"):
        bad = xyz.copy()
        bad[3, 1] = np.nan
        dlt.orient_photo(bad, xy, photo="IMG_7")


def test_coplanar_points_are_detected():
    xyz, xy, R, X0, cam = ring_photo(planar=True, **NO_DIST)
    with pytest.raises(dlt.CoplanarError, match=r"photo 'P3'.*one plane.*DLT is singular"):
        dlt.linear_dlt(xyz, xy, photo="P3")
    with pytest.raises(dlt.CoplanarError):
        dlt.exact_dlt(xyz, xy, photo="P3")
    line = np.column_stack([np.linspace(0, 1, 8), np.zeros(8), np.zeros(8)])
    with pytest.raises(dlt.CoplanarError, match="on one line"):
        dlt.linear_dlt(line, xy[:8])


def test_planar_object_oriented_by_the_plane_homography():
    xyz, xy, R, X0, cam = ring_photo(planar=True, **NO_DIST)
    o = dlt.orient_photo(xyz, xy, interior=cam.params[:3], photo="P3")
    assert o["method"] == "plane homography (known interior)"
    assert np.abs(o["R"] - R).max() < 1e-8 and np.abs(o["X0"] - X0).max() < 1e-8
    # unknown interior: c from the tilt of the plane (exact when the principal point is central)
    xyz, xy, R, X0, cam = ring_photo(planar=True, x0=0.0, y0=0.0, **NO_DIST)
    o = dlt.orient_photo(xyz, xy, photo="P3")
    assert o["method"].startswith("plane homography (c from the tilt")
    assert abs(o["c"] - 12.0) < 1e-8 and np.abs(o["X0"] - X0).max() < 1e-8
    # a plane seen square-on gives no c: a clear error, or the guess when there is one
    g = np.random.default_rng(0)
    flat = np.column_stack([g.uniform(-1, 1, 20), g.uniform(-1, 1, 20), np.zeros(20)])
    Rv = simulate.look_at([0, 0, 5.0], [0, 0, 0])
    xyv = cm.project_ideal(Rv, np.array([0, 0, 5.0]), flat, 12.0)
    with pytest.raises(dlt.DLTError, match=r"photo 'top'.*square-on"):
        dlt.orient_photo(flat, xyv, photo="top")
    o = dlt.orient_photo(flat, xyv, photo="top", c_guess=12.0)
    assert np.abs(o["X0"] - [0, 0, 5.0]).max() < 1e-8 and o["warnings"]
    for tilt, c in ((2.0, None), (10.0, 12.0)):  # c needs a tilt of more than about 4 degrees
        C = 5.0 * np.array([0.0, -np.sin(np.radians(tilt)), np.cos(np.radians(tilt))])
        H = dlt.homography(flat[:, :2], cm.project_ideal(simulate.look_at(C, [0, 0, 0]), C, flat, 12.0))
        f = dlt.focal_from_homography(H)
        assert (np.isnan(f) if c is None else abs(f - c) < 1e-9)


def test_mirrored_image_is_refused():
    xyz, xy, R, X0, cam = ring_photo(**NO_DIST)
    with pytest.raises(dlt.DLTError, match=r"photo '1'.*behind the camera.*mirrored"):
        dlt.orient_photo(xyz, xy * [1, -1], photo="1")  # image y down by mistake


# -- intersection --------------------------------------------------------------------------
def test_intersection_from_dlt_coefficients_of_several_photos():
    proj, truth = simulate.ring_network(n_photos=6, n_points=60, sigma_px=0.3, rng=5, **NO_DIST)
    cam = proj.cameras[0]
    xy = cm.pixel_to_image(proj.marks.xy_px, cam)
    Ps = []
    for i in range(proj.n_photos):
        sel = proj.marks.photo == i
        o = dlt.orient_photo(truth["xyz"][proj.marks.point[sel]], xy[sel], photo=proj.photos[i].id)
        Ps.append(o["P"])
    X, ok, rays = dlt.intersect(np.array(Ps), proj.marks.photo, proj.marks.point, xy, proj.n_points)
    assert ok.all() and (rays >= 2).all()
    assert np.sqrt(np.mean((X - truth["xyz"]) ** 2)) < 1e-3  # sub-millimetre at 3 m
    # a photo without orientation (nan P) is left out, the others still intersect
    Pn = np.array(Ps)
    Pn[0] = np.nan
    X2, ok2, rays2 = dlt.intersect(Pn, proj.marks.photo, proj.marks.point, xy, proj.n_points)
    assert np.all(rays2 <= rays) and rays2.sum() < rays.sum()
    assert np.sqrt(np.mean((X2[ok2] - truth["xyz"][ok2]) ** 2)) < 2e-3
    # exact with exact P, also in map coordinates; one-ray points are not positioned
    off = np.array([5e5, 5e6, 0.0])
    Pt = np.array([dlt.compose(truth["R"][i], truth["X0"][i] + off, *cam.params[:3])
                   for i in range(proj.n_photos)])
    clean = simulate.ring_network(n_photos=6, n_points=60, sigma_px=0.0, rng=5, **NO_DIST)[0]
    xy0 = cm.pixel_to_image(clean.marks.xy_px, cam)
    keep = ~((clean.marks.point == 0) & (clean.marks.photo > 0))
    X, ok, rays = dlt.intersect(Pt, clean.marks.photo[keep], clean.marks.point[keep], xy0[keep], clean.n_points)
    assert not ok[0] and rays[0] == 1 and np.isnan(X[0]).all()
    assert np.abs(X[ok] - truth["xyz"][ok] - off).max() < 1e-6


# -- single-photo calibration from a project ----------------------------------------------------
def test_calibrate_single_photo_from_project_control():
    proj, truth = simulate.ring_network(n_photos=4, n_points=80, sigma_px=0.0, rng=6,
                                        estimate=("c", "x0", "y0", "k1"), k2=0.0, p1=0.0, p2=0.0)
    n = proj.n_points
    xyz = truth["xyz"].copy()
    xyz[5, 2] = np.nan  # a planimetric-only control point is not used
    proj = replace(proj, control=Control(np.arange(n), xyz, np.zeros((n, 3))))
    out = dlt.calibrate_single_photo(proj, 1)
    assert out["photo"] == "2" and out["camera"] == proj.cameras[0].id
    assert proj.point_ids[5] not in out["points"]
    assert out["method"] == "dlt (Okamoto, k1; Bopp & Krauss, 2 constraints)"
    assert np.abs(out["params"] - proj.cameras[0].params).max() < 1e-8
    assert np.abs(out["X0"] - truth["X0"][1]).max() < 1e-8
    assert np.abs(out["residuals_px"]).max() < 1e-6
    empty = replace(proj, control=Control(np.zeros(0, int), np.zeros((0, 3)), np.zeros((0, 3))))
    with pytest.raises(dlt.DLTError, match="photo '2': no control points"):
        dlt.calibrate_single_photo(empty, 1)


def test_robust_orientation_screens_wrong_marks():
    xyz, xy, R, X0, cam = ring_photo(sigma_px=0.3, rng=3, **NO_DIST)
    bad = xy.copy()
    wrong = [4, 17, 30]
    bad[wrong] += np.array([[20, -15], [-25, 5], [0, 30]]) * cam.pixel_mm  # 20-30 px off
    plain = dlt.orient_photo(xyz, bad)
    o = dlt.orient_photo(xyz, bad, robust=True, photo="7")
    assert sorted(o["outliers"]) == wrong and o["n_points"] == len(xyz) - 3
    assert o["rms_mm"] < 1.3 * 0.3 * cam.pixel_mm < plain["rms_mm"]
    clean = dlt.orient_photo(np.delete(xyz, wrong, 0), np.delete(xy, wrong, 0))
    assert np.abs(o["X0"] - clean["X0"]).max() < 1e-9
    assert dlt.orient_photo(xyz, xy, robust=True)["outliers"] == []


def test_cli_calibrate_photo_writes_interior_exterior_and_method(tmp_path):
    import json
    import subprocess
    import sys
    from pathlib import Path

    from solver.io.tables import write_project

    proj, truth = simulate.ring_network(n_photos=4, n_points=60, sigma_px=0.2, rng=8, radius=1.5,
                                        estimate=("c", "x0", "y0", "k1"), k1=-5e-4, k2=0.0, p1=0.0, p2=0.0)
    cam = proj.cameras[0]
    true_p = cam.params.copy()
    guess = cam.params.copy()
    guess[1:] = 0.0
    guess[0] = 11.0
    ctrl = np.arange(0, proj.n_points, 3)  # ~20 full control points per photo, 0.3 m of relief
    proj = replace(proj, cameras=[replace(cam, params=guess)],
                   control=Control(ctrl, truth["xyz"][ctrl], np.zeros((len(ctrl), 3))))
    write_project(proj, tmp_path / "p")
    out = tmp_path / "cal.json"
    repo = Path(__file__).resolve().parents[2]
    run = subprocess.run([sys.executable, "-m", "solver", "calibrate-photo", str(tmp_path / "p"), "--photo",
                          proj.photos[2].id, "-o", str(out)], cwd=repo, capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    d = json.loads(out.read_text())
    assert d["photo"] == proj.photos[2].id and d["camera"] == cam.id
    assert d["method"].startswith("dlt (Okamoto, k1")
    assert abs(d["interior"]["c"] - true_p[0]) < 0.02
    assert abs(d["interior"]["k1"] / true_p[3] - 1) < 0.05
    assert abs(d["interior"]["x0"] - true_p[1]) < 0.02 and abs(d["interior"]["y0"] - true_p[2]) < 0.02
    assert np.abs(np.array(d["exterior"]["center"]) - truth["X0"][2]).max() < 0.005
    R = np.array(d["exterior"]["R"])
    assert simulate.angle_deg(R, truth["R"][2]) < 0.1
    assert d["rms_px"] < 0.4 and d["n_points"] == len(d["points"]) >= 8
    bad = subprocess.run([sys.executable, "-m", "solver", "calibrate-photo", str(tmp_path / "p"), "--photo",
                          "nope"], cwd=repo, capture_output=True, text=True)
    assert bad.returncode == 2 and "photo 'nope'" in bad.stderr
