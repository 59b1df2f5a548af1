"""The interchange menu entries in Blender (bpy module): imports replace the
project whole or not at all; exports write what the solver formats write."""
from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

bpy = pytest.importorskip("bpy", reason="needs the bpy module (pip install bpy) or Blender")

from addon_support import REPO, synthetic_project, truth_result, write_images  # noqa: E402

from addon import bridge, operators  # noqa: E402
from solver.io import tables  # noqa: E402

SHARED = Path(REPO) / ".." / "shared" / "data"
CAMCAL = SHARED / "camcal"
PMS = SHARED / "pm-csv-sample"
need_shared = pytest.mark.skipif(not (CAMCAL / "dbat" / "camcaldemo.xml").exists(),
                                 reason=f"shared data not found at {SHARED}")


pytestmark = pytest.mark.usefixtures("registered_addon")  # tests/conftest.py


def _marks(crp):
    return sorted((ph.name, m.point, m.x_px, m.y_px) for ph in crp.photos for m in ph.marks)


def _same_marks(a, b):
    d = np.abs(np.array([k[2:] for k in a]) - np.array([k[2:] for k in b]))
    return [k[:2] for k in a] == [k[:2] for k in b] and d.max() < 3e-4  # DBAT: 4 decimals; Blender: float32


@need_shared
def test_import_dbat_and_photomodeler(scene):
    crp = scene.crp
    assert bpy.ops.crp.import_dbat(filepath=str(CAMCAL / "dbat" / "camcaldemo.xml")) == {'FINISHED'}
    assert len(crp.photos) == 21 and sum(len(p.marks) for p in crp.photos) == 2074
    assert crp.cameras[0].est_k1 and not crp.cameras[0].est_b2
    assert os.path.exists(crp.photos[0].filepath)
    dbat_marks = _marks(crp)
    res = bpy.ops.crp.import_photomodeler(filepath=str(PMS / "fixed-no-orient-2dpts.txt"),
                                          camera_file=str(CAMCAL / "dbat" / "camcal-pmexport.txt"),
                                          images_dir=str(CAMCAL / "images"))
    assert res == {'FINISHED'}
    assert len(crp.photos) == 21 and _same_marks(_marks(crp), dbat_marks)  # the same marks, from the other program
    assert crp.cameras[0].c == pytest.approx(7.4653) and not crp.cameras[0].est_c
    ctrl = sorted(p.name for p in crp.points if p.kind == 'CONTROL')
    assert ctrl == ["1001", "1002", "1003", "1004"]  # the control file was found beside the table


@need_shared
def test_bad_file_changes_nothing(scene, tmp_path):
    crp = scene.crp
    bpy.ops.crp.import_dbat(filepath=str(CAMCAL / "dbat" / "camcaldemo.xml"))
    before = _marks(crp)
    bad = tmp_path / "bad-2dpts.txt"
    text = (PMS / "fixed-no-orient-2dpts.txt").read_bytes().decode().replace("2,5,330.056929,", "2,5,33O.05,")
    bad.write_bytes(text.encode())
    with pytest.raises(RuntimeError, match=r"bad-2dpts.txt, line 9, column 3 \(X \(pixels\)\): '33O.05' is not"):
        bpy.ops.crp.import_photomodeler(filepath=str(bad), find_siblings=False,
                                        camera_file=str(CAMCAL / "dbat" / "camcal-pmexport.txt"))
    assert _marks(crp) == before
    with pytest.raises(RuntimeError, match="carry no camera"):
        bpy.ops.crp.import_photomodeler(filepath=str(PMS / "fixed-no-orient-2dpts.txt"))
    assert _marks(crp) == before


def _solved_scene(scene, tmp_path):
    d = str(tmp_path / "synthetic")
    P, truth = synthetic_project()
    tables.write_project(P, d)
    write_images(P, d)
    operators.import_tables(scene.crp, d)
    P2, index = bridge.project_from_scene(scene.crp)
    order = [P.point_ids.index(p) for p in P2.point_ids]
    r = truth_result(P2, {**truth, "xyz": truth["xyz"][order]})
    r.camera_std = np.full((2, 10), np.nan)
    r.camera_std[0, :4] = [1e-3, 2e-3, 2e-3, 1e-5]
    operators.apply_and_build(scene, r, index, backgrounds=False, cache=str(tmp_path / "cache"))
    return r


def test_result_from_scene_is_the_result(scene, tmp_path):
    r = _solved_scene(scene, tmp_path)
    back = bridge.result_from_scene(scene.crp)
    assert np.allclose(back.X0, r.X0) and np.allclose(back.R, r.R) and np.allclose(back.xyz, r.xyz)
    assert np.allclose(back.camera_params, r.camera_params)
    assert np.allclose(back.residuals_px, r.residuals_px, atol=1e-5, equal_nan=True)
    assert back.camera_std[0, 0] == pytest.approx(1e-3)


def test_exports(scene, tmp_path):
    _solved_scene(scene, tmp_path)
    out = tmp_path / "out"
    out.mkdir()
    assert bpy.ops.crp.export_report(filepath=str(out / "r.html")) == {'FINISHED'}
    assert "id='residuals'" in (out / "r.html").read_text(encoding="utf-8")
    assert bpy.ops.crp.export_points_csv(filepath=str(out / "p.csv")) == {'FINISHED'}
    from solver.io.points_csv import read_points_csv
    assert len(read_points_csv(out / "p.csv")) == len(scene.crp.points)
    assert bpy.ops.crp.export_calibration(filepath=str(out / "cam.json"), camera="landscape") == {'FINISHED'}
    data = json.loads((out / "cam.json").read_text())
    assert data["camera"]["width_px"] == 640 and data["camera"]["std"]["c_mm"] == pytest.approx(1e-3)
    # COLMAP with undistorted photos read through Blender
    assert bpy.ops.crp.export_colmap(directory=str(out / "colmap")) == {'FINISHED'}
    imgs = sorted(os.listdir(out / "colmap" / "images"))
    assert len(imgs) == 8 and all(n.endswith(".png") for n in imgs)
    from colmap_support import parse_colmap, reproject
    d = reproject(*parse_colmap(out / "colmap"))
    assert len(d) > 300 and d.max() < 0.3  # noise-free truth: the marks and the pinhole model agree
    # the calibration goes back into a new scene camera, fixed
    n = len(scene.crp.cameras)
    assert bpy.ops.crp.import_calibration(filepath=str(out / "cam.json"), target='NEW') == {'FINISHED'}
    cam = scene.crp.cameras[n]
    assert cam.c == pytest.approx(4.8) and not cam.est_c and cam.width_px == 640


def test_menus_list_the_entries():
    # the File > Import / Export menus draw our entries
    from addon import interchange
    assert interchange.menu_import in bpy.types.TOPBAR_MT_file_import._dyn_ui_initialize()
    assert interchange.menu_export in bpy.types.TOPBAR_MT_file_export._dyn_ui_initialize()
    # drawn: every entry, each an operator that exists, with its text
    drawn = {}

    class Layout:
        def separator(self):
            pass

        def operator(self, idname, text=""):
            assert hasattr(bpy.ops.crp, idname.split(".")[1]), idname
            drawn.setdefault(self.menu, []).append((idname, text))

    for menu in (interchange.menu_import, interchange.menu_export):
        layout = Layout()
        layout.menu = menu.__name__
        menu(type("Menu", (), {"layout": layout})(), bpy.context)
    assert drawn["menu_import"] == [
        ("crp.import_tables", "Photogrammetry Project Tables (folder)"),
        ("crp.import_photomodeler", "PhotoModeler Tables (.txt)"), ("crp.import_dbat", "DBAT Script (.xml)"),
        ("crp.import_jaicov", "JAICOV / AICON Project (.ior .phc ...)"),
        ("crp.import_calibration", "Camera Calibration (.json)")]
    assert drawn["menu_export"] == [
        ("crp.export_tables", "Photogrammetry Project Tables (folder)"),
        ("crp.export_colmap", "COLMAP Model, Undistorted (folder)"),
        ("crp.export_points_csv", "Photogrammetry Points (.csv)"),
        ("crp.export_calibration", "Camera Calibration (.json)"),
        ("crp.export_report", "Photogrammetry Report (.html)")]


@pytest.mark.skipif(not (SHARED / "jaicov-example" / "example.phc").exists(), reason=f"shared data not found at {SHARED}")
def test_import_jaicov(scene):
    crp = scene.crp
    path = SHARED / "jaicov-example" / "example.ior"
    assert bpy.ops.crp.import_jaicov(filepath=str(path), sigma_mm=0.0005) == {'FINISHED'}
    assert len(crp.photos) == 115 and len(crp.scalebars) == 1
    assert sum(len(ph.marks) for ph in crp.photos) == 9972
    assert crp.cameras[0].est_k3 and not crp.cameras[0].est_b1


def test_result_from_scene_keeps_the_flags_w_and_reason(scene, tmp_path):
    r = _solved_scene(scene, tmp_path)
    crp = scene.crp
    import json
    data = json.loads(crp.result.json)
    ph, m = crp.photos[0], crp.photos[0].marks[0]
    m.flagged = True
    data["flagged"] = [{"photo": ph.name, "point": m.point, "residual_px": [1.0, 2.0], "w": 5.5, "reason": "x"}]
    crp.result.json = json.dumps(data)
    back = bridge.result_from_scene(crp)
    assert len(back.flagged) == 1
    fl = back.flagged[0]
    assert (fl["photo"], fl["point"], fl["w"], fl["reason"]) == (ph.name, m.point, 5.5, "x")
    assert np.allclose(fl["residual_px"], tuple(m.residual))  # the residual of the solution in the scene
