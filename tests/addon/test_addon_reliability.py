"""The add-on keeps every coordinate in double precision, changes the scene all or
nothing, and reports bad input with the command line's own messages (issue 11).

Precision: the synthetic network of tests/addon_support.py shifted onto a site
grid (X 9000 m, Y 6000 m) and onto UTM (500 000 / 5 000 000 m) goes through
import -> solve -> export -> save -> reload and loses nothing above 1e-3 px or
1 um.  All or nothing: failures and interrupts are injected midway through
writing the result and building the scene.  Messages: errors provoked today
(bad tables, names Blender would cut, injected solver errors) come back
verbatim, without traceback text; scripts/reconstruct.py leaves nothing behind
when an output cannot be written.
"""
from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

bpy = pytest.importorskip("bpy", reason="needs the bpy module (pip install bpy) or Blender")

from addon_support import REPO, synthetic_project, truth_result, write_images  # noqa: E402

from addon import bridge, headless, operators, properties  # noqa: E402
from addon import scene as crp_scene  # noqa: E402
from addon.precision import double, doubles, set_double  # noqa: E402
from solver import pipeline  # noqa: E402
from solver.io import tables  # noqa: E402

pytestmark = pytest.mark.usefixtures("registered_addon")  # tests/conftest.py

SITE_GRID = np.array([9000.0, 6000.0, 100.0])
UTM = np.array([500000.0, 5000000.0, 300.0])
UM = 1e-6  # a micrometre, in metres (the object unit here)
MILLI_PX = 1e-3


# -- helpers ----------------------------------------------------------------------------------
def shifted_project(shift):
    P, truth = synthetic_project(sigma_px=0.05)
    P.control.xyz = P.control.xyz + shift
    P.checkpoints.xyz = P.checkpoints.xyz + shift
    truth = {**truth, "X0": truth["X0"] + shift, "xyz": truth["xyz"] + shift}
    return P, truth


def tables_dir(tmp_path, P, name="tables", images=False):
    d = str(tmp_path / name)
    tables.write_project(P, d)
    if images:
        write_images(P, d)
    return d


def marks_of(P):
    return {(P.photos[P.marks.photo[t]].id, P.point_ids[P.marks.point[t]]): P.marks.xy_px[t]
            for t in range(len(P.marks))}


def known_of(P):
    out = {P.point_ids[P.control.point[q]]: P.control.xyz[q] for q in range(len(P.control))}
    out.update({P.point_ids[P.checkpoints.point[q]]: P.checkpoints.xyz[q] for q in range(len(P.checkpoints))})
    return out


def crp_marks(crp):
    return {(ph.name, m.point): m.xy() for ph in crp.photos for m in ph.marks}


def crp_known(crp):
    off = np.array(crp.offset, float)
    return {p.name: np.array(doubles(p, "control")) + off for p in crp.points if p.kind != 'TIE'}


def max_diff(a: dict, b: dict) -> float:
    assert a.keys() == b.keys()
    return max(float(np.max(np.abs(np.asarray(a[k]) - np.asarray(b[k])))) for k in a)


def state(scene):
    """Everything a failed build must leave as it was: crp's solution, exactly, and the objects."""
    crp = scene.crp
    bpy.context.view_layer.update()  # matrix_world as evaluated from the transform channels
    objs = sorted((o.name, tuple(map(tuple, o.matrix_world)), o.data.name if o.data else "",
                   tuple(c.name for c in o.users_collection)) for o in bpy.data.objects)
    data = (sorted(c.name for c in bpy.data.cameras), sorted(m.name for m in bpy.data.meshes),
            sorted(c.name for c in bpy.data.collections), sorted(i.name for i in bpy.data.images))
    snap = properties.snapshot_solution(crp)
    for key in ("photos", "points"):  # ID pointers compare by name
        snap[key] = [[v.name if isinstance(v, bpy.types.ID) else v for v in row] for row in snap[key]]
    return objs, data, snap, len(crp.points)


def solved_scene(scene, tmp_path, shift=np.zeros(3), backgrounds=False):
    """The shifted synthetic project imported, 'solved' with its truth and built."""
    P, truth = shifted_project(shift)
    d = tables_dir(tmp_path, P, images=backgrounds)
    operators.import_tables(scene.crp, d)
    Q, index = bridge.project_from_scene(scene.crp)
    order = [P.point_ids.index(p) for p in Q.point_ids]
    r = truth_result(Q, {**truth, "xyz": truth["xyz"][order]})
    operators.apply_and_build(scene, r, index, backgrounds=backgrounds, cache=str(tmp_path / "cache"))
    return P, r


class Boom(RuntimeError):
    pass


def fail_on_call(n, exc=Boom("injected failure")):
    """A function that raises ``exc`` on its n-th call and passes before (counting calls)."""
    calls = {"n": 0}

    def wrap(real):
        def f(*a, **kw):
            calls["n"] += 1
            if calls["n"] == n:
                raise exc
            return real(*a, **kw)
        return f
    return wrap, calls


def op_error(excinfo) -> str:
    """The message an operator reported (bpy.ops raises RuntimeError("Error: ...\\n"))."""
    return str(excinfo.value).strip().removeprefix("Error:").strip()


# -- precision: site grid and UTM ---------------------------------------------------------------
@pytest.mark.parametrize("shift", [SITE_GRID, UTM], ids=["site-grid", "utm"])
def test_import_keeps_every_value_in_double_precision(scene, tmp_path, shift):
    P, _ = shifted_project(shift)
    assert bpy.ops.crp.import_tables(directory=tables_dir(tmp_path, P)) == {'FINISHED'}
    crp = scene.crp
    assert max_diff(crp_marks(crp), marks_of(P)) == 0.0  # bit for bit
    assert max_diff(crp_known(crp), known_of(P)) < 1e-9
    for k, cam in enumerate(P.cameras):
        assert crp.cameras[cam.id].values() == [float(v) for v in cam.params]
        assert crp.cameras[cam.id].pixel_size() == cam.pixel_mm
    bar = crp.scalebars[0]
    assert double(bar, "distance") == float(P.scalebars.distance[0])
    # what float32 properties alone would have kept: the test can fail
    f32 = {k: np.float32(v - np.array(crp.offset)) + np.array(crp.offset) for k, v in known_of(P).items()}
    assert max_diff(f32, known_of(P)) > 1e-4 or tuple(crp.offset) != (0, 0, 0)
    assert max(np.max(np.abs(np.float32(v) - v)) for v in marks_of(P).values()) > 1e-5


@pytest.mark.parametrize("shift", [SITE_GRID, UTM], ids=["site-grid", "utm"])
def test_solve_export_save_reload_loses_nothing(scene, tmp_path, shift):
    P, r = solved_scene(scene, tmp_path, shift)
    crp = scene.crp
    off = np.array(crp.offset, float)
    Q = r.project
    solved = {pid: r.xyz[j] for j, pid in enumerate(Q.point_ids)}
    centres = {ph.id: r.X0[i] for i, ph in enumerate(Q.photos)}

    def check(crp):
        assert max_diff({p.name: np.array(doubles(p, "xyz")) + off for p in crp.points}, solved) < UM / 100
        assert max_diff({ph.name: np.array(doubles(ph, "center")) + off for ph in crp.photos}, centres) < UM / 100
        for i, ph in enumerate(Q.photos):
            assert np.max(np.abs(np.array(doubles(crp.photos[ph.id], "R")) - r.R[i].ravel())) < 1e-15
        assert max_diff(crp_marks(crp), marks_of(P)) < MILLI_PX / 1000
        assert max_diff(crp_known(crp), known_of(P)) < UM / 100
        res = {(Q.photos[Q.marks.photo[t]].id, Q.point_ids[Q.marks.point[t]]): r.residuals_px[t]
               for t in range(len(Q.marks))}
        got = {(ph.name, m.point): np.array(doubles(m, "residual")) for ph in crp.photos for m in ph.marks}
        assert max_diff(got, res) < MILLI_PX / 1000

    check(crp)
    out = tmp_path / "exported"
    assert bpy.ops.crp.export_tables(directory=str(out)) == {'FINISHED'}
    E = tables.read_project(str(out))
    assert max_diff(marks_of(E), marks_of(P)) < MILLI_PX / 1000  # Export Tables writes the values read
    assert max_diff(known_of(E), known_of(P)) < UM / 100
    assert float(E.scalebars.distance[0]) == float(P.scalebars.distance[0])
    blend = str(tmp_path / "saved.blend")
    bpy.ops.wm.save_as_mainfile(filepath=blend)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.wm.open_mainfile(filepath=blend)
    check(bpy.context.scene.crp)


def test_a_solve_in_the_addon_equals_the_command_line_on_a_site_grid(scene, tmp_path):
    P, _ = shifted_project(SITE_GRID)
    d = tables_dir(tmp_path, P)
    cli = pipeline.solve(tables.read_project(d))
    assert bpy.ops.crp.import_tables(directory=d) == {'FINISHED'}
    assert bpy.ops.crp.solve() == {'FINISHED'}
    crp = scene.crp
    off = np.array(crp.offset, float)
    got = {p.name: np.array(doubles(p, "xyz")) + off for p in crp.points if p.solved}
    want = {pid: cli.xyz[j] for j, pid in enumerate(cli.project.point_ids) if cli.point_ok[j]}
    assert max_diff(got, want) < UM
    assert len(crp.result.flagged) == len(cli.flagged)  # no good control mark flagged for storage error
    assert double(crp.result, "sigma0") == pytest.approx(cli.sigma0, rel=1e-9)


def test_ui_edits_and_undo_keep_the_doubles(scene, tmp_path):
    P, _ = shifted_project(SITE_GRID)
    operators.import_tables(scene.crp, tables_dir(tmp_path, P))
    m = scene.crp.photos[0].marks[0]
    x, y = m.xy()
    bpy.ops.ed.undo_push(message="before")
    set_double(m, "x_px", 123.4567891234)
    m.y_px = 10.5  # an edit through RNA (the UI): float precision, still a double property
    assert double(m, "y_px") == 10.5 and isinstance(m["y_px"], float)
    assert double(m, "x_px") == 123.4567891234 and m.x_px == pytest.approx(123.4567891234, abs=1e-4)
    bpy.ops.ed.undo_push(message="edited")
    assert bpy.ops.ed.undo() == {'FINISHED'}
    m = bpy.context.scene.crp.photos[0].marks[0]
    assert m.xy() == (x, y)


# -- all or nothing -------------------------------------------------------------------------------
@pytest.mark.parametrize("exc", [Boom("disk full"), KeyboardInterrupt()], ids=["error", "interrupt"])
def test_a_build_failing_midway_leaves_the_previous_scene_and_result(scene, tmp_path, monkeypatch, exc):
    P, r = solved_scene(scene, tmp_path)
    before = state(scene)
    Q, index = bridge.project_from_scene(scene.crp)
    r2 = truth_result(Q, {"R": r.R, "X0": r.X0 + 0.5, "xyz": r.xyz + 0.5, "camera_params": r.camera_params})
    wrap, calls = fail_on_call(5, exc)
    monkeypatch.setattr(crp_scene, "set_camera_data", wrap(crp_scene.set_camera_data))
    with pytest.raises(type(exc)):
        operators.apply_and_build(scene, r2, index, backgrounds=False)
    assert calls["n"] == 5  # four cameras were already moved when it failed
    assert state(scene) == before


def test_a_failure_while_writing_the_result_changes_nothing(scene, tmp_path, monkeypatch):
    P, r = solved_scene(scene, tmp_path)
    before = state(scene)
    Q, index = bridge.project_from_scene(scene.crp)
    wrap, calls = fail_on_call(4)
    monkeypatch.setattr(bridge._rot, "to_opk", wrap(bridge._rot.to_opk))
    with pytest.raises(Boom):
        operators.apply_and_build(scene, truth_result(Q, {"R": r.R, "X0": r.X0 * 2, "xyz": r.xyz * 2,
                                                          "camera_params": r.camera_params}), index)
    assert state(scene) == before


def test_a_failing_first_build_leaves_no_collection_or_data(scene, tmp_path, monkeypatch):
    P, truth = shifted_project(np.zeros(3))
    operators.import_tables(scene.crp, tables_dir(tmp_path, P))
    before = state(scene)
    Q, index = bridge.project_from_scene(scene.crp)
    order = [P.point_ids.index(p) for p in Q.point_ids]
    r = truth_result(Q, {**truth, "xyz": truth["xyz"][order]})
    scene.crp.settings.show_ellipsoids = True
    before = state(scene)
    wrap, _ = fail_on_call(10)
    monkeypatch.setattr(crp_scene, "_ellipsoid_matrix", wrap(crp_scene._ellipsoid_matrix))
    with pytest.raises(Boom):
        operators.apply_and_build(scene, r, index, backgrounds=False)
    assert state(scene) == before
    assert not [c for c in bpy.data.collections if c.get(crp_scene.ROLE)]
    assert not bpy.data.cameras and not bpy.data.meshes and not scene.crp.result.valid


def test_the_solve_operator_reports_and_keeps_everything_when_the_build_fails(scene, tmp_path, monkeypatch):
    P, r = solved_scene(scene, tmp_path)
    before = state(scene)
    monkeypatch.setattr(bridge, "solve", lambda project, settings=None, **kw: truth_result(
        project, {"R": r.R, "X0": r.X0 + 1, "xyz": r.xyz + 1, "camera_params": r.camera_params}))
    wrap, _ = fail_on_call(3, OSError(28, "No space left on device", "/tmp/x.png"))
    monkeypatch.setattr(crp_scene, "photo_matrix", wrap(crp_scene.photo_matrix))
    with pytest.raises(RuntimeError) as e:
        bpy.ops.crp.solve()
    assert op_error(e) == "/tmp/x.png: No space left on device"
    assert state(scene) == before


def test_update_scene_failing_keeps_the_scene(scene, tmp_path, monkeypatch):
    solved_scene(scene, tmp_path)
    scene.crp.settings.show_ellipsoids = True
    before = state(scene)
    wrap, _ = fail_on_call(7)
    monkeypatch.setattr(crp_scene, "_ellipsoid_matrix", wrap(crp_scene._ellipsoid_matrix))
    with pytest.raises(RuntimeError, match="Boom: injected failure"):
        bpy.ops.crp.build_scene()
    assert state(scene) == before and not bpy.data.collections["Precision"].objects


def test_an_object_of_the_wrong_type_is_replaced_under_its_own_name(scene, tmp_path):
    solved_scene(scene, tmp_path)
    crp = scene.crp
    pt = crp.points[0]
    crp_scene._remove_object(pt.object)
    wrong = bpy.data.objects.new(pt.name, bpy.data.meshes.new("not an empty"))  # ours by its key, not an empty
    wrong["crp_point"] = pt.name
    bpy.data.collections["Points"].objects.link(wrong)
    crp_scene.build_scene(scene, backgrounds=False)
    assert pt.object.type == 'EMPTY' and pt.object.name == pt.name  # no ".001": the old one went first
    assert sorted(o.name for o in bpy.data.collections["Points"].objects) == sorted(p.name for p in crp.points)


# -- messages -----------------------------------------------------------------------------------------
def cli_error(folder) -> str:
    p = subprocess.run([sys.executable, "-c", "import sys; sys.modules['bpy'] = None\nfrom solver.cli import main;"
                        " raise SystemExit(main())", "solve", str(folder), "-o", str(folder.parent / "cli-result.json")],
                       capture_output=True, text=True, timeout=120, cwd=REPO)
    assert p.returncode == 2, p.stderr
    assert p.stderr.startswith("error: ") and "Traceback" not in p.stderr
    return p.stderr.strip().removeprefix("error: ")


BAD_TABLES = {
    "negative focal length": ("cameras.csv", "camera,width_px,height_px,pixel_mm,focal_mm\nA,100,100,0.01,-5\n"),
    "a number that is not": ("marks.csv", "photo,point,x_px,y_px\n1,7,12.5,1O.5\n"),
    "missing columns": ("marks.csv", "photo;point;x_px;y_px\n1;7;12.5;10.5\n"),
    "unknown photo": ("marks.csv", "photo,point,x_px,y_px\n9,7,12.5,10.5\n"),
}


def good_tables(folder):
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "cameras.csv").write_text("camera,width_px,height_px,pixel_mm,focal_mm\nA,100,100,0.01,5\n")
    (folder / "photos.csv").write_text("photo,camera\n1,A\n2,A\n")
    (folder / "marks.csv").write_text("photo,point,x_px,y_px\n1,7,12.5,10.5\n2,7,13.5,11.5\n")


@pytest.mark.parametrize("case", sorted(BAD_TABLES))
def test_bad_tables_are_reported_as_the_command_line_does_and_change_nothing(scene, tmp_path, case):
    solved_scene(scene, tmp_path)
    before = state(scene), crp_marks(scene.crp), scene.crp.project_dir
    bad = tmp_path / "bad"
    good_tables(bad)
    name, text = BAD_TABLES[case]
    (bad / name).write_text(text)
    want = cli_error(bad)
    with pytest.raises(RuntimeError) as e:
        bpy.ops.crp.import_tables(directory=str(bad))
    got = op_error(e)
    assert got == want and name in got  # verbatim, and it names the file
    assert "Traceback" not in str(e.value)
    assert (state(scene), crp_marks(scene.crp), scene.crp.project_dir) == before


def test_a_missing_folder_or_unreadable_bytes_are_reported_by_name(scene, tmp_path):
    with pytest.raises(RuntimeError) as e:
        bpy.ops.crp.import_tables(directory=str(tmp_path / "nowhere"))
    assert "nowhere" in op_error(e) and "Traceback" not in str(e.value)
    bad = tmp_path / "latin1"
    good_tables(bad)
    (bad / "marks.csv").write_bytes(b"photo,point,x_px,y_px\n1,M\xfcller,12.5,10.5\n")
    with pytest.raises(RuntimeError) as e:
        bpy.ops.crp.import_tables(directory=str(bad))
    assert "marks.csv" in op_error(e) and "Traceback" not in str(e.value)
    assert len(scene.crp.photos) == 0


def test_a_name_blender_would_cut_is_refused_whole(scene, tmp_path):
    solved_scene(scene, tmp_path)
    before = state(scene), crp_marks(scene.crp)
    bad = tmp_path / "long"
    good_tables(bad)
    long_id = "IMG_" + "x" * 70
    (bad / "photos.csv").write_text(f"photo,camera\n{long_id},A\n2,A\n")
    (bad / "marks.csv").write_text(f"photo,point,x_px,y_px\n{long_id},7,12.5,10.5\n2,7,13.5,11.5\n")
    with pytest.raises(RuntimeError) as e:
        bpy.ops.crp.import_tables(directory=str(bad))
    assert op_error(e).startswith(f"photo {long_id!r} has a name of 74 bytes")
    assert (state(scene), crp_marks(scene.crp)) == before


def test_solver_messages_reach_the_report_verbatim(scene, tmp_path, monkeypatch):
    solved_scene(scene, tmp_path)
    before = state(scene)
    msg = "the first pair needs at least 5 common points; IMG_03 and IMG_05 share 4"

    def refuse(project, settings=None, **kw):
        raise bridge.ProjectError(msg)
    monkeypatch.setattr(bridge, "solve", refuse)
    with pytest.raises(RuntimeError) as e:
        bpy.ops.crp.solve()
    assert op_error(e) == msg
    assert state(scene) == before


def test_an_internal_error_is_named_without_traceback(scene, tmp_path, monkeypatch):
    solved_scene(scene, tmp_path)
    before = state(scene)

    def crash(project, settings=None, **kw):
        np.zeros(5).reshape(2, 3)
    monkeypatch.setattr(bridge, "solve", crash)
    with pytest.raises(RuntimeError) as e:
        bpy.ops.crp.solve()
    assert op_error(e).startswith("ValueError: cannot reshape") and "Traceback" not in str(e.value)
    assert state(scene) == before


def test_an_unusable_mark_in_the_scene_names_the_photo_and_point(scene, tmp_path):
    solved_scene(scene, tmp_path)
    before = state(scene)
    m = scene.crp.photos["2"].marks[0]
    x = m.xy()[0]
    set_double(m, "x_px", float("nan"))
    with pytest.raises(RuntimeError) as e:
        bpy.ops.crp.solve()
    assert op_error(e) == f"photo '2': the mark of point {m.point!r} is not a number"
    set_double(m, "x_px", x)
    assert state(scene) == before


def test_export_into_a_file_names_it(scene, tmp_path):
    solved_scene(scene, tmp_path)
    f = tmp_path / "a-file"
    f.write_text("keep")
    with pytest.raises(RuntimeError) as e:
        bpy.ops.crp.export_tables(directory=str(f))
    assert str(f) in op_error(e) and "Traceback" not in str(e.value)
    assert f.read_text() == "keep"


# -- scripts/reconstruct.py: nothing left behind ---------------------------------------------------
def reconstruct(*args):
    return subprocess.run([sys.executable, os.path.join(REPO, "scripts", "reconstruct.py"), *map(str, args)],
                          capture_output=True, text=True, timeout=300, cwd=REPO)


def listing(root):
    return sorted(os.path.relpath(os.path.join(d, n), root) for d, ds, fs in os.walk(root) for n in ds + fs)


@pytest.fixture(scope="module")
def small_project(tmp_path_factory):
    d = tmp_path_factory.mktemp("small")
    P, _ = synthetic_project(sigma_px=0.05)
    tables.write_project(P, str(d / "tables"))
    write_images(P, str(d / "tables"))
    return d / "tables"


@pytest.mark.parametrize("where", ["parent is a file", "blend is a folder", "report is a folder"])
def test_reconstruct_refuses_an_unwritable_output_before_solving(tmp_path, small_project, where):
    out = tmp_path / "out"
    out.mkdir()
    (out / "file").write_text("x")
    blend, extra = out / "sub" / "r.blend", []
    if where == "parent is a file":
        blend = out / "file" / "deeper" / "r.blend"
    elif where == "blend is a folder":
        blend = out / "folder.blend"
        blend.mkdir()
    else:
        (out / "report.html").mkdir()
        extra = ["--report", out / "report.html"]
    before = listing(out)
    p = reconstruct(small_project, blend, *extra)
    assert p.returncode == 2, p.stderr
    assert p.stderr.startswith("reconstruct: error: ") and "Traceback" not in p.stderr
    assert str(blend if not extra else out / "report.html") in p.stderr
    assert "sigma0" not in p.stdout  # refused before the solve
    assert listing(out) == before  # no crp_undistorted/, no folder


def test_reconstruct_with_bad_tables_creates_no_folder(tmp_path):
    bad = tmp_path / "bad"
    good_tables(bad)
    (bad / "marks.csv").write_text("photo,point,x_px,y_px\n1,7,12.5,1O.5\n")
    p = reconstruct(bad, tmp_path / "new" / "deeper" / "r.blend")
    assert p.returncode == 2 and "marks.csv, line 2" in p.stderr and "Traceback" not in p.stderr
    assert not (tmp_path / "new").exists()


def test_a_failure_after_the_build_removes_what_the_run_made(scene, tmp_path, small_project, monkeypatch):
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    cache = out / headless.CACHE_DIR
    cache.mkdir()
    (cache / "old.png").write_bytes(b"old")  # an earlier run's photo stays

    def no_report(result, path):
        with open(path, "w") as f:
            f.write("<html>half")
        raise OSError(28, "No space left on device", path)
    monkeypatch.setattr(bridge, "write_report", no_report)
    with pytest.raises(OSError):
        headless.reconstruct(str(small_project), str(out / "new" / "r.blend"), str(out / "r.html"))
    assert listing(out) == ["crp_undistorted", "crp_undistorted/old.png", "keep.txt"]
