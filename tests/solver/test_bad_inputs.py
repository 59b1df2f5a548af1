"""Bad inputs through the command line (``python -m solver``): every case ends with
exit code 2, a message naming the file and the line and column (or the photo and
point) at fault, no traceback, and nothing written or lost (every file of the work
folder is byte for byte what it was, and no new file appears).

Categories: the project tables (structure, quoting, separators, encodings,
numbers and ranges, references, duplicate keys), PhotoModeler's tables
(truncation, numbers, photos, control layouts), DBAT scripts (hostile XML,
missing lists, formats, references), JAICOV's files, and the outputs of a solve
or an import (missing folder, folder for a file, file for a folder, an input
table, one path twice, a place that cannot be written)."""
from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
SAMPLE = REPO / "sample"
SHARED = REPO / ".." / "shared" / "data"
PMS = SHARED / "pm-csv-sample"
CAMCAL = SHARED / "camcal"
JAICOV = SHARED / "jaicov-example"
TABLES = ("cameras.csv", "photos.csv", "marks.csv", "control.csv", "scalebars.csv", "checkpoints.csv")


def _snapshot(root: Path) -> dict:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def _run(args, cwd) -> subprocess.CompletedProcess:
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=str(REPO))
    return subprocess.run([sys.executable, "-m", "solver", *args], cwd=cwd, capture_output=True, text=True,
                          timeout=120, env=env)


def _edit(path: Path, old: str, new: str, count: int = 1) -> None:
    """Replace text, keeping the file's own line ends (PhotoModeler's are \\r\\r\\n)."""
    text = path.read_bytes().decode("utf-8")
    assert old in text, (path.name, old)
    path.write_bytes(text.replace(old, new, count).encode("utf-8"))


def _edit_case(name, file, old, new, expect):
    def case(d):
        _edit(d / file, old, new)
        return expect
    case.__name__ = name
    return case


def _refused(p: subprocess.CompletedProcess, expect: str, root: Path, before: dict) -> None:
    """Exit 2, no traceback, the message expected, and every file as it was."""
    import re
    assert p.returncode == 2, (p.returncode, p.stderr[-2000:])
    assert "Traceback" not in p.stderr
    assert re.search(expect, p.stderr), p.stderr
    assert _snapshot(root) == before  # nothing written, nothing lost


# -- the project tables: (name, edit(folder) -> expected message regex) ------------------------------
def t_missing_table(d):
    (d / "photos.csv").unlink()
    return r"photos.csv: not found in "


def t_marks_x_and_y_swapped(d):
    # the whole table transposed (columns in the wrong order): it converged to a mirror image of
    # the object, sigma0 230 and c 16.5 mm, with exit 0
    lines = (d / "marks.csv").read_text().splitlines()
    rows = [ln.split(",") for ln in lines[1:]]
    (d / "marks.csv").write_text("\n".join([lines[0]] + [",".join([r[0], r[1], r[3], r[2], *r[4:]]) for r in rows])
                                 + "\n")
    return (r"marks.csv, line 8, column 4 \(y_px\): point '26' on photo 'IMG_01' at 1348.57 px is outside the "
            r"1600 x 1200 px image of camera 'cam' \(pixels from the top-left corner, x right, y down\); all 284 marks "
            r"lie inside their image with x and y exchanged: are the columns x_px and y_px swapped")


def t_empty(d):
    (d / "marks.csv").write_text("")
    return r"marks.csv: the file is empty"


def t_header_only(d):
    (d / "marks.csv").write_text("photo,point,x_px,y_px,sigma_px\n")
    return r"marks.csv: the table has a header \(line 1\) but no rows"


def t_semicolons(d):
    text = (d / "marks.csv").read_text().replace(",", ";")
    (d / "marks.csv").write_text(text)
    return r"marks.csv, line 1: missing column\(s\) .*separated by semicolons, not commas"


def t_duplicate_camera(d):
    text = (d / "cameras.csv").read_text()
    (d / "cameras.csv").write_text(text + text.splitlines()[1] + "\n")  # the same camera again
    return r"cameras.csv, line 3: camera 'cam' is listed twice \(also on line 2\)"


def t_duplicate_control(d):
    text = (d / "control.csv").read_text()
    (d / "control.csv").write_text(text + text.splitlines()[1].replace("-0.45", "-0.46") + "\n")
    return r"control.csv, line \d+: control point '1' is listed twice \(also on line 2\)"


def t_not_utf8(d):
    raw = (d / "marks.csv").read_bytes().replace(b"IMG_01,6,", b"IMG_01,\xe96,", 1)
    (d / "marks.csv").write_bytes(raw)
    return r"marks.csv, line 3, column 8: byte 0xe9 is not UTF-8 text"


def t_binary(d):
    (d / "photos.csv").write_bytes(b"photo,camera\nIMG_01,\x00\x01cam\n")
    return r"photos.csv, line 2, column 8: not a text file \(binary data\)"


def t_table_is_a_folder(d):
    (d / "control.csv").unlink()
    (d / "control.csv").mkdir()
    return r"control.csv: is a folder, not a file"


#: edits of the project tables: (case, file, old text, new text, the message expected)
TABLE_EDITS = [
    ("t_missing_column", "marks.csv", "photo,point,x_px,y_px", "photo,point,x,y_px",
     r"marks.csv, line 1: missing column\(s\) x_px"),
    ("t_case_of_a_column", "marks.csv", "photo,point,x_px,y_px", "Photo,point,x_px,y_px",
     r"marks.csv, line 1: missing column\(s\) photo \(found 'Photo' for 'photo': the names are case-sensitive"),
    ("t_duplicate_column", "marks.csv", "photo,point,x_px,y_px,sigma_px", "photo,point,x_px,y_px,x_px",
     r"marks.csv, line 1, column 5: the column 'x_px' is there twice \(also column 3\)"),
    ("t_stray_quote", "marks.csv", "IMG_01,6,50.1946", 'IMG_01,"6,50.1946',
     r"marks.csv, line 3, column 8: this quote is not closed on its line"),
    ("t_quote_inside_value", "marks.csv", "IMG_01,6,50.1946", 'IMG_01,6",50.1946',
     r"marks.csv, line 3, column 9: a quote inside a value that is not quoted"),
    ("t_text_after_quote", "marks.csv", "IMG_01,6,50.1946", 'IMG_01,"6"x,50.1946',
     r"marks.csv, line 3, column 11: text after the closing quote"),
    ("t_short_row", "marks.csv", "IMG_01,6,50.1946,817.756,0.1", "IMG_01,6,50.1946,817.756",
     r"marks.csv, line 3, column 5 \(sigma_px\): the line ends after 4 values, but the header \(line 1\) has 5"),
    ("t_long_row", "marks.csv", "IMG_01,6,50.1946,817.756,0.1", "IMG_01,6,50,1946,817.756,0.1",
     r"marks.csv, line 3, column 6: 6 values, but the header \(line 1\) has 5 columns"),
    ("t_not_a_number", "marks.csv", "IMG_01,6,50.1946", "IMG_01,6,5O.1946",
     r"marks.csv, line 3, column 3 \(x_px\): '5O.1946' is not a number"),
    ("t_decimal_comma", "marks.csv", "IMG_01,6,50.1946,817.756", 'IMG_01,6,"50,1946",817.756',
     r"marks.csv, line 3, column 3 \(x_px\): '50,1946' is not a number \(a decimal comma"),
    ("t_not_finite", "marks.csv", "IMG_01,6,50.1946,817.756", "IMG_01,6,50.1946,inf",
     r"marks.csv, line 3, column 4 \(y_px\): 'inf' is not a finite number"),
    ("t_nan", "marks.csv", "IMG_01,6,50.1946,817.756", "IMG_01,6,nan,817.756",
     r"marks.csv, line 3, column 3 \(x_px\): 'nan' is not a finite number"),
    ("t_negative_sigma", "marks.csv", "IMG_01,6,50.1946,817.756,0.1", "IMG_01,6,50.1946,817.756,-0.1",
     r"marks.csv, line 3, column 5 \(sigma_px\): must be positive, not -0.1"),
    ("t_mark_outside", "marks.csv", "IMG_01,6,50.1946,817.756", "IMG_01,6,50.1946,1817.756",
     r"marks.csv, line 3, column 4 \(y_px\): point '6' on photo 'IMG_01' at 1817.76 px is outside the 1600 x 1200"),
    ("t_duplicate_mark", "marks.csv", "IMG_01,6,50.1946", "IMG_01,5,50.1946",
     r"marks.csv, line 3: the mark of point '5' on photo 'IMG_01' is listed twice \(also on line 2\)"),
    ("t_unknown_photo", "marks.csv", "IMG_01,6,50.1946", "IMG_1,6,50.1946",
     r"marks.csv, line 3, column 1 \(photo\): 'IMG_1' is not in photos.csv"),
    ("t_empty_point", "marks.csv", "IMG_01,6,50.1946", "IMG_01,,50.1946",
     r"marks.csv, line 3, column 2 \(point\): a value is required \(empty\)"),
    ("t_unknown_camera", "photos.csv", "IMG_02,cam,", "IMG_02,kam,",
     r"photos.csv, line 3, column 2 \(camera\): photo 'IMG_02' names camera 'kam', which is not in cameras.csv"),
    ("t_duplicate_photo", "photos.csv", "IMG_02,cam,", "IMG_01,cam,",
     r"photos.csv, line 3: photo 'IMG_01' is listed twice \(also on line 2\)"),
    ("t_fractional_width", "cameras.csv", "cam,1600,", "cam,1600.5,",
     r"cameras.csv, line 2, column 2 \(width_px\): 1600.5 is not a whole number of pixels"),
    ("t_zero_pixel", "cameras.csv", ",0.015,", ",0,",
     r"cameras.csv, line 2, column 4 \(pixel_mm\): must be positive, not 0"),
    ("t_negative_focal", "cameras.csv", ",20.0,", ",-20.0,",
     r"cameras.csv, line 2, column 5 \(focal_mm\): must be positive, not -20.0"),
    ("t_unknown_estimate", "cameras.csv", "c x0 y0 k1 k2", "c x0 y0 k1 k4",
     r"cameras.csv, line 2, column 6 \(estimate\): unknown parameter\(s\) k4"),
    ("t_control_without_coordinates", "control.csv", "1,-0.45,-0.32,0.0004", "1,,,",
     r"control.csv, line 2: point '1' has no coordinate"),
    ("t_negative_control_sigma", "control.csv", "1,-0.45,-0.32,0.0004,0.0", "1,-0.45,-0.32,0.0004,-0.01",
     r"control.csv, line 2, column 5 \(sX\): must not be negative"),
    ("t_scalebar_same_point", "scalebars.csv", "13,16,", "13,13,",
     r"scalebars.csv, line 2: a scale bar needs two different points, not '13' twice"),
    ("t_scalebar_unmarked", "scalebars.csv", "13,16,", "13,999,",
     r"scalebars.csv, line 2: point '999' of the scale bar 13-999 is not marked on any photo"),
    ("t_scalebar_distance", "scalebars.csv", ",0.9,", ",-0.9,",
     r"scalebars.csv, line 2, column 3 \(distance\): must be positive"),
    ("t_check_is_control", "checkpoints.csv", "34,", "1,",
     r"checkpoints.csv, line 2: point '1' is also a control point \(control.csv, line 2\)"),
    ("t_duplicate_check", "checkpoints.csv", "41,", "34,",
     r"checkpoints.csv, line 3: check point '34' is listed twice \(also on line 2\)"),
]


TABLE_CASES = ([f for name, f in sorted(globals().items()) if name.startswith("t_")]
               + [_edit_case(*e) for e in TABLE_EDITS])


@pytest.mark.parametrize("case", TABLE_CASES, ids=[f.__name__[2:] for f in TABLE_CASES])
def test_bad_project_tables(tmp_path, case):
    d = tmp_path / "project"
    shutil.copytree(SAMPLE, d, ignore=shutil.ignore_patterns("photos", "truth.json", "README.md"))
    old = tmp_path / "result.json"
    old.write_text('{"an earlier": "result"}\n')
    expect = case(d)
    before = _snapshot(tmp_path)
    p = _run(["solve", str(d), "-o", str(old), "--report", str(tmp_path / "r.html")], tmp_path)
    _refused(p, expect, tmp_path, before)


# -- other programs' files -------------------------------------------------------------------------------
def _pm_copy(tmp_path):
    d = tmp_path / "pm"
    d.mkdir()
    for f in PMS.iterdir():
        if f.suffix == ".txt":
            shutil.copy(f, d / f.name)
    return d


def _pm_args(d, out):
    return ["import", "photomodeler", str(d / "fixed-no-orient-2dpts.txt"), "--points3d",
            str(d / "fixed-no-orient-3dpts.txt"), "--control", str(d / "ctrlpts-fixed.txt"), "--pm-report",
            str(d / "fixed-no-orient-pmreport.txt"), "--camera", str(d / "fixed-no-orient-pmexport.txt"),
            "-o", str(out)]


def pm_truncated_2d(d):
    raw = (d / "fixed-no-orient-2dpts.txt").read_bytes()
    cut = raw.index(b"\n", len(raw) // 2) + 20
    (d / "fixed-no-orient-2dpts.txt").write_bytes(raw[:cut])
    return r"fixed-no-orient-2dpts.txt, line \d+(, column \d+ \(.*\))?: (the line ends|the file ends in the middle)"


def pm_cut_at_a_row(d):
    raw = (d / "fixed-no-orient-2dpts.txt").read_bytes()
    cut = raw.index(b"\r\r\n", len(raw) // 3)
    (d / "fixed-no-orient-2dpts.txt").write_bytes(raw[:cut])
    return r"fixed-no-orient-2dpts.txt, line \d+: the file ends in the middle of this line"


def pm_truncated_3d(d):
    raw = (d / "fixed-no-orient-3dpts.txt").read_bytes()
    (d / "fixed-no-orient-3dpts.txt").write_bytes(raw[:-200])
    return r"fixed-no-orient-3dpts.txt, line \d+"


PM2D, PM3D, PMCTRL = "fixed-no-orient-2dpts.txt", "fixed-no-orient-3dpts.txt", "ctrlpts-fixed.txt"
#: edits of PhotoModeler's files: (case, file, old text, new text, the message expected)
PM_EDITS = [
    ("pm_not_a_number", PM2D, "2,5,330.056929,", "2,5,33O.056929,",
     r"fixed-no-orient-2dpts.txt, line 9, column 3 \(X \(pixels\)\): '33O.056929' is not a number"),
    ("pm_unknown_photo", PM2D, "2,5,330.056929,", "2,55,330.056929,",
     r"fixed-no-orient-2dpts.txt, line 9, column 2 \(Photo #\): photo 55 is not among the photos"),
    ("pm_mark_outside", PM2D, "2,5,330.056929,", "2,5,3300.056929,",
     r"fixed-no-orient-2dpts.txt, line 9, column 3 \(X \(pixels\)\): point 2 on photo 5 at 3300.06 px is outside"),
    ("pm_control_layout", PMCTRL, "1003, CP3, 0.00, 0.00, 0.00", "1003, 0.00, 0.00, 0.00",
     r"ctrlpts-fixed.txt, line 4: 4 values, but line 2 has 5"),
    ("pm_duplicate_point_3d", PM3D, '\n3," "', '\n2," "',
     r"fixed-no-orient-3dpts.txt, line 6: point 2 is listed twice \(also on line 5\)"),
]
MARKS = "measurements/markpts.txt"
#: edits of DBAT's files, the same way
DB_EDITS = [
    ("db_unknown_format", "camcaldemo.xml", 'format="im,id,x,y,sxy"', 'format="im,id,x,y,s"',
     r"camcaldemo.xml, line \d+, column \d+: the format 'im,id,x,y,s' has unknown part\(s\) s"),
    ("db_image_not_listed", MARKS, " 1,    4, 1638.5148", " 99,    4, 1638.5148",
     r"markpts.txt, line 5, column 1 \(im\): image 99 is not in the image list"),
    ("db_broken_xml", "camcaldemo.xml", "</cameras>", "</camera>",
     r"camcaldemo.xml, line \d+, column \d+: not well-formed XML"),
    ("db_row_length", MARKS, " 1,    4, 1638.5148, 1454.0811, 0.1", " 1,    4, 1638.5148, 1454.0811",
     r"markpts.txt, line 5: 4 values, but the format 'im,id,x,y,sxy' has 5"),
]


def _dbat_copy(tmp_path):
    from io_support import writable_copy
    return writable_copy(CAMCAL / "dbat", tmp_path / "dbat")


def db_billion_laughs(d):
    ents = "".join(f'<!ENTITY l{i} "' + f"&l{i - 1};" * 10 + '">' for i in range(1, 10))
    _edit(d / "camcaldemo.xml", '<?xml version="1.0" encoding="UTF-8"?>',
          f'<?xml version="1.0" encoding="UTF-8"?>\n<!DOCTYPE document [<!ENTITY l0 "ha">{ents}]>')
    _edit(d / "camcaldemo.xml", "<name>Camcaldemo</name>", "<name>&l9;</name>")
    return r"camcaldemo.xml, line 2, column \d+: a document type declaration .* is refused"


def db_missing_marks(d):
    (d / "measurements" / "markpts.txt").unlink()
    return r"camcaldemo.xml, line \d+, column \d+: measurements/markpts.txt not found"


def jc_missing_file(d):
    (d / "example.eor").unlink()
    return r"example.eor: not found beside example.ior"


def jc_bad_number(d):
    _edit(d / "example.ior", "-28.78507", "-28.7B507")
    return r"example.ior, line 1, column 3 \(c\): '-28.7B507' is not a number"


IMPORT_CASES = ([("photomodeler", f) for n, f in sorted(globals().items()) if n.startswith("pm_")]
                + [("photomodeler", _edit_case(*e)) for e in PM_EDITS]
                + [("dbat", f) for n, f in sorted(globals().items()) if n.startswith("db_")]
                + [("dbat", _edit_case(*e)) for e in DB_EDITS]
                + [("jaicov", f) for n, f in sorted(globals().items()) if n.startswith("jc_")])


@pytest.mark.parametrize("kind, case", IMPORT_CASES, ids=[f.__name__ for _, f in IMPORT_CASES])
def test_bad_imports(tmp_path, kind, case):
    if not (PMS.is_dir() and CAMCAL.is_dir() and JAICOV.is_dir()):
        pytest.skip(f"shared data not found at {SHARED}")
    out = tmp_path / "tables"
    out.mkdir()
    (out / "marks.csv").write_text("an earlier project's marks\n")
    if kind == "photomodeler":
        d = _pm_copy(tmp_path)
        args = _pm_args(d, out)
    elif kind == "dbat":
        d = _dbat_copy(tmp_path)
        args = ["import", "dbat", str(d / "camcaldemo.xml"), "-o", str(out)]
    else:
        d = tmp_path / "jaicov"
        shutil.copytree(JAICOV, d, ignore=shutil.ignore_patterns("*.htm"))
        for p in d.iterdir():
            p.chmod(0o644)
        args = ["import", "jaicov", str(d / "example.ior"), "-o", str(out)]
    expect = case(d)
    before = _snapshot(tmp_path)
    import time
    t0 = time.perf_counter()
    p = _run(args, tmp_path)
    assert time.perf_counter() - t0 < 30
    _refused(p, expect, tmp_path, before)


# -- outputs ------------------------------------------------------------------------------------------------
OUTPUT_CASES = [
    ("missing folder", lambda w: ["-o", str(w / "nope" / "r.json")], r"-o .*r.json: the folder .*nope does not exist"),
    ("folder for a file", lambda w: ["-o", str(w)], r"-o .*: is a folder, but a file is wanted here"),
    ("report into a folder", lambda w: ["--report", str(w)], r"--report .*: is a folder, but a file is wanted"),
    ("file for a folder", lambda w: ["--colmap", str(w / "old.json")], r"--colmap .*old.json: is a file, but a folder"),
    ("an input table", lambda w: ["-o", str(w / "project" / "marks.csv")], r"-o .*marks.csv: is an input of this"
                                                                           r" command"),
    ("one path twice", lambda w: ["--report", str(w / "x"), "--points", str(w / "x")], r"--points .*x: the same path as"
                                                                                       r" --report"),
    ("unwritable place", lambda w: ["--points", "/proc/points.csv"], r"--points /proc/points.csv: cannot write into"
                                                                     r" /proc"),
    ("a file as the folder", lambda w: ["--calibration", str(w / "old.json" / "c.json")],
     r"--calibration .*old.json/c.json: .*old.json is a file, not a folder"),
]


@pytest.mark.parametrize("name, args, expect", OUTPUT_CASES, ids=[c[0] for c in OUTPUT_CASES])
def test_bad_outputs(tmp_path, name, args, expect):
    d = tmp_path / "project"
    shutil.copytree(SAMPLE, d, ignore=shutil.ignore_patterns("photos", "truth.json", "README.md"))
    (tmp_path / "old.json").write_text("an earlier result\n")
    before = _snapshot(tmp_path)
    p = _run(["solve", str(d), *args(tmp_path)], tmp_path)
    _refused(p, expect, tmp_path, before)
    assert "sigma0" not in p.stderr  # refused before the solve


def test_import_onto_a_file(tmp_path):
    if not CAMCAL.is_dir():
        pytest.skip(f"shared data not found at {SHARED}")
    (tmp_path / "out").write_text("a file, not a folder\n")
    before = _snapshot(tmp_path)
    p = _run(["import", "dbat", str(CAMCAL / "dbat" / "camcaldemo.xml"), "-o", str(tmp_path / "out")], tmp_path)
    assert p.returncode == 2 and "-o" in p.stderr and "is a file, but a folder is wanted" in p.stderr, p.stderr
    assert _snapshot(tmp_path) == before


def test_a_good_solve_writes_every_output_and_replaces_the_old_ones(tmp_path):
    """The counterpart: the same outputs on a good project are written (the old files
    replaced whole, no temporary file left behind)."""
    d = tmp_path / "project"
    shutil.copytree(SAMPLE, d, ignore=shutil.ignore_patterns("photos", "truth.json", "README.md"))
    (tmp_path / "r.json").write_text("old\n")
    p = _run(["solve", str(d), "-o", str(tmp_path / "r.json"), "--report", str(tmp_path / "r.html"), "--points",
              str(tmp_path / "p.csv"), "--calibration", str(tmp_path / "c.json"), "--colmap", str(tmp_path / "cm"),
              "--no-images"], tmp_path)
    assert p.returncode == 0, p.stderr
    import json
    assert json.loads((tmp_path / "r.json").read_text())["converged"] is True
    for f in ("r.html", "p.csv", "c.json", "cm/sparse/0/points3D.txt"):
        assert (tmp_path / f).stat().st_size > 0, f
    assert not [p for p in tmp_path.rglob("*.part")]
