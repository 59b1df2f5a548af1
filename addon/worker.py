# SPDX-License-Identifier: GPL-3.0-or-later
"""The full solve in a process of its own, so that Blender never freezes (no bpy here).

Blender runs Python add-ons' threads under one interpreter lock: a solve of
seconds in a thread stalled Blender's own thread for seconds at a time.  So
the add-on keeps one helper process (solver/worker.py, started with
Blender's Python the first time it is needed and kept for the next solves: no
import cost after the first) and sends it the project; the result comes back
by pickle, arrays in double precision.  The call blocks the calling thread
(the Solve operator's worker thread, which then only waits on a pipe and
leaves the lock to Blender); progress frames update ``progress(stage,
fraction)``; ``should_stop()`` is passed on through a stop file.

When no such process can be run (no Python found, a sandbox), :func:`call`
raises :class:`WorkerUnavailable` and the caller solves in its thread.
"""
from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import threading
import time

from .bridge import solver_worker

read_frame, write_frame = solver_worker.read_frame, solver_worker.write_frame
#: seconds between two looks at should_stop() while the child works
STOP_POLL_S = 0.1


class WorkerUnavailable(RuntimeError):
    """No helper process could be started."""


_proc = {"p": None, "lock": threading.Lock()}


def python_executable() -> str:
    """Blender's Python (sys.executable is it from Blender 2.91 on)."""
    exe = sys.executable or ""
    if os.path.basename(exe).lower().startswith("blender"):
        exe = ""
    return exe


def _start(package: str):
    exe = python_executable()
    if not exe or not os.path.exists(exe):
        raise WorkerUnavailable("no Python executable to run the solver in")
    root = os.path.dirname(os.path.dirname(os.path.abspath(solver_worker.__file__)))
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([root] + [p for p in sys.path if p])
    for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        env[k] = "1"  # small dense systems: more BLAS threads only spin
    flags = getattr(subprocess, "CREATE_NO_WINDOW", 0)
    try:
        p = subprocess.Popen([exe, "-u", "-m", "solver.worker", root, package], stdin=subprocess.PIPE,
                             stdout=subprocess.PIPE,
                             stderr=subprocess.DEVNULL, env=env, creationflags=flags)
    except OSError as e:
        raise WorkerUnavailable(f"cannot start {exe}: {e}") from e
    ready = read_frame(p.stdout)
    if not ready or ready[0] != "ready":
        p.kill()
        raise WorkerUnavailable("the solver process did not start (numpy or scipy missing for this Python?)")
    return p


def start(package: str) -> None:
    """Start the helper process now (in the background of a warm-up), if not running."""
    with _proc["lock"]:
        p = _proc["p"]
        if p is None or p.poll() is not None:
            _proc["p"] = _start(package)


def call(package: str, name: str, *, progress=None, should_stop=None, **kwargs):
    """``solver.live.<name>(**kwargs)`` in the helper process (see the module docstring)."""
    with _proc["lock"]:
        p = _proc["p"]
        if p is None or p.poll() is not None:
            p = _proc["p"] = _start(package)
        fd, stop_file = tempfile.mkstemp(prefix="crp-stop-")
        os.close(fd)
        os.remove(stop_file)
        done = threading.Event()

        def watch():  # should_stop() -> the stop file the child looks at
            while not done.is_set():
                if should_stop is not None and should_stop():
                    open(stop_file, "w").close()
                    return
                time.sleep(STOP_POLL_S)
        watcher = threading.Thread(target=watch, name="crp-stop-watch", daemon=True)
        watcher.start()
        try:
            write_frame(p.stdin, (name, kwargs, stop_file))
            while True:
                msg = read_frame(p.stdout)
                if msg is None:
                    _proc["p"] = None
                    raise RuntimeError("the solver process ended unexpectedly")
                if msg[0] == "progress":
                    if progress is not None:
                        progress(msg[1], msg[2])
                    continue
                if msg[0] == "error":
                    raise RuntimeError(msg[1])
                return msg[1]
        finally:
            done.set()
            if os.path.exists(stop_file):
                os.remove(stop_file)


def stop() -> None:
    """End the helper process (the add-on is unregistered)."""
    with _proc["lock"]:
        p = _proc["p"]
        _proc["p"] = None
    if p is not None and p.poll() is None:
        try:
            p.stdin.close()
            p.wait(timeout=2)
        except (OSError, subprocess.TimeoutExpired):
            p.kill()
