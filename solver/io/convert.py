"""The command-line side of the formats (``python -m solver import ...`` and the
export options of ``python -m solver solve``); see solver/cli.py."""
from __future__ import annotations

import sys
from dataclasses import replace

from ..project import ProjectError


def add_import_parser(sub) -> None:
    s = sub.add_parser("import", help="turn another program's project into project tables",
                       description="Convert a PhotoModeler table export or a DBAT script into a project-tables"
                       " folder (then: python -m solver solve FOLDER).")
    s.add_argument("kind", choices=("photomodeler", "dbat"))
    s.add_argument("file", help="PhotoModeler's 2D point table, or the DBAT script (.xml)")
    s.add_argument("-o", "--output", required=True, help="the project-tables folder to write")
    s.add_argument("--points3d", help="PhotoModeler: the 3D point table (control from its Control rows)")
    s.add_argument("--control", help="PhotoModeler: a control file id, name, X, Y, Z[, sX, sY, sZ]")
    s.add_argument("--pm-report", help="PhotoModeler: the status report (photo names, image size)")
    s.add_argument("--camera", help="PhotoModeler: a calibration file (.json) or an export through DBAT's template")
    s.add_argument("--estimate", default="", help="parameters to estimate, e.g. 'c x0 y0 k1 k2 p1 p2' (default: the"
                   " file's choice; PhotoModeler: none, the camera is calibrated)")
    s.add_argument("--images", help="where the photos are")
    s.add_argument("--sigma-px", type=float, help="a-priori precision of the marks (px)")
    s.set_defaults(func=run_import)


def add_export_options(s) -> None:
    s.add_argument("--colmap", metavar="DIR", help="also write a COLMAP model with undistorted photos")
    s.add_argument("--no-images", action="store_true", help="with --colmap: the model only, no photos")
    s.add_argument("--points", metavar="CSV", help="also write the points with their precisions")
    s.add_argument("--calibration", metavar="JSON", help="also write the calibration of the first camera")


def run_import(args) -> int:
    if args.kind == "photomodeler":
        from .photomodeler import read_photomodeler, read_pm_export_camera
        cam = None
        if args.camera:
            if args.camera.lower().endswith(".json"):
                from .calibration import load_camera
                cam = load_camera(args.camera, "1")
            else:
                cam = read_pm_export_camera(args.camera)
        P = read_photomodeler(args.file, args.points3d, args.control, args.pm_report, cam, sigma_px=args.sigma_px,
                              images_dir=args.images)
    else:
        from .dbat import read_dbat
        P = read_dbat(args.file, images_dir=args.images)
    if args.estimate:
        from ..project import PARAM_NAMES
        est = tuple(args.estimate.split())
        bad = [e for e in est if e not in PARAM_NAMES]
        if bad:
            raise ProjectError(f"--estimate: unknown parameter(s) {' '.join(bad)}")
        P = replace(P, cameras=[replace(c, estimate=est) for c in P.cameras])
    from .tables import write_project
    write_project(P, args.output)
    print(f"wrote {args.output}: {len(P.cameras)} camera(s), {P.n_photos} photos, {P.n_points} points,"
          f" {len(P.marks)} marks, {len(P.control)} control points", file=sys.stderr)
    return 0


def export_after_solve(result, args) -> None:
    if getattr(args, "points", None):
        from .points_csv import write_points_csv
        n = write_points_csv(result, args.points)
        print(f"wrote {n} points to {args.points}", file=sys.stderr)
    if getattr(args, "calibration", None):
        from .calibration import calibration_from_result, write_calibration
        write_calibration(args.calibration, calibration_from_result(result, 0))
        print(f"wrote the calibration of camera {result.project.cameras[0].id} to {args.calibration}",
              file=sys.stderr)
    if getattr(args, "colmap", None):
        from .colmap import write_colmap
        info = write_colmap(result, args.colmap, images=not args.no_images)
        print(f"wrote the COLMAP model to {args.colmap}: {info['points']} points, {info['images']} undistorted"
              " photos", file=sys.stderr)
        for pid, why in info["skipped"].items():
            print(f"photo {pid} not written: {why}", file=sys.stderr)
