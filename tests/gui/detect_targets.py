"""In the real Blender GUI: Detect Targets on the coded sample as a user runs it
(the modal operator: progress in the status bar, Esc cancels and changes
nothing), then a full run, undo and redo of it, and Solve.

    ../shared/tools/blender-matrix/run.sh gui tests/gui/detect_targets.py /project/out/screens/detect_targets.png 180

Writes its findings to /project/out/screens/detect_targets.json ("ok": true when
every check passed) and screenshots beside it.
"""
import os
import sys
import time

import bpy

sys.path.insert(0, os.path.join(os.environ.get("CRP_REPO", "/project"), "tests", "gui"))
import guikit as g  # noqa: E402


def n_marks(crp):
    return sum(len(ph.marks) for ph in crp.photos)


def detecting():
    from addon import targets
    return targets._running["op"] is not None


def steps():
    g.register_addon()
    from addon import targets
    area = g.area_of('VIEW_3D')
    with g.override(area):
        assert bpy.ops.crp.load_coded_sample('EXEC_DEFAULT', True) == {'FINISHED'}
    crp = bpy.context.scene.crp
    g.check("load", len(crp.photos) == 12 and n_marks(crp) == 0, f"{len(crp.photos)} photos")
    yield 0.5

    # 1. the modal run, cancelled with Esc while it works: nothing changes
    with g.override(area):
        r = bpy.ops.crp.detect_targets('INVOKE_DEFAULT', scope='ALL')
    g.log("invoke", r)
    yield 1.0
    running = detecting()
    status = targets._running["op"]._job.stage if running else ""
    g.move(800, 500)
    g.shot("detect_running.png", docs=False)
    g.key("Escape", what="cancel")
    yield from g.wait_for(lambda: not detecting(), 60, 0.2)
    crp = bpy.context.scene.crp
    g.check("esc_cancels", running and not detecting() and n_marks(crp) == 0,
            f"was running ({status}), marks after: {n_marks(crp)}")

    # 2. the full modal run
    with g.override(area):
        bpy.ops.crp.detect_targets('INVOKE_DEFAULT', scope='ALL')
    t0 = time.time()
    yield 0.5
    yield from g.wait_for(lambda: not detecting(), 300, 0.5)
    crp = bpy.context.scene.crp
    n = n_marks(crp)
    detected = sum(m.detected for ph in crp.photos for m in ph.marks)
    g.check("detect", n > 700 and detected == n, f"{n} marks ({detected} flagged detected) in {time.time() - t0:.1f} s")
    yield 0.5

    # 3. undo goes back to before the detection, redo brings the marks back
    with g.override(area):
        bpy.ops.ed.undo()
    yield 0.5
    g.check("undo", n_marks(bpy.context.scene.crp) == 0, f"{n_marks(bpy.context.scene.crp)} marks")
    with g.override(area):
        bpy.ops.ed.redo()
    yield 0.5
    g.check("redo", n_marks(bpy.context.scene.crp) == n, f"{n_marks(bpy.context.scene.crp)} marks")

    # 4. solve on the automatic marks
    yield from g.solve(area)
    crp = bpy.context.scene.crp
    r = crp.result
    g.check("solve", r.valid and r.n_oriented == 12 and abs(crp.cameras[0].solved_params[0] - 16.4) < 0.01,
            f"{r.n_oriented}/12 photos, c {crp.cameras[0].solved_params[0]:.4f} mm, RMS {r.rms_px:.3f} px")
    # 5. the photo in an Image Editor with its detected marks
    area.ui_type = 'IMAGE_EDITOR'
    area.spaces.active.image = crp.photos[1].image
    yield 1.5
    g.shot("detect_targets_marks.png", docs=False)


g.run(steps, "detect_targets", min_checks=6)
