# SPDX-License-Identifier: GPL-3.0-or-later
"""``python -m solver detect`` with Blender reading the photos (JPEG without
Pillow), and optionally the reconstruction of the result into a .blend:

    .venv/bin/python scripts/detect_targets.py PROJECT_DIR OUT_DIR [--blend OUT.blend] [--report OUT.html]
    blender --background --python scripts/detect_targets.py -- PROJECT_DIR OUT_DIR [...]

OUT_DIR gets the project tables with the automatic marks (as ``python -m
solver detect`` writes them); ``--blend`` then runs scripts/reconstruct.py's
reconstruction on OUT_DIR (addon.headless).  Every option of ``python -m
solver detect`` is taken (``--seed-marks``, ``--polarity``, ...).
"""
import argparse
import os
import sys

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if REPO not in sys.path:
    sys.path.insert(0, REPO)


def blender_reader(project):
    """read(i) -> photo i as a (h, w) float32 grey array, by Blender's image loading."""
    import bpy
    import numpy as np

    from solver.referencing.commands import photo_path

    def read(i):
        path = photo_path(project, i)
        try:
            img = bpy.data.images.load(path, check_existing=False)
        except RuntimeError as e:
            from solver.project import ProjectError
            raise ProjectError(f"photo {project.photos[i].id!r}: {path} cannot be read ({e})") from None
        try:
            w, h = img.size
            buf = np.empty(w * h * img.channels, np.float32)
            img.pixels.foreach_get(buf)
            a = buf.reshape(h, w, img.channels)[::-1]
            return a[..., :3].mean(axis=-1) if img.channels >= 3 else a[..., 0]
        finally:
            bpy.data.images.remove(img)
    return read


def main(argv=None):
    argv = sys.argv if argv is None else argv
    argv = argv[argv.index("--") + 1:] if "--" in argv else argv[1:]
    from solver.project import ProjectError
    from solver.referencing import commands

    ap = argparse.ArgumentParser(prog="detect_targets.py", description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="command")
    commands.add_parsers(sub)
    extra = argparse.ArgumentParser(add_help=False)
    extra.add_argument("project_dir")
    extra.add_argument("out_dir")
    extra.add_argument("--blend")
    extra.add_argument("--report")
    more, rest = extra.parse_known_args(argv)
    args = ap.parse_args(["detect", more.project_dir, "-o", more.out_dir, *rest])
    try:
        P = commands.read_inputs(args.project, args.seed_marks)
        code = commands.run_detect(args, read=blender_reader(P))
        if code == 0 and more.blend:
            import bpy
            import importlib
            bpy.ops.wm.read_homefile(use_empty=True)
            import addon
            addon.register()
            headless = importlib.import_module("addon.headless")
            result = headless.reconstruct(args.output, more.blend, more.report)
            print(f"detect_targets: {result.stage}, sigma0 {result.sigma0:.3f}, RMS {result.rms_px:.3f} px, "
                  f"{int(result.photo_ok.sum())}/{len(result.photo_ok)} photos -> {os.path.abspath(more.blend)}")
        return code
    except ProjectError as e:
        print(f"detect_targets: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
