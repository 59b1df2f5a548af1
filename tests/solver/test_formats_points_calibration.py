"""Points CSV and camera calibration files: round trips and refusals."""

import numpy as np
import pytest

from solver import simulate
from solver.io import calibration as calib
from solver.io.points_csv import read_points_csv, write_points_csv
from solver.project import ProjectError
from solver.result import empty_result


def _result():
    P, truth = simulate.ring_network(n_photos=6, n_points=20, rng=1)
    from solver.project import Control
    P.control = Control(np.array([0, 1]), truth["xyz"][[0, 1]] + 0.001, np.zeros((2, 3)))
    r = empty_result(P)
    r.xyz, r.point_ok[:] = truth["xyz"].copy(), True
    r.point_ok[19] = False
    r.photo_ok[:] = True
    r.used_marks = np.ones(len(P.marks), bool)
    r.xyz_std = np.full((20, 3), 1e-4)
    r.xyz_std[2] = np.nan
    r.camera_params = np.array([c.params for c in P.cameras])
    r.camera_std = np.full((1, 10), np.nan)
    r.camera_std[0, :3] = [0.001, 0.0008, 0.0009]
    r.camera_corr = {0: (["c", "x0"], np.array([[1.0, 0.3], [0.3, 1.0]]))}
    r.sigma0, r.rms_px = 1.1, 0.3
    return r


def test_points_csv_round_trip(tmp_path):
    r = _result()
    n = write_points_csv(r, tmp_path / "points.csv")
    assert n == 19
    back = read_points_csv(tmp_path / "points.csv")
    assert len(back) == 19 and r.project.point_ids[19] not in back
    pid = r.project.point_ids[5]
    assert np.array_equal(back[pid]["xyz"], r.xyz[5]) and np.allclose(back[pid]["std"], 1e-4)
    assert back[pid]["rays"] == r.point_rays()[5] and back[pid]["kind"] == "point"
    c = back[r.project.point_ids[0]]
    assert c["kind"] == "control" and np.allclose(c["diff"], -0.001)
    assert np.all(np.isnan(back[r.project.point_ids[2]]["std"]))


def test_points_csv_errors(tmp_path):
    p = tmp_path / "p.csv"
    p.write_text("point,X,Y\n1,2,3\n")
    with pytest.raises(ProjectError, match=r"p.csv, line 1: missing column\(s\) Z"):
        read_points_csv(p)
    p.write_text("point,X,Y,Z\n1,2,3,x\n")
    with pytest.raises(ProjectError, match=r"p.csv, line 2, column 4 \(Z\): 'x' is not a number"):
        read_points_csv(p)


def test_calibration_round_trip(tmp_path):
    r = _result()
    data = calib.calibration_from_result(r, 0, name="Test body + 12 mm", note="ring")
    path = tmp_path / "cam.json"
    calib.write_calibration(path, data)
    cam = calib.load_camera(path, id="A")
    src = r.project.cameras[0]
    assert cam.id == "A" and (cam.width_px, cam.height_px, cam.pixel_mm) == (src.width_px, src.height_px,
                                                                              src.pixel_mm)
    assert np.array_equal(cam.params, r.camera_params[0]) and cam.estimate == ()
    d = calib.read_calibration(path)
    assert d["camera"]["std"]["c_mm"] == 0.001 and d["source"]["sigma0"] == 1.1 and d["version"] == 1
    assert d["units"] == {"length": "mm", "image": "px"}
    prior = calib.load_camera(path, std_as_prior=True).prior_sigma
    assert prior[0] == 0.001 and np.isnan(prior[5])


@pytest.mark.parametrize("edit, expect", [
    (lambda t: t[:-20], r"cam.json, line \d+, column \d+: not valid JSON"),
    (lambda t: t.replace('"version": 1', '"version": 7'), "version 7; this version reads up to 1"),
    (lambda t: t.replace('"format": "cr_photogrammetry camera calibration"', '"format": "x"'),
     "not a camera calibration file"),
    (lambda t: t.replace('"width_px": 3000', '"width_px": -3'), "camera.width_px must be a positive number"),
    (lambda t: t.replace('"k1"', '"kk1"'), "unknown parameter camera.params.kk1"),
    (lambda t: "", "cam.json: the file is empty"),
])
def test_calibration_refusals(tmp_path, edit, expect):
    path = tmp_path / "cam.json"
    calib.write_calibration(path, calib.calibration_from_result(_result()))
    path.write_text(edit(path.read_text()))
    with pytest.raises(ProjectError, match=expect):
        calib.read_calibration(path)
