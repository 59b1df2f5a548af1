"""The add-on under hostile input (issue 11, the red team): the bad tables of the
command line through the import operator, solves of scenes a user broke (NaN
marks, a deleted image, a deleted camera, points renamed to clash, values out of
range), a non-ASCII project path, undo right after a failed solve, and the
precision of a site grid through export and import.

Each case asserts what the command line would: the operator is cancelled with a
message that names the photo, point, camera or file (never a traceback, never a
Python type name), and the scene is exactly as it was (tests/addon/
test_addon_reliability.state)."""
from __future__ import annotations

import os

import numpy as np
import pytest

bpy = pytest.importorskip("bpy", reason="needs the bpy module (pip install bpy) or Blender")

from addon_support import synthetic_project  # noqa: E402

from addon import bridge  # noqa: E402
from addon.precision import double, doubles, set_double, set_doubles  # noqa: E402
from solver.io import tables  # noqa: E402

from test_addon_reliability import SITE_GRID, crp_known, crp_marks, op_error, shifted_project, solved_scene, \
    state, tables_dir  # noqa: E402

pytestmark = pytest.mark.usefixtures("registered_addon")  # tests/conftest.py

#: words of a Python exception that a user must never see as the whole message
INTERNAL = ("Traceback", "Error:", "LinAlgError", "ValueError", "KeyError", "IndexError", "TypeError",
            "AttributeError", "ZeroDivisionError")


def refused(op, **kw) -> str:
    """Run an operator that must be refused; its message (asserted free of Python's words)."""
    with pytest.raises(RuntimeError) as e:
        op(**kw)
    msg = op_error(e)
    assert not any(w in msg for w in INTERNAL), msg
    return msg


# -- the command line's bad tables through the import operator ---------------------------------
def _tables(tmp_path, name="t"):
    P, _ = synthetic_project(sigma_px=0.05)
    return P, tables_dir(tmp_path, P, name)


def _edit(folder, name, fn):
    p = os.path.join(folder, name)
    with open(p, "rb") as f:
        raw = f.read()
    with open(p, "wb") as f:
        f.write(fn(raw))


BAD_IMPORTS = {
    "link loop for the control": (lambda d: (os.remove(os.path.join(d, "control.csv")),
                                             os.symlink("control.csv", os.path.join(d, "control.csv"))),
                                  r"control.csv: is a link that points back to itself"),
    "a pipe for a table": (lambda d: (os.remove(os.path.join(d, "checkpoints.csv")),
                                      os.mkfifo(os.path.join(d, "checkpoints.csv"))),
                           r"checkpoints.csv: is a device or a pipe, not a file"),
    "a sigma of 1e-300 px": (lambda d: _edit(d, "marks.csv", lambda b: b.replace(b",0.05\r\n", b",1e-300\r\n", 1)),
                             r"marks.csv, line 2, column 5 \(sigma_px\): a mark's standard deviation of 1e-300 px"),
    "c of 1e9 mm": (lambda d: _edit(d, "cameras.csv", lambda b: b.replace(b",0.01,4.8,", b",0.01,1e9,", 1)),
                    r"cameras.csv, line 2: camera 'landscape': the principal distance c = 1e\+09 mm"),
    "an invisible character in an id": (lambda d: _edit(d, "marks.csv", lambda b: b.replace(b"\n", "\n\u200b".encode(), 1)),
                                        r"marks.csv, line 2, column 1 \(photo\): the id .* holds an invisible"),
}


@pytest.mark.parametrize("case", sorted(BAD_IMPORTS))
def test_bad_tables_through_the_import_operator(scene, tmp_path, case):
    import re
    solved_scene(scene, tmp_path)
    before = state(scene), crp_marks(scene.crp), scene.crp.project_dir
    _, d = _tables(tmp_path, "bad")
    edit, expect = BAD_IMPORTS[case]
    edit(d)
    msg = refused(bpy.ops.crp.import_tables, directory=d)
    assert re.search(expect, msg), msg
    assert (state(scene), crp_marks(scene.crp), scene.crp.project_dir) == before


# -- scenes a user broke ----------------------------------------------------------------------------
def _broken(scene, tmp_path, breaks):
    """Solve a solved scene after ``breaks(crp)``: refused, and the scene as it was
    (the state taken after the break, so the break itself is not compared)."""
    solved_scene(scene, tmp_path)
    breaks(scene.crp)
    before = state(scene)
    msg = refused(bpy.ops.crp.solve)
    assert state(scene) == before
    return msg


def test_nan_and_inf_marks(scene, tmp_path):
    def nan(crp):
        set_double(crp.photos["3"].marks[2], "y_px", float("inf"))
    msg = _broken(scene, tmp_path, nan)
    assert msg.startswith("photo '3': the mark of point") and "not a number" in msg


@pytest.mark.parametrize("value, words", [(0.0, "must be positive"), (-1.0, "must be positive"),
                                          (1e-300, "below 0.0001 px"), (float("nan"), "not a finite number")])
def test_a_mark_precision_out_of_range(scene, tmp_path, value, words):
    def bad(crp):
        set_double(crp.photos["2"].marks[0], "sigma_px", value)
    msg = _broken(scene, tmp_path, bad)
    assert msg.startswith("photo '2': the mark of point ") and words in msg, msg


@pytest.mark.parametrize("field, value, words", [("pixel_mm", 0.0, "pixel size"), ("pixel_mm", 1e-300, "pixel"),
                                                 ("c", 1e9, "principal distance c"), ("c", float("nan"), "principal"),
                                                 ("width_px", 1, "the image is 1 x")])
def test_a_camera_out_of_range(scene, tmp_path, field, value, words):
    def bad(crp):
        cam = crp.cameras[0]
        if field == "width_px":
            cam.width_px = value
        else:
            set_double(cam, field, value)
    msg = _broken(scene, tmp_path, bad)
    assert words in msg and "camera" in msg, msg


def test_a_control_sigma_out_of_range(scene, tmp_path):
    def bad(crp):
        p = next(p for p in crp.points if p.kind == 'CONTROL')
        set_doubles(p, "control_sigma", [1e-300, 0.0, 0.0])
    msg = _broken(scene, tmp_path, bad)
    assert msg.startswith("control point ") and "1e-300" in msg, msg


def test_control_that_cannot_be_this_projects(scene, tmp_path):
    def bad(crp):  # every control point at the same place
        for p in crp.points:
            if p.kind == 'CONTROL':
                set_doubles(p, "control", [1.0, 2.0, 3.0])
    msg = _broken(scene, tmp_path, bad)
    assert "control points" in msg and "all have the same coordinates" in msg, msg


def test_a_deleted_image(scene, tmp_path):
    P, _ = solved_scene(scene, tmp_path, backgrounds=True)
    crp = scene.crp
    ph = crp.photos["2"]
    assert ph.image is not None
    bpy.data.images.remove(ph.image)
    assert bpy.ops.crp.solve() == {'FINISHED'}  # the marks are what is solved; the image is not needed
    assert crp.result.converged


def test_a_photo_whose_camera_was_deleted(scene, tmp_path):
    def bad(crp):
        crp.photos["4"].camera = "no such camera"
    msg = _broken(scene, tmp_path, bad)
    assert msg == "photo '4' names camera 'no such camera', which is not in the camera list"


def test_points_renamed_to_clash(scene, tmp_path):
    def bad(crp):
        marks = crp.photos["1"].marks
        marks[1].point = marks[0].point
    msg = _broken(scene, tmp_path, bad)
    assert msg.startswith("photo '1': point ") and "is marked twice" in msg


def test_a_mark_without_a_point_name(scene, tmp_path):
    def bad(crp):
        crp.photos["1"].marks[3].point = ""
    msg = _broken(scene, tmp_path, bad)
    assert msg == "photo '1': mark 4 has no point name"


def test_undo_right_after_a_failed_solve(scene, tmp_path):
    solved_scene(scene, tmp_path)
    solved = state(scene)
    bpy.ops.ed.undo_push(message="solved")
    m = scene.crp.photos["3"].marks[2]
    x = double(m, "x_px")
    set_double(m, "x_px", float("nan"))
    bpy.ops.ed.undo_push(message="a mark broken")
    broken = state(scene)
    refused(bpy.ops.crp.solve)
    assert state(scene) == broken  # the failed solve left no step of its own to undo
    assert bpy.ops.ed.undo() == {'FINISHED'}  # so undo takes back the user's edit
    scene = bpy.context.scene
    assert double(scene.crp.photos["3"].marks[2], "x_px") == x
    assert state(scene) == solved
    assert bpy.ops.crp.solve() == {'FINISHED'} and scene.crp.result.converged


def test_a_non_ascii_project_path_round_trips(scene, tmp_path):
    P, truth = shifted_project(SITE_GRID)
    d = tables_dir(tmp_path / "Проект é 測量", P)
    assert bpy.ops.crp.import_tables(directory=d) == {'FINISHED'}
    crp = scene.crp
    assert crp.project_dir == d
    out = str(tmp_path / "Export ø ✓")
    os.makedirs(out)
    assert bpy.ops.crp.export_tables(directory=out) == {'FINISHED'}
    Q = tables.read_project(out)
    # the site grid's coordinates went in and out through the add-on without losing a micrometre
    got = {Q.point_ids[Q.control.point[q]]: Q.control.xyz[q] for q in range(len(Q.control))}
    want = {P.point_ids[P.control.point[q]]: P.control.xyz[q] for q in range(len(P.control))}
    assert got.keys() == want.keys()
    assert max(np.max(np.abs(got[k] - want[k])) for k in got) < 1e-9
    assert max(np.max(np.abs(v - crp_known(crp)[k])) for k, v in want.items()) < 1e-9


# -- other programs' files through File > Import ------------------------------------------------------
SHARED = os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))), "..", "shared",
                      "data")


def _copy_shared(tmp_path, name):
    import shutil
    src = os.path.join(SHARED, name)
    if not os.path.isdir(src):
        pytest.skip(f"shared data not found at {src}")
    dst = str(tmp_path / name)
    shutil.copytree(src, dst, ignore=shutil.ignore_patterns("*.htm"))
    for root, dirs, files in os.walk(dst):
        for n in dirs:
            os.chmod(os.path.join(root, n), 0o755)
        for n in files:
            os.chmod(os.path.join(root, n), 0o644)
    return dst


def _cut(path, share=0.5):
    with open(path, "rb") as f:
        raw = f.read()
    cut = raw.index(b".", int(len(raw) * share)) + 2  # in the middle of a number of a row
    with open(path, "wb") as f:
        f.write(raw[:cut])


def _dbat_bomb(path):
    with open(path, encoding="utf-8") as f:
        text = f.read()
    ents = "".join(f'<!ENTITY l{i} "' + f"&l{i - 1};" * 10 + '">' for i in range(1, 10))
    text = text.replace('<?xml version="1.0" encoding="UTF-8"?>',
                        f'<?xml version="1.0" encoding="UTF-8"?>\n<!DOCTYPE d [<!ENTITY l0 "ha">{ents}]>', 1)
    with open(path, "w", encoding="utf-8") as f:
        f.write(text.replace("<name>Camcaldemo</name>", "<name>&l9;</name>"))


IMPORTS = {
    "PhotoModeler 2D table cut mid-row": (
        "pm-csv-sample", "fixed-no-orient-2dpts.txt", _cut,
        lambda d: bpy.ops.crp.import_photomodeler(filepath=os.path.join(d, "fixed-no-orient-2dpts.txt"),
                                                  camera_file=os.path.join(d, "fixed-no-orient-pmexport.txt")),
        r"fixed-no-orient-2dpts.txt, line \d+"),
    "PhotoModeler 3D table cut mid-row": (
        "pm-csv-sample", "fixed-no-orient-3dpts.txt", _cut,
        lambda d: bpy.ops.crp.import_photomodeler(filepath=os.path.join(d, "fixed-no-orient-2dpts.txt"),
                                                  camera_file=os.path.join(d, "fixed-no-orient-pmexport.txt")),
        r"fixed-no-orient-3dpts.txt, line \d+"),
    "DBAT script with nested entities": (
        "camcal", "dbat/camcaldemo.xml", _dbat_bomb,
        lambda d: bpy.ops.crp.import_dbat(filepath=os.path.join(d, "dbat", "camcaldemo.xml")),
        r"camcaldemo.xml, line 2, column \d+: a document type declaration"),
    "DBAT marks cut mid-line": (
        "camcal", "dbat/measurements/markpts.txt", lambda p: _cut(p, 0.7),
        lambda d: bpy.ops.crp.import_dbat(filepath=os.path.join(d, "dbat", "camcaldemo.xml")),
        r"markpts.txt, line \d+"),
    "JAICOV without its .phc": (
        "jaicov-example", "example.phc", os.remove,
        lambda d: bpy.ops.crp.import_jaicov(filepath=os.path.join(d, "example.ior")),
        r"example.phc: not found beside example.ior"),
    "JAICOV .obc cut mid-line": (
        "jaicov-example", "example.obc", lambda p: _cut(p, 0.6),
        lambda d: bpy.ops.crp.import_jaicov(filepath=os.path.join(d, "example.ior")),
        r"example.obc, line \d+"),
}


@pytest.mark.parametrize("case", sorted(IMPORTS))
def test_hostile_files_through_file_import(scene, tmp_path, case):
    import re
    import time
    solved_scene(scene, tmp_path)
    before = state(scene), crp_marks(scene.crp)
    data, rel, spoil, run, expect = IMPORTS[case]
    d = _copy_shared(tmp_path, data)
    spoil(os.path.join(d, rel))
    t0 = time.perf_counter()
    with pytest.raises(RuntimeError) as e:
        run(d)
    msg = op_error(e)
    assert time.perf_counter() - t0 < 30
    assert not any(w in msg for w in INTERNAL), msg
    assert re.search(expect, msg), msg
    assert (state(scene), crp_marks(scene.crp)) == before
