"""Issue 14, point 9: two photos side by side for referencing, and a magnifier under
the cursor.  The sample, solved: Side by Side puts IMG_05 and the photo sharing
the most points with it in two Image Editors; the cursor over a target shows the
magnifier (x6, with the cross-hair and the mark); a click on a mark on the left
photo pans the right one to that point when it is out of view.

    ../shared/tools/blender-matrix/run.sh -p /work/wt-gui gui tests/gui/side_by_side.py /project/out/screens/sbs.png 150
"""
import os
import sys

import bpy

sys.path.insert(0, os.path.join(os.environ.get("CRP_REPO", "/project"), "tests", "gui"))
import guikit as g  # noqa: E402


def reg_box(area):
    r = g.region_of(area)
    return (r.x, r.y, r.width, r.height)


def steps():
    yield from g.solved_sample()
    from addon import drawing, marking
    crp = bpy.context.scene.crp
    crp.active_photo_index = crp.photos.find("IMG_05")
    area = g.image_editor()
    with g.override(area):
        bpy.ops.crp.side_by_side()
    yield 1.5
    eds = sorted(g.areas('IMAGE_EDITOR'), key=lambda a: a.x)
    shown = [drawing.photo_for_image(crp, a.spaces.active.image) for a in eds]
    names = [p.name if p else None for p in shown]
    ref = marking.reference_photo(crp, crp.photos["IMG_05"])
    g.check("two_photos_side_by_side", len(eds) == 2 and sorted(names) == sorted([ref.name, "IMG_05"]),
            f"editors show {names}; {marking.common_points(ref, crp.photos['IMG_05'])} points in common")
    # the magnifier: the cursor over a mark of the right photo
    right, left = (eds[1], eds[0]) if names[1] == "IMG_05" else (eds[0], eds[1])
    shown = [drawing.photo_for_image(crp, left.spaces.active.image), None]
    ph = crp.photos["IMG_05"]
    m = ph.marks[0]
    g.move(*g.photo_to_screen(right, ph, (m.x_px, m.y_px)))
    yield 1.0
    g.check("magnifier_follows_the_cursor", drawing.HOVER.get("area") == right.as_pointer(), str(drawing.HOVER))
    g.shot("image_editor_side_by_side_magnifier.png", crop="1600x960+0+20")
    # zoom the right photo in far from a point, then click that point's mark on the left
    lp = shown[0]
    common = [mk.point for mk in lp.marks if ph.find_mark(mk.point) >= 0]
    target = common[len(common) // 2]
    far = next(mk for mk in ph.marks if mk.point != target)
    with g.override(right):
        marking.centre_view_on(bpy.context, right, crp, ph, (far.x_px, far.y_px), 4.0)
    yield 1.0
    k = ph.find_mark(target)
    before = g.photo_to_screen(right, ph, (ph.marks[k].x_px, ph.marks[k].y_px))
    lm = lp.marks[lp.find_mark(target)]
    g.click(*g.photo_to_screen(left, lp, (lm.x_px, lm.y_px)), what="pick a mark")
    yield 1.0
    after = g.photo_to_screen(right, ph, (ph.marks[k].x_px, ph.marks[k].y_px))
    g.log("right editor region", reg_box(right), "left", reg_box(left))
    reg = g.region_of(right)
    inside = reg.x <= after[0] <= reg.x + reg.width and g.window().height - reg.y - reg.height <= after[1] <= \
        g.window().height - reg.y
    g.check("the_other_photo_follows", crp.active_point.name == target and inside,
            f"point {target} on the right photo at {before} before, {after} after the click on the left")
    g.shot("image_editor_side_by_side_follow.png", crop="1600x960+0+20")
    yield 0.5


g.run(steps, "side_by_side", min_checks=3)
