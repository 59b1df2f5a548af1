"""In the real Blender GUI: Detect Targets on the coded sample as a user runs it
(the modal operator: progress in the status bar, Esc cancels and changes
nothing), then a full run, undo and redo of it, and Solve.

    ../shared/tools/blender-matrix/run.sh gui tests/gui/detect_targets.py /project/out/screens/detect_targets.png 180

Writes its findings to /project/out/screens/detect_targets.json ("ok": true when
every check passed) and screenshots beside it.
"""
import json
import os
import subprocess
import sys
import time
import traceback

import bpy

REPO = os.environ.get("CRP_REPO", "/project")
OUT = os.environ.get("CRP_SCREENS", os.path.join(REPO, "out", "screens"))
sys.path.insert(0, REPO)
try:
    import numpy  # noqa: F401
    import scipy  # noqa: F401
except ImportError:  # Debian's Blender in blender-matrix: borrow the bpy venv's packages (same Python)
    import glob
    sys.path += glob.glob("/opt/bpy/lib/python3*/site-packages")
os.makedirs(OUT, exist_ok=True)

REPORT = {"blender": bpy.app.version_string, "checks": {}, "log": []}


def log(*a):
    REPORT["log"].append(" ".join(str(x) for x in a))
    print("[detect_targets]", *a, flush=True)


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


def n_marks(crp):
    return sum(len(ph.marks) for ph in crp.photos)


def steps():
    import addon
    from addon import operators, targets
    addon.register()
    with override():
        assert bpy.ops.crp.load_coded_sample('EXEC_DEFAULT', True) == {'FINISHED'}
    crp = bpy.context.scene.crp
    check("load", len(crp.photos) == 12 and n_marks(crp) == 0, f"{len(crp.photos)} photos")
    yield 0.5

    # 1. the modal run, cancelled with Esc while it works: nothing changes
    with override():
        r = bpy.ops.crp.detect_targets('INVOKE_DEFAULT', scope='ALL')
    log("invoke", r)
    yield 1.0
    running = targets._running["op"] is not None
    status = targets._running["op"]._job.stage if running else ""
    subprocess.run(["xdotool", "mousemove", "800", "500"], check=False)
    shot("detect_running.png")
    subprocess.run(["xdotool", "key", "Escape"], check=False)
    t0 = time.time()
    while targets._running["op"] is not None and time.time() - t0 < 60:
        yield 0.2
    crp = bpy.context.scene.crp
    check("esc_cancels", running and targets._running["op"] is None and n_marks(crp) == 0,
          f"was running ({status}), marks after: {n_marks(crp)}")

    # 2. the full modal run
    with override():
        bpy.ops.crp.detect_targets('INVOKE_DEFAULT', scope='ALL')
    t0 = time.time()
    yield 0.5
    while targets._running["op"] is not None and time.time() - t0 < 300:
        yield 0.5
    crp = bpy.context.scene.crp
    n = n_marks(crp)
    detected = sum(m.detected for ph in crp.photos for m in ph.marks)
    check("detect", n > 700 and detected == n, f"{n} marks ({detected} flagged detected) in {time.time() - t0:.1f} s")
    yield 0.5

    # 3. undo goes back to before the detection, redo brings the marks back
    with override():
        bpy.ops.ed.undo()
    yield 0.5
    check("undo", n_marks(bpy.context.scene.crp) == 0, f"{n_marks(bpy.context.scene.crp)} marks")
    with override():
        bpy.ops.ed.redo()
    yield 0.5
    check("redo", n_marks(bpy.context.scene.crp) == n, f"{n_marks(bpy.context.scene.crp)} marks")

    # 4. solve on the automatic marks
    with override():
        bpy.ops.crp.solve('INVOKE_DEFAULT')
    t0 = time.time()
    yield 0.5
    while operators._running["op"] is not None and time.time() - t0 < 120:
        yield 0.5
    crp = bpy.context.scene.crp
    r = crp.result
    check("solve", r.valid and r.n_oriented == 12 and abs(crp.cameras[0].solved_params[0] - 16.4) < 0.01,
          f"{r.n_oriented}/12 photos, c {crp.cameras[0].solved_params[0]:.4f} mm, RMS {r.rms_px:.3f} px")
    # 5. the photo in an Image Editor with its detected marks
    area = view3d()
    area.ui_type = 'IMAGE_EDITOR'
    area.spaces.active.image = crp.photos[1].image
    yield 1.5
    shot("detect_targets_marks.png")


def run():
    gen = steps()

    def tick():
        try:
            return next(gen)
        except StopIteration:
            finish()
        except Exception:  # noqa: BLE001 - written to the report
            REPORT["error"] = traceback.format_exc()
            log(REPORT["error"])
            finish()
        return None
    bpy.app.timers.register(tick, first_interval=10.0)


def finish():
    REPORT["ok"] = bool(REPORT["checks"]) and all(c["ok"] for c in REPORT["checks"].values()) and \
        "error" not in REPORT
    with open(os.path.join(OUT, "detect_targets.json"), "w", encoding="utf-8") as f:
        json.dump(REPORT, f, indent=1)
    log("done, ok =", REPORT["ok"])
    bpy.ops.wm.quit_blender()


run()
