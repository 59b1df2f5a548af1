"""The command line of automatic targets (registered by ``solver/cli.py``):

    python -m solver detect PROJECT_DIR -o OUT_DIR [--seed-marks marks.csv]
    python -m solver targets-sheet -o sheet.svg --ids 1-60 --diameter-mm 10

``detect`` reads cameras.csv and photos.csv (and control.csv, scalebars.csv,
checkpoints.csv if there) from PROJECT_DIR, finds the targets on every photo
(solver.sensor.detect), references them (solver.referencing.loop) and writes
OUT_DIR as a project-tables folder: the same tables and a marks.csv of the
automatic marks (coded targets named by their ids, the others by the
referencing, sigma from the fit), plus ``targets.csv`` (every target found:
photo, position, radius, quality, code, the point it became and how) and
``referencing.json`` (what each round did, the dropped marks, the last
solve's result).  The marks.csv of PROJECT_DIR is not read; ``--seed-marks``
names a marks table (a few marks by hand) to start from.

Photos are read by solver.io.images (PNG and PPM always; JPEG, TIFF, ... with
Pillow when it is installed; inside Blender the add-on reads them).
"""
from __future__ import annotations

import csv
import io
import json
import os
import shutil
import sys
import tempfile
import time
from dataclasses import replace

import numpy as np

from ..project import Marks, ProjectError

# the detector, the loop and the tables are imported where they are used: ``python -m solver``
# registers these commands for every run and should not load scipy.ndimage for a solve

#: the tables of PROJECT_DIR that detect carries over (marks.csv: only with --seed-marks)
CARRIED = ("cameras.csv", "photos.csv", "control.csv", "scalebars.csv", "checkpoints.csv")
_PLACEHOLDER = "__crp_detect_placeholder__"


def add_parsers(sub) -> None:
    d = sub.add_parser("detect", help="find and reference the circular and coded targets on every photo",
                       description=__doc__.split("\n\n")[1])
    d.add_argument("project", help="folder with cameras.csv and photos.csv (photo paths relative to it)")
    d.add_argument("-o", "--output", required=True, help="the project-tables folder to write")
    d.add_argument("--seed-marks", metavar="CSV", help="a marks table (photo, point, x_px, y_px[, sigma_px]) to start"
                   " from: a few marks by hand name the targets under them")
    d.add_argument("--polarity", choices=("dark", "bright", "both"), default="both",
                   help="dark targets on a light ground, light (retro-reflective) ones on a dark ground, or both")
    d.add_argument("--min-radius-px", type=float, default=2.5, help="smallest target radius in pixels")
    d.add_argument("--max-radius-px", type=float, help="largest target radius in pixels (default: 1/16 of the"
                   " shorter image side)")
    d.add_argument("--no-codes", action="store_true", help="do not read coded targets")
    d.add_argument("--code-prefix", default="", help="point names of coded targets: this prefix and the id")
    d.add_argument("--new-prefix", default="T", help="point names of new (uncoded) points: this prefix and a number")
    d.add_argument("--no-eccentricity", action="store_true",
                   help="keep the ellipse centres (no correction to the images of the circles' centres)")
    d.add_argument("--detect-only", action="store_true",
                   help="only find the targets (targets.csv); no referencing, no marks")
    d.set_defaults(func=run_detect)
    s = sub.add_parser("targets-sheet", help="write a printable sheet of coded targets (SVG or PDF, sizes in mm)")
    s.add_argument("-o", "--output", required=True, help="sheet.svg (one file per page) or sheet.pdf")
    s.add_argument("--ids", default="1-20", help="which targets, e.g. 1-60 or 1,4,9-12 (ids 1 to 81)")
    s.add_argument("--diameter-mm", type=float, default=10.0, help="diameter of the central dot in mm")
    s.add_argument("--page", default="A4", help="A4, A3, letter or WIDTHxHEIGHT in mm")
    s.add_argument("--margin-mm", type=float, default=10.0, help="page margin in mm")
    s.set_defaults(func=run_sheet)


def run_sheet(args) -> int:
    from ..io import sheet
    ids = sheet.parse_ids(args.ids)
    written = sheet.write_sheet(args.output, ids, args.diameter_mm, args.page, args.margin_mm)
    print(f"wrote {', '.join(written)}: {len(ids)} coded targets, dot diameter {args.diameter_mm:g} mm"
          f" (print at 100 %)", file=sys.stderr)
    return 0


def read_inputs(folder: str, seed_marks: str | None = None):
    """The project of PROJECT_DIR (its tables, validated by solver.io.tables) with
    the seed marks as its marks (none without ``seed_marks``)."""
    from ..io.tables import read_project
    from ..io.text import Table
    folder = os.path.abspath(os.fspath(folder))
    if not os.path.isdir(folder):
        raise ProjectError(f"{folder}: folder not found" if not os.path.exists(folder) else f"{folder}: not a folder")
    for name in ("cameras.csv", "photos.csv"):
        if not os.path.isfile(os.path.join(folder, name)):
            raise ProjectError(f"{name}: not found in {folder}")
    with tempfile.TemporaryDirectory(prefix="crp-detect-") as tmp:
        for name in CARRIED:
            if os.path.isfile(os.path.join(folder, name)):
                shutil.copyfile(os.path.join(folder, name), os.path.join(tmp, name))
        if seed_marks:
            if not os.path.isfile(seed_marks):
                raise ProjectError(f"--seed-marks {seed_marks}: file not found")
            shutil.copyfile(seed_marks, os.path.join(tmp, "marks.csv"))
        else:  # the tables need a mark: one that is dropped again
            photos = Table(os.path.join(tmp, "photos.csv"), ("photo", "camera"))
            if not photos.rows:
                raise ProjectError("photos.csv: the table has a header but no rows")
            first = photos.text(*photos.rows[0], "photo")
            with open(os.path.join(tmp, "marks.csv"), "w", newline="", encoding="utf-8") as f:
                csv.writer(f).writerows([("photo", "point", "x_px", "y_px"), (first, _PLACEHOLDER, 0, 0)])
        try:
            P = read_project(tmp)
        except ProjectError as e:
            msg = str(e).replace(tmp, folder)
            if seed_marks:
                msg = msg.replace("marks.csv", f"--seed-marks {os.path.basename(seed_marks)}")
            raise ProjectError(msg) from None
    P = replace(P, root=folder)
    if not seed_marks:
        j = P.point_ids.index(_PLACEHOLDER)
        keep = P.marks.point != j
        m = P.marks.subset(keep)
        shift = lambda a: a - (a > j)  # noqa: E731
        P = replace(P, point_ids=[p for p in P.point_ids if p != _PLACEHOLDER],
                    marks=Marks(m.photo, shift(m.point), m.xy_px, m.sigma_px),
                    control=replace(P.control, point=shift(P.control.point)),
                    scalebars=replace(P.scalebars, a=shift(P.scalebars.a), b=shift(P.scalebars.b)),
                    checkpoints=replace(P.checkpoints, point=shift(P.checkpoints.point)))
    return P


def photo_path(project, i: int) -> str:
    ph = project.photos[i]
    if not ph.path:
        raise ProjectError(f"photos.csv: photo {ph.id!r} has no path (the image file is needed to find targets)")
    return ph.path if os.path.isabs(ph.path) else os.path.join(project.root, ph.path)


def detect_photo(project, i: int, image, **options):
    """The targets (solver.sensor.detect.Targets) on photo i's image, which must
    have its camera's size; none without an image.  options: for
    solver.sensor.detect.detect."""
    from ..sensor import detect as det
    if image is None:
        return det.empty_targets()
    ph = project.photos[i]
    cam = project.cameras[ph.camera]
    if image.shape[:2] != (cam.height_px, cam.width_px):
        raise ProjectError(f"photo {ph.id!r}: the image is {image.shape[1]} x {image.shape[0]} px but camera"
                           f" {cam.id!r} is {cam.width_px} x {cam.height_px} px")
    return det.detect(image, **options)


def detect_photos(project, read=None, progress=None, should_stop=None, **options) -> list:
    """The targets of every photo of a project (:func:`detect_photo`); read(i) ->
    the image of photo i as an array, or None for no targets on it (default: the
    photo's file, by solver.io.images.read_image)."""
    if read is None:
        from ..io.images import read_image

        def read(i):
            try:
                return read_image(photo_path(project, i))
            except ProjectError as e:
                if "Pillow" not in str(e):
                    raise
                raise ProjectError(f"{e}; or run scripts/detect_targets.py, which reads the photos with Blender"
                                   ) from None
    out = []
    for i in range(project.n_photos):
        if should_stop is not None and should_stop():
            break
        if progress is not None:
            progress("detecting", i / max(1, project.n_photos))
        out.append(detect_photo(project, i, read(i), **options))
    return out


def targets_table(project, targets, referencing=None) -> str:
    """targets.csv: every target found, with the point it became."""
    from .loop import SOURCES
    point_of = {}
    if referencing is not None:
        P = referencing.project
        for t in range(len(P.marks)):
            k = referencing.target[t]
            if k >= 0:
                point_of[(int(P.marks.photo[t]), int(k))] = (P.point_ids[P.marks.point[t]],
                                                             SOURCES[referencing.source[t]])
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["photo", "x_px", "y_px", "radius_px", "axis_ratio", "dark", "quality", "sigma_px", "rms_px",
                "code", "point", "source"])
    for i, t in enumerate(targets):
        for k in range(len(t)):
            pt, src = point_of.get((i, k), ("", ""))
            w.writerow([project.photos[i].id, f"{t.xy_px[k, 0]:.4f}", f"{t.xy_px[k, 1]:.4f}",
                        f"{t.radius_px[k]:.3f}", f"{t.axes_px[k, 1] / t.axes_px[k, 0]:.3f}", int(t.dark[k]),
                        f"{t.quality[k]:.3f}", f"{t.sigma_px[k]:.4f}", f"{t.rms_px[k]:.4f}",
                        int(t.code[k]) or "", pt, src])
    return buf.getvalue()


def run_detect(args, read=None) -> int:
    """``python -m solver detect`` (``read(i)``: another reader of photo i, e.g.
    Blender's, see scripts/detect_targets.py)."""
    from ..io.outputs import Staging, check_output_path
    from ..io.tables import write_project
    from .loop import SOURCES, reference
    out = check_output_path(args.output, folder=True, what="-o")
    P = read_inputs(args.project, args.seed_marks)
    t0 = time.perf_counter()
    options = dict(polarity=args.polarity, min_radius_px=args.min_radius_px, max_radius_px=args.max_radius_px,
                   codes=not args.no_codes)

    def progress(stage, fraction):
        if sys.stderr.isatty():
            print(f"\r{stage} {100 * fraction:3.0f} %", end="", file=sys.stderr, flush=True)

    targets = detect_photos(P, read=read, progress=progress, **options)
    t1 = time.perf_counter()
    n_found = sum(len(t) for t in targets)
    n_coded = sum(int(np.sum(t.code > 0)) for t in targets)
    print(f"\r{n_found} targets on {P.n_photos} photos ({n_coded} coded) in {t1 - t0:.1f} s", file=sys.stderr)
    if args.detect_only:
        with Staging() as st:
            st.write_text(os.path.join(out, "targets.csv"), targets_table(P, targets))
        return 0
    ref = reference(P, targets, code_prefix=args.code_prefix, new_prefix=args.new_prefix,
                    eccentricity=not args.no_eccentricity, progress=progress)
    t2 = time.perf_counter()
    R = ref.result
    summary = {"photos": P.n_photos, "targets": n_found, "coded": n_coded, "marks": len(ref.project.marks),
               "sources": {s: int(np.sum(ref.source == k)) for k, s in enumerate(SOURCES)},
               "rounds": ref.rounds, "dropped": ref.dropped,
               "timing_s": {"detection": t1 - t0, "referencing": t2 - t1},
               "result": R.to_dict()}
    with Staging() as st:
        write_project(ref.project, out, st)
        st.write_text(os.path.join(out, "targets.csv"), targets_table(P, targets, ref))
        st.write_text(os.path.join(out, "referencing.json"), json.dumps(summary, indent=1, allow_nan=False,
                                                                         default=_json_default) + "\n")
    n_pts = len(set(ref.project.marks.point.tolist()))
    print(f"\r{len(ref.project.marks)} marks of {n_pts} points "
          f"({', '.join(f'{v} {k}' for k, v in summary['sources'].items() if v)}); "
          f"{int(np.sum(R.photo_ok))}/{P.n_photos} photos oriented, RMS {R.rms_px:.3f} px, "
          f"{len(ref.rounds)} rounds in {t2 - t1:.1f} s -> {out}", file=sys.stderr)
    for pid, why in R.unoriented.items():
        print(f"photo {pid} not oriented: {why}", file=sys.stderr)
    return 0


def _json_default(v):
    if isinstance(v, (np.integer,)):
        return int(v)
    if isinstance(v, (np.floating,)):
        return float(v) if np.isfinite(v) else None
    return str(v)
