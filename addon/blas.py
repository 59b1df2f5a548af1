# SPDX-License-Identifier: GPL-3.0-or-later
"""One BLAS thread while the add-on solves in the background (no bpy here).

A multi-threaded BLAS (OpenBLAS, as numpy's and scipy's wheels and Linux
distributions ship it) gains nothing on the small dense systems of a
photogrammetric solve, and its threads spin on every core between calls: on a
machine with few cores they take the CPU from Blender's own thread, which then
freezes for seconds (measured: 12 s on camcal in Blender 4.3), and the solve
itself runs several times slower.  :func:`single_threaded` sets the BLAS
libraries the process has loaded (found by their files: numpy's and scipy's
bundled libraries, and on Linux whatever /proc/self/maps lists) to one thread
and puts the previous count back afterwards.  Without such a library (macOS's
Accelerate) it does nothing.
"""
from __future__ import annotations

import contextlib
import ctypes
import glob
import os
import sys
import threading

_SYMBOLS = (("openblas_set_num_threads", "openblas_get_num_threads"),
            ("openblas_set_num_threads64_", "openblas_get_num_threads64_"),
            ("scipy_openblas_set_num_threads", "scipy_openblas_get_num_threads"),
            ("scipy_openblas_set_num_threads64_", "scipy_openblas_get_num_threads64_"))
_lock = threading.Lock()
_found = {"libs": None}
_depth = {"n": 0, "saved": []}


def _library_files() -> set:
    files = set()
    for name in ("numpy", "scipy"):
        mod = sys.modules.get(name)
        if mod is None or not getattr(mod, "__file__", None):
            continue
        base = os.path.dirname(mod.__file__)
        for d in (base + ".libs", os.path.join(base, ".libs"), os.path.join(base, ".dylibs")):
            files.update(os.path.realpath(f) for f in glob.glob(os.path.join(d, "*blas*")))
    try:
        with open("/proc/self/maps", encoding="utf-8", errors="replace") as f:
            for line in f:
                path = line.split()[-1] if line.strip() else ""
                if "blas" in os.path.basename(path) and os.path.isfile(path):
                    files.add(os.path.realpath(path))
    except OSError:
        pass
    return files


def libraries() -> list:
    """[(set_threads, get_threads)] of the loaded BLAS libraries that have such functions."""
    if _found["libs"] is None:
        libs = []
        for path in sorted(_library_files()):
            try:
                lib = ctypes.CDLL(path)
            except OSError:
                continue
            for set_name, get_name in _SYMBOLS:
                setter, getter = getattr(lib, set_name, None), getattr(lib, get_name, None)
                if setter is not None and getter is not None:
                    setter.argtypes, setter.restype, getter.restype = [ctypes.c_int], None, ctypes.c_int
                    libs.append((setter, getter))
                    break
        _found["libs"] = libs
    return _found["libs"]


@contextlib.contextmanager
def single_threaded():
    """One BLAS thread inside the ``with`` block (nested and concurrent uses share it)."""
    with _lock:
        if _depth["n"] == 0:
            _depth["saved"] = [(s, g()) for s, g in libraries()]
            for s, _g in _depth["saved"]:
                s(1)
        _depth["n"] += 1
    try:
        yield
    finally:
        with _lock:
            _depth["n"] -= 1
            if _depth["n"] == 0:
                for s, n in _depth["saved"]:
                    s(max(int(n), 1))
