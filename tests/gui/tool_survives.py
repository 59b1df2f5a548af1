"""Issue 14, point 1: the Mark Points tool keeps working after saving and
reopening the .blend, after undo, and after switching workspaces (real clicks).

    ../shared/tools/blender-matrix/run.sh -p /work/wt-gui gui tests/gui/tool_survives.py /project/out/screens/tool.png 90

Each check clicks with xdotool on an empty spot of the photo in the Image
Editor and asserts that a mark appeared there (to a pixel).
"""
import os
import sys
import tempfile

import bpy

sys.path.insert(0, os.path.join(os.environ.get("CRP_REPO", "/project"), "tests", "gui"))
import guikit as g  # noqa: E402

STATE = {}


def editor():
    a = g.area_of('IMAGE_EDITOR')
    if a is None:
        a = g.main_area()
        a.type = 'IMAGE_EDITOR'
    return a


def show(area, photo_name):
    crp = bpy.context.scene.crp
    area.spaces.active.image = crp.photos[photo_name].image
    with g.override(area):
        bpy.ops.image.view_all(fit_view=True)


def n_marks():
    return len(bpy.context.scene.crp.photos["1"].marks)


def click_empty(area, frac):
    """Click at a fraction (fx, fy) of the photo (pixel frame); returns the expected pixel."""
    from addon import drawing
    crp = bpy.context.scene.crp
    ph = crp.photos["1"]
    reg = g.region_of(area)
    vm = drawing.view_map(reg, drawing.photo_size(crp, ph))
    w, h = drawing.photo_size(crp, ph)
    xy = (frac[0] * w, frac[1] * h)
    rx, ry = vm.px_to_region(xy)
    g.click(*g.screen_xy(reg, rx, ry), what="mark")
    return xy, vm.px_per_region_px()


def clicked_ok(name, before, xy, tol):
    crp = bpy.context.scene.crp
    ph = crp.photos["1"]
    ok = len(ph.marks) == before + 1
    last = ph.marks[len(ph.marks) - 1] if len(ph.marks) else None
    d = ((last.x_px - xy[0]) ** 2 + (last.y_px - xy[1]) ** 2) ** 0.5 if last is not None else -1
    return g.check(name, ok and 0 <= d <= tol, f"marks {before} -> {len(ph.marks)}, distance {d:.2f} px")


def steps():
    g.register_addon()
    import demo
    demo.build(bpy.context.scene, solve=False)
    crp = bpy.context.scene.crp
    crp.photos["1"].marks.clear()
    if hasattr(crp, "live"):
        crp.live.enabled = False  # only the tool is tested here
    area = editor()
    g.sidebar(area)
    show(area, "1")
    with g.override(area):
        bpy.ops.wm.tool_set_by_id(name="crp.mark_tool", space_type='IMAGE_EDITOR')
    yield 1.5
    before = n_marks()
    xy, tol = click_empty(editor(), (0.3, 0.3))
    yield 1.0
    clicked_ok("click_fresh", before, xy, 2 * tol + 0.5)

    # 1. save, reopen (the tool shows as active), click
    path = os.path.join(tempfile.mkdtemp(prefix="crp_tool_"), "tool.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.open_mainfile(filepath=path)
    yield 2.0
    area = editor()
    tool = bpy.context.workspace.tools.from_space_image_mode('VIEW', create=False)
    g.log("after reload the active tool is", tool.idname if tool else None)
    before = n_marks()
    xy, tol = click_empty(area, (0.6, 0.3))
    yield 1.0
    clicked_ok("click_after_reload", before, xy, 2 * tol + 0.5)
    g.shot("tool_after_reload.png", crop="1600x960+0+20", docs=False)

    # 2. undo (the last mark goes: Ctrl+Z over the editor, as a user does), click again
    g.move(*g.region_centre(g.region_of(editor())))
    g.key("ctrl+z", what="undo")
    yield 1.0
    g.check("undo_removed_the_mark", n_marks() == before, f"{n_marks()} marks after undo, {before} expected")
    before = n_marks()
    xy, tol = click_empty(editor(), (0.6, 0.6))
    yield 1.0
    clicked_ok("click_after_undo", before, xy, 2 * tol + 0.5)

    # 3. another workspace and back
    win = g.window()
    home = win.workspace
    other = bpy.data.workspaces.get("UV Editing") or next(w for w in bpy.data.workspaces if w != home)
    win.workspace = other
    yield 1.5
    win.workspace = home
    yield 1.5
    before = n_marks()
    xy, tol = click_empty(editor(), (0.3, 0.6))
    yield 1.0
    clicked_ok("click_after_workspace_switch", before, xy, 2 * tol + 0.5)
    g.shot("tool_survives.png", crop="1600x960+0+20")
    yield 0.5


g.run(steps, "tool_survives", min_checks=5)
