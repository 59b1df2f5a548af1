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

import numpy as np

from ..project import ProjectError
from .outputs import Staging, staged
from .text import Table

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


def write_points_csv(result, path, staging: Staging | None = None) -> int:
    """Write the table (atomically, or into ``staging``); returns the number of points."""
    rows = point_rows(result)
    with staged(staging) as st, st.open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(HEADER)
        w.writerows(rows)
    return len(rows)


def read_points_csv(path) -> dict:
    """``{id: {"xyz", "std", "rays", "kind", "diff"}}`` of a table written by
    :func:`write_points_csv` (or any CSV with point, X, Y, Z columns)."""
    t = Table(path, ("point", "X", "Y", "Z"))
    out, seen = {}, {}
    for no, f in t.rows:
        pid = t.text(no, f, "point", required=True)
        if pid in seen:
            raise ProjectError(f"{t.name}, line {no}: point {pid} is listed twice (also on line {seen[pid]})")
        seen[pid] = no
        rays = t.number(no, f, "rays", nonnegative=True)
        out[pid] = {"xyz": np.array([t.number(no, f, c, required=True) for c in "XYZ"]),
                    "std": np.array([t.number(no, f, "s" + c, nonnegative=True) for c in "XYZ"]),
                    "rays": int(np.nan_to_num(rays)),
                    "kind": t.text(no, f, "kind"),
                    "diff": np.array([t.number(no, f, "d" + c) for c in "XYZ"])}
    return out
