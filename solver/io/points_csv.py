"""Solved points with their precisions as a CSV table.

One row per solved point: ``point, X, Y, Z, sX, sY, sZ, rays, kind,
dX, dY, dZ`` where sX.. are the a-posteriori standard deviations (blank when
the solve gave none), kind is ``control``, ``check`` or ``point``, and dX..
the difference from the known coordinates of a control or check point.
Coordinates are in object units (the control's), in full (no offset).
"""
from __future__ import annotations

import csv
import math
import os

import numpy as np

from ..project import ProjectError
from .text import TextFile

HEADER = ("point", "X", "Y", "Z", "sX", "sY", "sZ", "rays", "kind", "dX", "dY", "dZ")


def _f(v) -> str:
    v = float(v)
    return "" if not math.isfinite(v) else repr(v)


def point_rows(result) -> list:
    P = result.project
    rays = result.point_rays()
    known = {}
    for q in range(len(P.control)):
        known[int(P.control.point[q])] = ("control", P.control.xyz[q])
    for q in range(len(P.checkpoints)):
        known.setdefault(int(P.checkpoints.point[q]), ("check", P.checkpoints.xyz[q]))
    rows = []
    for j, pid in enumerate(P.point_ids):
        if not result.point_ok[j]:
            continue
        X = result.xyz[j]
        s = result.xyz_std[j] if result.xyz_std is not None else np.full(3, np.nan)
        kind, ref = known.get(j, ("point", np.full(3, np.nan)))
        rows.append([pid, *map(_f, X), *map(_f, s), str(int(rays[j])), kind, *map(_f, X - ref)])
    return rows


def write_points_csv(result, path) -> int:
    """Write the table; returns the number of points."""
    rows = point_rows(result)
    path = os.fspath(path)
    tmp = path + ".tmp"
    with open(tmp, "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(HEADER)
        w.writerows(rows)
    os.replace(tmp, path)
    return len(rows)


def read_points_csv(path) -> dict:
    """``{id: {"xyz", "std", "rays", "kind", "diff"}}`` of a table written by
    :func:`write_points_csv` (or any CSV with point, X, Y, Z columns)."""
    t = TextFile(path)
    lines = list(t.data_lines())
    if not lines:
        raise ProjectError(f"{t.name}: no header row")
    hno, hdr = lines[0]
    col = {h: j for j, h in enumerate(t.split(hno, hdr))}
    missing = [c for c in ("point", "X", "Y", "Z") if c not in col]
    if missing:
        raise ProjectError(f"{t.name}, line {hno}: missing column(s) {', '.join(missing)}")
    out = {}
    get = lambda no, f, c, req: t.number(no, f, col[c], c, required=req) if c in col else math.nan  # noqa: E731
    for no, line in lines[1:]:
        f = t.split(no, line)
        pid = t.cell(no, f, col["point"], "point")
        if pid in out:
            raise ProjectError(f"{t.name}, line {no}: point {pid} is listed twice")
        out[pid] = {"xyz": np.array([get(no, f, c, True) for c in "XYZ"]),
                    "std": np.array([get(no, f, "s" + c, False) for c in "XYZ"]),
                    "rays": int(np.nan_to_num(get(no, f, "rays", False))),
                    "kind": f[col["kind"]] if "kind" in col and col["kind"] < len(f) else "",
                    "diff": np.array([get(no, f, "d" + c, False) for c in "XYZ"])}
    return out
