"""Issue 14, point 2: a project that cannot be solved yet is explained in words, with
the numbers: one photo; two photos sharing 6 points (the first pair needs 8); a
third photo with 3 marks of solved points (it needs 5).  Solve says the same and
changes nothing.

    ../shared/tools/blender-matrix/run.sh -p /work/wt-gui gui tests/gui/degenerate.py /project/out/screens/degenerate.png 120
"""
import os
import sys

import bpy

sys.path.insert(0, os.path.join(os.environ.get("CRP_REPO", "/project"), "tests", "gui"))
import guikit as g  # noqa: E402


def press_solve(area):
    """Solve as its button does; returns the message it reported."""
    try:
        with g.override(area):
            bpy.ops.crp.solve('INVOKE_DEFAULT')
    except RuntimeError as e:  # an operator that reports an error raises it to a script
        return str(e)
    return ""


def steps():
    g.register_addon()
    import demo
    from addon import live, panels
    project, truth = demo.network()
    demo.build(bpy.context.scene, solve=False)
    crp = bpy.context.scene.crp
    crp.cameras[0].auto_estimate = True
    for pt in crp.points:  # no control: a free network, as in the case
        pt.kind = 'TIE'
    for ph in crp.photos:
        if ph.name != "1":
            ph.marks.clear()
    crp.live.enabled = True
    m = project.marks
    pos = {(project.photos[i].id, project.point_ids[j]): xy for i, j, xy in zip(m.photo, m.point, m.xy_px)}
    area = g.area_of('VIEW_3D')
    yield from g.open_sidebar(area)

    def step():
        with g.override(area):
            return panels.next_step(bpy.context)

    # one photo marked
    s = step()
    g.check("one_photo_step", s.title == "Mark the same points on photo 2" and "Photo 1 has" in s.why, s.title)
    rep = press_solve(area)
    yield 0.5
    g.check("one_photo_solve_says_why", "Cannot solve yet: only photo 1 has marks" in rep and not crp.result.valid,
            rep)
    # two photos sharing 6 points
    order1 = [mk.point for mk in crp.photos["1"].marks if ("2", mk.point) in pos]
    for p in order1[:6]:
        with g.override(area):
            bpy.ops.crp.mark_add(photo="2", point=p, x_px=float(pos[("2", p)][0]), y_px=float(pos[("2", p)][1]))
    yield 1.0
    s = step()
    g.check("six_shared_step", s.title == "Mark 2 more of photo 1's points on photo 2" and "share 6 points" in s.why
            and "at least 8" in s.why, f"{s.title}: {s.why}")
    g.check("six_shared_live_waits", "share 6 points; the first pair needs 8" in crp.live.state, crp.live.state)
    rep = press_solve(area)
    yield 0.5
    g.check("six_shared_solve_says_why", "photos 1 and 2 share 6 points; the first pair needs 8 (mark 2 more" in rep
            and not crp.result.valid, rep)
    g.shot("sidebar_degenerate_pair.png", crop="560x880+1040+60")
    # eight shared: the live solve orients the pair; a third photo with 3 solved points needs 5
    for p in order1[6:10]:
        with g.override(area):
            bpy.ops.crp.mark_add(photo="2", point=p, x_px=float(pos[("2", p)][0]), y_px=float(pos[("2", p)][1]))
    yield from g.wait_for(lambda: crp.photos["2"].oriented and not live.busy(), 30)
    on3 = [p for p in order1[:10] if ("3", p) in pos][:3]
    for p in on3:
        with g.override(area):
            bpy.ops.crp.mark_add(photo="3", point=p, x_px=float(pos[("3", p)][0]), y_px=float(pos[("3", p)][1]))
    yield 1.5
    yield from g.wait_for(lambda: not live.busy(), 20)
    s = step()
    g.check("third_photo_step", s.title.startswith("Mark 2 more solved points on photo 3") and "has 3 marks" in s.why
            and "needs 5" in s.why, f"{s.title}: {s.why}")
    yield 1.0
    g.shot("sidebar_degenerate_third_photo.png", crop="560x880+1040+60")
    yield 0.5


g.run(steps, "degenerate", min_checks=6)
