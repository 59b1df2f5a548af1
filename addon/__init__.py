"""The Blender side of the extension: properties, operators, panels, drawing,
and one bridge to the solver (``bridge.py``).  Nothing here does photogrammetry.

Each module listed in ``_MODULES`` has ``register()`` and ``unregister()``;
they are registered in this order and unregistered in reverse.

Exit of the ``bpy`` module (4.2 LTS and 4.5 LTS): see :func:`_release_at_exit`.
"""
import atexit
import importlib
import sys

_MODULES = (
    "properties",   # PropertyGroups saved in the .blend (scene.crp)
    "preferences",  # add-on preferences (camera library)
    "jobs",         # background work with progress and Esc
    "live",         # live solving after every mark
    "operators",    # import, solve, scene building
    "interchange",  # import/export menus for other programs' files
    "marking",      # the marking tool in the Image Editor
    "workflow",     # the guided flow's buttons (open marking, pick a sensor, flagged marks)
    "drawing",      # overlays: marks, predictions, epipolar lines, residuals
    "panels",       # the UI
    "modelling",    # points mesh, faces, fits, photo textures, measurements, scene axes (its own panel)
    "targets",      # Detect Targets: automatic marks of circular and coded targets (after panels: a sub-panel)
)

_loaded = []


def _modules():
    for name in _MODULES:
        try:
            yield importlib.import_module("." + name, __name__)
        except ModuleNotFoundError as e:
            if e.name != f"{__name__}.{name}":
                raise  # a real missing dependency inside the module


def register():
    _install_exit_hook()
    for mod in _modules():
        mod.register()
        _loaded.append(mod)


def unregister():
    while _loaded:
        _loaded.pop().unregister()


# -- a clean exit of the bpy module ---------------------------------------------------------
# The bpy module (pip install bpy) shuts Blender down (WM_exit) when the ``bpy``
# module object is freed while Python finalises.  Blender holds every registered
# class from C, where Python's garbage collector cannot see it -- bpy 4.2 even
# after unregister_class -- and a class's methods hold their module's globals,
# which hold ``bpy``.  Python wipes the globals only of modules that are still
# alive late in finalisation; ours are freed earlier (their dicts live on through
# those methods), so ``bpy`` is never freed, Blender never shuts down, and its
# C++ static destructors then free the classes after the interpreter is gone:
# bpy 4.2 crashes there (SIGSEGV in bpy_class_free -> PyGILState_Ensure), bpy 4.5
# hangs or crashes (a destructor waits for a thread WM_exit would have stopped).
# bpy 5.0 releases classes on unregister and exits cleanly either way.
#
# The workaround (root cause inside bpy): at exit, while the interpreter is
# still whole, unregister what is still registered and drop the globals of our
# modules, as Python itself does for the modules it still holds; then ``bpy`` is
# freed in finalisation and Blender shuts down normally.  Only the bpy module
# (whose ``bpy.app.binary_path`` is empty) gets the hook: a full Blender frees
# the classes itself before it finalises Python, where an unregister would fail.
_exit_hook = {"installed": False}


def _our_modules():
    prefix = __name__ + "."
    return [m for n, m in list(sys.modules.items()) if n.startswith(prefix) and m is not None]


def _release_at_exit():
    try:
        unregister()
    except Exception as e:  # noqa: BLE001 - at exit there is nobody to raise to
        print(f"Photogrammetry: unregister at exit failed ({type(e).__name__}: {e})", file=sys.stderr)
    for mod in _our_modules():
        d = mod.__dict__
        for key in list(d):
            if key not in ("__name__", "__builtins__"):
                d[key] = None


def _install_exit_hook():
    import bpy
    if bpy.app.binary_path:  # a full Blender (GUI or --background) ends Python itself
        return
    if not _exit_hook["installed"]:
        atexit.register(_release_at_exit)
        _exit_hook["installed"] = True
