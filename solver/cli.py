"""Command line: ``python -m solver solve PROJECT_DIR -o result.json``."""
from __future__ import annotations

import argparse
import json
import sys

from .project import ProjectError


def _solve(args) -> int:
    from .tables import read_project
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
        from .report import write_report
        write_report(result, args.report)
    from .formats.convert import export_after_solve
    export_after_solve(result, args)
    s0 = data["sigma0"]
    print(f"{data['stage']}: {'converged' if data['converged'] else 'NOT converged'}"
          f" after {data['iterations']} iterations; sigma0 {s0 if s0 is None else round(s0, 4)},"
          f" rms {data['rms_px'] if data['rms_px'] is None else round(data['rms_px'], 3)} px;"
          f" {len(data['photos'])}/{project.n_photos} photos, {len(data['points'])} points;"
          f" {len(data['flagged'])} flagged marks", file=sys.stderr)
    for pid, why in data["unoriented"].items():
        print(f"photo {pid} not oriented: {why}", file=sys.stderr)
    for w in data["warnings"]:
        print(f"warning: {w}", file=sys.stderr)
    return 0 if (data["converged"] or args.approx_only) else 3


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
    from .formats.convert import add_export_options, add_import_parser
    add_export_options(s)
    s.set_defaults(func=_solve)
    add_import_parser(sub)
    args = ap.parse_args(argv)
    try:
        return args.func(args)
    except ProjectError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
