"""In the real Blender GUI: the modal solve (progress, Esc cancels), undo and redo
of a solve, look-through and a Workbench render that matches the marks.

    ../shared/tools/blender-matrix/run.sh gui tests/gui/solve_undo.py /project/out/screens/solve_undo.png 120

Writes its findings to /project/out/screens/solve_undo.json ("ok": true when
every check passed) and screenshots beside it.
"""
import json
import os
import subprocess
import sys
import tempfile
import time
import traceback

import bpy

REPO = os.environ.get("CRP_REPO", "/project")
OUT = os.environ.get("CRP_SCREENS", os.path.join(REPO, "out", "screens"))
sys.path.insert(0, REPO)
sys.path.insert(0, os.path.join(REPO, "tests"))
try:
    import numpy  # noqa: F401
    import scipy  # noqa: F401  (the extension bundles it; Debian's Blender has none)
except ImportError:  # Debian's Blender in blender-matrix: borrow the bpy venv's packages (same Python)
    import glob
    sys.path += glob.glob("/opt/bpy/lib/python3*/site-packages")
os.makedirs(OUT, exist_ok=True)
import numpy as np  # noqa: E402

REPORT = {"blender": bpy.app.version_string, "checks": {}, "log": []}


def log(*a):
    REPORT["log"].append(" ".join(str(x) for x in a))
    print("[solve_undo]", *a, flush=True)


def check(name, ok, detail=""):
    REPORT["checks"][name] = {"ok": bool(ok), "detail": str(detail)}
    log("CHECK", name, "ok" if ok else "FAILED", detail)


def window():
    return bpy.context.window_manager.windows[0]


def view3d():
    return max((a for a in window().screen.areas if a.type == 'VIEW_3D'), key=lambda a: a.width * a.height)


def override(area=None):
    area = area or view3d()
    region = next(r for r in area.regions if r.type == 'WINDOW')
    return bpy.context.temp_override(window=window(), area=area, region=region)


def shot(name):
    path = os.path.join(OUT, name)
    subprocess.run(["import", "-window", "root", path], check=False)
    log("screenshot", path)


def marks_of(crp):
    return [(ph.name, m.point, round(m.x_px, 4), round(m.y_px, 4)) for ph in crp.photos for m in ph.marks]


def our_objects():
    return sorted(o.name for o in bpy.data.objects if "crp_photo" in o or "crp_point" in o)


STATE = {}


def steps():
    import addon
    from addon import bridge, operators
    from addon import scene as crp_scene
    from addon_support import synthetic_project, write_images
    from solver.io import tables
    addon.register()
    for o in list(bpy.data.objects):  # the factory startup's cube would hide spheres in the render
        if o.type == 'MESH':
            bpy.data.objects.remove(o)
    d = tempfile.mkdtemp(prefix="crp_gui_")
    P, truth = synthetic_project(sigma_px=0.2)
    tables.write_project(P, d)
    write_images(P, d)
    with override():
        bpy.ops.crp.import_tables('EXEC_DEFAULT', True, directory=d)  # True: push an undo step, as a button does
    crp = bpy.context.scene.crp
    STATE["marks"] = marks_of(crp)
    check("import", len(crp.photos) == 8 and len(STATE["marks"]) == len(P.marks), f"{len(STATE['marks'])} marks")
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
    with override():
        r = bpy.ops.crp.solve('INVOKE_DEFAULT')
    log("invoke", r)
    yield 1.5
    running = operators._running["op"] is not None
    status = ""
    subprocess.run(["xdotool", "mousemove", "800", "500"], check=False)
    shot("solve_running.png")
    subprocess.run(["xdotool", "key", "Escape"], check=False)
    t0 = time.time()
    while operators._running["op"] is not None and time.time() - t0 < 10:
        yield 0.2
    worker.call = real_call
    crp = bpy.context.scene.crp
    check("esc_cancels", running and operators._running["op"] is None and not crp.result.valid
          and not our_objects() and marks_of(crp) == STATE["marks"], f"was running: {running} {status}")

    # 2. the real solve, modal
    with override():
        bpy.ops.crp.solve('INVOKE_DEFAULT')
    t0 = time.time()
    yield 0.2
    while operators._running["op"] is not None and time.time() - t0 < 60:
        yield 0.2
    crp = bpy.context.scene.crp
    check("solve", crp.result.valid and len(our_objects()) > 60,
          f"{bridge.result_summary(crp)} in {time.time() - t0:.1f} s")
    STATE["solved_objects"] = our_objects()
    STATE["sigma0"] = crp.result.sigma0
    yield 0.5

    # 3. look through photo 2, with its resolution; screenshot of the camera view with its background
    with override():
        crp.active_photo_index = list(crp.photos).index(crp.photos["2"])
        bpy.ops.crp.look_through()
    cam = crp.cameras[crp.photos["2"].camera]
    sc = bpy.context.scene
    check("look_through", sc.camera == crp.photos["2"].object and
          (sc.render.resolution_x, sc.render.resolution_y) == (cam.width_px, cam.height_px),
          f"{sc.render.resolution_x} x {sc.render.resolution_y}")
    area = view3d()
    area.spaces.active.region_3d.view_perspective = 'CAMERA'
    yield 1.5
    shot("look_through.png")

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
    check("projection", worst < 0.3, f"worst |projection - undistorted mark| - |residual| = {worst:.4f} px")
    yield 0.2

    # 5. undo restores the state before the solve; redo brings it back
    bpy.context.window_manager.print_undo_steps()
    with override():
        bpy.ops.ed.undo()
    yield 0.5
    crp = bpy.context.scene.crp
    check("undo", not crp.result.valid and not our_objects() and marks_of(crp) == STATE["marks"],
          f"result valid: {crp.result.valid}, objects: {len(our_objects())}, marks: {len(marks_of(crp))}")
    with override():
        bpy.ops.ed.redo()
    yield 0.5
    crp = bpy.context.scene.crp
    check("redo", crp.result.valid and our_objects() == STATE["solved_objects"]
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
    r.filepath = os.path.join(OUT, "render_photo1.png")
    with override():
        bpy.ops.render.render(write_still=True)
    img = bpy.data.images.load(r.filepath)
    w, h = img.size
    spheres = [o for o in bpy.data.objects if o.type == 'MESH' and o.name.startswith("Sphere")]
    log("render", w, h, "spheres", len(spheres), "first at", tuple(spheres[0].matrix_world.translation),
        "scale", tuple(spheres[0].scale), "dims", tuple(spheres[0].dimensions))
    log("camera", tuple(ph.object.matrix_world.translation), ph.object.data.lens, ph.object.data.shift_x,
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
        REPORT.setdefault("proj", []).append((v.x * w, (1 - v.y) * h, float(ux), float(uy)))
        to_mark.append(np.hypot(cx - ux, cy - uy))
    errs, to_mark = np.array(errs), np.array(to_mark)
    check("render", len(errs) >= 10 and errs.max() < 0.5 and np.median(to_mark) < 0.5,
          f"{len(errs)} isolated spheres: centre to the projected point worst {errs.max():.3f} px, median "
          f"{np.median(errs):.3f} px; to the undistorted mark median {np.median(to_mark):.3f}, worst "
          f"{to_mark.max():.3f} px (marks have 0.2 px noise); mean offset {np.mean(STATE['dxy'], axis=0).round(3)}, AA {sc.display.render_aa}")
    yield 0.2


_gen = None


def tick():
    global _gen
    try:
        if _gen is None:
            _gen = steps()
        return next(_gen)
    except StopIteration:
        pass
    except Exception:  # noqa: BLE001
        log(traceback.format_exc())
        check("no_exception", False, traceback.format_exc().splitlines()[-1])
    REPORT["ok"] = all(c["ok"] for c in REPORT["checks"].values()) and len(REPORT["checks"]) >= 8
    with open(os.path.join(OUT, "solve_undo.json"), "w") as f:
        json.dump(REPORT, f, indent=1)
    log("done", REPORT["ok"])
    bpy.ops.wm.quit_blender()
    return None


bpy.app.timers.register(tick, first_interval=10.0)
