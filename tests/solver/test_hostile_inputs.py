"""Hostile inputs (issue 11, the red team's cases beyond test_bad_inputs.py): what a
demanding new user does to the command line, the readers, the geometry and the
outputs.  Every case asserts the exit code, that the message names the place
(file, line and column; photo, point or camera; the option), that no exception
escapes (in-process: an exception fails the test; through a subprocess: no
traceback), and that nothing was written or lost (every file of the work folder
is byte for byte what it was).

Categories: tables (files that are not files, line ends, ids, numbers out of
range), geometry (degenerate networks and control that cannot be this
project's, explained with the numbers), importers (cut at every byte of a small
file, cut mid-line, hostile XML), outputs (links, separators, read-only folders,
a full disk) and interruptions (Ctrl+C and SIGTERM: exit 130 / 143, nothing
half-written)."""
from __future__ import annotations

import errno
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from solver import simulate
from solver.cli import main
from solver.io import outputs
from solver.pipeline import solve
from solver.project import ProjectError, make_project

from test_bad_inputs import CAMCAL, JAICOV, PMS, REPO, SAMPLE, SHARED, _run, _snapshot  # noqa: E402


def _sample(tmp_path) -> Path:
    """The sample's tables (LF line ends) in tmp_path/project, an earlier result beside it."""
    d = tmp_path / "project"
    shutil.copytree(SAMPLE, d, ignore=shutil.ignore_patterns("photos", "truth.json", "README.md"))
    for p in d.glob("*.csv"):
        p.write_bytes(p.read_bytes().replace(b"\r\n", b"\n"))
    (tmp_path / "result.json").write_text('{"an earlier": "result"}\n')
    return d


def _replace(path: Path, old: str, new: str) -> None:
    raw = path.read_bytes()
    assert old.encode() in raw, (path.name, old)
    path.write_bytes(raw.replace(old.encode(), new.encode(), 1))


def _cli(capsys, *argv) -> tuple:
    """(exit code, stderr) of python -m solver in this process (an exception fails the test)."""
    code = main([str(a) for a in argv])
    return code, capsys.readouterr().err


def _refused(capsys, tmp_path, argv, expect: str, code: int = 2) -> str:
    before = _snapshot(tmp_path)
    got, err = _cli(capsys, *argv)
    assert got == code, err
    assert re.search(expect, err), err
    assert _snapshot(tmp_path) == before  # nothing written, nothing lost
    return err


def _solve_args(tmp_path, d):
    return ["solve", d, "-o", tmp_path / "result.json", "--report", tmp_path / "r.html"]


# -- tables ---------------------------------------------------------------------------------------------
def _link_loop(d):
    (d / "control.csv").unlink()
    os.symlink("control.csv", d / "control.csv")


def _link_to_nothing(d):
    (d / "checkpoints.csv").unlink()
    os.symlink("/nonexistent/checkpoints.csv", d / "checkpoints.csv")


def _two_link_loop(d):
    (d / "scalebars.csv").unlink()
    os.symlink("other.csv", d / "scalebars.csv")
    os.symlink("scalebars.csv", d / "other.csv")


def _pipe(d):
    (d / "checkpoints.csv").unlink()
    os.mkfifo(d / "checkpoints.csv")


def _device(d):
    (d / "checkpoints.csv").unlink()
    os.symlink("/dev/zero", d / "checkpoints.csv")


NOT_FILES = {  # before: a loop or a dangling link was taken for a missing optional table (the control
    # dropped without a word, exit 0); a pipe or /dev/zero was read forever
    "control.csv a link to itself": (_link_loop, r"control.csv: is a link that points back to itself"),
    "checkpoints.csv a link to nothing": (_link_to_nothing, r"checkpoints.csv: is a link to nothing "
                                                            r"\(/nonexistent/checkpoints.csv does not exist\)"),
    "scalebars.csv in a loop of two links": (_two_link_loop, r"scalebars.csv: is a link that points back to itself"),
    "checkpoints.csv a pipe": (_pipe, r"checkpoints.csv: is a device or a pipe, not a file"),
    "checkpoints.csv /dev/zero": (_device, r"checkpoints.csv: is a device or a pipe, not a file"),
}


@pytest.mark.parametrize("case", sorted(NOT_FILES))
def test_a_table_that_is_not_a_file(tmp_path, capsys, case):
    d = _sample(tmp_path)
    make, expect = NOT_FILES[case]
    make(d)
    t0 = time.perf_counter()
    _refused(capsys, tmp_path, _solve_args(tmp_path, d), expect)
    assert time.perf_counter() - t0 < 30  # not read forever


#: (file, old text, new text, the message expected): values out of range, ids that cannot be seen
OUT_OF_RANGE = [  # before: LinAlgError tracebacks from the adjustment (eigvalsh, SVD), or exit 0 silently
    ("marks.csv", ",0.1\n", ",1e-300\n", r"marks.csv, line 2, column 5 \(sigma_px\): a mark's standard deviation "
                                         r"of 1e-300 px is below 0.0001 px"),
    ("marks.csv", ",0.1\n", ",5e-324\n", r"marks.csv, line 2, column 5 \(sigma_px\): .* below 0.0001 px"),
    ("marks.csv", ",0.1\n", ",1e300\n", r"marks.csv, line 2, column 5 \(sigma_px\): a mark's standard deviation "
                                        r"of 1e\+300 px is larger than the image \(1600 px\)"),
    ("control.csv", "0.0004,0.0,0.0,0.0", "0.0004,1e-300,0,0", r"control.csv, line 2, column 5 \(sX\): a standard "
                                                               r"deviation of 1e-300 is outside"),
    ("control.csv", "1,-0.45,", "1,1e300,", r"control.csv, line 2, column 2 \(X\): 1e\+300 is larger than any "
                                            r"coordinate"),
    ("scalebars.csv", ",0.0001", ",1e-300", r"scalebars.csv, line 2, column 4 \(sigma\): a standard deviation of "
                                            r"1e-300 is outside"),
    ("scalebars.csv", ",0.9,", ",1e300,", r"scalebars.csv, line 2, column 3 \(distance\): 1e\+300 is larger"),
    ("cameras.csv", ",0.015,", ",1e-300,", r"cameras.csv, line 2: camera 'cam': a pixel of 1e-300 mm is not a "
                                           r"camera's"),
    ("cameras.csv", ",0.015,", ",1e300,", r"cameras.csv, line 2: camera 'cam': a pixel of 1e\+300 mm"),
    ("cameras.csv", ",20.0,", ",1e9,", r"cameras.csv, line 2: camera 'cam': the principal distance c = 1e\+09 mm is "
                                       r"3.33e\+07 times the image diagonal \(30 mm\)"),
    ("cameras.csv", "cam,1600,", "cam,1e18,", r"cameras.csv, line 2: camera 'cam': the image is 1e\+18 x 1200 px; "
                                              r"at most 1000000 px"),
    ("cameras.csv", "c x0 y0 k1 k2", "c c x0", r"cameras.csv, line 2, column 6 \(estimate\): c listed twice"),
    ("marks.csv", "IMG_01,6,", "IMG_01,6\u200b,", r"marks.csv, line 3, column 2 \(point\): the id .* holds an "
                                                  r"invisible character \(U\+200B ZERO WIDTH SPACE"),
    ("photos.csv", "IMG_02,cam", "IMG_02\u2060,cam", r"photos.csv, line 3, column 1 \(photo\): .*U\+2060 WORD JOINER"),
]


@pytest.mark.parametrize("file, old, new, expect", OUT_OF_RANGE, ids=[f"{c[0]} {c[2]!r}" for c in OUT_OF_RANGE])
def test_a_value_out_of_range_is_refused_at_its_cell(tmp_path, capsys, file, old, new, expect):
    d = _sample(tmp_path)
    _replace(d / file, old, new)
    _refused(capsys, tmp_path, _solve_args(tmp_path, d), expect)


def _lines_ends(d, how):
    p = d / "marks.csv"
    raw = p.read_bytes()
    if how == "mixed":  # the first lines end with a lone CR (old Mac), the rest with LF
        p.write_bytes(raw.replace(b"\n", b"\r", 5))
    elif how == "double BOM":
        p.write_bytes(b"\xef\xbb\xbf\xef\xbb\xbf" + raw)
    elif how == "header with a trailing separator":
        p.write_bytes(raw.replace(b"sigma_px\n", b"sigma_px,\n", 1))


@pytest.mark.parametrize("how", ["mixed", "double BOM", "header with a trailing separator"])
def test_files_spreadsheets_write_are_read_as_they_look(tmp_path, capsys, how):
    # before: mixed line ends merged the first lines into one header ("the column '0.1\rIMG_01' is there
    # twice"); a double BOM was "missing column(s) photo"; a header's trailing comma refused every row
    d = _sample(tmp_path)
    _lines_ends(d, how)
    code, err = _cli(capsys, "solve", d, "-o", tmp_path / "r.json", "--approx-only")
    assert code == 0, err
    import json
    r = json.loads((tmp_path / "r.json").read_text())
    assert len(r["photos"]) == 12 and len(r["points"]) == 48


def test_control_and_check_points_that_cannot_be_used_are_named(tmp_path, capsys):
    # before: a control point whose id matches no mark, and a check point of another project, were
    # dropped without a word (exit 0)
    d = _sample(tmp_path)
    _replace(d / "control.csv", "\n7,", "\nQ7,")
    _replace(d / "checkpoints.csv", "\n34,", "\nZZ34,")
    code, err = _cli(capsys, "solve", d, "-o", tmp_path / "r.json", "--approx-only")
    assert code == 0
    assert "warning: 1 control point(s) of 5 cannot be positioned, its coordinates are not used (Q7: not marked on " \
           "any photo)" in err
    assert "warning: 1 check point(s) of 2 cannot be positioned, no difference is computed for it (ZZ34: not " \
           "marked on any photo)" in err


def test_a_table_of_a_million_rows_with_a_bad_last_row(tmp_path, capsys):
    """A big table read whole before the error at its end (the fast path of good rows must not let
    a bad one through); 2 x 10^5 rows here, 10^6 in benchmarks/bench_readers.py."""
    d = _sample(tmp_path)
    n = 200_000
    photos = "".join(f"P{i:04d},cam,\n" for i in range(200))
    (d / "photos.csv").write_text("photo,camera,path\n" + photos)
    g = np.random.default_rng(0)
    xy = g.uniform([0, 0], [1600, 1200], (n, 2))
    rows = "".join(f"P{k // 1000:04d},{k % 1000},{x:.4f},{y:.4f},0.5\n" for k, (x, y) in enumerate(xy))
    (d / "marks.csv").write_text("photo,point,x_px,y_px,sigma_px\n" + rows + "P0001,X7,12.5,1O.5,0.5\n")
    for name in ("control.csv", "scalebars.csv", "checkpoints.csv"):
        (d / name).unlink()
    _refused(capsys, tmp_path, _solve_args(tmp_path, d), rf"marks.csv, line {n + 2}, column 4 \(y_px\): '1O.5' is "
                                                         r"not a number")


# -- geometry ---------------------------------------------------------------------------------------------
def _ring(n=8, npts=40, rng=0, estimate=("c",), line=False):
    g = np.random.default_rng(rng)
    if line:
        t = g.uniform(-3, 3, npts)
        xyz = np.column_stack([t, 0.3 * t, 0.1 * t])
    else:
        xyz = g.uniform([-3, -3, 0], [3, 3, 2], (npts, 3))
    cam = simulate.default_camera(c=24.0, estimate=estimate)
    X0, R = [], []
    for k in range(n):
        a = 2 * np.pi * k / n
        pos = np.array([10 * np.cos(a), 10 * np.sin(a), 6.0 + k % 2])
        X0.append(pos)
        R.append(simulate.look_at(pos, [0, 0, 0.5], roll_deg=90 * (k % 2)))
    return cam, np.array(R), np.array(X0), xyz


def _network(cam, R, X0, xyz, control=(), control_xyz=None, scalebars=()):
    P, _ = simulate.build([cam], [0] * len(R), R, X0, xyz, sigma_px=0.5, rng=1)
    names = [str(j + 1) for j in range(len(xyz))]
    cx = xyz if control_xyz is None else control_xyz
    rows = [(P.photos[P.marks.photo[k]].id, P.point_ids[P.marks.point[k]], *P.marks.xy_px[k], 0.5)
            for k in range(len(P.marks))]
    ctrl = [(names[j], *cx[j], 0.0, 0.0, 0.0) for j in control]
    bars = [(names[a], names[b], d, 0.0) for a, b, d in scalebars]
    return make_project(P.cameras, P.photos, rows, ctrl, bars)


def _refused_solve(project) -> str:
    with pytest.raises(ProjectError) as e:
        solve(project)
    return str(e.value)


def test_control_all_at_one_spot():  # before: LinAlgError (eigvalsh) in the adjustment
    cam, R, X0, xyz = _ring()
    msg = _refused_solve(_network(cam, R, X0, xyz, range(5), np.zeros_like(xyz)))
    assert msg == ("the 5 control points (1, 2, 3, 4, 5) all have the same coordinates (0, 0, 0): they cannot give "
                   "the scale or the orientation")


def test_control_in_a_left_handed_frame():  # before: not converged (exit 3) without a reason
    cam, R, X0, xyz = _ring()
    msg = _refused_solve(_network(cam, R, X0, xyz, range(8), xyz * [1, -1, 1]))
    assert msg.startswith("the control is a mirror image of the photos' geometry: the 8 control points")
    assert "is one axis of the control reversed (a left-handed frame)" in msg


def test_marks_counted_upward_with_control():
    cam, R, X0, xyz = _ring()
    P = _network(cam, R, X0, xyz, range(8))
    xy = P.marks.xy_px.copy()
    xy[:, 1] = cam.height_px - xy[:, 1]
    msg = _refused_solve(P.with_marks(replace(P.marks, xy_px=xy)))
    assert msg.startswith("the control is a mirror image") and "marks' y counted upward" in msg


@pytest.mark.parametrize("wrong, words", [
    ({3: [0.5, -0.4, 0.3]}, r"^control point 4 is 0.707 away from where the photos and the 5 other control points put "
                            r"it \(those agree to 0.000\d+; the control spans 2.89\): its coordinates or marks are "
                            r"wrong"),
    ("swap 1 2", r"^control points 1 \(5.25 away\), 2 \(5.25 away\) are far from where the photos and the 4 other"),
    ("scale 3 of 6", r"^the control does not fit the photos' geometry: the 6 control points are off by 1.42 rms "
                     r"after the best similarity \(34 % of their extent, 4.16\): 1 1.35, 2 2.05"),
])
def test_control_that_contradicts_the_photos_is_named(wrong, words):
    # before: the adjustment's Cholesky failed (a traceback) or eight marks were flagged, exit 0
    cam, R, X0, xyz = _ring()
    cx = xyz.copy()
    if wrong == "swap 1 2":
        cx[[0, 1]] = cx[[1, 0]]
    elif wrong == "scale 3 of 6":
        cx[:3] *= 2.0
    else:
        for j, d in wrong.items():
            cx[j] += d
    assert re.search(words, _refused_solve(_network(cam, R, X0, xyz, range(6), cx)))


def test_scale_bars_that_contradict_the_control_or_each_other():
    cam, R, X0, xyz = _ring()
    d = float(np.linalg.norm(xyz[10] - xyz[11]))
    msg = _refused_solve(_network(cam, R, X0, xyz, range(5), scalebars=[(10, 11, 2 * d)]))
    assert re.fullmatch(rf"scale bar 11-12 is {2 * d:g} long, but the control puts its ends 0.91\d\d apart \(a "
                        r"factor 2\): is its length right \(the unit, the points\)\?", msg), msg
    d2 = float(np.linalg.norm(xyz[12] - xyz[13]))
    msg = _refused_solve(_network(cam, R, X0, xyz, scalebars=[(10, 11, d), (12, 13, 3 * d2)]))
    assert msg.startswith("the scale bars disagree: scale bar 11-12") and "differ by a factor 0.333" in msg


@pytest.mark.parametrize("n_control", [1, 2])
def test_one_or_two_control_points_solve(n_control):
    # before: the arbitrary frame (a base of 1 unit) stayed 10x off the fixed control: not converged
    cam, R, X0, xyz = _ring()
    r = solve(_network(cam, R, X0, xyz, range(n_control)))
    assert r.converged and r.sigma0 < 1.5
    assert np.max(np.abs(r.xyz[[r.project.point_index(str(j + 1)) for j in range(n_control)]]
                         - xyz[:n_control])) < 1e-9  # the fixed control where it is
    assert any("does not fix the frame" in w for w in r.warnings)


def test_points_on_a_line():  # before: not converged after 50 iterations (exit 3), no reason
    msg = _refused_solve(_network(*_ring(line=True)))
    assert msg.startswith("the 40 points positioned lie on one straight line") and "mark points off the line" in msg


def test_a_photo_listed_twice_with_the_same_marks():  # before: SVD did not converge (a traceback)
    cam, R, X0, xyz = _ring()
    P = _network(cam, R, X0, xyz)
    m = P.marks
    rows = [(P.photos[m.photo[k]].id, P.point_ids[m.point[k]], *m.xy_px[k], 0.5) for k in range(len(m))]
    rows += [("copy", P.point_ids[m.point[k]], *m.xy_px[k], 0.5) for k in np.flatnonzero(m.photo == 0)]
    from solver.project import Photo
    r = solve(make_project(P.cameras, P.photos + [Photo("copy", 0, "")], rows))
    assert r.converged and r.photo_ok.all()


def test_a_principal_distance_a_thousand_times_too_long():  # before: the reshape traceback of issue 11
    cam, R, X0, xyz = _ring()
    P = _network(cam, R, X0, xyz)
    bad = replace(P.cameras[0], params=np.r_[24e3 * 50, P.cameras[0].params[1:]])
    msg = _refused_solve(replace(P, cameras=[bad]))
    assert msg.startswith("camera 1: the principal distance c = 1.2e+06 mm is 4e+04 times the image diagonal (30 mm)")


def test_a_self_calibration_from_two_photos_says_why_it_may_not_converge():
    cam, R, X0, xyz = _ring(n=6, estimate=("c", "x0", "y0", "k1", "k2"))
    r = solve(_network(cam, R[:2], X0[:2], xyz[:12]))
    assert any(w.startswith("camera 1 estimates c x0 y0 k1 k2 from 2 photo(s): a self-calibration needs 3 or more "
                            "photos") for w in r.warnings)


# -- importers -------------------------------------------------------------------------------------------------
def _shared_copy(tmp_path, src: Path, name: str) -> Path:
    if not src.is_dir():
        pytest.skip(f"shared data not found at {SHARED}")
    from io_support import writable_copy
    return writable_copy(src, tmp_path / name, ignore=shutil.ignore_patterns("*.htm"))


def _every_cut(path: Path, read, full: int, tail: int = 10 ** 9, step: int = 1):
    """Cut ``path`` at every byte (of its last ``tail`` bytes, every ``step``-th before): each
    read is refused (ProjectError) or, cut at the end of a line, the project of the lines before
    it; never a traceback, never a cut row taken."""
    raw = path.read_bytes()
    for k in sorted(set(range(0, len(raw), step)) | set(range(max(0, len(raw) - tail), len(raw)))):
        path.write_bytes(raw[:k])
        try:
            P = read()
        except ProjectError:
            continue
        assert k == 0 or raw[k - 1:k] in (b"\n", b"\r") or len(P.marks) == full, (path.name, k, raw[max(0, k - 20):k])
    path.write_bytes(raw)


def test_photomodeler_control_file_cut_at_every_byte(tmp_path):
    from solver.io.photomodeler import read_control_file
    d = _shared_copy(tmp_path, PMS, "pm")
    p = d / "ctrlpts-fixed.txt"
    full = len(read_control_file(p))
    raw = p.read_bytes()
    for k in range(len(raw)):
        p.write_bytes(raw[:k])
        try:
            rows = read_control_file(p)
        except ProjectError:
            continue
        assert raw[k - 1:k] in (b"\n", b"\r") or len(rows) == full, k


@pytest.mark.parametrize("rel, tail, step", [("images/images.txt", 40, 37), ("reference/camcal-fixed.txt", 999, 1)])
def test_dbat_lists_cut_at_every_byte(tmp_path, rel, tail, step):
    from solver.io.dbat import read_dbat
    d = _shared_copy(tmp_path, CAMCAL / "dbat", "dbat")
    read = lambda: read_dbat(d / "camcaldemo.xml", dbat_dir=str(d))  # noqa: E731
    _every_cut(d / rel, read, len(read().marks), tail, step)


def test_dbat_script_cut_at_every_byte(tmp_path):
    from solver.io.dbat import read_dbat
    d = _shared_copy(tmp_path, CAMCAL / "dbat", "dbat")
    p = d / "camcaldemo.xml"
    raw = p.read_bytes()
    for k in range(0, len(raw), 7):
        p.write_bytes(raw[:k])
        with pytest.raises(ProjectError):  # XML cut anywhere is not well-formed
            read_dbat(p, dbat_dir=str(d))


def test_jaicov_camera_file_cut_at_every_byte(tmp_path):
    from solver.io.jaicov import read_ior
    d = _shared_copy(tmp_path, JAICOV, "jaicov")
    p = d / "example.ior"
    raw = p.read_bytes()
    for k in range(len(raw)):  # five lines of numbers: a cut anywhere is refused, even at a line's end
        p.write_bytes(raw[:k])
        with pytest.raises(ProjectError):
            read_ior(p)


def test_jaicov_scale_file_cut_at_every_byte(tmp_path):
    from solver.io.jaicov import read_jaicov
    d = _shared_copy(tmp_path, JAICOV, "jaicov")
    read = lambda: read_jaicov(d / "example.ior")  # noqa: E731
    full = read()
    p = d / "example.scale"
    raw = p.read_bytes()
    for k in range(1, len(raw)):
        p.write_bytes(raw[:k])
        with pytest.raises(ProjectError):  # one line: cut anywhere, it is refused
            read()
    assert len(full.scalebars) == 1


@pytest.mark.parametrize("kind, rel", [("dbat", "measurements/markpts.txt"), ("jaicov", "example.obc"),
                                       ("jaicov", "example.phc"), ("jaicov", "example.eor")])
def test_a_list_cut_mid_line_is_refused(tmp_path, capsys, kind, rel):
    # before: DBAT's marks and JAICOV's files cut in the last line's last number were taken shorter
    # (a cut .obc dropped the marks of every point after the cut: 548 of 9972 marks, exit 0)
    src, stem = (CAMCAL / "dbat", "camcaldemo.xml") if kind == "dbat" else (JAICOV, "example.ior")
    d = _shared_copy(tmp_path, src, kind)
    p = d / rel
    raw = p.read_bytes()
    cut = raw.index(b".", len(raw) // 3) + 2  # in a number
    cut = raw.index(b"\n", cut) - 1  # the line's last character
    p.write_bytes(raw[:cut])
    out = tmp_path / "tables"
    _refused(capsys, tmp_path, ["import", kind, d / stem, "-o", out],
             rf"{p.name}, line \d+: the file ends in the middle of this line")


def _xml(d: Path, old: str, new: str) -> None:
    _replace(d / "camcaldemo.xml", old, new)


HOSTILE_XML = {
    "external entity": ('<document', '<!DOCTYPE d [<!ENTITY x SYSTEM "file:///etc/passwd">]>\n<document',
                        r"a document type declaration"),
    "parameter entity": ('<document', '<!DOCTYPE d [<!ENTITY % x SYSTEM "http://example.com/x">%x;]>\n<document',
                         r"a document type declaration"),
    "an undefined entity": ("<name>Camcaldemo</name>", "<name>&nope;</name>", r"camcaldemo.xml, line \d+, column \d+"),
    "two roots": ("</document>", "</document><document dbat_script_version='1'/>", r"not well-formed XML"),
    "a NUL character": ("Camcaldemo", "Cam\x00caldemo", r"not a text file \(binary data\)"),
}


@pytest.mark.parametrize("case", sorted(HOSTILE_XML))
def test_hostile_dbat_scripts(tmp_path, capsys, case):
    d = _shared_copy(tmp_path, CAMCAL / "dbat", "dbat")
    old, new, expect = HOSTILE_XML[case]
    _xml(d, old, new)
    t0 = time.perf_counter()
    _refused(capsys, tmp_path, ["import", "dbat", d / "camcaldemo.xml", "-o", tmp_path / "t"], expect)
    assert time.perf_counter() - t0 < 10


def test_a_deeply_nested_or_huge_dbat_script_costs_what_its_size_warrants(tmp_path, capsys):
    from solver.io.dbat import read_dbat
    d = _shared_copy(tmp_path, CAMCAL / "dbat", "dbat")
    _xml(d, "<name>Camcaldemo</name>", "<a>" * 100_000 + "</a>" * 100_000 + "<name>" + "x" * 10_000_000 + "</name>")
    t0 = time.perf_counter()
    P = read_dbat(d / "camcaldemo.xml", dbat_dir=str(d))
    assert len(P.marks) == 2074 and time.perf_counter() - t0 < 20


@pytest.mark.parametrize("option, value, expect", [
    ("--sigma-px", "-1", r"--sigma-px: a mark's standard deviation must be positive, not -1 px"),
    ("--sigma-px", "nan", r"--sigma-px: nan is not a finite number"),
    ("--dbat-dir", "nowhere", r"--dbat-dir nowhere: folder not found"),
    ("--images", "nowhere", r"--images nowhere: folder not found"),
])
def test_import_options_are_checked(tmp_path, capsys, monkeypatch, option, value, expect):
    # before: --sigma-px -1 wrote tables with negative precisions, exit 0
    if not CAMCAL.is_dir():
        pytest.skip(f"shared data not found at {SHARED}")
    monkeypatch.chdir(tmp_path)
    _refused(capsys, tmp_path, ["import", "dbat", CAMCAL / "dbat" / "camcaldemo.xml", "-o", tmp_path / "t",
                                option, value], expect)


# -- outputs ---------------------------------------------------------------------------------------------
OUTPUTS = {
    "an empty -o": (lambda w: ["-o", ""], r"-o: no path given"),  # before: the result silently not written
    "a file name ending in a separator": (lambda w: ["-o", f"{w}/new/"], r"-o .*new/: ends with a separator"),
    "a link into a missing folder": (lambda w: (os.symlink("/nonexistent/dir/x.json", w / "dl.json"),
                                                ["-o", w / "dl.json"])[1],
                                     r"-o /nonexistent/dir/x.json: the folder /nonexistent/dir does not exist"),
    "a link onto an input table": (lambda w: (os.symlink(w / "project" / "control.csv", w / "alias.json"),
                                              ["-o", w / "alias.json"])[1], r"-o .*alias.json: is an input"),
    "a read-only folder, even for root": (lambda w: ((w / "ro").mkdir(), os.chmod(w / "ro", 0o555),
                                                     ["--report", w / "ro" / "r.html"])[2],
                                          r"--report .*ro/r.html: cannot write into .*ro \(the folder is read-only"),
    "/dev/full": (lambda w: ["-o", "/dev/full"], r"-o /dev/full: is not a regular file"),
}


@pytest.mark.parametrize("case", sorted(OUTPUTS))
def test_an_output_that_cannot_be_is_refused_before_the_solve(tmp_path, capsys, case):
    d = _sample(tmp_path)
    make, expect = OUTPUTS[case]
    args = make(tmp_path)
    try:
        err = _refused(capsys, tmp_path, ["solve", d, *args], expect)
    finally:
        os.chmod(tmp_path, 0o755)
        for p in tmp_path.iterdir():
            if p.is_dir() and not p.is_symlink():
                os.chmod(p, 0o755)
    assert "sigma0" not in err


def test_outputs_are_written_through_links_and_keep_their_permissions(tmp_path, capsys):
    # before: a link was replaced by a file (its target left old) and every output became 0600
    d = _sample(tmp_path)
    (tmp_path / "store").mkdir()
    target = tmp_path / "store" / "today.json"
    target.write_text("old\n")
    target.chmod(0o640)
    os.symlink(target, tmp_path / "link.json")
    old_umask = os.umask(0o022)
    try:
        code, err = _cli(capsys, "solve", d, "-o", tmp_path / "link.json", "--points", tmp_path / "p.csv",
                         "--approx-only")
    finally:
        os.umask(old_umask)
    assert code == 0, err
    assert (tmp_path / "link.json").is_symlink() and '"stage": "approximation"' in target.read_text()
    assert (target.stat().st_mode & 0o777) == 0o640
    assert ((tmp_path / "p.csv").stat().st_mode & 0o777) == 0o644


def _full_disk(monkeypatch, after_bytes=100, suffix=""):
    """Every write of a staged file (whose name ends with ``suffix``) fails with ENOSPC
    after ``after_bytes`` (a disk that fills up)."""
    real = outputs.Staging.open

    def open_(self, target, mode="w", **kw):
        f = real(self, target, mode, **kw)
        if not str(target).endswith(suffix):
            return f
        write = f.write
        state = {"n": 0}

        def limited(data):
            state["n"] += len(data)
            if state["n"] > after_bytes:
                write(data[:10])
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
            return write(data)
        f.write = limited
        return f
    monkeypatch.setattr(outputs.Staging, "open", open_)


def test_a_full_disk_during_an_import_changes_nothing(tmp_path, capsys, monkeypatch):
    # before: an OSError traceback from solver/io/tables.py
    if not CAMCAL.is_dir():
        pytest.skip(f"shared data not found at {SHARED}")
    out = tmp_path / "tables"
    out.mkdir()
    (out / "marks.csv").write_text("an earlier project's marks\n")
    _full_disk(monkeypatch)
    _refused(capsys, tmp_path, ["import", "dbat", CAMCAL / "dbat" / "camcaldemo.xml", "-o", out],
             r"tables: cannot be written \(No space left on device\); no output was changed")
    assert not list(tmp_path.rglob("*.part"))


def test_a_full_disk_during_a_solve_names_the_output(tmp_path, capsys, monkeypatch):
    d = _sample(tmp_path)
    _full_disk(monkeypatch, after_bytes=1000, suffix=".html")
    _refused(capsys, tmp_path, ["solve", d, "-o", tmp_path / "result.json", "--report", tmp_path / "r.html",
                                "--approx-only"],
             r"error: --report .*r.html: cannot be written \(No space left on device\); no output was changed")
    assert not list(tmp_path.rglob("*.part"))


# -- interruptions ------------------------------------------------------------------------------------------
def test_ctrl_c_while_the_outputs_are_written_changes_nothing(tmp_path, monkeypatch):
    import solver.__main__ as entry
    from solver.io import report
    d = _sample(tmp_path)
    (tmp_path / "r.html").write_text("an earlier report\n")
    before = _snapshot(tmp_path)

    def interrupted(result, path, staging=None):
        with staging.open(path, "w") as f:
            f.write("<html>half")
        raise KeyboardInterrupt
    monkeypatch.setattr(report, "write_report", interrupted)
    monkeypatch.setattr(sys, "argv", ["solver", "solve", str(d), "-o", str(tmp_path / "result.json"), "--report",
                                      str(tmp_path / "r.html"), "--approx-only"])
    assert entry.run() == 130
    assert _snapshot(tmp_path) == before and not list(tmp_path.rglob("*.part"))


@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)], ids=["ctrl-c", "sigterm"])
def test_an_interrupted_solve_exits_with_the_signal_and_writes_nothing(tmp_path, sig, code):
    # before: Ctrl+C ended in a KeyboardInterrupt traceback (status -2)
    d = tmp_path / "project"
    P, _ = simulate.ring_network(100, 1500, rng=3)  # 150,000 marks: a solve of ~13 s here, 4 s on a fast machine
    from solver.io.tables import write_project
    write_project(P, d)
    (tmp_path / "r.json").write_text("an earlier result\n")
    before = _snapshot(tmp_path)
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=str(REPO))
    p = subprocess.Popen([sys.executable, "-m", "solver", "solve", str(d), "-o", str(tmp_path / "r.json"), "--report",
                          str(tmp_path / "r.html")], cwd=tmp_path, env=env, stderr=subprocess.PIPE, text=True)
    time.sleep(3.0)  # python, numpy and scipy started; the solve runs
    p.send_signal(sig)
    err = p.communicate(timeout=120)[1]
    if p.returncode == 0:
        pytest.skip("the solve ended before the signal (a fast machine)")
    assert p.returncode == code, err
    assert "Traceback" not in err
    assert _snapshot(tmp_path) == before and not list(tmp_path.rglob("*.part"))
