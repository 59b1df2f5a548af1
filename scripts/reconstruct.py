# SPDX-License-Identifier: GPL-3.0-or-later
"""Project tables in, a .blend with the oriented cameras and the points out.

    .venv/bin/python scripts/reconstruct.py PROJECT_DIR OUT.blend [--report OUT.html]
    blender --background --python scripts/reconstruct.py -- PROJECT_DIR OUT.blend [--report OUT.html]

From the source checkout the add-on is registered from the repository; in a
Blender where the extension is installed and enabled, the installed one is used.

Exit status as the solver's command line: 0 done, 2 bad input (the message
names the file, line, photo or point; also an output that cannot be written,
checked before the solve: then nothing is left behind), 3 not converged.
"""
import argparse
import importlib
import os
import sys

EXIT_BAD_INPUT = 2
EXIT_NOT_CONVERGED = 3


def _args(argv):
    if "--" in argv:
        argv = argv[argv.index("--") + 1:]
    elif argv and os.path.basename(argv[0]).startswith("reconstruct"):
        argv = argv[1:]
    ap = argparse.ArgumentParser(prog="reconstruct.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("project_dir", help="folder with cameras.csv, photos.csv, marks.csv, ...")
    ap.add_argument("blend", help="the .blend to write")
    ap.add_argument("--report", help="also write an HTML report")
    ap.add_argument("--no-control", action="store_true", help="ignore the control table")
    ap.add_argument("--no-backgrounds", action="store_true", help="no (undistorted) photo backgrounds")
    return ap.parse_args(argv)


def _headless():
    import bpy
    if hasattr(bpy.types.Scene, "crp"):  # the installed extension is enabled
        pkg = bpy.types.Scene.crp.keywords["type"].__module__.rpartition(".")[0]
        return importlib.import_module(pkg + ".headless")
    repo = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    if repo not in sys.path:
        sys.path.insert(0, repo)
    import addon
    addon.register()
    return importlib.import_module("addon.headless")


def main(argv=None):
    a = _args(sys.argv if argv is None else argv)
    import bpy
    # an empty scene, but keep the preferences: read_factory_settings would
    # disable an installed and enabled extension (and its camera library)
    bpy.ops.wm.read_homefile(use_empty=True)
    headless = _headless()
    crp_scene = bpy.context.scene
    crp_scene.crp.settings.no_control = a.no_control
    try:
        result = headless.reconstruct(a.project_dir, a.blend, a.report, backgrounds=not a.no_backgrounds)
    except ValueError as e:  # ProjectError (bad input, an output that cannot be written) is a ValueError
        print(f"reconstruct: error: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    print(f"reconstruct: {result.stage}, sigma0 {result.sigma0:.3f}, RMS {result.rms_px:.3f} px, "
          f"{int(result.photo_ok.sum())}/{len(result.photo_ok)} photos, {int(result.point_ok.sum())} points "
          f"-> {os.path.abspath(a.blend)}")
    for w in result.warnings:
        print(f"reconstruct: warning: {w}")
    if result.stage == "adjustment" and not result.converged:
        print("reconstruct: the adjustment did not converge (the .blend holds its last state)", file=sys.stderr)
        return EXIT_NOT_CONVERGED
    return 0


if __name__ == "__main__":
    code = main()
    if code:
        sys.exit(code)
