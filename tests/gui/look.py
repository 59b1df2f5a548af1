"""Drive the real Blender GUI and take screenshots of the add-on.

    ../shared/tools/blender-matrix/run.sh gui tests/gui/look.py /project/out/screens/last.png 90

Registers the add-on from /project (the repository), fills the scene with the
demo project of tests/gui/demo.py (rendered photos, solved), then, one step
per timer: the Image Editor with marks, residuals, the flagged mark and an
epipolar line (photo 2); predictions (photo 3); a mark at high zoom (the
flagged-marks click); the 3D View with the sidebar tab and the built scene.
Screenshots go to /project/out/screens/ (OUT env CRP_SCREENS overrides).
"""
import os
import sys
import traceback

import bpy

REPO = os.environ.get("CRP_REPO", "/project")
OUT = os.environ.get("CRP_SCREENS", os.path.join(REPO, "out", "screens"))
sys.path.insert(0, REPO)
try:
    import numpy  # noqa: F401  (official Blender builds bundle numpy)
    import scipy  # noqa: F401  (the extension bundles it; Debian's Blender has none)
except ImportError:
    # Debian's Blender in blender-matrix has no numpy: borrow the bpy venv's (same Python 3.13)
    import glob
    sys.path += glob.glob("/opt/bpy/lib/python3*/site-packages")
sys.path.insert(0, os.path.join(REPO, "tests", "gui"))
os.makedirs(OUT, exist_ok=True)
LOG = open(os.path.join(OUT, "look.log"), "w")


def log(*a):
    print(*a, file=LOG, flush=True)
    print("[look]", *a, flush=True)


def window():
    return bpy.context.window_manager.windows[0]


def area_of(kind):
    for a in window().screen.areas:
        if a.type == kind:
            return a
    return None


def region_of(area, kind='WINDOW'):
    return next(r for r in area.regions if r.type == kind)


def main_area():
    """The biggest area of the screen (the 3D View of the default layout)."""
    return max(window().screen.areas, key=lambda a: a.width * a.height)


from guikit import shot  # noqa: E402  (the shared screenshot helper of the GUI scripts)


def xdo(*args):
    import subprocess
    subprocess.run(["xdotool", *[str(a) for a in args]], check=False)


def screen_xy(region, rx, ry):
    """Window-relative region coordinates -> X screen coordinates (y down)."""
    return int(region.x + rx), int(window().height - (region.y + ry))


def override(area, region=None):
    return bpy.context.temp_override(window=window(), area=area, region=region or region_of(area))


def sidebar_tab(area, name="Photogrammetry"):
    area.spaces.active.show_region_ui = True
    ui = region_of(area, 'UI')
    try:
        ui.active_panel_category = name
    except (TypeError, AttributeError) as e:
        log("tab:", e)


def show_photo(area, photo_name, fit=True):
    crp = bpy.context.scene.crp
    sp = area.spaces.active
    sp.image = crp.photos[photo_name].image
    crp.active_photo_index = crp.photos.find(photo_name)
    if fit:
        with override(area):
            bpy.ops.image.view_all(fit_view=True)
    area.tag_redraw()


STATE = {}


def step_setup():
    import addon
    addon.register()
    import demo
    project, truth = demo.build(bpy.context.scene)
    crp = bpy.context.scene.crp
    log("solve:", crp.result.stage, "sigma0", round(crp.result.sigma0, 3), "rms", round(crp.result.rms_px, 3),
        "flagged", [(f.photo, f.point, round(f.size, 2)) for f in crp.result.flagged])
    crp.settings.residual_scale = 30.0
    cube = bpy.data.objects.get("Cube")
    if cube is not None:
        bpy.data.objects.remove(cube)
    area = main_area()
    STATE["area"] = area
    area.type = 'IMAGE_EDITOR'
    sidebar_tab(area)
    with override(area):
        bpy.ops.wm.tool_set_by_id(name="crp.mark_tool", space_type='IMAGE_EDITOR')
    show_photo(area, "2")
    return 2.0


def step_overview():
    area = STATE["area"]
    sidebar_tab(area)
    return 1.0


def step_overview_fit():
    show_photo(STATE["area"], "2")
    return 1.5


def step_overview_shot():
    shot("image_editor_marks_residuals_epipolar.png", crop="1300x880+0+30")
    area = STATE["area"]
    crp = bpy.context.scene.crp
    crp.active_point_index = crp.points.find("14")  # predicted (not marked) on photo 3
    show_photo(area, "3")
    return 1.5


def step_predictions_shot():
    shot("image_editor_predictions.png", crop="1300x880+0+30")
    # the flagged-marks list's click: photo 2 centred on the flagged mark, zoomed in
    crp = bpy.context.scene.crp
    fl = crp.result.flagged[0] if len(crp.result.flagged) else None
    area = STATE["area"]
    if fl is not None:
        with override(area):
            bpy.ops.crp.show_mark(photo=fl.photo, point=fl.point, zoom=6.0)
        log("show_mark", fl.photo, fl.point)
    return 1.5


def step_zoom_shot():
    from addon import drawing
    crp = bpy.context.scene.crp
    area = STATE["area"]
    fl = crp.result.flagged[0] if len(crp.result.flagged) else None
    if fl is not None:
        ph = crp.photos[fl.photo]
        m = ph.marks[ph.find_mark(fl.point)]
        reg = region_of(area)
        vm = drawing.view_map(reg, drawing.photo_size(crp, ph))
        rx, ry = vm.px_to_region([m.x_px, m.y_px])
        log("flagged mark on screen at", round(rx, 1), round(ry, 1), "region centre", reg.width / 2, reg.height / 2,
            "zoom", round(1 / vm.px_per_region_px(), 3))
    shot("image_editor_flagged_mark_zoom.png", crop="1300x880+0+30")
    # accept a prediction by a click in the real editor: photo 3, point 14 (predicted)
    area = STATE["area"]
    show_photo(area, "3")
    return 1.0


def step_click_prediction():
    import numpy as np
    from addon import drawing
    area = STATE["area"]
    crp = bpy.context.scene.crp
    photo = crp.photos["3"]
    geo = drawing.overlay_geometry(crp, photo, want_epipolar=False)
    if "14" in geo["pred_names"]:
        xy = geo["pred_xy"][geo["pred_names"].index("14")]
        reg = region_of(area)
        vm = drawing.view_map(reg, drawing.photo_size(crp, photo))
        rx, ry = vm.px_to_region(np.array(xy))
        # screen coordinates for xdotool: region x/y are window-relative, y up
        win_h = window().height
        sx, sy = int(reg.x + rx), int(win_h - (reg.y + ry))
        STATE["click"] = (sx, sy)
        import subprocess
        subprocess.run(["xdotool", "mousemove", str(sx), str(sy)], check=False)
        subprocess.run(["xdotool", "click", "1"], check=False)
        log("clicked prediction 14 at screen", sx, sy)
    return 1.5


def step_after_click():
    crp = bpy.context.scene.crp
    photo = crp.photos["3"]
    k = photo.find_mark("14")
    log("after click: mark 14 on photo 3:", k >= 0 and (round(photo.marks[k].x_px, 3), round(photo.marks[k].y_px, 3)))
    shot("image_editor_prediction_accepted.png", docs=False)
    # the 3D View with the sidebar and the built scene
    area = STATE["area"]
    area.type = 'VIEW_3D'
    sidebar_tab(area)
    sp = area.spaces.active
    sp.shading.type = 'SOLID'
    return 1.0


def step_view3d():
    area = STATE["area"]
    sidebar_tab(area)
    # frame the add-on's collection
    for ob in bpy.context.view_layer.objects:
        ob.select_set(False)
    coll = bpy.data.collections.get("Photogrammetry")
    if coll is not None:
        for ob in coll.all_objects:
            if ob.name in bpy.context.view_layer.objects:
                ob.select_set(True)
    with override(area):
        bpy.ops.view3d.view_selected()
    return 1.5


def step_view3d_shot():
    from addon import panels
    shot("view3d_panels_scene.png", crop="1300x880+0+30")
    panels.HIDDEN.update({"CRP_PT_project", "CRP_PT_photos", "CRP_PT_points", "CRP_PT_control", "CRP_PT_frame"})
    STATE["area"].tag_redraw()
    return 1.5


def step_view3d_solve_shot():
    from addon import panels
    shot("view3d_solve_flagged_cameras.png", crop="560x880+740+30")
    panels.HIDDEN.update({"CRP_PT_solve", "CRP_PT_flagged"})
    STATE["area"].tag_redraw()
    return 1.5


def step_view3d_cameras_shot():
    shot("view3d_cameras_calibration.png", crop="560x880+740+30")
    return None


STEPS = [step_setup, step_overview, step_overview_fit, step_overview_shot, step_predictions_shot, step_zoom_shot,
         step_click_prediction, step_after_click, step_view3d, step_view3d_shot, step_view3d_solve_shot,
         step_view3d_cameras_shot]


def runner():
    if not STEPS:
        log("done")
        bpy.ops.wm.quit_blender()
        return None
    step = STEPS.pop(0)
    try:
        delay = step()
    except Exception:
        log("step", step.__name__, "failed:\n" + traceback.format_exc())
        delay = 0.5
    return delay if delay is not None else 0.5


bpy.app.timers.register(runner, first_interval=10.0)
