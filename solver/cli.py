"""Command line: ``python -m solver solve PROJECT_DIR -o result.json``."""
from __future__ import annotations

import argparse
import json
import sys

from .project import ProjectError
from .referencing import commands as referencing_commands


def _solve(args) -> int:
    from .io.tables import read_project
    from .pipeline import solve

    project = read_project(args.project)
    result = solve(project, no_control=args.no_control, approx_only=args.approx_only,
                   drop_flagged=args.drop_flagged)
    data = result.to_dict()
    text = json.dumps(data, indent=1)
    if args.output == "-":
        sys.stdout.write(text + "\n")
    else:
        with open(args.output, "w", encoding="utf-8") as f:
            f.write(text + "\n")
    if args.report:
        from .io.report import write_report
        write_report(result, args.report)
    from .io.convert import export_after_solve
    export_after_solve(result, args)
    from .result import brief_report
    print(brief_report(data, project.n_photos), file=sys.stderr)
    for pid, why in data["unoriented"].items():
        print(f"photo {pid} not oriented: {why}", file=sys.stderr)
    for w in data["warnings"]:
        print(f"warning: {w}", file=sys.stderr)
    return 0 if (data["converged"] or args.approx_only) else 3


def _calibrate_photo(args) -> int:
    """Single-photo calibration and orientation from the control points marked on one photo
    (solver.dlt.calibrate_single_photo: Okamoto's DLT with the distortion terms the camera
    estimates, then Bopp & Krauss's exact DLT)."""
    import numpy as np

    from .estimators import dlt
    from .geometry import rotation
    from .project import PARAM_NAMES
    from .io.tables import read_project

    project = read_project(args.project)
    ids = [p.id for p in project.photos]
    if args.photo not in ids:
        raise ProjectError(f"photo {args.photo!r} is not in photos.csv (photos: {', '.join(ids[:20])})")
    i = ids.index(args.photo)
    try:
        out = dlt.calibrate_single_photo(project, i)
    except dlt.DLTError as e:
        print(f"error: {e}", file=sys.stderr)
        return 3
    f = lambda v: float(v)  # noqa: E731
    data = {"photo": out["photo"], "camera": out["camera"], "method": out["method"],
            "interior": {nm: f(v) for nm, v in zip(PARAM_NAMES, out["params"])},
            "exterior": {"center": [f(v) for v in out["X0"]], "R": [[f(v) for v in row] for row in out["R"]],
                         "angles_deg": {k: (v if k == "order" else f(v))
                                        for k, v in rotation.angles(np.asarray(out["R"])).items()}},
            "rms_px": f(np.sqrt(np.mean(np.asarray(out["residuals_px"]) ** 2))),
            "n_points": int(out["n_points"]), "points": list(out["points"]),
            "residuals_px": {pid: [f(v) for v in r] for pid, r in zip(out["points"], out["residuals_px"])},
            "outliers": [out["points"][k] for k in out["outliers"]], "warnings": list(out["warnings"])}
    text = json.dumps(data, indent=1)
    if args.output == "-":
        sys.stdout.write(text + "\n")
    else:
        with open(args.output, "w", encoding="utf-8") as fh:
            fh.write(text + "\n")
    print(f"photo {data['photo']}: {data['method']}; c {data['interior']['c']:.4f} mm, rms {data['rms_px']:.3f} px "
          f"from {data['n_points']} control points", file=sys.stderr)
    for w in data["warnings"]:
        print(f"warning: {w}", file=sys.stderr)
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m solver", description=__doc__)
    sub = ap.add_subparsers(dest="command", required=True)
    s = sub.add_parser("solve", help="approximate and adjust a project-tables folder")
    s.add_argument("project", help="folder with cameras.csv, photos.csv, marks.csv, ...")
    s.add_argument("-o", "--output", default="-", help="result JSON file (default: standard output)")
    s.add_argument("--no-control", action="store_true", help="ignore control.csv (free network)")
    s.add_argument("--approx-only", action="store_true", help="only the automatic approximation")
    s.add_argument("--drop-flagged", action="store_true", help="remove flagged marks and solve again")
    s.add_argument("--report", metavar="HTML", help="also write a readable HTML report")
    from .io.convert import add_export_options, add_import_parser
    add_export_options(s)
    s.set_defaults(func=_solve)
    add_import_parser(sub)
    c = sub.add_parser("calibrate-photo", help="calibrate and orient one photo from its control points (DLT)")
    c.add_argument("project", help="folder with cameras.csv, photos.csv, marks.csv, control.csv")
    c.add_argument("--photo", required=True, help="the photo's id (photos.csv)")
    c.add_argument("-o", "--output", default="-", help="JSON file (default: standard output)")
    c.set_defaults(func=_calibrate_photo)
    referencing_commands.add_parsers(sub)  # detect, targets-sheet
    args = ap.parse_args(argv)
    try:
        return args.func(args)
    except ProjectError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
