"""Issue 14, point 3: point naming follows the user, F2 focuses the name, and the
live solve orients photos as soon as they can be (no Solve button pressed).

    ../shared/tools/blender-matrix/run.sh -p /work/wt-gui gui tests/gui/naming_follow.py /project/out/screens/naming.png 150

The demo project (tests/gui/demo.py: six rendered photos of 30 targets) with
only photo 1 marked.  18 real clicks on photo 2 at its targets, in photo 1's order,
with no point picked: each mark takes the next name of photo 1.  After the
eighth common point the live solve orients photos 1 and 2.  F2 over a mark opens
the rename field in edit mode: typing a name and Enter renames it.  On photo 3,
five clicks following photo 2 orient it; its other points are then predicted,
and a click next to a prediction (on empty surface) marks that point where
clicked.
"""
import os
import sys
import time

import bpy

sys.path.insert(0, os.path.join(os.environ.get("CRP_REPO", "/project"), "tests", "gui"))
import guikit as g  # noqa: E402


def click_in_order(area, crp, photo, order, pos, n, wait_s):
    """In steps(): ``want, got = yield from click_in_order(...)``: real clicks at the targets of
    the first ``n`` points of ``order`` seen on ``photo`` (``pos``: (photo, point) -> pixel), in
    that order; ``got`` the name each click's mark was given."""
    want = [p for p in order if (photo, p) in pos][:n]
    got = []
    for p in want:
        g.click_photo(area, crp.photos[photo], pos[(photo, p)])
        yield wait_s
        ph = crp.photos[photo]
        got.append(ph.marks[len(ph.marks) - 1].point if len(ph.marks) else "")
    return want, got


def steps():
    g.register_addon()
    import demo
    import numpy as np
    from addon import live
    project, truth = demo.network()
    demo.build(bpy.context.scene, solve=False)
    crp = bpy.context.scene.crp
    crp.cameras[0].auto_estimate = True  # as a camera made from photos: the network decides
    for ph in crp.photos:
        if ph.name != "1":
            ph.marks.clear()
    crp.live.enabled = True
    crp.live.auto_point = crp.active_point.name if crp.active_point else ""
    crp.live.last_photo = "1"
    m = project.marks
    pos = {(project.photos[i].id, project.point_ids[j]): xy for i, j, xy in zip(m.photo, m.point, m.xy_px)}
    order1 = [mk.point for mk in crp.photos["1"].marks]
    area = g.image_editor()
    g.sidebar(area)
    g.show(area, "2")
    yield 1.0
    yield from g.open_tab(area)
    # photo 2: clicks at the targets of photo 1's points visible on 2, in photo 1's order
    want, got = yield from click_in_order(area, crp, "2", order1, pos, 18, 0.6)
    g.check("names_follow_photo_1", got == want, f"clicked {want}, named {got}")
    yield from g.wait_for(lambda: crp.photos["1"].oriented and crp.photos["2"].oriented and not live.busy(), 30)
    g.check("live_orients_the_first_pair", crp.photos["1"].oriented and crp.photos["2"].oriented
            and crp.result.live, f"live: {crp.live.state}")
    g.shot("image_editor_names_follow.png", crop="1600x960+0+20")
    # F2 over the last mark: the name field is in edit mode at once
    last = crp.photos["2"].marks[len(crp.photos["2"].marks) - 1]
    old = last.point
    g.move(*g.photo_to_screen(area, crp.photos["2"], (last.x_px, last.y_px)))
    yield 0.3
    g.key("F2", what="rename")
    yield 1.0
    g.shot("image_editor_f2_rename.png", crop="1600x960+0+20")
    g.type_text("Z9", what="type the new name")
    yield 0.5
    g.shot("image_editor_f2_typed.png", docs=False)
    g.key("Return", what="confirm")
    yield 1.0
    if crp.photos["2"].find_mark("Z9") < 0:  # the first Enter ends the text field, the second the dialog
        g.shot("image_editor_f2_after_enter.png", docs=False)
        g.key("Return", what="confirm the dialog")
        yield 1.0
    g.check("f2_renames_with_the_name_focused", crp.photos["2"].find_mark("Z9") >= 0 and
            crp.photos["2"].find_mark(old) < 0, f"{old} -> Z9")
    # photo 3: five clicks follow photo 2 (the previous photo) and orient it
    g.show(area, "3")
    yield 1.0
    order2 = [mk.point for mk in crp.photos["2"].marks]
    want3, got3 = yield from click_in_order(area, crp, "3", order2, pos, 5, 0.8)
    g.check("names_follow_photo_2", got3 == want3, f"clicked {want3}, named {got3}")
    yield from g.wait_for(lambda: crp.photos["3"].oriented and not live.busy(), 30)
    from addon import drawing
    geo = drawing.overlay_geometry(crp, crp.photos["3"], want_epipolar=False)
    g.check("photo_3_oriented_and_predicted", crp.photos["3"].oriented and len(geo["pred_names"]) >= 5,
            f"{len(geo['pred_names'])} predictions on photo 3; live: {crp.live.state}")
    yield 1.0
    g.shot("image_editor_live_predictions.png", crop="1600x960+0+20")
    # a click 4 px beside a prediction names the mark after it and puts it where clicked
    if geo["pred_names"]:
        name = geo["pred_names"][0]
        xy = np.array(geo["pred_xy"][0]) + [3.0, -2.0]
        g.click_photo(area, crp.photos["3"], xy, what="mark a predicted point")
        yield 1.0
        k = crp.photos["3"].find_mark(name)
        mk = crp.photos["3"].marks[k] if k >= 0 else None
        vm = drawing.view_map(g.region_of(area), drawing.photo_size(crp, crp.photos["3"]))
        tol = vm.px_per_region_px()  # a screen pixel: xdotool clicks whole screen pixels
        g.check("prediction_names_the_click", mk is not None and np.hypot(mk.x_px - xy[0], mk.y_px - xy[1]) <= tol
                and np.hypot(mk.x_px - geo["pred_xy"][0][0], mk.y_px - geo["pred_xy"][0][1]) > 2.0,
                f"mark of {name} at {(round(mk.x_px, 2), round(mk.y_px, 2)) if mk else None}, clicked {xy.round(2)}")
    t0 = time.time()
    yield from g.wait_for(lambda: not live.busy(), 10)
    g.log("live after the last click:", crp.live.state, round(time.time() - t0, 2))
    yield 0.5


g.run(steps, "naming_follow", min_checks=6)
