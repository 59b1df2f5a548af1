"""The Blender side of the extension: properties, operators, panels, drawing,
and one bridge to the solver (``bridge.py``).  Nothing here does photogrammetry.

Each module listed in ``_MODULES`` has ``register()`` and ``unregister()``;
they are registered in this order and unregistered in reverse.
"""
import importlib

_MODULES = (
    "properties",   # PropertyGroups saved in the .blend (scene.crp)
    "preferences",  # add-on preferences (camera library)
    "operators",    # import, solve, scene building
    "interchange",  # import/export menus for other programs' files
    "marking",      # the marking tool in the Image Editor
    "drawing",      # overlays: marks, predictions, epipolar lines, residuals
    "panels",       # the UI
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
    for mod in _modules():
        mod.register()
        _loaded.append(mod)


def unregister():
    while _loaded:
        _loaded.pop().unregister()
