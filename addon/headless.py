# SPDX-License-Identifier: GPL-3.0-or-later
"""Headless use: a project-tables folder in, a .blend with the scene out.

    from addon.headless import reconstruct
    result = reconstruct("my_project", "out.blend", report_path="out.html")

Used by scripts/reconstruct.py (``blender --background --python`` or the bpy
module).  The undistorted photos go into ``crp_undistorted/`` beside the .blend.
"""
from __future__ import annotations

import os

import bpy

from . import bridge
from .operators import import_tables, solve_scene


def reconstruct(project_dir, blend_path, report_path=None, *, scene=None, backgrounds=True, **options):
    """Load the tables into ``scene.crp``, solve, build the scene, save the .blend;
    returns the solver's Result.  Raises ProjectError (bad tables) or ValueError
    (nothing could be solved) before anything is saved."""
    scene = scene or bpy.context.scene
    blend_path = os.path.abspath(blend_path)
    os.makedirs(os.path.dirname(blend_path), exist_ok=True)
    import_tables(scene.crp, os.path.abspath(project_dir))
    cache = os.path.join(os.path.dirname(blend_path), "crp_undistorted")
    os.makedirs(cache, exist_ok=True)
    result = solve_scene(scene, backgrounds=backgrounds, cache=cache, **options)
    ph = next((p for p in scene.crp.photos if p.object is not None), None)
    if ph is not None:
        from .scene import look_through
        look_through(scene, ph)
    bpy.ops.wm.save_as_mainfile(filepath=blend_path)
    if report_path:
        if not bridge.write_report(result, os.path.abspath(report_path)):
            print("reconstruct: no report module in the solver (solver/report.py); no report written")
    return result
