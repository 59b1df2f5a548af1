"""PhotoModeler's table exports: import the sample, refuse corrupt files whole."""
from pathlib import Path

import numpy as np
import pytest

from solver.io import photomodeler as pm
from solver.project import ProjectError

SHARED = Path(__file__).resolve().parents[2] / ".." / "shared" / "data"
PM = SHARED / "pm-csv-sample"
CAMCAL = SHARED / "camcal"
if not (PM / "fixed-no-orient-2dpts.txt").exists():
    pytest.skip(f"shared data not found at {PM} (../shared beside the repository)", allow_module_level=True)

F2D, F3D = PM / "fixed-no-orient-2dpts.txt", PM / "fixed-no-orient-3dpts.txt"
REPORT, CTRL = PM / "fixed-no-orient-pmreport.txt", PM / "ctrlpts-fixed.txt"
EXPORT = CAMCAL / "dbat" / "camcal-pmexport.txt"


def _raw_marks():
    """The 2D table read naively, for comparison."""
    rows = {}
    lines = F2D.read_text().splitlines()
    start = next(i for i, ln in enumerate(lines) if ln.startswith("Object Point ID"))
    for ln in lines[start + 1:]:
        if ln.strip():
            f = ln.split(",")
            rows[(f[1], f[0])] = (float(f[2]), float(f[3]))
    return rows


def _project(**kw):
    return pm.read_photomodeler(F2D, F3D, CTRL, REPORT, camera=pm.read_pm_export_camera(EXPORT),
                                images_dir=CAMCAL / "images", **kw)


def test_sample_marks_are_the_file():
    P = _project()
    raw = _raw_marks()
    assert len(P.marks) == len(raw) == 2074
    got = {(P.photos[P.marks.photo[i]].id, P.point_ids[P.marks.point[i]]): tuple(P.marks.xy_px[i])
           for i in range(len(P.marks))}
    assert got.keys() == raw.keys()
    assert max(abs(got[k][0] - raw[k][0]) + abs(got[k][1] - raw[k][1]) for k in raw) == 0.0
    assert P.n_photos == 21 and P.n_points == 100
    assert np.all(P.marks.sigma_px == 0.1)  # LSM circular targets are sub-pixel marks
    # photo names from the report, found in the images folder
    assert P.photos[0].path.endswith("P8250021.JPG")
    assert (Path(P.root) / P.photos[20].path).resolve() == (CAMCAL / "images" / "P8250041.JPG").resolve()
    # control from the control file: the four corners, held fixed
    ids = [P.point_ids[j] for j in P.control.point]
    assert ids == ["1001", "1002", "1003", "1004"]
    assert np.array_equal(P.control.xyz, [[0, 1, 0], [1, 1, 0], [0, 0, 0], [1, 0, 0]])
    assert np.all(P.control.sigma == 0)


def test_control_from_the_3d_table_equals_the_control_file():
    a = _project()
    b = pm.read_photomodeler(F2D, F3D, None, REPORT, camera=pm.read_pm_export_camera(EXPORT))
    assert [a.point_ids[j] for j in a.control.point] == [b.point_ids[j] for j in b.control.point]
    assert np.array_equal(a.control.xyz, b.control.xyz) and np.array_equal(a.control.sigma, b.control.sigma)


def test_same_marks_as_camcal_tables():
    """The sample is the camcal project measured in PhotoModeler: same marks."""
    from solver.io.tables import read_project
    Q = read_project(CAMCAL)
    P = _project()
    key = lambda R, i: (R.photos[R.marks.photo[i]].id, R.point_ids[R.marks.point[i]])
    q = {key(Q, i): Q.marks.xy_px[i] for i in range(len(Q.marks))}
    p = {key(P, i): P.marks.xy_px[i] for i in range(len(P.marks))}
    assert p.keys() == q.keys()
    assert max(np.abs(p[k] - q[k]).max() for k in p) < 1e-4  # the tables round to 4 decimals


def test_points_table_and_report():
    pts = pm.read_points_table(F3D)
    assert len(pts) == 100
    assert pts["1001"]["type"] == "Control" and np.all(pts["1001"]["precision"] == 0)
    assert np.allclose(pts["2"]["xyz"], [0.285721, 1.143037, -0.000990])
    assert np.allclose(pts["2"]["precision"], [0.000044, 0.000043, 0.000075])
    rep = pm.read_report(REPORT)
    assert rep["photos"]["1"] == "P8250021.JPG" and len(rep["photos"]) == 21
    assert (rep["cameras"][0]["width_px"], rep["cameras"][0]["height_px"]) == (2272, 1704)
    assert pm.report_camera(rep) is None  # calibration off: the report lists no calibration


def test_camera_conversion():
    """PhotoModeler's camera (principal point from the top-left, y down; format in mm) in our model."""
    cam = pm.read_pm_export_camera(EXPORT)
    assert (cam.width_px, cam.height_px) == (2272, 1704)
    assert cam.pixel_mm == pytest.approx(5.43764 / 1704)
    assert cam.params[0] == 7.4653
    # principal point 3.6173 / 2.6128 mm from the top-left corner, y down
    pp_px = (3.6173 / (7.25319 / 2272), 2.6128 / (5.43764 / 1704))
    from solver.sensor.camera import image_to_pixel
    assert np.allclose(image_to_pixel(cam.params[1:3], cam), pp_px)
    # the coefficients carry over with their signs (see the module and test_pm_solve)
    assert cam.params[3] == 0.00498 and cam.params[6] == -0.00006 and cam.params[7] == -0.00004
    assert cam.params[8] == pytest.approx(7.25319 / 2272 / (5.43764 / 1704) - 1)
    # a point 2 mm right of and 1.5 mm below the principal point: the correction
    # with PhotoModeler's values (y up) equals ours
    from solver.sensor.camera import pixel_to_image, undistort
    xpm, ypm = 3.6173 + 2.0, 2.6128 + 1.5
    K1, K2, P1, P2 = 0.00498, -0.0001, -0.00006, -0.00004
    xb, yb = 2.0, -1.5
    r2 = xb * xb + yb * yb
    ix = xb + xb * (K1 * r2 + K2 * r2 * r2) + P1 * (r2 + 2 * xb * xb) + 2 * P2 * xb * yb
    iy = yb + yb * (K1 * r2 + K2 * r2 * r2) + P2 * (r2 + 2 * yb * yb) + 2 * P1 * xb * yb
    px = (xpm / (7.25319 / 2272), ypm / (5.43764 / 1704))
    ours = undistort(pixel_to_image(np.array(px), cam), cam.params)
    # x differs by the aspect approximation (see the module): b1 * xb * d(dx)/dxb = 5.7e-5 mm here
    assert ours[0] == pytest.approx(ix, abs=6e-5)
    assert ours[1] == pytest.approx(iy, abs=3e-5)
    # with square pixels the conversion is exact
    sq = pm.pm_camera(2272, 1704, 7.4653, (3.6173, 2.6128), (5.43764 / 1704 * 2272, 5.43764), (K1, K2), (P1, P2))
    px = (xpm / (5.43764 / 1704), ypm / (5.43764 / 1704))
    ours = undistort(pixel_to_image(np.array(px), sq), sq.params)
    assert np.allclose(ours, [ix, iy], atol=1e-12, rtol=0)


def test_dbat_report_calibration():
    rep = pm.read_report(CAMCAL / "dbat" / "camcal-dbat-report.txt")
    cam = pm.report_camera(rep)
    assert cam.params[0] == 7.457
    assert cam.params[8] == pytest.approx(0.000389598, rel=2e-3)  # DBAT's aspect term


# -- corrupt files -------------------------------------------------------------------------------
def _copy(tmp_path, edit2d=None, edit3d=None, editctrl=None):
    d = tmp_path / "pm"
    d.mkdir(parents=True)
    for src, edit in ((F2D, edit2d), (F3D, edit3d), (CTRL, editctrl), (REPORT, None)):
        text = src.read_bytes().decode()  # keep PhotoModeler's \r\r\n line ends
        (d / src.name).write_bytes((edit(text) if edit else text).encode())
    return d


def _read(d):
    return pm.read_photomodeler(d / F2D.name, d / F3D.name, d / CTRL.name, d / REPORT.name,
                                camera=pm.read_pm_export_camera(EXPORT))


def _line_of(text, start):
    return next(i for i, ln in enumerate(text.splitlines(), 1) if ln.startswith(start))


@pytest.mark.parametrize("case, edit, expect", [
    ("truncated line", lambda t: t.replace("2,5,330.056929,836.292587,0.048372,-0.022235,0.053238,LSM Circular,"
                                           "Default,White, ", "2,5,330.05"),
     "line {n}, column 4 (Y (pixels)): a value is required"),
    ("non-number", lambda t: t.replace("2,5,330.056929,", "2,5,33O.056929,"),
     "line {n}, column 3 (X (pixels)): '33O.056929' is not a number"),
    ("unknown photo", lambda t: t.replace("2,5,330.056929,", "2,55,330.056929,"),
     "line {n}, column 2 (Photo #): photo 55 is not among the photos"),
    ("duplicate mark", lambda t: t.replace("2,5,330.056929,", "2,4,330.056929,"),
     "line {n}: point 2 is marked twice on photo 4"),
])
def test_corrupt_2d_table(tmp_path, case, edit, expect):
    d = _copy(tmp_path, edit2d=edit)
    n = 5 + 4  # header on line 4, the fifth mark of point 2 on line 9
    with pytest.raises(ProjectError) as e:
        _read(d)
    assert F2D.name in str(e.value) and expect.format(n=n) in str(e.value), str(e.value)


def test_missing_column_and_empty(tmp_path):
    d = _copy(tmp_path, edit2d=lambda t: t.replace("Y (pixels),", "Y (pix),"))
    with pytest.raises(ProjectError, match=r"fixed-no-orient-2dpts.txt, line 4: missing column\(s\) Y \(pixels\)"):
        _read(d)
    (d / F2D.name).write_text("")
    with pytest.raises(ProjectError, match="2dpts.txt: the file is empty"):
        _read(d)
    (d / F2D.name).write_text("Project Units: meters\n\n1,2,3\n")
    with pytest.raises(ProjectError, match="no header row starting with 'Object Point ID'"):
        _read(d)


def test_corrupt_3d_and_control(tmp_path):
    d = _copy(tmp_path, editctrl=lambda t: t.replace("1003, CP3, 0.00, 0.00", "1003, CP3, 0.00, zero"))
    with pytest.raises(ProjectError, match=r"ctrlpts-fixed.txt, line 4, column 4 \(Y\): 'zero' is not a number"):
        _read(d)
    d = _copy(tmp_path / "b", edit3d=lambda t: t.replace("0.285721,1.143037", "0.285721,"))
    with pytest.raises(ProjectError, match=r"3dpts.txt, line 5, column 5 \(Y \(project units\)\): a value is"):
        pm.read_points_table(d / F3D.name)


def test_no_camera_is_a_clear_error():
    with pytest.raises(ProjectError, match="carry no camera .the report lists no calibration"):
        pm.read_photomodeler(F2D, F3D, CTRL, REPORT)


# -- the sample solved ----------------------------------------------------------------------------
def test_pm_sample_solved_within_photomodelers_precisions():
    """Imported with PhotoModeler's calibration (held fixed, as in its project) and
    solved: the points agree with PhotoModeler's coordinates within its stated
    precisions, and the residuals are PhotoModeler's (RMS 0.229 px in its report)."""
    from solver.pipeline import solve
    P = _project()
    r = solve(P, keep_flagged=True)  # PhotoModeler keeps every mark
    assert r.converged
    v = np.linalg.norm(r.residuals_px[r.used_marks], axis=1)
    assert np.sqrt(np.mean(v ** 2)) == pytest.approx(0.229, abs=0.001)  # "Overall RMS: 0.229 pixels"
    pts = pm.read_points_table(F3D)
    free = [j for j, pid in enumerate(P.point_ids) if pts[pid]["type"] != "Control"]
    assert len(free) == 96
    d = np.array([r.xyz[j] - pts[P.point_ids[j]]["xyz"] for j in free])
    prec = np.array([pts[P.point_ids[j]]["precision"] for j in free])
    z = d / prec
    assert np.all(np.abs(z) < 2.0), np.abs(z).max(axis=0)  # every coordinate within 2 of PM's sigmas
    assert np.all(np.mean(np.abs(z) <= 1, axis=0) >= 0.9)  # at least 90 % within one sigma
    assert np.all(np.sqrt(np.mean(z ** 2, axis=0)) < 0.6)
    # our precisions are PhotoModeler's, within 10 %
    if r.xyz_std is not None:
        ratio = np.median(np.array([r.xyz_std[j] for j in free]) / prec, axis=0)
        assert np.all(np.abs(ratio - 1) < 0.1), ratio


def test_decentring_signs_match_dbat_and_photomodeler():
    """Our self-calibration of camcal (y up) finds DBAT's P1, P2 with their signs,
    so PhotoModeler's/DBAT's coefficients carry over unchanged."""
    from solver.pipeline import solve
    from solver.io.tables import read_project
    r = solve(read_project(CAMCAL), keep_flagged=True)  # as DBAT: every mark
    dbat = pm.report_camera(pm.read_report(CAMCAL / "dbat" / "camcal-dbat-report.txt"))
    for k in (6, 7):  # p1, p2
        assert r.camera_params[0, k] == pytest.approx(dbat.params[k], rel=0.05)
    assert r.camera_params[0, 0] == pytest.approx(7.457, abs=0.002)  # DBAT: 7.457 +- 0.00105 mm
