"""The C allocator of a process the solver owns, set for its large temporaries.

glibc's malloc hands every block above its mmap threshold (128 KiB at start,
raised as blocks are freed, to 32 MiB at most) back to the system when it is
freed, and every new one arrives as fresh pages, faulted in and zeroed on first
touch.  An iteration of a 10^5-mark adjustment makes and drops arrays of tens of
megabytes (the Jacobians, their products, the point blocks), so a large solve
spends a tenth of its time in page faults.  :func:`keep_freed_memory` raises the
mmap and trim thresholds so that freed blocks stay in the heap and are reused.

Measured (grid of 200 photos, 95,675 marks, one fresh process, one BLAS
thread, 2-core machine): a complete solve 5.3 s -> 4.55 s, peak resident memory
759 MB -> 737 MB; camcal 0.25 -> 0.22 s.

Called only in processes the solver owns (``python -m solver``: the command
line and the GUI's solver process, see solver/__init__.py), never inside
Blender's own process: the setting is process-wide.  A no-op where the C library
has no ``mallopt`` (macOS, Windows, musl).
"""
from __future__ import annotations

import ctypes
import sys

#: mallopt parameters (malloc.h)
M_TRIM_THRESHOLD = -1
M_TOP_PAD = -2
M_MMAP_THRESHOLD = -3
#: blocks up to this size come from the heap (and stay there when freed)
MMAP_THRESHOLD = 1 << 30
#: the heap gives memory back to the system only when this much is free at its top
TRIM_THRESHOLD = (1 << 31) - 1
#: the heap grows by at least this much at a time
TOP_PAD = 64 << 20

_done = None


def keep_freed_memory() -> bool:
    """Set the allocator of this process for large, short-lived arrays (module
    docstring); True when it was set (glibc), False where it cannot be."""
    global _done
    if _done is not None:
        return _done
    _done = False
    if not sys.platform.startswith("linux"):
        return False
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes = (ctypes.c_int, ctypes.c_int)
    mallopt.restype = ctypes.c_int
    ok = mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD) == 1
    if not ok:  # an older glibc caps the threshold: its largest value
        ok = mallopt(M_MMAP_THRESHOLD, 32 << 20) == 1
    ok = ok and mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD) == 1
    ok = ok and mallopt(M_TOP_PAD, TOP_PAD) == 1
    _done = bool(ok)
    return _done
