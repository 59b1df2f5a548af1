# SPDX-License-Identifier: GPL-3.0-or-later
"""The solver in a process of its own, for the GUI (started by addon/worker.py).

    python -m solver.worker EXTENSION_ROOT SOLVER_PACKAGE

A Python thread inside Blender shares Blender's interpreter lock: a solve of a
few seconds in one froze Blender's own thread for seconds at a time (measured on
camcal in Blender 4.3).  This process runs the solve instead.  It imports the
solver from EXTENSION_ROOT as the top-level package ``solver`` and makes it known
under SOLVER_PACKAGE too (the name the add-on imported it by, e.g.
``bl_ext.user_default.cr_photogrammetry.solver``), so that projects and results
pickle between the two processes unchanged (numpy arrays, double precision).

Protocol on stdin/stdout: frames of a 4-byte big-endian length and a pickle.
Requests ``(name, kwargs, stop_file)`` call ``solver.live.<name>(**kwargs)``
with ``should_stop`` true once ``stop_file`` exists; replies are
``("progress", stage, fraction)`` while it runs, then ``("result", value)`` or
``("error", text)``.  End of stdin ends the process.
"""
import os
import pickle
import struct
import sys
import types


def read_frame(stream):
    head = stream.read(4)
    if len(head) < 4:
        return None
    (n,) = struct.unpack(">I", head)
    return pickle.loads(stream.read(n))


def write_frame(stream, obj):
    data = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    stream.write(struct.pack(">I", len(data)) + data)
    stream.flush()


def alias(package):
    """Make the imported ``solver`` modules known as ``package`` (and its classes pickle so)."""
    if package == "solver":
        return
    parts = package.split(".")
    for k in range(1, len(parts)):
        name = ".".join(parts[:k])
        sys.modules.setdefault(name, types.ModuleType(name))
    for name, mod in list(sys.modules.items()):
        if mod is None or not (name == "solver" or name.startswith("solver.")):
            continue
        new = package + name[len("solver"):]
        sys.modules[new] = mod
        for obj in vars(mod).values():
            if isinstance(obj, type) and getattr(obj, "__module__", "") == name:
                obj.__module__ = new


def main():
    root, package = sys.argv[1], sys.argv[2]
    if root not in sys.path:
        sys.path.insert(0, root)
    # everything a solve uses, imported now (the first solve does not wait for it)
    from . import live, pipeline  # noqa: F401
    from .adjustment import blunders, bundle, precision  # noqa: F401
    from .approximation import network  # noqa: F401
    alias(package)
    stdin, stdout = sys.stdin.buffer, sys.stdout.buffer
    write_frame(stdout, ("ready", os.getpid()))
    while True:
        req = read_frame(stdin)
        if req is None:
            return
        name, kwargs, stop_file = req

        def progress(stage, fraction):
            write_frame(stdout, ("progress", str(stage), float(fraction)))
        try:
            out = getattr(live, name)(progress=progress, should_stop=lambda: os.path.exists(stop_file), **kwargs)
            if getattr(out, "adjustment", None) is not None:  # the adjustment's internals: not needed, large
                out.adjustment = None
            write_frame(stdout, ("result", out))
        except Exception as e:  # noqa: BLE001 - reported by the add-on
            write_frame(stdout, ("error", f"{type(e).__name__}: {e}"))


if __name__ == "__main__":
    main()
