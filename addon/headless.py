# SPDX-License-Identifier: GPL-3.0-or-later
"""Headless use: a project-tables folder in, a .blend with the scene out.

    from addon.headless import reconstruct
    result = reconstruct("my_project", "out.blend", report_path="out.html")

Used by scripts/reconstruct.py (``blender --background --python`` or the bpy
module).  The undistorted photos go into ``crp_undistorted/`` beside the .blend.

All or nothing on disk: the outputs are checked before anything is read or
solved, and when the run fails after that (a bad table, a failed solve, a
.blend that cannot be saved, an interrupt) everything it created -- folders,
undistorted photos, a half-written report -- is removed again; files that
existed before are left as they were.  The report is written to a temporary
file and renamed; Blender saves the .blend the same way.
"""
from __future__ import annotations

import os
import tempfile

import bpy

from . import bridge
from .operators import import_tables, solve_scene

CACHE_DIR = "crp_undistorted"


def check_output(path: str, what: str) -> None:
    """Raise ProjectError naming ``path`` when a file cannot be written there
    (a folder in its place, a file in the way of its folder, no permission)."""
    if os.path.isdir(path):
        raise bridge.ProjectError(f"{what} {path}: is a folder, not a file")
    parent = os.path.dirname(path)
    while parent and not os.path.exists(parent):
        parent = os.path.dirname(parent)
    parent = parent or os.getcwd()
    if not os.path.isdir(parent):
        raise bridge.ProjectError(f"{what} {path}: {parent} is a file, not a folder")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise bridge.ProjectError(f"{what} {path}: cannot write into {parent} (permission denied)")
    if os.path.exists(path) and not os.access(path, os.W_OK):
        raise bridge.ProjectError(f"{what} {path}: the file is read-only")


class _Created:
    """Folders and files a run made, removed again when it fails."""

    def __init__(self):
        self.dirs, self.files = [], set()
        self._listed = {}

    def makedirs(self, path):
        missing = []
        p = path
        while p and not os.path.exists(p):
            missing.append(p)
            p = os.path.dirname(p)
        os.makedirs(path, exist_ok=True)
        self.dirs += reversed(missing)  # parents first

    def watch(self, folder):
        """Files appearing in ``folder`` from now on are ours."""
        self._listed[folder] = set(os.listdir(folder))

    def remove_all(self):
        for folder, before in self._listed.items():
            for name in set(os.listdir(folder)) - before if os.path.isdir(folder) else ():
                self.files.add(os.path.join(folder, name))
        for f in self.files:
            try:
                os.remove(f)
            except OSError:
                pass
        for d in reversed(self.dirs):  # deepest first, only when empty
            try:
                os.rmdir(d)
            except OSError:
                pass


def _write_report(result, path, created):
    fd, tmp = tempfile.mkstemp(prefix=".crp-report-", suffix=".html", dir=os.path.dirname(path))
    os.close(fd)
    created.files.add(tmp)
    bridge.write_report(result, tmp)
    os.replace(tmp, path)
    created.files.discard(tmp)


def reconstruct(project_dir, blend_path, report_path=None, *, scene=None, backgrounds=True, **options):
    """Load the tables into ``scene.crp``, solve, build the scene, save the .blend;
    returns the solver's Result.  Raises ProjectError (bad tables, an output that
    cannot be written) or ValueError (nothing could be solved); then nothing this
    run created is left on disk."""
    scene = scene or bpy.context.scene
    blend_path = os.path.abspath(blend_path)
    report_path = os.path.abspath(report_path) if report_path else None
    check_output(blend_path, "the .blend")
    if report_path:
        check_output(report_path, "the report")
    created = _Created()
    try:
        import_tables(scene.crp, os.path.abspath(project_dir))
        created.makedirs(os.path.dirname(blend_path))
        cache = os.path.join(os.path.dirname(blend_path), CACHE_DIR)
        if backgrounds:
            created.makedirs(cache)
            created.watch(cache)
        result = solve_scene(scene, backgrounds=backgrounds, cache=cache, **options)
        ph = next((p for p in scene.crp.photos if p.object is not None), None)
        if ph is not None:
            from .scene import look_through
            look_through(scene, ph)
        existed = os.path.exists(blend_path)
        try:
            bpy.ops.wm.save_as_mainfile(filepath=blend_path)
        except RuntimeError as e:
            msg = str(e).strip().removeprefix("Error:").strip()
            raise bridge.ProjectError(f"the .blend {blend_path}: could not be saved ({msg})") from None
        if not existed:
            created.files.add(blend_path)
        if report_path:
            created.makedirs(os.path.dirname(report_path))
            _write_report(result, report_path, created)
    except BaseException:
        created.remove_all()
        raise
    return result
