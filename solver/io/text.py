"""Other programs' files: import into and export from the one data model.

* :mod:`.photomodeler` - PhotoModeler's 2D/3D table exports and status report;
* :mod:`.dbat` - DBAT's XML script projects;
* :mod:`.colmap` - a COLMAP text model with the photos undistorted to pinhole;
* :mod:`.points_csv` - solved points with their precisions as CSV;
* :mod:`.calibration` - a camera calibration file (JSON) for camera libraries.

Every reader either returns a whole :class:`~solver.project.Project` or raises
:class:`~solver.project.ProjectError` naming the file, the line and the
column at fault; nothing is imported half-way.  This module holds the small
text helpers the readers share.
"""
from __future__ import annotations

import csv
import math
import os

from ..project import ProjectError

__all__ = ["ProjectError", "TextFile", "read_text"]


def read_text(path) -> str:
    """The text of a file, or a ProjectError that names it."""
    path = os.fspath(path)
    name = os.path.basename(path)
    if not os.path.exists(path):
        raise ProjectError(f"{path}: file not found")
    if os.path.isdir(path):
        raise ProjectError(f"{path}: is a folder, not a file")
    try:
        with open(path, "rb") as f:
            raw = f.read()
    except OSError as e:
        raise ProjectError(f"{name}: cannot be read ({e.strerror})") from None
    for enc in ("utf-8-sig", "cp1252"):  # PhotoModeler writes ANSI text on Windows
        try:
            text = raw.decode(enc)
            break
        except UnicodeDecodeError:
            continue
    else:  # pragma: no cover - cp1252 decodes nearly anything
        raise ProjectError(f"{name}: not a text file")
    if "\x00" in text:
        raise ProjectError(f"{name}: not a text file (binary data)")
    return normalise_newlines(text)


def normalise_newlines(text: str) -> str:
    """Lines as an editor counts them: PhotoModeler ends its lines with
    ``\\r\\r\\n``, which ``str.splitlines`` would count as two."""
    if "\n" in text:
        return "\n".join(ln.rstrip("\r") for ln in text.split("\n"))
    return text.replace("\r", "\n")


class TextFile:
    """A delimited text file, read as (line number, fields) with typed access
    whose errors name the file, line and column."""

    def __init__(self, path, text: str | None = None, comment: str = "#"):
        self.path = os.fspath(path)
        self.name = os.path.basename(self.path)
        text = read_text(self.path) if text is None else normalise_newlines(text)
        self.lines = [(i + 1, ln) for i, ln in enumerate(text.split("\n"))]
        self.comment = comment
        if not any(ln.strip() for _, ln in self.lines):
            raise ProjectError(f"{self.name}: the file is empty")

    def data_lines(self):
        """Non-blank, non-comment lines."""
        for no, ln in self.lines:
            s = ln.strip()
            if s and not (self.comment and s.startswith(self.comment)):
                yield no, ln

    def split(self, no: int, line: str) -> list:
        try:
            return [f.strip() for f in next(csv.reader([line], skipinitialspace=True))]
        except (csv.Error, StopIteration) as e:
            raise ProjectError(f"{self.name}, line {no}: not a valid comma-separated line ({e})") from None

    # -- typed cells ---------------------------------------------------------
    def where(self, no: int, column) -> str:
        return f"{self.name}, line {no}, column {column}"

    def cell(self, no: int, fields: list, j: int, column: str, required: bool = True) -> str:
        if j >= len(fields) or fields[j] == "":
            if required:
                what = "the line ends before it" if j >= len(fields) else "empty"
                raise ProjectError(f"{self.where(no, _colname(j, column))}: a value is required ({what})")
            return ""
        return fields[j]

    def number(self, no: int, fields: list, j: int, column: str, required: bool = True,
               default: float = math.nan) -> float:
        s = self.cell(no, fields, j, column, required)
        if s == "":
            return default
        try:
            v = float(s)
        except ValueError:
            raise ProjectError(f"{self.where(no, _colname(j, column))}: {s!r} is not a number") from None
        if not math.isfinite(v):
            raise ProjectError(f"{self.where(no, _colname(j, column))}: {s!r} is not a finite number")
        return v

    def integer(self, no: int, fields: list, j: int, column: str) -> int:
        v = self.number(no, fields, j, column)
        if v != int(v):
            raise ProjectError(f"{self.where(no, _colname(j, column))}: {fields[j]!r} is not a whole number")
        return int(v)


def _colname(j: int, column: str) -> str:
    return f"{j + 1} ({column})" if column else str(j + 1)
