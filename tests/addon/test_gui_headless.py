"""The user-facing parts of the add-on, headless (bpy module): the marking
operators, the overlays' geometry, the panels' draw code (through a layout
that checks every property it is asked to show), registration.

What needs a window (the tool's clicks, the gpu overlay) is driven in the
real GUI by tests/gui/look.py.
"""
from __future__ import annotations

import numpy as np
import pytest

bpy = pytest.importorskip("bpy", reason="needs the bpy module (pip install bpy) or Blender")

from addon_support import synthetic_project, truth_result  # noqa: E402

import addon  # noqa: E402
from addon import bridge, drawing, marking, panels  # noqa: E402
from solver.sensor import camera as cm  # noqa: E402


pytestmark = pytest.mark.usefixtures("registered_addon")  # tests/conftest.py


@pytest.fixture
def crp():
    bpy.ops.wm.read_factory_settings(use_empty=True)
    return bpy.context.scene.crp


def one_photo(crp, w=400, h=300, name="p1"):
    c = crp.cameras.add()
    c.name, c.width_px, c.height_px = "cam", w, h
    ph = crp.photos.add()
    ph.name, ph.camera = name, "cam"
    crp.active_photo_index = len(crp.photos) - 1
    return ph


def disc_image(name, w, h, cx, cy, r, ss=8):
    """A Blender image with a bright area-sampled disc centred at (cx, cy) in the pixel frame."""
    t = (np.arange(ss) + 0.5) / ss
    X, Y = np.meshgrid((np.arange(w)[:, None] + t).ravel(), (np.arange(h)[:, None] + t).ravel())
    cover = (((X - cx) ** 2 + (Y - cy) ** 2) <= r * r).reshape(h, ss, w, ss).mean(axis=(1, 3))
    grey = 0.15 + 0.7 * cover  # rows top-down
    rgba = np.ones((h, w, 4), np.float32)
    rgba[..., :3] = grey[..., None]
    img = bpy.data.images.new(name, w, h)
    img.pixels.foreach_set(rgba[::-1].ravel())  # Blender stores rows bottom-up
    return img


# -- registration ---------------------------------------------------------------------------------
def test_register_twice_and_everything_is_there():
    addon.unregister()
    addon.register()
    for op in ("mark_add", "mark_delete", "mark_rename", "mark_refine", "mark_click", "show_mark"):
        assert hasattr(bpy.ops.crp, op), op
    assert hasattr(bpy.types.Scene, "crp_marking")
    assert hasattr(bpy.types, "CRP_PT_photos_3d") and hasattr(bpy.types, "CRP_PT_photos_ie")
    assert hasattr(bpy.types, "CRP_PT_marking_ie") and not hasattr(bpy.types, "CRP_PT_marking_3d")
    assert hasattr(bpy.types, "CRP_UL_flags")
    assert drawing._handle is not None


# -- marking operators ------------------------------------------------------------------------------
def test_naming_rules_next_active_and_refusals(crp):
    ph = one_photo(crp)
    bpy.context.scene.crp_marking.naming = 'AUTO'
    assert bpy.ops.crp.mark_add(x_px=10.25, y_px=20.75) == {'FINISHED'}
    assert bpy.ops.crp.mark_add(x_px=30.0, y_px=40.0) == {'FINISHED'}
    assert [(m.point, m.x_px, m.y_px) for m in ph.marks] == [("1", 10.25, 20.75), ("2", 30.0, 40.0)]
    assert crp.active_point.name == "2"  # the new mark's point becomes the active point
    # the active point is picked from the list: AUTO names the next mark after it on another photo
    ph2 = crp.photos.add()
    ph2.name, ph2.camera = "p2", "cam"
    crp.active_point_index = crp.points.find("1")
    assert bpy.ops.crp.mark_add(photo="p2", x_px=50.0, y_px=60.0) == {'FINISHED'}
    assert ph2.marks[0].point == "1"
    # ... and on a photo where it is already marked, the next free name
    crp.active_point_index = crp.points.find("1")
    bpy.ops.crp.mark_add(photo="p2", x_px=70.0, y_px=80.0)
    assert ph2.marks[1].point == "3"
    # ACTIVE moves the active point's mark
    bpy.context.scene.crp_marking.naming = 'ACTIVE'
    crp.active_point_index = crp.points.find("1")
    bpy.ops.crp.mark_add(photo="p2", x_px=55.5, y_px=66.5)
    assert len(ph2.marks) == 2 and (ph2.marks[0].x_px, ph2.marks[0].y_px) == (55.5, 66.5)
    bpy.context.scene.crp_marking.naming = 'AUTO'
    # outside the image: refused, nothing added
    with pytest.raises(RuntimeError, match="outside photo p2"):
        bpy.ops.crp.mark_add(photo="p2", x_px=401.0, y_px=10.0)
    assert len(ph2.marks) == 2


def test_rename_and_delete(crp):
    ph = one_photo(crp)
    for x in (10, 20, 30):
        bpy.ops.crp.mark_add(x_px=x, y_px=x)
    assert bpy.ops.crp.mark_rename(photo="p1", point="2", new_name="A") == {'FINISHED'}
    assert [m.point for m in ph.marks] == ["1", "A", "3"]
    assert crp.active_point.name == "A"
    # a name already marked on this photo is refused (a photo sees a point once)
    with pytest.raises(RuntimeError, match="point 3 is already marked on photo p1"):
        bpy.ops.crp.mark_rename(photo="p1", point="A", new_name="3")
    assert [m.point for m in ph.marks] == ["1", "A", "3"]
    assert bpy.ops.crp.mark_delete(photo="p1", point="1") == {'FINISHED'}
    assert [m.point for m in ph.marks] == ["A", "3"]
    assert bpy.ops.crp.mark_delete(photo="p1", point="nope") == {'CANCELLED'}
    # undo-able: the operators are registered with UNDO
    for op in (marking.CRP_OT_mark_add, marking.CRP_OT_mark_delete, marking.CRP_OT_mark_rename,
               marking.CRP_OT_mark_refine, marking.CRP_OT_mark_click):
        assert 'UNDO' in op.bl_options


def test_mark_operators_refuse_a_missing_photo_or_mark(crp):
    """Delete, Rename and Refine aim at one mark (named, else the active one): without a photo
    the error names that, without that mark nothing changes."""
    for op, kw in ((bpy.ops.crp.mark_delete, {}), (bpy.ops.crp.mark_rename, {"new_name": "B"}),
                   (bpy.ops.crp.mark_refine, {}), (bpy.ops.crp.mark_refine, {"all_marks": True})):
        with pytest.raises(RuntimeError, match="no photo"):
            op(photo="p1", point="1", **kw)
    ph = one_photo(crp)
    bpy.ops.crp.mark_add(x_px=10.0, y_px=10.0)
    before = [(m.point, m.x_px, m.y_px) for m in ph.marks]
    assert bpy.ops.crp.mark_rename(photo="p1", point="nope", new_name="B") == {'CANCELLED'}
    assert bpy.ops.crp.mark_rename(photo="p1", point="1", new_name="  ") == {'CANCELLED'}
    assert bpy.ops.crp.mark_refine(photo="p1", point="nope") == {'CANCELLED'}
    ph.active_mark_index = -1
    assert bpy.ops.crp.mark_delete(photo="p1") == {'CANCELLED'}  # no point named, no active mark
    assert [(m.point, m.x_px, m.y_px) for m in ph.marks] == before


@pytest.mark.parametrize("cx,cy", [(123.37, 77.81), (200.5, 150.5)])
def test_refine_on_a_blender_image_finds_the_disc_centre(crp, cx, cy):
    """Through Blender's bottom-up pixel buffer: the refined mark is the disc centre in the
    pixel frame (y down), within 0.05 px."""
    ph = one_photo(crp, 320, 240)
    ph.image = disc_image("disc", 320, 240, cx, cy, 6.0)
    assert bpy.ops.crp.mark_add(x_px=cx + 2.2, y_px=cy - 1.7, refine='BLOB') == {'FINISHED'}
    m = ph.marks[0]
    assert np.hypot(m.x_px - cx, m.y_px - cy) < 0.05
    # and the refine operator on an existing mark
    m.x_px, m.y_px = cx - 2.0, cy + 2.5
    assert bpy.ops.crp.mark_refine(photo="p1", point=m.point, kind='BLOB') == {'FINISHED'}
    assert np.hypot(m.x_px - cx, m.y_px - cy) < 0.05


def test_refine_refused_keeps_the_mark(crp):
    ph = one_photo(crp, 64, 48)
    img = bpy.data.images.new("flat", 64, 48)
    img.pixels.foreach_set(np.full(64 * 48 * 4, 0.5, np.float32))
    ph.image = img
    bpy.ops.crp.mark_add(x_px=30.0, y_px=20.0)
    assert bpy.ops.crp.mark_refine(photo="p1", point="1", kind='CORNER') == {'CANCELLED'}
    assert (ph.marks[0].x_px, ph.marks[0].y_px) == (30.0, 20.0)


def test_show_mark_without_an_image_editor_selects_photo_and_point(crp):
    ph = one_photo(crp)
    one = crp.photos.add()
    one.name, one.camera = "p0", "cam"
    bpy.ops.crp.mark_add(photo="p1", x_px=10.0, y_px=10.0, point="X")
    crp.active_photo_index = 1
    crp.active_point_index = -1
    assert bpy.ops.crp.show_mark(photo="p1", point="X") == {'FINISHED'}
    assert crp.active_photo.name == "p1" and crp.active_point.name == "X"
    assert ph.active_mark_index == 0
    with pytest.raises(RuntimeError, match="no photo 'nope'"):
        bpy.ops.crp.show_mark(photo="nope", point="X")


# -- overlay geometry from scene.crp ----------------------------------------------------------------
@pytest.fixture
def solved(crp):
    """The synthetic project of addon_support with its truth applied as a solve."""
    P0, truth = synthetic_project(sigma_px=0.0)
    bridge.scene_from_project(crp, P0)
    P, index = bridge.project_from_scene(crp)
    order = [P0.point_ids.index(p) for p in P.point_ids]
    r = truth_result(P, {**truth, "xyz": truth["xyz"][order]})
    bridge.apply_result(crp, r, index)
    return crp, P, r


def test_predictions_are_where_the_removed_marks_were(solved):
    crp, P, r = solved
    ph = crp.photos[0]
    removed = {}
    for name in [m.point for m in ph.marks][::3]:
        k = ph.find_mark(name)
        removed[name] = (ph.marks[k].x_px, ph.marks[k].y_px)
        ph.marks.remove(k)
    geo = drawing.overlay_geometry(crp, ph)
    assert set(removed) <= set(geo["pred_names"])
    assert not set(geo["pred_names"]) & {m.point for m in ph.marks}
    err = [np.hypot(*(geo["pred_xy"][geo["pred_names"].index(n)] - xy)) for n, xy in removed.items()]
    assert max(err) < 0.01  # float32 properties, noise-free marks


def test_epipolar_line_of_a_point_on_one_other_photo(solved):
    crp, P, r = solved
    a, b = crp.photos[0], crp.photos[2]
    cam_a = P.cameras[P.photos[0].camera]
    cam_b = P.cameras[P.photos[2].camera]
    X = np.array([0.1, -0.2, 0.3])
    xa = cm.project_to_pixel(cam_a, r.R[0], r.X0[0], X[None], r.camera_params[P.photos[0].camera])[0]
    xb = cm.project_to_pixel(cam_b, r.R[2], r.X0[2], X[None], r.camera_params[P.photos[2].camera])[0]
    m = a.marks.add()
    m.point, m.x_px, m.y_px = "NEW", float(xa[0]), float(xa[1])
    geo = drawing.overlay_geometry(crp, b)
    assert "NEW" in geo["epipolar"]
    epi = bridge.epipolar
    assert epi.line_distance_px(geo["epipolar"]["NEW"], xb) < 0.05
    # on the photo that marks it there is no line, and once a second photo marks it, none anywhere
    assert "NEW" not in drawing.overlay_geometry(crp, a)["epipolar"]
    m2 = b.marks.add()
    m2.point, m2.x_px, m2.y_px = "NEW", float(xb[0]), float(xb[1])
    assert "NEW" not in drawing.overlay_geometry(crp, crp.photos[4])["epipolar"]


def test_unoriented_photo_has_no_predictions(solved):
    crp, P, r = solved
    ph = crp.photos[1]
    ph.oriented = False
    geo = drawing.overlay_geometry(crp, ph)
    assert geo["pred_names"] == [] and geo["epipolar"] == {}


def test_photo_for_image_and_size(crp):
    ph = one_photo(crp, 640, 480)
    img = bpy.data.images.new("half", 320, 240)  # a half-size proxy: marks stay in the camera frame
    ph.image = img
    assert drawing.photo_for_image(crp, img) == ph
    assert drawing.photo_size(crp, ph, img) == (640, 480)
    assert drawing.photo_for_image(crp, bpy.data.images.new("other", 8, 8)) is None


# -- panels: draw through a layout that checks what it is asked to show ------------------------------
class CheckingLayout:
    """Stands in for bpy.types.UILayout: every prop/template names a real property."""

    def __init__(self, log):
        self.log = log

    def __getattr__(self, name):
        if name in ("row", "column", "box", "split", "grid_flow", "column_flow"):
            return lambda *a, **k: CheckingLayout(self.log)
        if name in ("label", "separator", "separator_spacer", "progress"):
            return lambda *a, **k: self.log.append((name, k.get("text", "")))
        raise AttributeError(name)

    def prop(self, data, prop, **kw):
        assert prop in data.bl_rna.properties, f"{data!r} has no property {prop!r}"
        self.log.append(("prop", prop))

    def prop_search(self, data, prop, search_data, search_prop, **kw):
        assert prop in data.bl_rna.properties, prop
        assert search_prop in search_data.bl_rna.properties, search_prop

    def template_list(self, list_type, list_id, data, prop, active_data, active_prop, **kw):
        assert hasattr(bpy.types, list_type), list_type
        assert prop in data.bl_rna.properties and active_prop in active_data.bl_rna.properties
        self.log.append(("list", list_type))

    def operator(self, idname, **kw):
        mod, name = idname.split(".")
        assert hasattr(getattr(bpy.ops, mod), name), idname
        self.log.append(("operator", idname))

        class Props:  # accepts the operator's properties
            pass
        return Props()


def draw_all_panels(log):
    for cls in panels._panel_classes():
        if not cls.poll(bpy.context):
            continue
        fake = type("P", (), {"layout": CheckingLayout(log)})()
        if hasattr(cls, "draw_header"):
            cls.draw_header(fake, bpy.context)
        cls.draw(fake, bpy.context)


def test_panels_draw_empty_and_solved(solved):
    crp, P, r = solved
    log = []
    draw_all_panels(log)
    ops = {x[1] for x in log if x[0] == "operator"}
    assert {"crp.solve", "crp.import_photos", "crp.show_mark", "crp.control_from_object"} - ops <= {
        "crp.control_from_object"}  # shown only for a control point
    texts = " ".join(x[1] for x in log if x[0] == "label")
    assert "σ0" in texts and "RMS" in texts
    # every list of the UI draws its rows
    for lst in (panels.CRP_UL_photos, panels.CRP_UL_points, panels.CRP_UL_cameras, panels.CRP_UL_marks,
                panels.CRP_UL_scalebars, panels.CRP_UL_control):
        assert ("list", lst.__name__) in log or lst in (panels.CRP_UL_marks,)
    rows = []
    lay = CheckingLayout(rows)
    for it in crp.photos:
        panels.CRP_UL_photos.draw_item(None, bpy.context, lay, crp, it, 0, crp, "active_photo_index", 0)
    for it in crp.points:
        panels.CRP_UL_points.draw_item(panels.CRP_UL_points, bpy.context, lay, crp, it, 0, crp, "", 0)
    for it in crp.photos[0].marks:
        panels.CRP_UL_marks.draw_item(None, bpy.context, lay, crp.photos[0], it, 0, None, "", 0)
    crp.active_point_index = crp.points.find(P.point_ids[P.control.point[0]])
    draw_all_panels(log)
    assert ("operator", "crp.control_from_object") in log
    # empty project
    bpy.ops.wm.read_factory_settings(use_empty=True)
    draw_all_panels([])


def test_flagged_list_rows_show_the_mark(solved):
    crp, P, r = solved
    fl = crp.result.flagged.add()
    fl.photo, fl.point, fl.size = crp.photos[0].name, crp.photos[0].marks[0].point, 3.2
    rows = []
    panels.CRP_UL_flags.draw_item(None, bpy.context, CheckingLayout(rows), crp.result, fl, 0, None, "", 0)
    assert ("operator", "crp.show_mark") in rows
    assert bpy.ops.crp.show_mark(photo=fl.photo, point=fl.point) == {'FINISHED'}
    assert crp.active_photo == crp.photos[0] and crp.active_point.name == fl.point
