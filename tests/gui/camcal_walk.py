"""The from-scratch camcal project of six photos, done as a user does it, with the
actions counted and the seconds the user waits measured (issue 14: 93 actions and
37.7 s before).

    ../shared/tools/blender-matrix/run.sh -p /work/wt-gui gui tests/gui/camcal_walk.py /project/out/screens/walk.png 400

The user adds camcal's photos 1-6 (P8250021-26), marks ten targets spread over
the sheet on photo 1 and the same ten, in the same order, on photo 2 (each click
takes the next name of photo 1: nothing is picked in a list); on photos 3-6 five
of them, then Shift+A marks the other five where the live solution predicts
them, refined on the dots; then Solve.  The clicks land where camcal's marks.csv
has the targets, with 1.5 px of hand jitter; the tool refines them (dark target).

Real input (xdotool): the N key, the sidebar tab, every click on a photo, Page
Down, Shift+A.  Buttons whose screen position the API does not give are pressed
by running their operator, as the button does, and counted as the user's
actions: Add Photos with its file dialog (6: the button, the folder typed, Enter,
a click on the first photo, a Shift+click on the sixth, the dialog's button),
Mark (1), Refine: Dark target (2: the menu and the item), Solve (1).

Seconds waited: Add Photos (reading the photos), each wait for a photo to be
oriented by the live solve before its predictions can be used, and Solve (from
the press until the result is on the screen: crp.result.wait_s).
"""
import csv
import os
import sys
import time

import bpy

sys.path.insert(0, os.path.join(os.environ.get("CRP_REPO", "/project"), "tests", "gui"))
import guikit as g  # noqa: E402

CAMCAL = "/shared/data/camcal"
PHOTOS = [f"P82500{k}" for k in range(21, 27)]
N_POINTS, N_LATER = 10, 5
JITTER_PX = 1.5
WAITS = []


def counted(kind, what, n=1):
    for _ in range(n):
        g.REPORT["actions"].append((kind, what))


def waited(what, seconds):
    WAITS.append((what, round(seconds, 2)))
    g.log(f"waited {seconds:.2f} s: {what}")


def chosen_targets():
    """Ten targets seen on all six photos, spread over photo 1 (farthest-point order)."""
    import numpy as np
    rows = list(csv.DictReader(open(os.path.join(CAMCAL, "marks.csv"), newline="")))
    pos = {(r["photo"], r["point"]): (float(r["x_px"]), float(r["y_px"])) for r in rows}
    on_all = [p for p in {r["point"] for r in rows} if all((str(i), p) in pos for i in range(1, 7))]
    xy = np.array([pos[("1", p)] for p in on_all])
    centre = xy.mean(axis=0)
    order = [int(np.argmin(np.hypot(*(xy - centre).T)))]
    while len(order) < N_POINTS:
        d = np.min(np.hypot(xy[:, None, 0] - xy[order][None, :, 0], xy[:, None, 1] - xy[order][None, :, 1]), axis=1)
        order.append(int(np.argmax(d)))
    return [on_all[k] for k in order], pos


def steps():
    import numpy as np
    g.register_addon()
    from addon import live, operators
    rng = np.random.default_rng(14)
    targets, pos = chosen_targets()
    area3d = g.area_of('VIEW_3D')
    yield 2.0
    # the sidebar and its tab
    g.move(*g.region_centre(g.region_of(area3d)))
    g.key("n", what="sidebar")
    yield 1.0
    yield from g.open_tab(area3d)
    # Add Photos (the file dialog's actions counted)
    t = time.perf_counter()
    with g.override(area3d):
        bpy.ops.crp.import_photos(directory=os.path.join(CAMCAL, "images") + "/",
                                  files=[{"name": p + ".JPG"} for p in PHOTOS])
    counted("click", "Add Photos, its file dialog", 6)
    waited("Add Photos", time.perf_counter() - t)
    crp = bpy.context.scene.crp
    cam = crp.cameras[0]
    g.log("camera from EXIF:", cam.name, "c", round(cam.c, 3), "pixel", round(cam.pixel_mm * 1000, 4), "um",
          cam.sensor)
    # Mark: an Image Editor opens beside the 3D View with the tool; Refine: Dark target
    with g.override(area3d):
        bpy.ops.crp.open_marking(photo=PHOTOS[0])
    counted("click", "Mark")
    bpy.context.scene.crp_marking.refine = 'DARK'
    counted("click", "Refine: Dark target", 2)
    yield 1.5
    area = g.area_of('IMAGE_EDITOR')
    names_by_photo = {}

    def click_targets(photo, which):
        ph = crp.photos[photo]
        k = PHOTOS.index(photo) + 1
        got = []
        for p in which:
            xy = np.array(pos[(str(k), p)]) + rng.normal(0, JITTER_PX, 2)
            g.click_photo(area, ph, xy, what=f"mark on {photo}")
            yield 0.35
            got.append(ph.marks[len(ph.marks) - 1].point if len(ph.marks) else "")
        names_by_photo[photo] = got

    def wait_oriented(photo, what):
        t0 = time.perf_counter()
        yield from g.wait_for(lambda: crp.photos[photo].oriented and not live.busy(), 60)
        waited(what, time.perf_counter() - t0)

    # photo 1: ten targets
    yield from click_targets(PHOTOS[0], targets)
    # photo 2: the same ten, in the same order
    g.move(*g.region_centre(g.region_of(area)))
    g.key("Next", what="next photo (Page Down)")
    yield 1.0
    yield from click_targets(PHOTOS[1], targets)
    yield from wait_oriented(PHOTOS[1], "the first pair oriented (live)")
    # photos 3-6: five, then the predicted rest
    for photo in PHOTOS[2:]:
        g.move(*g.region_centre(g.region_of(area)))
        g.key("Next", what="next photo (Page Down)")
        yield 1.0
        yield from click_targets(photo, targets[:N_LATER])
        yield from wait_oriented(photo, f"photo {photo} oriented (live)")
        g.move(*g.region_centre(g.region_of(area)))
        n0 = len(crp.photos[photo].marks)
        g.key("shift+a", what="mark the predicted points")
        yield 1.0
        g.log(photo, "Shift+A marked", len(crp.photos[photo].marks) - n0, "predicted points")
    yield from g.wait_for(lambda: not live.busy(), 30)
    g.shot("walk_before_solve.png", crop="1600x960+0+20", docs=False)
    # Solve
    with g.override(area3d):
        bpy.ops.crp.solve('INVOKE_DEFAULT')
    counted("click", "Solve")
    yield from g.wait_for(lambda: not operators.solve_running(), 120)
    r = crp.result
    waited("Solve (press to result on screen)", r.wait_s)
    first = names_by_photo[PHOTOS[0]]
    g.check("names_followed", all(names_by_photo[p] == first[:len(names_by_photo[p])] for p in PHOTOS),
            {p: names_by_photo[p] for p in PHOTOS})
    n_marks = sum(len(ph.marks) for ph in crp.photos)
    g.check("solved", r.valid and r.converged and r.n_oriented == 6 and n_marks >= 6 * N_POINTS - 4,
            f"{r.n_oriented}/6 photos, {n_marks} marks, sigma0 {r.sigma0:.3f}, RMS {r.rms_px:.3f} px, "
            f"{len(r.flagged)} flagged")
    g.check("camera", abs(cam.solved_params[0] - 7.457) < 0.03 and cam.estimate() == ("c", "x0", "y0", "k1", "k2"),
            f"c {cam.solved_params[0]:.4f} mm (DBAT, 21 photos and 2074 marks: 7.457), estimated {cam.estimate()}")
    total_wait = sum(s for _, s in WAITS)
    g.REPORT["waits"] = WAITS
    g.REPORT["seconds_waited"] = round(total_wait, 2)
    g.check("fewer_actions_and_less_waiting", len(g.REPORT["actions"]) < 93 and total_wait < 37.7,
            f"{len(g.REPORT['actions'])} actions (93 before), {total_wait:.1f} s waited (37.7 s before)")
    yield 1.0
    g.shot("walk_camcal_solved.png", crop="1600x960+0+20")
    yield 0.5


g.run(steps, "camcal_walk", min_checks=4)
