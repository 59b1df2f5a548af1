"""In the real Blender GUI: the modal solve (progress, Esc cancels), undo and redo
of a solve, look-through and a Workbench render that matches the marks.

    ../shared/tools/blender-matrix/run.sh gui tests/gui/solve_undo.py /project/out/screens/solve_undo.png 120

Writes its findings to /project/out/screens/solve_undo.json ("ok": true when
every check passed) and screenshots beside it.
"""
import os
import sys
import tempfile
import time

import bpy

sys.path.insert(0, os.path.join(os.environ.get("CRP_REPO", "/project"), "tests", "gui"))
import guikit as g  # noqa: E402
import numpy as np  # noqa: E402  (after guikit: Debian's Blender borrows the bpy venv's numpy)


def marks_of(crp):
    return [(ph.name, m.point, round(m.x_px, 4), round(m.y_px, 4)) for ph in crp.photos for m in ph.marks]


def our_objects():
    return sorted(o.name for o in bpy.data.objects if "crp_photo" in o or "crp_point" in o)


STATE = {}


def steps():
    g.register_addon()
    from addon import bridge, operators
    from addon import scene as crp_scene
    from addon_support import synthetic_project, write_images
    from solver.io import tables
    area = g.area_of('VIEW_3D')
    for o in list(bpy.data.objects):  # the factory startup's cube would hide spheres in the render
        if o.type == 'MESH':
            bpy.data.objects.remove(o)
    d = tempfile.mkdtemp(prefix="crp_gui_")
    P, truth = synthetic_project(sigma_px=0.2)
    tables.write_project(P, d)
    write_images(P, d)
    with g.override(area):
        bpy.ops.crp.import_tables('EXEC_DEFAULT', True, directory=d)  # True: push an undo step, as a button does
    crp = bpy.context.scene.crp
    STATE["marks"] = marks_of(crp)
    g.check("import", len(crp.photos) == 8 and len(STATE["marks"]) == len(P.marks), f"{len(STATE['marks'])} marks")
    yield 0.5

    # 1. Esc cancels a (slow) solve and changes nothing (the solve runs in the solver's process: addon/worker.py)
    from addon import worker
    real_call = worker.call

    def slow(package, name, *, progress=None, should_stop=None, **kw):
        for k in range(400):
            if should_stop and should_stop():
                return None
            if progress:
                progress("adjustment", k / 400)
            time.sleep(0.05)
        return real_call(package, name, progress=progress, should_stop=should_stop, **kw)

    worker.call = slow
    with g.override(area):
        r = bpy.ops.crp.solve('INVOKE_DEFAULT')
    g.log("invoke", r)
    yield 1.5
    running = operators.solve_running()
    g.move(800, 500)
    g.shot("solve_running.png", docs=False)
    g.key("Escape", what="cancel")
    yield from g.wait_for(lambda: not operators.solve_running(), 10, 0.2)
    worker.call = real_call
    crp = bpy.context.scene.crp
    g.check("esc_cancels", running and not operators.solve_running() and not crp.result.valid
            and not our_objects() and marks_of(crp) == STATE["marks"], f"was running: {running}")

    # 2. the real solve, modal
    with g.override(area):
        bpy.ops.crp.solve('INVOKE_DEFAULT')
    t0 = time.time()
    yield 0.2
    yield from g.wait_for(lambda: not operators.solve_running(), 60, 0.2)
    crp = bpy.context.scene.crp
    g.check("solve", crp.result.valid and len(our_objects()) > 60,
            f"{bridge.result_summary(crp)} in {time.time() - t0:.1f} s")
    STATE["solved_objects"] = our_objects()
    STATE["sigma0"] = crp.result.sigma0
    yield 0.5

    # 3. look through photo 2, with its resolution; screenshot of the camera view with its background
    with g.override(area):
        crp.active_photo_index = list(crp.photos).index(crp.photos["2"])
        bpy.ops.crp.look_through()
    cam = crp.cameras[crp.photos["2"].camera]
    sc = bpy.context.scene
    g.check("look_through", sc.camera == crp.photos["2"].object and
            (sc.render.resolution_x, sc.render.resolution_y) == (cam.width_px, cam.height_px),
            f"{sc.render.resolution_x} x {sc.render.resolution_y}")
    area.spaces.active.region_3d.view_perspective = 'CAMERA'
    yield 1.5
    g.shot("look_through.png", docs=False)

    # 4. projection through every Blender camera vs the undistorted marks (GUI Blender's own math)
    from bpy_extras.object_utils import world_to_camera_view
    from mathutils import Vector
    worst = 0.0
    for ph in crp.photos:
        c = crp.cameras[ph.camera]
        obj = crp_scene.look_through(sc, ph)
        marks = [m for m in ph.marks if crp.points[m.point].solved]
        und = bridge.undistort_marks_px(c, [(m.x_px, m.y_px) for m in marks])
        for m, u in zip(marks, und):
            v = world_to_camera_view(sc, obj, Vector(crp.points[m.point].xyz))
            e = np.hypot(v.x * c.width_px - u[0], (1 - v.y) * c.height_px - u[1]) - np.hypot(*m.residual)
            worst = max(worst, e)
    g.check("projection", worst < 0.3, f"worst |projection - undistorted mark| - |residual| = {worst:.4f} px")
    yield 0.2

    # 5. undo restores the state before the solve; redo brings it back
    bpy.context.window_manager.print_undo_steps()
    with g.override(area):
        bpy.ops.ed.undo()
    yield 0.5
    crp = bpy.context.scene.crp
    g.check("undo", not crp.result.valid and not our_objects() and marks_of(crp) == STATE["marks"],
            f"result valid: {crp.result.valid}, objects: {len(our_objects())}, marks: {len(marks_of(crp))}")
    with g.override(area):
        bpy.ops.ed.redo()
    yield 0.5
    crp = bpy.context.scene.crp
    g.check("redo", crp.result.valid and our_objects() == STATE["solved_objects"]
            and crp.result.sigma0 == STATE["sigma0"] and marks_of(crp) == STATE["marks"])

    # 6. Workbench render through photo 1: spheres where the marks are
    sc = bpy.context.scene
    crp = sc.crp
    ext = crp_scene.scene_extent(crp)
    for p in crp.points:
        if p.solved:
            bpy.ops.mesh.primitive_uv_sphere_add(radius=0.0025 * ext, location=p.xyz, segments=24, ring_count=12)
    ph = crp.photos["1"]
    c = crp.cameras[ph.camera]
    crp_scene.look_through(sc, ph)
    r = sc.render
    r.engine = 'BLENDER_WORKBENCH'
    r.film_transparent = True
    r.image_settings.file_format = 'PNG'
    r.image_settings.color_mode = 'RGBA'
    r.resolution_percentage = 200  # supersampled: 2 render pixels per photo pixel
    sc.display.render_aa = '16'
    r.filepath = os.path.join(g.OUT, "render_photo1.png")
    with g.override(area):
        bpy.ops.render.render(write_still=True)
    img = bpy.data.images.load(r.filepath)
    w, h = img.size
    spheres = [o for o in bpy.data.objects if o.type == 'MESH' and o.name.startswith("Sphere")]
    g.log("render", w, h, "spheres", len(spheres), "first at", tuple(spheres[0].matrix_world.translation),
          "scale", tuple(spheres[0].scale), "dims", tuple(spheres[0].dimensions))
    g.log("camera", tuple(ph.object.matrix_world.translation), ph.object.data.lens, ph.object.data.shift_x,
          ph.object.data.shift_y, ph.object.data.sensor_fit, sc.render.pixel_aspect_x, sc.render.pixel_aspect_y)
    a = np.empty(w * h * 4, np.float32)
    img.pixels.foreach_get(a)
    alpha = a.reshape(h, w, 4)[::-1, :, 3]
    alpha = alpha.reshape(h // 2, 2, w // 2, 2).mean(axis=(1, 3))  # back to photo pixels
    h, w = h // 2, w // 2
    und = bridge.undistort_marks_px(c, [(m.x_px, m.y_px) for m in ph.marks])
    res = np.array([np.hypot(*m.residual) for m in ph.marks])
    gap = np.linalg.norm(und[:, None] - und[None, :], axis=2) + 1e9 * np.eye(len(und))
    alone = (gap.min(axis=1) > 12) & (und[:, 0] > 10) & (und[:, 0] < w - 10) & (und[:, 1] > 10) & (und[:, 1] < h - 10)
    errs, to_mark = [], []
    yy, xx = np.mgrid[0:h, 0:w] + 0.5
    obj = ph.object
    for m, (ux, uy) in zip([m for k, m in enumerate(ph.marks) if alone[k]], und[alone]):
        win = (np.abs(xx - ux) < 6) & (np.abs(yy - uy) < 6)
        wsum = alpha[win].sum()
        cx, cy = (alpha[win] * xx[win]).sum() / wsum, (alpha[win] * yy[win]).sum() / wsum
        v = world_to_camera_view(sc, obj, Vector(crp.points[m.point].xyz))
        errs.append(np.hypot(cx - v.x * w, cy - (1 - v.y) * h))
        STATE.setdefault("dxy", []).append((cx - v.x * w, cy - (1 - v.y) * h))
        g.REPORT.setdefault("proj", []).append((v.x * w, (1 - v.y) * h, float(ux), float(uy)))
        to_mark.append(np.hypot(cx - ux, cy - uy))
    errs, to_mark = np.array(errs), np.array(to_mark)
    g.check("render", len(errs) >= 10 and errs.max() < 0.5 and np.median(to_mark) < 0.5,
            f"{len(errs)} isolated spheres: centre to the projected point worst {errs.max():.3f} px, median "
            f"{np.median(errs):.3f} px; to the undistorted mark median {np.median(to_mark):.3f}, worst "
            f"{to_mark.max():.3f} px (marks have 0.2 px noise); mean offset {np.mean(STATE['dxy'], axis=0).round(3)}, AA {sc.display.render_aa}")
    yield 0.2


g.run(steps, "solve_undo", min_checks=8)
