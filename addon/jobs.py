# SPDX-License-Identifier: GPL-3.0-or-later
"""Work that must not freeze Blender: a queue of background jobs with real
progress in the status bar and the panel, and Esc to cancel.

A :class:`Job` is a list of :class:`Task` s run one after the other; a task
has up to three parts: ``prepare()`` on Blender's main thread (read what the
work needs from the properties and images: Blender data is not thread-safe),
``work(data, progress, should_stop)`` in a worker thread (numpy, the solver),
and ``finish(out)`` back on the main thread (write the result into Blender).
One modal operator (``crp.jobs``, no undo step of its own) polls the worker
on a window timer, passes every event through except Esc while a job runs,
and shows "<job>: <task> 45 % (3 s)  Esc: cancel" in the status bar.

Other parts of the add-on (undistortion, target detection, refinement of
many marks) queue work with :func:`start`; :func:`state` is what the panels
show (``None`` when idle).
"""
from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Optional

import bpy
from bpy.types import Operator

#: seconds between two polls of the worker
POLL_S = 0.1


@dataclass
class Task:
    label: str
    work: Optional[Callable[..., Any]] = None  # (data, progress, should_stop) -> out, in a thread
    prepare: Optional[Callable[[], Any]] = None  # () -> data, main thread
    finish: Optional[Callable[[Any], None]] = None  # (out) -> None, main thread


@dataclass
class Job:
    name: str
    tasks: list = field(default_factory=list)
    on_end: Optional[Callable[["Job"], None]] = None  # main thread, after the last task (or the cancel)
    # filled while it runs
    started: float = 0.0
    done_tasks: int = 0
    fraction: float = 0.0  # of the current task
    stage: str = ""
    cancelled: bool = False
    errors: list = field(default_factory=list)
    seconds: float = 0.0

    @property
    def progress(self) -> float:
        n = max(len(self.tasks), 1)
        return min(1.0, (self.done_tasks + min(max(self.fraction, 0.0), 1.0)) / n)

    def status(self) -> str:
        task = self.tasks[self.done_tasks].label if self.done_tasks < len(self.tasks) else ""
        what = "cancelling..." if self.cancelled else f"{task} {self.stage}".strip()
        return f"{self.name}: {what} {100 * self.progress:.0f} % ({time.perf_counter() - self.started:.0f} s)"


_queue: list = []
_current = {"job": None, "thread": None, "out": None, "error": None, "data": None}
_modal = {"running": False}


def state() -> Optional[Job]:
    """The running job (or None)."""
    return _current["job"]


def busy() -> bool:
    return _current["job"] is not None or bool(_queue)


def start(job: Job, context=None) -> Job:
    """Queue a job; the monitor (crp.jobs) starts if it is not running.  Without a
    window (background mode, tests) the job runs at once, synchronously."""
    _queue.append(job)
    if bpy.app.background or context is None or context.window is None:
        run_now()
    elif not _modal["running"]:
        with context.temp_override(window=context.window):
            bpy.ops.crp.jobs('INVOKE_DEFAULT')
    return job


def cancel() -> None:
    job = _current["job"]
    if job is not None:
        job.cancelled = True
    for j in _queue:
        j.cancelled = True


def run_now() -> None:
    """Run every queued job to its end on this thread (background mode, tests)."""
    while _step():
        t = _current["thread"]
        if t is not None:
            t.join()


def _begin(job: Job) -> None:
    job.started = time.perf_counter()
    _current.update(job=job, thread=None, out=None, error=None, data=None)


def _launch(job: Job) -> None:
    """Start the current task of ``job`` (prepare on this thread, work in a worker)."""
    task = job.tasks[job.done_tasks]
    job.fraction, job.stage = 0.0, ""
    data = task.prepare() if task.prepare is not None else None
    _current.update(out=data, error=None)
    if task.work is None:
        _current["thread"] = None
        return

    def progress(stage, fraction):
        job.stage, job.fraction = str(stage), float(fraction)

    def run():
        try:
            _current["out"] = task.work(data, progress, lambda: job.cancelled)
        except Exception as e:  # noqa: BLE001 - reported on the main thread
            _current["error"] = e

    t = threading.Thread(target=run, name=f"crp-{job.name}", daemon=True)
    _current["thread"] = t
    t.start()


def _step() -> bool:
    """Advance: returns True while there is work (call again after a poll)."""
    job = _current["job"]
    if job is None:
        if not _queue:
            return False
        job = _queue.pop(0)
        _begin(job)
        if job.tasks and not job.cancelled:
            _safely(job, _launch)
        return True
    t = _current["thread"]
    if t is not None and t.is_alive():
        return True
    # the current task's work is over: finish it on this thread
    if job.done_tasks < len(job.tasks):
        task = job.tasks[job.done_tasks]
        err = _current["error"]
        if err is not None:
            job.errors.append(f"{task.label}: {err}")
        elif task.finish is not None and not job.cancelled:
            _safely(job, lambda j: task.finish(_current["out"]))
        job.done_tasks += 1
        job.fraction = 0.0
    if job.done_tasks < len(job.tasks) and not job.cancelled:
        _safely(job, _launch)
        return True
    job.seconds = time.perf_counter() - job.started
    _current.update(job=None, thread=None, out=None, error=None, data=None)
    if job.on_end is not None:
        try:
            job.on_end(job)
        except (ReferenceError, AttributeError, RuntimeError) as e:  # its data went (undo, file load)
            job.errors.append(f"end: {e}")
    return bool(_queue)


def _safely(job, fn):
    try:
        fn(job)
    except Exception as e:  # noqa: BLE001 - a task that fails never stops the queue
        job.errors.append(f"{job.tasks[min(job.done_tasks, len(job.tasks) - 1)].label}: {e}")
        _current["thread"] = None
        _current["error"] = None


#: seconds between two redraws of the progress bars
REDRAW_S = 0.5
_last_redraw = {"t": 0.0}


def redraw_panels(context, force=False):
    """Redraw the sidebars (their progress bars), at most every REDRAW_S: never the 3D
    Views or the photos, whose redraws (software OpenGL on some machines) would take
    the CPU the work needs."""
    now = time.perf_counter()
    if not force and now - _last_redraw["t"] < REDRAW_S:
        return
    _last_redraw["t"] = now
    for win in context.window_manager.windows:
        for area in win.screen.areas:
            if area.type in ('VIEW_3D', 'IMAGE_EDITOR'):
                for region in area.regions:
                    if region.type == 'UI':
                        region.tag_redraw()


# -- a modal operator of its own (Solve, Detect Targets) -------------------------------------------
def begin_modal(op, context, interval_s: float, running: dict) -> None:
    """Start a modal operator that polls its worker thread: a window timer every
    ``interval_s``, the progress cursor and ``running["op"] = op`` (what the panels ask)."""
    wm = context.window_manager
    op._timer = wm.event_timer_add(interval_s, window=context.window)
    wm.progress_begin(0, 100)
    running["op"] = op
    wm.modal_handler_add(op)


def end_modal(op, context, running: dict) -> None:
    """Undo what ``begin_modal`` started, and clear the status bar."""
    wm = context.window_manager
    wm.event_timer_remove(op._timer)
    wm.progress_end()
    if context.workspace is not None:
        context.workspace.status_text_set(None)
    running["op"] = None


class CRP_OT_jobs(Operator):
    """Runs the add-on's background work (status bar: progress; Esc cancels)"""
    bl_idname = "crp.jobs"
    bl_label = "Photogrammetry Background Work"
    bl_options = {'INTERNAL'}

    def invoke(self, context, event):
        if _modal["running"]:
            return {'CANCELLED'}
        _modal["running"] = True
        self._timer = context.window_manager.event_timer_add(POLL_S, window=context.window)
        context.window_manager.modal_handler_add(self)
        _step()
        return {'RUNNING_MODAL'}

    def modal(self, context, event):
        if event.type == 'ESC' and event.value == 'PRESS' and state() is not None:
            cancel()
            return {'RUNNING_MODAL'}
        if event.type != 'TIMER':
            return {'PASS_THROUGH'}
        more = _step()
        job = state()
        if context.workspace is not None:
            context.workspace.status_text_set(f"Photogrammetry {job.status()}   Esc: cancel" if job else None)
        redraw_panels(context, force=job is None)
        if more or job is not None:
            return {'PASS_THROUGH'}
        self._end(context)
        return {'FINISHED'}

    def _end(self, context):
        context.window_manager.event_timer_remove(self._timer)
        if context.workspace is not None:
            context.workspace.status_text_set(None)
        _modal["running"] = False

    def cancel(self, context):  # the window closes, a file is loaded
        cancel()
        self._end(context)


@bpy.app.handlers.persistent
def _on_load(*_args):
    """A file load, an undo or a redo ends the jobs (they refer to data that is replaced)."""
    cancel()
    _queue.clear()


_HANDLERS = ("load_pre", "undo_pre", "redo_pre")


classes = (CRP_OT_jobs,)


def register():
    for c in classes:
        bpy.utils.register_class(c)
    for name in _HANDLERS:
        getattr(bpy.app.handlers, name).append(_on_load)


def unregister():
    for name in _HANDLERS:
        handlers = getattr(bpy.app.handlers, name)
        if _on_load in handlers:
            handlers.remove(_on_load)
    cancel()
    _queue.clear()
    for c in reversed(classes):
        bpy.utils.unregister_class(c)
