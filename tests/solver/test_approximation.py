"""Automatic approximations (solver.approximation.approximate) against known truth."""
import json
import os
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from solver import simulate
from solver.approximation import approximate
from solver.project import Marks, Photo, UserFrame
from solver.geometry.similarity import similarity_masked, similarity_transform

REPO = Path(__file__).resolve().parents[2]


def compare(result, truth):
    """Errors of a result against the truth after the best similarity of the
    points: (max angle error deg, max centre error / object distance)."""
    ok = result.point_ok
    s, R, t = similarity_transform(result.xyz[ok], truth["xyz"][ok])
    po = result.photo_ok
    X0 = s * result.X0[po] @ R.T + t
    Rp = result.R[po] @ R.T
    dang = [simulate.angle_deg(a, b) for a, b in zip(Rp, truth["R"][po])]
    dist = np.median(np.linalg.norm(truth["X0"] - truth["xyz"].mean(0), axis=1))
    dpos = np.linalg.norm(X0 - truth["X0"][po], axis=1) / dist
    return max(dang), float(dpos.max())


def add_marks(project, photo, point, xy, new_photos=(), new_points=()):
    """A copy of the project with extra marks (and photos, points)."""
    mk = project.marks
    photos = list(project.photos) + [Photo(pid, 0, "") for pid in new_photos]
    ids = list(project.point_ids) + list(new_points)
    marks = Marks(np.concatenate([mk.photo, photo]), np.concatenate([mk.point, point]),
                  np.concatenate([mk.xy_px, np.asarray(xy, float).reshape(-1, 2)]),
                  np.concatenate([mk.sigma_px, np.full(len(photo), 0.5)]))
    return replace(project, photos=photos, point_ids=ids, marks=marks)


# -- Hattori & Myint's two experiments, without control ---------------------------------
def test_hattori_stereo_pair_without_control():
    project, truth = simulate.hattori_stereo()
    r = approximate(project)
    assert r.photo_ok.all() and r.point_ok.all()
    dang, dpos = compare(r, truth)
    assert dang < 1.0 and dpos < 0.01  # the paper's Table 1 was off by up to 10 degrees
    assert "arbitrary frame" in r.datum
    assert r.method[0].startswith("relative orientation")


def test_hattori_convergent_calibration_network_without_control():
    project, truth = simulate.hattori_convergent()
    r = approximate(project)
    assert r.photo_ok.all() and r.point_ok.all()
    dang, dpos = compare(r, truth)
    assert dang < 1.0 and dpos < 0.01
    assert r.rms_px < 2.0
    assert not r.screened


# -- networks of other kinds ---------------------------------------------------------------
@pytest.mark.parametrize("planar", [False, True])
def test_ring_network(planar):
    project, truth = simulate.ring_network(planar=planar)
    r = approximate(project)
    assert r.photo_ok.all() and r.point_ok.all()
    dang, dpos = compare(r, truth)
    assert dang < 1.0 and dpos < 0.01


def test_aerial_block_in_map_coordinates_free_and_with_control():
    project, truth = simulate.aerial_block()
    r = approximate(project)
    assert r.photo_ok.all(), r.unoriented
    dang, dpos = compare(r, truth)
    assert dang < 1.0 and dpos < 0.01
    # with control points the result is in map coordinates (a million metres)
    ctrl = np.flatnonzero(truth["xyz"][:, 0] > 0)[:: max(1, project.n_points // 12)]
    names = [project.point_ids[j] for j in ctrl]
    from solver.project import Control
    C = Control(np.array(ctrl), truth["xyz"][ctrl], np.zeros((len(ctrl), 3)))
    r2 = approximate(replace(project, control=C))
    assert r2.photo_ok.all()
    assert "control" in r2.datum
    err = np.linalg.norm(r2.X0 - truth["X0"], axis=1)
    assert np.median(err) < 0.02 * 600 and np.all(np.abs(r2.X0[:, 1] - 5e6) < 5e3), names


def test_mixed_planimetric_and_height_control():
    project, truth = simulate.aerial_block(strips=2, per_strip=6)
    n = project.n_points
    g = np.random.default_rng(5)
    pick = g.choice(n, 10, replace=False)
    xyz = truth["xyz"][pick].copy()
    xyz[:5, 2] = np.nan  # planimetric
    xyz[5:, :2] = np.nan  # height
    from solver.project import Control
    r = approximate(replace(project, control=Control(pick, xyz, np.zeros((10, 3)))))
    assert r.photo_ok.all()
    assert "planimetric" in r.datum and "height" in r.datum
    err = np.linalg.norm(r.xyz[r.point_ok] - truth["xyz"][r.point_ok], axis=1)
    assert np.median(err) < 10.0  # m, at 600 m flying height


def test_similarity_with_partial_coordinates():
    g = np.random.default_rng(2)
    src = g.normal(size=(8, 3))
    from solver.geometry import rotation
    R = rotation.from_opk(0.4, -0.3, 2.0)
    dst = 3.0 * src @ R.T + [5e5, 5e6, 100]
    s, R1, t = similarity_transform(src, dst)
    assert s == pytest.approx(3.0) and np.allclose(R1, R) and np.allclose(t, [5e5, 5e6, 100])
    known = np.zeros((8, 3), bool)
    known[:2, :2] = True  # two planimetric points
    known[2:5, 2] = True  # three height points: seven coordinates
    s2, R2, t2, rms = similarity_masked(src, np.where(known, dst, np.nan), known)
    assert rms < 1e-6 and s2 == pytest.approx(3.0, rel=1e-6) and np.allclose(R2, R, atol=1e-6)


# -- wrong marks, wrong c ------------------------------------------------------------------------
def test_three_percent_wrong_marks_are_screened():
    project, truth = simulate.ring_network(blunder_fraction=0.03)
    r = approximate(project)
    assert r.photo_ok.all()
    screened = {s["mark"] for s in r.screened}
    blunders = set(np.flatnonzero(truth["blunder"]).tolist())
    assert len(blunders & screened) >= 0.9 * len(blunders)
    assert len(screened - blunders) <= 0.005 * len(project.marks)
    dang, dpos = compare(r, truth)
    assert dang < 1.0 and dpos < 0.01


def test_swapped_point_ids_are_screened():
    project, truth = simulate.hattori_convergent()
    # on photo 3 two points swap their ids (a classic marking mistake)
    a, b = np.flatnonzero(project.marks.photo == 3)[[4, 20]]
    r = approximate(simulate.with_ids_swapped(project, a, b))
    assert r.photo_ok.all()
    assert {a, b} <= {s["mark"] for s in r.screened}


def test_a_wrong_ray_of_a_three_ray_point_is_the_one_screened(sample_project, sample_truth):
    # control points 1 and 29 of the sample are seen on three photos; their ids swapped on IMG_11
    # give each two good rays and a wrong one, which pulls the least-squares intersection so far
    # that a good ray misses it most: dropping the worst ray first left each point one wrong ray
    # and one good one, and then nothing ("its rays intersect at 0.00 deg")
    P = sample_project
    mk = P.marks
    a, b = 246, 220
    ids = {P.point_ids[mk.point[a]], P.point_ids[mk.point[b]]}
    assert ids == {"1", "29"} and P.photos[mk.photo[a]].id == "IMG_11"
    r = approximate(simulate.with_ids_swapped(P, a, b))
    assert {a, b} <= {s["mark"] for s in r.screened}
    for pid in ids:
        j = P.point_ids.index(pid)
        assert r.point_ok[j], r.unpositioned
        assert np.linalg.norm(r.xyz[j] - sample_truth["points"][pid]["xyz"]) < 0.002


def test_c_guess_15_percent_off():
    project, truth = simulate.ring_network(estimate=("c", "x0", "y0"))
    cam = project.cameras[0]
    p = cam.params.copy()
    p[0] *= 1.15
    project = replace(project, cameras=[replace(cam, params=p)])
    r = approximate(project)
    assert r.photo_ok.all() and r.point_ok.all()
    dang, _ = compare(r, truth)
    assert dang < 2.0


# -- bad input is named -------------------------------------------------------------------------
def test_photo_with_too_few_marks_and_point_on_one_photo_are_named():
    project, truth = simulate.hattori_convergent()
    m, n = project.n_photos, project.n_points
    # photo "lonely" with 3 marks; point "solo" seen on photo 1 only
    project = add_marks(project, np.array([m, m, m, 0]), np.array([0, 1, 2, n]),
                        [[100, 100], [200, 300], [400, 500], [1234, 2345]], new_photos=["lonely"],
                        new_points=["solo"])
    r = approximate(project)
    assert r.photo_ok[:m].all()
    assert "too few marks" in r.unoriented["lonely"]
    assert "only one photo" in r.unpositioned["solo"]
    d = r.to_dict()
    assert "lonely" in d["unoriented"] and "solo" in d["unpositioned"]


def test_duplicate_and_nan_marks_are_handled():
    project, truth = simulate.hattori_convergent()
    mk = project.marks
    k = np.flatnonzero(mk.photo == 2)[:2]
    # a NaN mark, the same mark twice (same place), and a mark twice at different places
    project = add_marks(project, np.array([2, mk.photo[k[0]], mk.photo[k[1]]]),
                        np.array([mk.point[k[0]] + 0, mk.point[k[0]], mk.point[k[1]]]),
                        [[np.nan, 5.0], mk.xy_px[k[0]], mk.xy_px[k[1]] + [300, 0]])
    r = approximate(project)
    assert r.photo_ok.all()
    reasons = {s["mark"]: s["reason"] for s in r.screened}
    nm = len(mk)
    assert "not numbers" in reasons[nm]
    assert "twice" in reasons[nm + 1]
    assert "px apart" in reasons[nm + 2] and "px apart" in reasons[int(k[1])]
    dang, dpos = compare(r, truth)
    assert dang < 1.0


def test_photos_without_common_points():
    from solver.project import ProjectError
    project, truth = simulate.hattori_stereo()
    mk = project.marks
    keep = ~((mk.photo == 1) & np.isin(mk.point, mk.point[mk.photo == 0]))
    keep[np.flatnonzero(mk.photo == 1)[:5]] = True  # photo 2 keeps five marks of points of photo 1 ...
    pt = mk.point.copy()
    pt[np.flatnonzero(mk.photo == 1)[:5]] += 100  # ... under other point ids
    ids = list(project.point_ids) + [f"x{k}" for k in range(200)]
    with pytest.raises(ProjectError, match="no two photos share a point: the first pair needs at least 8 common "
                                           r"points \(2 photos with marks\)"):
        approximate(replace(project, point_ids=ids, marks=replace(mk, point=pt)).with_marks(
            replace(mk, point=pt).subset(keep)))


# -- control, DLT and the user frame -------------------------------------------------------------
def test_photos_seeing_control_are_oriented_by_the_dlt():
    project, truth = simulate.hattori_convergent()
    from solver.project import Control
    ctrl = np.arange(0, 63, 4)
    C = Control(ctrl, truth["xyz"][ctrl], np.zeros((len(ctrl), 3)))
    r = approximate(replace(project, control=C))
    assert r.photo_ok.all()
    assert sum(m.startswith("dlt") for m in r.method) >= 2
    err = np.linalg.norm(r.X0 - truth["X0"], axis=1)
    assert err.max() < 0.05  # m, at about 7 m
    assert "control" in r.datum


def test_user_frame():
    project, truth = simulate.hattori_convergent()
    o, x, p = 0, 1, 2
    dist = float(np.linalg.norm(truth["xyz"][3] - truth["xyz"][4]))
    F = UserFrame(origin=o, x_axis=x, plane=p, distance_a=3, distance_b=4, distance=dist)
    r = approximate(replace(project, frame=F))
    assert np.allclose(r.xyz[o], 0, atol=1e-9)
    assert abs(r.xyz[x][1]) < 1e-9 and abs(r.xyz[x][2]) < 1e-9 and r.xyz[x][0] > 0
    assert abs(r.xyz[p][2]) < 1e-9 and r.xyz[p][1] > 0
    assert np.linalg.norm(r.xyz[3] - r.xyz[4]) == pytest.approx(dist, rel=1e-9)
    # distances are true to scale
    d_true = np.linalg.norm(truth["xyz"][10] - truth["xyz"][40])
    assert np.linalg.norm(r.xyz[10] - r.xyz[40]) == pytest.approx(d_true, rel=0.01)
    assert "user frame" in r.datum


# -- the real calibration project ----------------------------------------------------------------------
# -- an unknown lens: c from EXIF a few percent off, no distortion --------------------------------
def _user_start(project, c_factor):
    """The start a user has: c off by c_factor, principal point and distortion 0."""
    cam = project.cameras[0]
    p = np.zeros_like(cam.params)
    p[0] = cam.params[0] * c_factor
    return replace(project, cameras=[replace(cam, params=p)])


@pytest.mark.parametrize("c_factor", [1.04, 0.96])
def test_facade_with_strong_distortion_from_exif_c(c_factor):
    # 28 photos of a 30 x 15 m facade from the street, 7152 x 5368 px, about 170 px of
    # radial distortion in the corners: without estimating the lens the approximation
    # was 5.8 deg and 10.9 % (c 4 % long) / 4.7 deg and 6.7 % (short) off
    project, truth = simulate.facade_network()
    assert project.n_photos == 28 and project.cameras[0].width_px == 7152
    r = approximate(_user_start(project, c_factor))
    assert r.photo_ok.all() and r.point_ok.all()
    dang, dpos = compare(r, truth)
    assert dang < 1.0 and dpos < 0.01
    c, k1 = r.camera_params[0, 0], r.camera_params[0, 3]
    assert abs(c / 20.0 - 1) < 0.01 and abs(k1 / -1e-4 - 1) < 0.1
    assert r.rms_px < 1.0


@pytest.mark.parametrize("network, c_factor", [
    # 20 photos of a flat 1 x 1 m target, about 220 px of radial distortion in the corners,
    # c 3 % short: 0.5 deg and 4.6 % off without estimating the lens
    (dict(n_photos=20, n_points=120, planar=True, rng=6, k1=-1.5e-3, k2=5e-6), 0.97),
    # 60 photos, 600 points (36000 marks), about 180 px of radial distortion, c 5 % long:
    # 0.4 deg and 4.4 % off without estimating the lens
    (dict(n_photos=60, n_points=600, rng=11, k1=-1.2e-3, k2=3e-6), 1.05)])
def test_ring_networks_with_strong_distortion_from_exif_c(network, c_factor):
    project, truth = simulate.ring_network(**network)
    r = approximate(_user_start(project, c_factor))
    assert r.photo_ok.all() and r.point_ok.all()
    dang, dpos = compare(r, truth)
    assert dang < 1.0 and dpos < 0.01
    assert abs(r.camera_params[0, 0] / 12.0 - 1) < 0.01


def test_interior_the_network_cannot_determine_is_held():
    # vertical photos of flat terrain do not fix c: the camera asks for c, x0, y0, k1, k2,
    # the approximation keeps the given values instead of letting them drift
    project, truth = simulate.aerial_block(3, 8, rng=7)
    cam = replace(project.cameras[0], estimate=("c", "x0", "y0", "k1", "k2"))
    r = approximate(_user_start(replace(project, cameras=[cam]), 1.04))
    assert r.photo_ok.all()
    assert np.array_equal(r.camera_params[0], _user_start(replace(project, cameras=[cam]), 1.04).cameras[0].params)
    dang, _ = compare(r, truth)
    assert dang < 0.5


def test_camcal_without_control_from_the_guess(shared):
    from solver.io.tables import read_project
    folder = shared / "data" / "camcal"
    project = read_project(str(folder)).without_control()
    assert project.cameras[0].c == 7.5 and not np.any(project.cameras[0].params[3:])
    r = approximate(project)
    assert r.photo_ok.all(), r.unoriented
    assert r.point_ok.all()
    # the sheet's corner targets, compared after a similarity with their known positions
    full = read_project(str(folder))
    C = full.control
    s, R, t = similarity_transform(r.xyz[C.point], C.xyz)
    err = np.linalg.norm(s * r.xyz[C.point] @ R.T + t - C.xyz, axis=1)
    # m, on a 1 m sheet, with 116 px of distortion unknown at the start (3 mm before the lens
    # was estimated as the network grew)
    assert err.max() < 0.0015
    assert r.rms_px < 0.5
    # the lens as approximated, against the adjustment's (DBAT: c 7.457 mm, k1 4.59e-3)
    assert abs(r.camera_params[0, 0] / 7.457 - 1) < 0.005 and abs(r.camera_params[0, 3] / 4.59e-3 - 1) < 0.2


def test_camcal_approximation_against_its_adjustment(shared):
    # from c = 7.5 mm and no distortion the approximation was 2.9 deg and 5.8 % of the
    # distance off the adjusted network; with the lens estimated as it grows, 0.12 deg, 0.12 %
    from solver.io.tables import read_project
    from solver.pipeline import solve
    project = read_project(str(shared / "data" / "camcal"))
    ref = solve(project)
    r = approximate(project.without_control())
    dang, dpos = compare(r, {"xyz": ref.xyz, "R": ref.R, "X0": ref.X0})
    assert dang < 0.5 and dpos < 0.005


def test_cli_approx_only_no_control(shared, tmp_path):
    out = tmp_path / "a.json"
    env = dict(os.environ, PYTHONPATH=str(REPO))
    p = subprocess.run([sys.executable, "-m", "solver", "solve", str(shared / "data" / "camcal"), "--no-control",
                        "--approx-only", "-o", str(out)], cwd=REPO, env=env, capture_output=True, text=True,
                       timeout=120)
    assert p.returncode == 0, p.stderr
    d = json.loads(out.read_text())
    assert d["stage"] == "approximation" and len(d["photos"]) == 21 and not d["unoriented"]
    assert all(ph["method"] for ph in d["photos"].values())
    assert d["datum"]


def test_adjustment_converges_from_c_15_percent_off():
    from solver.pipeline import solve
    project, truth = simulate.hattori_convergent(estimate=("c", "x0", "y0", "k1"))
    cam = project.cameras[0]
    for f in (0.85, 1.15):
        p = cam.params.copy()
        p[0] *= f
        r = solve(replace(project, cameras=[replace(cam, params=p)]))
        assert r.converged
        assert r.camera_params[0, 0] == pytest.approx(truth["camera_params"][0, 0], abs=0.01)


# -- Okamoto's DLT for photos with enough control ----------------------------------------------
def _okamoto_project(estimate=("c", "x0", "y0", "k1"), k1=-5e-4):
    """8 photos, 1.5 m from a 1 x 1 x 0.3 m field (c = 12 mm, up to ~25 px of radial
    distortion); every fifth point a full control point (about 12 per photo); the
    camera table gives no distortion and no principal point offset."""
    from solver.project import Control
    proj, truth = simulate.ring_network(n_photos=8, n_points=60, sigma_px=0.3, rng=4, radius=1.5,
                                        estimate=estimate, k1=k1, k2=0.0, p1=0.0, p2=0.0)
    cam = proj.cameras[0]
    p0 = cam.params.copy()
    p0[1:] = 0.0
    ctrl = np.arange(0, proj.n_points, 5)
    proj = replace(proj, cameras=[replace(cam, params=p0)],
                   control=Control(ctrl, truth["xyz"][ctrl], np.zeros((len(ctrl), 3))))
    return proj, truth


def test_photos_with_control_oriented_by_okamoto_with_distortion():
    from solver.approximation.control import control_start
    from solver.approximation.network import GROW_FRACTION
    from solver.approximation.observations import Observations
    from solver.approximation.state import Network
    proj, truth = _okamoto_project()
    r = approximate(proj)
    assert r.photo_ok.all()
    assert all(m_.startswith("dlt (Okamoto, with distortion k1") for m_ in r.method)
    # the first value of k1 comes from Okamoto's DLT (before the radial fit of the network)
    params = np.array([c.params for c in proj.cameras], float)
    obs = Observations(proj, params)
    net = Network.empty(proj.n_photos, proj.n_points)
    assert control_start(net, obs, obs.valid.copy(), obs.growth_threshold(GROW_FRACTION)) is not None
    assert abs(obs.params[0, 3] / -5e-4 - 1) < 0.05
    assert abs(r.camera_params[0, 3] / -5e-4 - 1) < 0.02
    dang, dpos = compare(r, truth)
    assert dang < 0.3 and dpos < 0.003


def test_okamoto_not_used_when_the_camera_keeps_its_distortion():
    proj, truth = _okamoto_project(estimate=("c",), k1=0.0)
    r = approximate(proj)
    assert r.photo_ok.all()
    assert all(m_.startswith("dlt (Bopp & Krauss") for m_ in r.method)
    assert r.camera_params[0, 3] == 0.0
