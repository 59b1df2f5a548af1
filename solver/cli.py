"""Command line: ``python -m solver solve PROJECT_DIR -o result.json``.

BLAS threads: ``python -m solver`` runs numpy's and scipy's BLAS with one thread
unless OPENBLAS_NUM_THREADS / OMP_NUM_THREADS / MKL_NUM_THREADS say otherwise
(set in solver/__init__.py before numpy is imported: threadpoolctl is not a
dependency).  The adjustment's dense systems are small (a few hundred to a few
thousand unknowns), where a second thread gains little on an idle machine and
costs many times over on a loaded one.
"""
from __future__ import annotations

import argparse
import json
import sys

from .project import ProjectError
from .referencing import commands as referencing_commands


def _solve(args) -> int:
    """Exit status: 0 solved (converged, or the approximation asked for), 2 bad
    input (ProjectError), 3 not converged."""
    import time

    t0 = time.perf_counter()
    from .io.tables import read_project
    from .pipeline import solve
    from .result import to_json

    from .io.convert import check_outputs, project_inputs, write_solve_outputs
    check_outputs(args, inputs=project_inputs(args.project))  # before any work: a bad output path is exit 2
    project = read_project(args.project)
    result = solve(project, no_control=args.no_control, approx_only=args.approx_only,
                   drop_flagged=args.drop_flagged, **({"keep_flagged": True} if args.keep_flagged else {}))
    result.timing["total"] = time.perf_counter() - t0  # from reading the tables to the finished result
    data = result.to_dict()
    from .measure import add_record
    add_record(data, result, args.project)  # what `python -m solver measure` needs to rebuild the covariance
    text = to_json(data)  # strict JSON, json's C encoder (json.dumps(indent=1) is three times slower)
    write_solve_outputs(result, text, args)  # all outputs staged, then renamed together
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

    from .io.convert import check_outputs, project_inputs
    check_outputs(args, (("output", "-o", False),), inputs=project_inputs(args.project))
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
        from .io.outputs import atomic_write
        atomic_write(args.output, text + "\n")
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
    s.add_argument("--keep-flagged", action="store_true",
                   help="return the least-squares solution of all marks; flagged marks are only reported "
                        "(by default the solution leaves them out)")
    s.add_argument("--drop-flagged", action="store_true",
                   help="with --keep-flagged: remove the flagged marks and solve again")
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
    from .io.tables import read_project
    from .measure import add_parser as add_measure_parser
    add_measure_parser(sub, read_project)
    referencing_commands.add_parsers(sub)  # detect, targets-sheet
    args = ap.parse_args(argv)
    try:
        return args.func(args)
    except ProjectError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
