"""Issue 14, point 6: after Load Sample and Solve the result is in view -- the
default cube (which encloses the sample and hid it) is hidden, not deleted, the
3D View is framed on the points and cameras, and Look Through shows the photo
with the points on it, not the inside of the cube.

    ../shared/tools/blender-matrix/run.sh -p /work/wt-gui gui tests/gui/scene_frame.py /project/out/screens/scene.png 90
"""
import os
import sys
import time

import bpy

sys.path.insert(0, os.path.join(os.environ.get("CRP_REPO", "/project"), "tests", "gui"))
import guikit as g  # noqa: E402


def points_in_view(area):
    from bpy_extras.view3d_utils import location_3d_to_region_2d
    crp = bpy.context.scene.crp
    reg = g.region_of(area)
    r3d = area.spaces.active.region_3d
    inside = total = 0
    for p in crp.points:
        if p.solved:
            total += 1
            xy = location_3d_to_region_2d(reg, r3d, p.xyz)
            inside += xy is not None and 0 <= xy.x <= reg.width and 0 <= xy.y <= reg.height
    return inside, total


def steps():
    g.register_addon()
    from addon import operators
    area = g.area_of('VIEW_3D')
    cube = bpy.data.objects.get("Cube")
    g.check("factory_cube_present", cube is not None and cube.visible_get())
    g.check("photogrammetry_tab", (yield from g.open_sidebar(area)))
    with g.override(area):
        bpy.ops.crp.load_sample('INVOKE_DEFAULT')
    yield 1.0
    inside0, total0 = points_in_view(area)
    g.log("before the solve: view", tuple(area.spaces.active.region_3d.view_location))
    t0 = time.time()
    with g.override(area):
        bpy.ops.crp.solve('INVOKE_DEFAULT')
    yield from g.wait_for(lambda: not operators.solve_running(), 60)
    crp = bpy.context.scene.crp
    g.log("solved in", round(time.time() - t0, 2), "s:", crp.result.sigma0, "waited", crp.result.wait_s)
    g.check("solved", crp.result.valid and crp.result.n_oriented == 12, f"sigma0 {crp.result.sigma0:.3f}")
    cube = bpy.data.objects.get("Cube")
    g.check("cube_hidden_not_deleted", cube is not None and cube.hide_get() and
            [t.name for t in crp.live.hidden_objects] == ["Cube"],
            f"hidden objects: {[t.name for t in crp.live.hidden_objects]}")
    yield 1.5
    inside, total = points_in_view(area)
    g.check("framed", crp.live.framed and inside == total and total == 48,
            f"{inside}/{total} solved points inside the 3D View (before: {inside0} of the 48 at the default view)")
    g.shot("view3d_sample_solved_framed.png", crop="1600x960+0+20")
    # look through photo IMG_03: the background photo with the points, the cube out of the way
    with g.override(area):
        crp.active_photo_index = crp.photos.find("IMG_03")
        bpy.ops.crp.look_through(photo="IMG_03")
    area.spaces.active.region_3d.view_perspective = 'CAMERA'
    with g.override(area):
        bpy.ops.view3d.view_center_camera()
    yield 2.0
    cam = crp.photos["IMG_03"].object
    inside_cube = False
    if cube is not None:
        import numpy as np
        from mathutils import Vector
        box = np.array([tuple(v) for v in cube.bound_box])
        c = np.array(cube.matrix_world.inverted() @ cam.matrix_world.translation)
        inside_cube = bool(np.all((box.min(0) <= c) & (c <= box.max(0))))
    g.check("look_through_not_inside_a_visible_object", bpy.context.scene.camera == cam and
            (not inside_cube or cube.hide_get()), f"camera inside the cube: {inside_cube}, cube hidden")
    g.shot("view3d_sample_look_through_after_solve.png", crop="1600x960+0+20")
    yield 0.5


g.run(steps, "scene_frame", min_checks=6)
