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


def _raw_2d(columns=(2, 3)):
    """The 2D table read naively, for comparison: {(photo, point): the given columns as floats}."""
    rows = {}
    lines = F2D.read_text().splitlines()
    start = next(i for i, ln in enumerate(lines) if ln.startswith("Object Point ID"))
    for ln in lines[start + 1:]:
        if ln.strip():
            f = ln.split(",")
            rows[(f[1], f[0])] = tuple(float(f[j]) for j in columns)
    return rows


def _raw_marks():
    return _raw_2d()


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
     "line {n}, column 4 (Y (pixels)): the line ends after 3 values, but the header (line 4) has 11"),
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
OWN_CAMERA = PM / "fixed-no-orient-pmexport.txt"


def _solve_keeping_flags(P):
    """A solve whose solution keeps every mark, as PhotoModeler's does."""
    from solver.pipeline import solve
    try:
        return solve(P, keep_flagged=True)
    except TypeError as e:  # a solver whose default keeps the flagged marks
        if "keep_flagged" not in str(e):
            raise
        return solve(P)


def _pm_residuals():
    """PhotoModeler's residual of every mark (its 2D table), on the photo, x right and y down
    (PhotoModeler's x residual is computed minus measured)."""
    return {k: (-vx, vy) for k, (vx, vy) in _raw_2d((4, 5)).items()}


def test_pm_sample_solved_with_its_own_camera():
    """Imported with the project's own camera (the template export, held fixed as in
    PhotoModeler) and solved: every point within 0.1 of PhotoModeler's sigmas, our
    precisions PhotoModeler's within 1 %, and the residuals PhotoModeler's.

    RMS definitions: PhotoModeler's "Overall RMS: 0.229 pixels" is the RMS of the
    length of the residual vector of each mark ON THE PHOTO (its 2D table's
    "Residual Vector"); computed the same way from our solution (the measured
    mark minus the projection of the solved point through the camera and its
    distortion) it is 0.2292 px.  The result's ``rms_px`` is per coordinate and
    in the corrected (ideal) image, pixel for pixel, so it is larger by the
    local scale of the distortion (1.04 here) and smaller by sqrt(2)."""
    from solver.sensor import camera as cm
    P = pm.read_photomodeler(F2D, F3D, CTRL, REPORT, camera=pm.read_pm_export_camera(OWN_CAMERA))
    assert P.cameras[0].params[0] == 7.4693 and P.cameras[0].estimate == ()
    r = _solve_keeping_flags(P)
    assert r.converged
    pts = pm.read_points_table(F3D)
    free = [j for j, pid in enumerate(P.point_ids) if pts[pid]["type"] != "Control"]
    assert len(free) == 96
    z = np.array([(r.xyz[j] - pts[P.point_ids[j]]["xyz"]) / pts[P.point_ids[j]]["precision"] for j in free])
    assert np.abs(z).max() < 0.1, np.abs(z).max(axis=0)  # PhotoModeler's coordinates, to 0.03 of its sigmas
    ratio = np.median(np.array([r.xyz_std[j] for j in free]) / np.array([pts[P.point_ids[j]]["precision"]
                                                                       for j in free]), axis=0)
    assert np.all(np.abs(ratio - 1) < 0.01), ratio
    m = P.marks
    on_photo = np.full((len(m), 2), np.nan)
    for i in range(P.n_photos):
        sel = m.photo == i
        on_photo[sel] = m.xy_px[sel] - cm.project_to_pixel(P.cameras[0], r.R[i], r.X0[i], r.xyz[m.point[sel]],
                                                           r.camera_params[0])
    rms_vector = float(np.sqrt(np.mean(np.sum(on_photo ** 2, axis=1))))
    assert rms_vector == pytest.approx(0.229, abs=0.0006)  # "Overall RMS: 0.229 pixels"
    theirs = _pm_residuals()
    assert rms_vector == pytest.approx(np.sqrt(np.mean([a * a + b * b for a, b in theirs.values()])), rel=1e-3)
    v = np.array([theirs[(P.photos[m.photo[t]].id, P.point_ids[m.point[t]])] for t in range(len(m))])
    assert np.abs(on_photo - v).max() < 0.005  # mark by mark (the table prints 6 decimals of PM's solution)
    # the result's rms_px: per coordinate, in the corrected image
    assert r.rms_px == pytest.approx(np.sqrt(np.nanmean(r.residuals_px[r.used_marks] ** 2)))
    assert r.rms_px > rms_vector / np.sqrt(2)


def test_with_the_camcal_camera_the_points_move():
    """The camcal calibration (another session of the same camera) is not this
    project's: the points then move by up to 1.6 of PhotoModeler's sigmas."""
    r = _solve_keeping_flags(_project())
    P = r.project
    pts = pm.read_points_table(F3D)
    z = np.array([(r.xyz[j] - pts[pid]["xyz"]) / pts[pid]["precision"] for j, pid in enumerate(P.point_ids)
                  if pts[pid]["type"] != "Control"])
    assert 1.0 < np.abs(z).max() < 2.0


def test_decentring_signs_match_dbat_and_photomodeler():
    """Our self-calibration of camcal (y up) finds DBAT's P1, P2 with their signs,
    so PhotoModeler's/DBAT's coefficients carry over unchanged."""
    from solver.pipeline import solve
    from solver.io.tables import read_project
    r = _solve_keeping_flags(read_project(CAMCAL))  # as DBAT: every mark
    dbat = pm.report_camera(pm.read_report(CAMCAL / "dbat" / "camcal-dbat-report.txt"))
    for k in (6, 7):  # p1, p2
        assert r.camera_params[0, k] == pytest.approx(dbat.params[k], rel=0.05)
    assert r.camera_params[0, 0] == pytest.approx(7.457, abs=0.002)  # DBAT: 7.457 +- 0.00105 mm


# -- mark types, several tables, what the 3D table says -------------------------------------------
@pytest.mark.parametrize("kind, sigma", [("LSM Circular", 0.1), ("Sub-pixel Target", 0.1), ("Coded Target", 0.1),
                                         ("Centroid", 0.1), ("Non-sub-pixel", 1.0), ("Non Sub-pixel", 1.0),
                                         ("Normal", 1.0), ("SmartPoint", 1.0), ("", 1.0)])
def test_mark_type_precision(kind, sigma):
    assert pm.mark_type_sigma(kind) == sigma


def _split_2d(tmp_path):
    """The 2D table cut in two: the marks of the control points, and the others."""
    lines = [ln.rstrip("\r") for ln in F2D.read_bytes().decode().split("\n")]
    k = next(i for i, ln in enumerate(lines) if ln.startswith("Object Point ID"))
    head, rows = lines[:k + 1], [ln for ln in lines[k + 1:] if ln]
    ctrl = [ln for ln in rows if ln.split(",")[0] in ("1001", "1002", "1003", "1004")]
    other = [ln.replace("LSM Circular", "Non-sub-pixel") for ln in rows if ln not in ctrl]
    a, b = tmp_path / "ctrl-2dpts.txt", tmp_path / "smart-2dpts.txt"
    a.write_text("\n".join(head + ctrl + [""]))
    b.write_text("\n".join(head + other + [""]))
    return a, b, len(ctrl), len(other)


def test_several_2d_tables_at_once(tmp_path):
    a, b, n_ctrl, n_other = _split_2d(tmp_path)
    cam = pm.read_pm_export_camera(OWN_CAMERA)
    P = pm.read_photomodeler([b, a], F3D, CTRL, REPORT, camera=cam)
    Q = pm.read_photomodeler(F2D, F3D, CTRL, REPORT, camera=cam)
    key = lambda R: {(R.photos[R.marks.photo[i]].id, R.point_ids[R.marks.point[i]]): (*R.marks.xy_px[i],)  # noqa
                     for i in range(len(R.marks))}
    assert key(P) == key(Q) and len(P.marks) == n_ctrl + n_other == 2074
    sig = {P.point_ids[P.marks.point[i]]: P.marks.sigma_px[i] for i in range(len(P.marks))}
    assert sig["1001"] == 0.1 and sig["2"] == 1.0  # each table's mark type
    assert len(P.control) == 4
    assert any("Non-sub-pixel 1 px" in n for n in P.notes), P.notes
    # a mark in two tables is an error naming both
    with pytest.raises(ProjectError, match=r"ctrl-2dpts.txt, line \d+: point 1001 on photo \d+ is also marked in"
                                           r" ctrl-2dpts.txt, line \d+"):
        pm.read_photomodeler([a, a], F3D, CTRL, REPORT, camera=cam)


def test_points_not_used_in_processing(tmp_path):
    """PhotoModeler leaves a point that is not 'used in processing' out of its
    solution: so do we, and a control point so set becomes a check point."""
    text = F3D.read_bytes().decode()
    rows = text.split("\r\r\n")
    for k, ln in enumerate(rows):
        f = ln.split(",")
        if f[0] in ("1003", "7"):
            rows[k] = ln.replace(",Control,yes,", ",Control,no,").replace(",Regular,yes,", ",Regular,no,")
    (tmp_path / F3D.name).write_bytes("\r\r\n".join(rows).encode())
    P = pm.read_photomodeler(F2D, tmp_path / F3D.name, None, REPORT, camera=pm.read_pm_export_camera(OWN_CAMERA))
    assert "7" not in P.point_ids
    assert sorted(P.point_ids[j] for j in P.control.point) == ["1001", "1002", "1004"]
    assert [P.point_ids[j] for j in P.checkpoints.point] == ["1003"]
    assert any("not used in processing" in n for n in P.notes)


@pytest.mark.parametrize("body, expect", [
    ("1001, 0, 1, 0\n1002, 1, 1, 0\n", [(0, 1, 0, 0, 0, 0), (1, 1, 0, 0, 0, 0)]),
    ("1001, CP1, 0, 1, 0, 0.002\n1002, CP2, 1, 1, 0, -1\n", [(0, 1, 0, .002, .002, .002), (1, 1, 0, 0, 0, 0)]),
    ("1001, 0, 1, 0, 0.001, 0.002, 0.003\n1002, 1, 1, 0, 0.001, 0.002, 0.003\n",
     [(0, 1, 0, .001, .002, .003), (1, 1, 0, .001, .002, .003)]),
])
def test_control_file_layouts(tmp_path, body, expect):
    f = tmp_path / "ctrl.txt"
    f.write_text("# a control file\n" + body)
    notes = []
    rows = pm.read_control_file(f, notes)
    assert [r[1:] for r in rows] == expect
    assert ("-1" in body) == bool(notes)  # a negative precision holds the point fixed, and says so


def test_control_file_with_mixed_layouts(tmp_path):
    f = tmp_path / "ctrl.txt"
    f.write_text("1001, CP1, 0, 1, 0\n1002, 1, 1, 0\n")
    with pytest.raises(ProjectError, match=r"ctrl.txt, line 2: 4 values, but line 1 has 5"):
        pm.read_control_file(f)


def test_truncated_tables_are_errors(tmp_path):
    """A table cut off (an interrupted copy, a full disk) is an error, never a
    shorter project: PhotoModeler ends every line, so a last line without its
    line break is cut, wherever the cut falls."""
    cam = pm.read_pm_export_camera(OWN_CAMERA)
    raw = F2D.read_bytes()
    for cut in (len(raw) // 3, raw.rindex(b"\r\r\n", 0, len(raw) // 2) + 3 - 3):
        (tmp_path / F2D.name).write_bytes(raw[:cut])
        with pytest.raises(ProjectError, match=r"2dpts.txt, line \d+(, column \d+ \(.*\))?: (the file ends in the middle|the line ends)"):
            pm.read_photomodeler(tmp_path / F2D.name, F3D, CTRL, REPORT, camera=cam)
    raw3 = F3D.read_bytes()
    (tmp_path / F3D.name).write_bytes(raw3[:len(raw3) - 40])
    with pytest.raises(ProjectError, match=r"3dpts.txt, line \d+"):
        pm.read_photomodeler(F2D, tmp_path / F3D.name, None, REPORT, camera=cam)
