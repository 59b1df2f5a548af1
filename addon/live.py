# SPDX-License-Identifier: GPL-3.0-or-later
"""Live solving: after every mark, move or delete, the solution again, in the
background, from the last one (solver/live.py through the bridge).

The marking operators call :func:`notify`; a short timer later (so that a
burst of changes is one solve) the project is read from ``scene.crp`` on the
main thread (Blender data is not thread-safe), solved in a worker thread
(warm: a few milliseconds to a few tens; cold when a photo can newly be
oriented), and the result written back on the main thread: orientations,
points, residuals, predictions and epipolar lines follow at once.  If the
marks changed while it ran, the result is dropped and the newer marks solved.

Live results have no precision and no blunder check (``crp.result.live``);
marks a full solve left out stay out (``CRP_Mark.excluded``) and stay listed
under Flagged Marks, until the user puts them back, moves them or solves
again.  Nothing here is an undo step: after an undo the live solve runs again.

Also here, as the full solve and the live one share them:
:func:`prepare` (the camera parameters chosen automatically, the marks to
leave out, the project) and :func:`apply` (the result into the properties,
the flags, the distortion hint).
"""
from __future__ import annotations

import threading
import time

import bpy
import numpy as np

from . import blas, bridge, guide
from .precision import doubles, set_doubles

#: seconds after the last change before a live solve starts
DEBOUNCE_S = 0.05
#: seconds between two polls of the worker
POLL_S = 0.02

_state = {"previous": None, "scene": None, "gen": 0, "solving_gen": -1, "thread": None, "out": None,
          "error": None, "snapshot": None, "t0": 0.0}


# -- shared by the live and the full solve ------------------------------------------------------------
def sync_auto_estimates(crp) -> dict:
    """Set what each camera in Automatic mode estimates from the network (guide.auto_estimate):
    its photos with MIN_PHOTO_MARKS marks or more of points marked on two photos or more, and
    the points marked on AUTO_MIN_PHOTOS of those.  Returns {camera: estimated names}."""
    out = {}
    cams = [cam for cam in crp.cameras if cam.auto_estimate]
    if not cams:
        return out
    on = {}
    for ph in crp.photos:
        if ph.use:
            for m in ph.marks:
                if m.use:
                    on[m.point] = on.get(m.point, 0) + 1
    for cam in cams:
        photos = []
        for ph in crp.photos:
            if ph.camera == cam.name and ph.use:
                pts = [m.point for m in ph.marks if m.use and on.get(m.point, 0) >= 2]
                if len(pts) >= bridge.live.MIN_PHOTO_MARKS:
                    photos.append(pts)
        counts = {}
        for pts in photos:
            for q in pts:
                counts[q] = counts.get(q, 0) + 1
        est = guide.auto_estimate(len(photos), sum(1 for n in counts.values() if n >= guide.AUTO_MIN_PHOTOS))
        for n in bridge.PARAM_NAMES:
            setattr(cam, "est_" + n, n in est)
        out[cam.name] = est
    return out


def prepare(crp, *, full=False):
    """(project, index, mark_mask, protect) for a solve of ``crp``; raises ProjectError.
    ``mark_mask`` leaves out the marks a full solve excluded (live only: a full solve
    tests every mark again); ``protect`` marks the ones the user put back."""
    sync_auto_estimates(crp)
    project, index = bridge.project_from_scene(crp)
    marks = [crp.photos[pi].marks[mi] for pi, mi in index.marks]
    protect = np.array([m.keep for m in marks], bool)
    if full:
        mask = np.ones(len(marks), bool)
    else:
        mask = np.array([not (m.excluded and not m.keep) for m in marks], bool)
    return project, index, mask, protect


def carry_flags(crp, result, index) -> None:
    """Live results have no blunder check: keep the flags of the last full solve
    (marks still left out, or kept in by the user) on the new result."""
    flags = []
    for t, (pi, mi) in enumerate(index.marks):
        m = crp.photos[pi].marks[mi]
        if m.flagged or m.excluded:
            flags.append({"photo": crp.photos[pi].name, "point": m.point, "mark": t, "w": float(m.w),
                          "residual_px": doubles(m, "residual"),
                          "excluded": bool(m.excluded and not m.keep)})
    result.flagged = flags


def apply(crp, result, index, *, live: bool) -> None:
    """Write a live solve's result into ``crp`` (bridge.apply_result, then :func:`apply_gui`)."""
    old = {}
    for pi, mi in index.marks:
        m = crp.photos[pi].marks[mi]
        if m.flagged or m.excluded:
            old[(pi, mi)] = (doubles(m, "residual"), m.has_residual)
    bridge.apply_result(crp, result, index)
    apply_gui(crp, result, index, live=live, old_residuals=old)


def apply_gui(crp, result, index, *, live: bool, old_residuals=None) -> None:
    """What the GUI adds to a result in ``crp`` (after bridge.apply_result): which flagged
    marks are left out and why (w), their residual against the clean solution, the
    live flag, the distortion hint."""
    old = old_residuals or {}
    r = crp.result
    r.live = live
    for pi, mi in index.marks:
        m = crp.photos[pi].marks[mi]
        m.excluded = False
        if not live:
            m.w = 0.0
    for fl, item in zip(result.flagged, r.flagged):
        t = fl.get("mark")
        if t is None or not 0 <= t < len(index.marks):
            continue
        pi, mi = index.marks[t]
        m = crp.photos[pi].marks[mi]
        excluded = bool(fl.get("excluded", False))
        m.excluded = excluded
        m.w = float(fl.get("w", 0.0))
        item.excluded = excluded
        item.reason = str(fl.get("reason", "")) or _reason(m.w, excluded)
        if excluded and (pi, mi) in old and old[(pi, mi)][1] and not m.has_residual:
            set_doubles(m, "residual", old[(pi, mi)][0])
            m.has_residual = True
        elif excluded and not m.has_residual and "residual_px" in fl:
            set_doubles(m, "residual", fl["residual_px"])
            m.has_residual = True
    r.hint = residual_hint(crp)


def _reason(w, excluded):
    what = "left out of the solution" if excluded else "kept in the solution (you put it back)"
    return (f"normalised residual w = {w:.1f}: its residual is {w:.1f} times its standard deviation "
            f"(above {bridge.live.CRITICAL_W:g} flags a blunder); {what}")


def residual_hint(crp) -> str:
    """The distortion hint (guide.distortion_hint) for the first camera that shows it."""
    for cam in crp.cameras:
        est = cam.estimate()
        xy, v = [], []
        for ph in crp.photos:
            if ph.camera != cam.name or not ph.oriented:
                continue
            for m in ph.marks:
                if m.has_residual and m.use and not m.excluded:
                    xy.append(m.xy())
                    v.append(doubles(m, "residual"))
        hint = guide.distortion_hint(xy, v, (cam.width_px, cam.height_px), cam.name, est)
        if hint:
            return hint
    return ""


def forget(scene=None) -> None:
    """Drop the remembered solution (a new project, a file load)."""
    _state.update(previous=None, scene=None)


def remembered(scene):
    """The last solution of ``scene`` kept in memory (None after a file load or another scene)."""
    return _state["previous"] if scene is not None and _state["scene"] == scene.as_pointer() else None


def remember(scene, result, *, current=False) -> None:
    """The solution the next live solve starts from; ``current``: it is the solution of the
    marks as they are (a full solve), so no live solve is due."""
    _state.update(previous=result, scene=scene.as_pointer() if scene is not None else None)
    if current:
        _state["solving_gen"] = _state["gen"]
        if bpy.app.timers.is_registered(_tick):
            bpy.app.timers.unregister(_tick)


# -- the live loop -------------------------------------------------------------------------------------
def notify(context=None) -> None:
    """The marks changed: solve again soon (if live solving is on)."""
    _state["gen"] += 1
    scene = (context or bpy.context).scene
    crp = getattr(scene, "crp", None)
    if crp is None or not crp.live.enabled:
        return
    bridge.warm_up()
    if not bpy.app.timers.is_registered(_tick):
        bpy.app.timers.register(_tick, first_interval=DEBOUNCE_S)


def busy() -> bool:
    t = _state["thread"]
    return t is not None and t.is_alive()


def ready(crp) -> str:
    """"" when a live solve can run, else why not (in words, with the numbers)."""
    marks = {ph.name: [m.point for m in ph.marks if m.use] for ph in crp.photos if ph.use}
    net = guide.Network(photos=list(marks), marks=marks)
    marked = [p for p, ms in marks.items() if ms]
    if len(marked) < 2:
        return (f"only photo {marked[0]} has marks: mark the same points on a second photo" if marked
                else "there are no marks: mark points on two photos")
    a, b, k = guide.best_pair(net)
    need = bridge.live.MIN_PAIR_POINTS
    if not any(ph.oriented for ph in crp.photos) and k < need and not _has_control(crp):
        return (f"photos {a} and {b} share {k} points; the first pair needs {need} "
                f"(mark {need - k} more of them on both)")
    return ""


def _has_control(crp) -> bool:
    """Control points marked on photos can orient photos by themselves (resection, DLT)."""
    return (not crp.settings.no_control) and sum(1 for p in crp.points if p.kind == 'CONTROL') >= 4


def _tick():
    """Timer: start a solve, or collect one."""
    scene = bpy.context.scene
    crp = getattr(scene, "crp", None)
    if crp is None:
        return None
    from . import operators  # the full solve running: wait for it
    if operators.solve_running():
        return 0.25
    t = _state["thread"]
    if t is not None:
        if t.is_alive():
            return POLL_S
        _collect(scene)
        _state["thread"] = None
    if _state["solving_gen"] != _state["gen"] and crp.live.enabled:
        return _launch(scene)
    return None


def _launch(scene):
    crp = scene.crp
    gen = _state["gen"]
    why = ready(crp)
    if why:
        crp.live.state = f"waiting: {why}"
        _state["solving_gen"] = gen
        _redraw()
        return None
    try:
        project, index, mask, _protect = prepare(crp)
    except bridge.ProjectError as e:
        crp.live.state = f"cannot solve: {e}"
        _state["solving_gen"] = gen
        _redraw()
        return None
    previous = remembered(scene)
    opts = {"no_control": bool(crp.settings.no_control)}
    _state.update(solving_gen=gen, snapshot=(project, index, mask), out=None, error=None, t0=time.perf_counter())

    def work():
        from . import worker
        try:
            try:  # in the solver's process (a cold start is seconds of Python: here it would stall Blender)
                _state["out"] = worker.call(bridge.solver_package(), "resolve", project=project, previous=previous,
                                            mark_mask=mask, cold_options=opts)
            except worker.WorkerUnavailable:
                with blas.single_threaded():
                    _state["out"] = bridge.live.resolve(project, previous, mark_mask=mask, cold_options=opts)
        except Exception as e:  # noqa: BLE001 - shown in the panel
            _state["error"] = e

    crp.live.state = "solving..."
    th = threading.Thread(target=work, name="crp-live", daemon=True)
    _state["thread"] = th
    th.start()
    return POLL_S


def _collect(scene):
    """Main thread: write a finished live solve into the properties (if still current)."""
    crp = scene.crp
    out, err = _state["out"], _state["error"]
    if _state["solving_gen"] != _state["gen"]:
        return  # the marks changed meanwhile: the next tick solves again
    project, index, mask = _state["snapshot"]
    if err is not None:
        crp.live.state = f"live solve failed: {err}"
        return
    try:
        bridge.check_result(out)
    except ValueError as e:
        crp.live.state = f"not solved yet: {e}"
        _redraw()
        return
    carry_flags(crp, out, index)
    apply(crp, out, index, live=True)
    info = getattr(out, "live", {}) or {}
    crp.live.last_ms = 1000.0 * float(info.get("seconds", time.perf_counter() - _state["t0"]))
    crp.live.start = str(info.get("start", ""))
    n_or = sum(1 for ph in crp.photos if ph.oriented)
    crp.live.state = (f"{crp.live.start} solve in {crp.live.last_ms:.0f} ms: {n_or}/{len(crp.photos)} photos, "
                      f"RMS {crp.result.rms_px:.2f} px" + (f" ({info.get('why')})" if info.get("why") else ""))
    remember(scene, out)
    if not crp.live.framed and n_or >= 2:  # the first solution: objects hiding it out of the way
        from . import framing
        try:
            for msg in framing.hide_occluders(bpy.context, crp):
                crp.live.state += "; " + msg
        except (AttributeError, RuntimeError, ValueError):
            pass
    _redraw()


def run_sync(scene) -> None:
    """Run a pending live solve to its end (scripts and tests, which have no event loop)."""
    if bpy.app.timers.is_registered(_tick):
        bpy.app.timers.unregister(_tick)
    for _ in range(1000):
        nxt = _tick()
        t = _state["thread"]
        if t is not None:
            t.join()
            continue
        if nxt is None:
            break


def _redraw():
    from . import drawing
    try:
        drawing.tag_redraw_image_editors()
    except (AttributeError, RuntimeError):
        pass


@bpy.app.handlers.persistent
def _after_load(*_args):
    forget()
    _state["gen"] += 1


@bpy.app.handlers.persistent
def _after_undo(*_args):
    scene = bpy.context.scene
    crp = getattr(scene, "crp", None)
    if crp is not None and crp.live.enabled and any(len(ph.marks) for ph in crp.photos):
        notify()


_HANDLERS = (("load_post", _after_load), ("undo_post", _after_undo), ("redo_post", _after_undo))


#: seconds after the add-on starts before the solver's heavy imports are warmed up in a thread
WARM_UP_AFTER_S = 1.0


def _warm_up():
    """The solver's imports, and its process for the full solves, made ready in the background."""
    from . import worker
    bridge.warm_up()

    def start():
        try:
            worker.start(bridge.solver_package())
        except worker.WorkerUnavailable:
            pass  # the full solve runs in a thread then
    threading.Thread(target=start, name="crp-worker-start", daemon=True).start()
    return None


def register():
    for name, fn in _HANDLERS:
        getattr(bpy.app.handlers, name).append(fn)
    if not bpy.app.background:  # the first Solve then does not wait for scipy's import
        bpy.app.timers.register(_warm_up, first_interval=WARM_UP_AFTER_S)


def unregister():
    for name, fn in _HANDLERS:
        h = getattr(bpy.app.handlers, name)
        if fn in h:
            h.remove(fn)
    for fn in (_tick, _warm_up):
        if bpy.app.timers.is_registered(fn):
            bpy.app.timers.unregister(fn)
    from . import worker
    worker.stop()
    forget()
