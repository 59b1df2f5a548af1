"""The command-line side of the formats (``python -m solver import ...`` and the
export options of ``python -m solver solve``); see solver/cli.py."""
from __future__ import annotations

import os
import sys
from dataclasses import replace

from ..project import ProjectError
from .outputs import Staging, check_output_path


def add_import_parser(sub) -> None:
    s = sub.add_parser("import", help="turn another program's project into project tables",
                       description="Convert a PhotoModeler table export or a DBAT script into a project-tables"
                       " folder (then: python -m solver solve FOLDER).")
    s.add_argument("kind", choices=("photomodeler", "dbat", "jaicov"))
    s.add_argument("file", nargs="+", help="PhotoModeler's 2D point table(s) (several: e.g. the SmartPoints and the"
                   " control marks of one project), the DBAT script (.xml), or one of JAICOV's / AICON's files"
                   " (.ior .eor .obc .phc .scale: the others are found beside it)")
    s.add_argument("-o", "--output", required=True, help="the project-tables folder to write")
    s.add_argument("--points3d", help="PhotoModeler: the 3D point table (control from its Control rows)")
    s.add_argument("--control", help="PhotoModeler: a control file id, name, X, Y, Z[, sX, sY, sZ]")
    s.add_argument("--pm-report", help="PhotoModeler: the status report (photo names, image size)")
    s.add_argument("--camera", help="PhotoModeler: a calibration file (.json) or an export through DBAT's template")
    s.add_argument("--estimate", default="", help="parameters to estimate, e.g. 'c x0 y0 k1 k2 p1 p2' (default: the"
                   " file's choice; PhotoModeler: none, the camera is calibrated)")
    s.add_argument("--images", help="where the photos are")
    s.add_argument("--dbat-dir", help="DBAT: its installation folder (for $DBAT in the script's paths)")
    s.add_argument("--sigma-px", type=float, help="a-priori precision of the marks (px)")
    s.set_defaults(func=run_import)


def add_export_options(s) -> None:
    s.add_argument("--colmap", metavar="DIR", help="also write a COLMAP model with undistorted photos")
    s.add_argument("--no-images", action="store_true", help="with --colmap: the model only, no photos")
    s.add_argument("--points", metavar="CSV", help="also write the points with their precisions")
    s.add_argument("--calibration", metavar="JSON", help="also write the calibration of the first camera")


def run_import(args) -> int:
    check_outputs(args, (("output", "-o", True),))
    if args.sigma_px is not None:
        from ..approximation.feasibility import value_problem
        why = value_problem(args.sigma_px, sigma_px=True)
        if why:
            raise ProjectError(f"--sigma-px: {why}")
    if args.dbat_dir and not os.path.isdir(args.dbat_dir):
        raise ProjectError(f"--dbat-dir {args.dbat_dir}: " + ("not a folder" if os.path.exists(args.dbat_dir)
                                                               else "folder not found"))
    if args.images and not os.path.isdir(args.images):
        raise ProjectError(f"--images {args.images}: " + ("not a folder" if os.path.exists(args.images)
                                                          else "folder not found"))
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
        if len(args.file) > 1:
            raise ProjectError(f"import {args.kind}: one file, not {len(args.file)}")
        if args.kind == "dbat":
            from .dbat import read_dbat
            P = read_dbat(args.file[0], dbat_dir=args.dbat_dir, images_dir=args.images)
        else:
            from .jaicov import read_jaicov
            P = read_jaicov(args.file[0])
    if args.estimate:
        from ..project import PARAM_NAMES
        est = tuple(args.estimate.split())
        bad = [e for e in est if e not in PARAM_NAMES]
        if bad:
            raise ProjectError(f"--estimate: unknown parameter(s) {' '.join(bad)}")
        P = replace(P, cameras=[replace(c, estimate=est) for c in P.cameras])
    from ..approximation.feasibility import check_cameras, check_values
    check_cameras(P)  # what the solver would refuse is refused now, before a folder of tables is written
    check_values(P)
    from .outputs import written
    from .tables import write_project
    with written(args.output):
        write_project(P, args.output)
    for note in P.notes:
        print(f"note: {note}", file=sys.stderr)
    print(f"wrote {args.output}: {len(P.cameras)} camera(s), {P.n_photos} photos, {P.n_points} points,"
          f" {len(P.marks)} marks, {len(P.control)} control points", file=sys.stderr)
    return 0


#: the outputs of ``solve``: (argument, option, a folder?)
SOLVE_OUTPUTS = (("output", "-o", False), ("report", "--report", False), ("points", "--points", False),
                 ("calibration", "--calibration", False), ("colmap", "--colmap", True))


def check_outputs(args, outputs=SOLVE_OUTPUTS, inputs=()) -> None:
    """Check every output path of a command before any work (outputs.check_output_path):
    a missing folder, a folder where a file is wanted, a file where a folder is
    wanted, a place that cannot be written, two outputs on one path, an output on
    an input file -- all a ProjectError (exit 2) before anything is read or solved."""
    seen = {}
    protected = {os.path.realpath(p): p for p in inputs}
    for attr, label, folder in outputs:
        path = getattr(args, attr, None)
        if path is None or path == "-":
            continue
        full = os.path.realpath(check_output_path(path, folder=folder, what=label))
        if full in seen:
            raise ProjectError(f"{label} {path}: the same path as {seen[full]}")
        if full in protected:
            raise ProjectError(f"{label} {path}: is an input of this command ({protected[full]}); it would be"
                               " overwritten")
        seen[full] = label


def project_inputs(folder) -> list:
    """The table files of a project folder (outputs must not overwrite them)."""
    from .tables import REQUIRED
    return [os.path.join(folder, name) for name in REQUIRED]


def write_solve_outputs(result, text: str, args) -> None:
    """Write the result JSON ``text`` (-o), and the report, points, calibration and
    COLMAP model the options ask for, all staged and renamed into place together
    once every one is written: a failure (a full disk: the error names the output
    being written) leaves every existing file as it was."""
    from .outputs import written
    messages = []
    text = text if text.endswith("\n") else text + "\n"
    with written("the outputs"), Staging() as st:
        if args.output and args.output != "-":
            with written(f"-o {args.output}"):
                st.write_text(args.output, text)
        if getattr(args, "report", None):
            from .report import write_report
            with written(f"--report {args.report}"):
                write_report(result, args.report, staging=st)
        if getattr(args, "points", None):
            from .points_csv import write_points_csv
            with written(f"--points {args.points}"):
                n = write_points_csv(result, args.points, staging=st)
            messages.append(f"wrote {n} points to {args.points}")
        if getattr(args, "calibration", None):
            from .calibration import calibration_from_result, write_calibration
            with written(f"--calibration {args.calibration}"):
                write_calibration(args.calibration, calibration_from_result(result, 0), staging=st)
            messages.append(f"wrote the calibration of camera {result.project.cameras[0].id} to"
                            f" {args.calibration}")
        if getattr(args, "colmap", None):
            from .colmap import write_colmap
            with written(f"--colmap {args.colmap}"):
                info = write_colmap(result, args.colmap, images=not args.no_images, staging=st)
            messages.append(f"wrote the COLMAP model to {args.colmap}: {info['points']} points,"
                            f" {info['images']} undistorted photos")
            messages += [f"photo {pid} not written: {why}" for pid, why in info["skipped"].items()]
    if args.output == "-":
        sys.stdout.write(text)
    for msg in messages:
        print(msg, file=sys.stderr)
