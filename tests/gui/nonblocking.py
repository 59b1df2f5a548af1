"""Issue 14, point 5: the solve and the undistortion never freeze Blender.  The full
camcal project (21 photos, 2074 marks): while it solves, the script waits in 50 ms
steps of Blender's timer (the longest step is the longest freeze), a real mouse
wheel zooms the 3D View, the status bar and the panel show the progress; the
panel then says how long the user waited; the undistorted backgrounds follow in
the background with progress, and Esc stops them; Esc during a solve cancels
it and changes nothing.

    ../shared/tools/blender-matrix/run.sh -p /work/wt-gui gui tests/gui/nonblocking.py /project/out/screens/nonblocking.png 240
"""
import os
import sys
import time

import bpy

sys.path.insert(0, os.path.join(os.environ.get("CRP_REPO", "/project"), "tests", "gui"))
import guikit as g  # noqa: E402

#: the longest stall accepted: under blender-matrix (software OpenGL, a shared 2-core machine) one redraw
#: of the window takes 0.5-0.9 s even with nothing else running (tests/gui/README: measured)
STALL_LIMIT_S = 3.0
PROBE = {"gap": 0.0, "on": False, "gaps": [], "t0": 0.0, "ticks": 0}


def _note(gap: float) -> None:
    """One measured step of Blender's timer (while PROBE is on)."""
    if not PROBE["on"]:
        return
    PROBE["ticks"] += 1
    PROBE["gap"] = max(PROBE["gap"], gap)
    if gap > 0.3:
        PROBE["gaps"].append((round(time.perf_counter() - gap - PROBE["t0"], 2), round(gap, 2)))


def _sleep(seconds: float, until=lambda: False):
    """In steps(): wait ``seconds`` (or until ``until()``) in 50 ms timer steps, each noted."""
    return g.wait_for(until, seconds, 0.05, on_step=_note)


def steps():
    g.register_addon()
    from addon import jobs, operators
    area = g.area_of('VIEW_3D')
    yield from g.open_sidebar(area)
    with g.override(area):
        bpy.ops.crp.import_tables(directory="/shared/data/camcal/")
    crp = bpy.context.scene.crp
    crp.live.enabled = False
    yield 2.0  # the add-on's warm-up of the solver's imports

    r3d = area.spaces.active.region_3d
    d0 = r3d.view_distance
    t0 = time.perf_counter()
    PROBE.update(on=True, gap=0.0, gaps=[], t0=t0, ticks=0)
    with g.override(area):
        bpy.ops.crp.solve('INVOKE_DEFAULT')
    yield from _sleep(0.1)
    running = operators.solve_running()  # (camcal solves in about half a second now)
    yield from _sleep(0.7)
    g.move(*g.region_centre(g.region_of(area)))
    for _ in range(3):
        g.xdo("click", 4)  # the mouse wheel: zoom in
    yield from _sleep(0.5)
    zoomed = r3d.view_distance < d0
    yield from _sleep(3.0, lambda: crp.result.valid or not operators.solve_running())  # the progress shows
    PROBE["on"] = False  # the screenshot itself holds Blender's thread
    g.shot("solve_in_progress.png", crop="1600x1000+0+0")
    PROBE["on"] = True
    yield from _sleep(180, lambda: not operators.solve_running())
    PROBE["on"] = False
    g.log("freezes (start s, length s) after Solve:", PROBE["gaps"], "solve ended at", round(time.perf_counter() - t0, 2))
    r = crp.result
    g.check("solved", r.valid and r.n_oriented == 21, f"sigma0 {r.sigma0:.3f}, {r.n_oriented} photos")
    # steps must have been measured (none measured would show no stall)
    g.check("ui_alive_during_the_solve", running and zoomed and PROBE["ticks"] >= 5 and PROBE["gap"] < STALL_LIMIT_S,
            f"running {running}, wheel zoomed the view {zoomed} ({d0:.2f} -> {r3d.view_distance:.2f}), longest step "
            f"of a 50 ms timer step {PROBE['gap']:.2f} s ({PROBE['ticks']} steps measured)")
    g.check("waited_shown", 0 < r.wait_s < time.perf_counter() - t0 + 1 and r.time_s <= r.wait_s,
            f"waited {r.wait_s:.2f} s (solve {r.time_s:.2f} s, scene {r.build_s:.2f} s)")
    # the backgrounds: in the background, with progress; Esc stops them
    yield 1.5
    job = jobs.state()
    g.check("backgrounds_in_the_background", job is not None and job.name == "Undistorting backgrounds",
            job.status() if job else "no job")
    g.shot("backgrounds_in_progress.png", crop="1600x1000+0+0")
    g.move(*g.region_centre(g.region_of(area)))
    g.key("Escape", what="cancel")
    yield from g.wait_for(lambda: not jobs.busy(), 30)
    g.check("esc_stops_the_backgrounds", job is not None and job.cancelled and job.done_tasks < len(job.tasks),
            f"{job.done_tasks if job else 0} of {len(job.tasks) if job else 0} photos done when cancelled")
    # Esc during a solve: cancelled, nothing changed
    before = (r.sigma0, r.json)
    with g.override(area):
        bpy.ops.crp.solve('INVOKE_DEFAULT', from_scratch=True)
    yield 0.1  # camcal from scratch takes about half a second now
    g.key("Escape", what="cancel")
    yield from g.wait_for(lambda: not operators.solve_running(), 60)
    g.check("esc_cancels_the_solve", (crp.result.sigma0, crp.result.json) == before, "result unchanged")
    yield 0.5


g.run(steps, "nonblocking", min_checks=6)
