"""Issue 14, point 7: the sidebar in view -- the Photogrammetry panel with the next
step, Solve and Flagged Marks at the top (sub-panels), full photo names, units on
every number; a click on a flagged mark (Show) with no Image Editor open opens one
beside the 3D View, on the photo, centred on the mark; w explained.

    ../shared/tools/blender-matrix/run.sh -p /work/wt-gui gui tests/gui/panels_layout.py /project/out/screens/panels.png 120
"""
import os
import sys

import bpy

sys.path.insert(0, os.path.join(os.environ.get("CRP_REPO", "/project"), "tests", "gui"))
import guikit as g  # noqa: E402


def steps():
    g.register_addon()
    area = g.area_of('VIEW_3D')
    yield from g.open_sidebar(area)
    g.load_sample(area)
    yield 0.5
    crp = bpy.context.scene.crp
    ph = crp.photos["IMG_04"]
    ph.marks[2].x_px += 40.0  # a blunder: flagged and left out
    ph.name = "IMG_04_a_photo_with_a_long_file_name"
    yield from g.solve(area)
    r = crp.result
    fl = [f for f in r.flagged if f.excluded]
    g.check("flagged_and_left_out", r.valid and fl and fl[0].photo == ph.name,
            f"{len(r.flagged)} flagged, {len(fl)} left out: {[(f.photo, f.point, round(f.w, 1)) for f in fl]}")
    g.check("w_explained", fl and "times its standard deviation" in fl[0].reason, fl[0].reason if fl else "")
    yield 1.5
    g.shot("sidebar_3d_solve_flagged.png", crop="560x880+1040+60")
    # Show (the flagged row's button) with no Image Editor open: one opens beside the 3D View
    n_areas = len(g.areas())
    with g.override(area):
        bpy.ops.crp.show_mark(photo=fl[0].photo, point=fl[0].point, zoom=4.0)
    yield 1.5
    ie = g.area_of('IMAGE_EDITOR')
    from addon import drawing
    shown = drawing.photo_for_image(crp, ie.spaces.active.image) if ie else None
    g.check("show_opens_an_image_editor", ie is not None and len(g.areas()) == n_areas + 1 and shown is not None
            and shown.name == fl[0].photo and ie.spaces.active.show_region_ui, f"areas {n_areas} -> {len(g.areas())}")
    if ie is not None:
        reg = g.region_of(ie)
        m = shown.marks[shown.find_mark(fl[0].point)]
        x, y = g.photo_to_screen(ie, shown, (m.x_px, m.y_px))
        cx, cy = g.region_centre(reg)
        g.check("centred_on_the_mark", abs(x - cx) < 3 and abs(y - cy) < 3, f"mark at {x},{y}, centre {cx},{cy}")
        yield from g.open_tab(ie)
        yield 1.0
    g.shot("sidebar_image_editor_flagged.png", crop="1600x960+0+20")
    yield 0.5


g.run(steps, "panels_layout", min_checks=4)
