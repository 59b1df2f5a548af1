"""Printable sheets of coded targets (SVG or PDF, sizes in millimetres).

Every target is drawn by the geometry of :mod:`solver.sensor.codes` (the
dot, the code ring's dark sectors, the quiet zone kept clear) with its id
printed below it; each page carries a 100 mm scale bar and a line saying how
to print it (at 100 %, no "fit to page"), so that the printed size can be
checked with a ruler.  Targets are laid out in a grid of cells of
``2 * QUIET_RADIUS`` dot radii plus the label, in reading order, as many
pages as needed.

SVG: one file per page (``sheet.svg``, ``sheet-2.svg``, ...), the page size
in mm (``width="210mm"``) and the user unit 1 mm.  PDF: one file, one page
per page, written here without any library (vector paths and the standard
Helvetica font).
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass

from ..project import ProjectError
from ..sensor import codes
from .outputs import Staging, check_output_path

#: page sizes (width, height) in mm
PAGES = {"A4": (210.0, 297.0), "A3": (297.0, 420.0), "LETTER": (215.9, 279.4)}
LABEL_MM = 5.0  # the id's line below each target
HEADER_MM = 14.0  # the print instructions and the scale bar at the top of the page
SCALE_BAR_MM = 100.0
PT_PER_MM = 72.0 / 25.4


@dataclass
class Layout:
    page_mm: tuple
    radius_mm: float  # the dot's radius
    cell_mm: tuple
    pages: list  # per page: [(id, centre x mm, centre y mm from the top)]


def parse_ids(text: str) -> list:
    """'1-60', '1,3,7-9' -> ids; every id must exist."""
    out = []
    for part in str(text).replace(" ", "").split(","):
        if not part:
            continue
        a, _, b = part.partition("-")
        try:
            lo, hi = int(a), int(b) if b else int(a)
        except ValueError:
            raise ProjectError(f"--ids: {part!r} is not an id or a range of ids (e.g. 1-60)") from None
        if lo > hi:
            raise ProjectError(f"--ids: the range {part!r} runs backwards")
        for i in range(lo, hi + 1):
            if not 1 <= i <= codes.MAX_ID:
                raise ProjectError(f"--ids: there is no coded target {i} (ids 1 to {codes.MAX_ID})")
            out.append(i)
    if not out:
        raise ProjectError("--ids: no ids given")
    return out


def page_size(name: str) -> tuple:
    key = str(name).upper()
    if key in PAGES:
        return PAGES[key]
    w, sep, h = key.partition("X")
    try:
        size = (float(w), float(h))
    except ValueError:
        raise ProjectError(f"--page: {name!r} is not A4, A3, letter or WIDTHxHEIGHT in mm") from None
    if not sep or min(size) <= 0:
        raise ProjectError(f"--page: {name!r} is not A4, A3, letter or WIDTHxHEIGHT in mm")
    return size


def layout(ids, diameter_mm: float, page_mm=PAGES["A4"], margin_mm: float = 10.0) -> Layout:
    if not diameter_mm > 0:
        raise ProjectError(f"--diameter-mm must be positive, not {diameter_mm}")
    r = diameter_mm / 2.0
    cell = (2 * codes.QUIET_RADIUS * r, 2 * codes.QUIET_RADIUS * r + LABEL_MM)
    usable = (page_mm[0] - 2 * margin_mm, page_mm[1] - 2 * margin_mm - HEADER_MM)
    cols, rows = int(usable[0] // cell[0]), int(usable[1] // cell[1])
    if cols < 1 or rows < 1:
        raise ProjectError(f"a target of {diameter_mm:g} mm needs a cell of {cell[0]:.0f} x {cell[1]:.0f} mm,"
                           f" more than the page ({page_mm[0]:g} x {page_mm[1]:g} mm less the margins) has")
    # centre the grid on the page
    x0 = (page_mm[0] - cols * cell[0]) / 2 + cell[0] / 2
    y0 = margin_mm + HEADER_MM + (usable[1] - rows * cell[1]) / 2 + codes.QUIET_RADIUS * r
    per_page = cols * rows
    pages = []
    for start in range(0, len(ids), per_page):
        chunk = ids[start:start + per_page]
        pages.append([(i, x0 + (k % cols) * cell[0], y0 + (k // cols) * cell[1]) for k, i in enumerate(chunk)])
    return Layout(tuple(page_mm), r, cell, pages)


def _header(lay: Layout) -> str:
    return (f"Coded targets, {codes.BITS}-bit ring code (solver/sensor/codes.py), dot diameter "
            f"{2 * lay.radius_mm:g} mm. Print at 100 % (no scaling, no fit to page); the bar is "
            f"{SCALE_BAR_MM:g} mm long.")


# -- SVG -------------------------------------------------------------------------------------------
def _svg_target(code_id: int, x: float, y: float, r: float) -> str:
    parts = [f'<circle cx="{x:.4f}" cy="{y:.4f}" r="{r * codes.DOT_RADIUS:.4f}"/>']
    ri, ro = r * codes.RING_INNER, r * codes.RING_OUTER
    for a0, a1 in codes.dark_sectors(code_id):
        big = 1 if a1 - a0 > math.pi else 0

        def p(rad, a):  # counter-clockwise as seen: SVG's y runs down
            return f"{x + rad * math.cos(a):.4f},{y - rad * math.sin(a):.4f}"
        parts.append(f'<path d="M{p(ro, a0)} A{ro:.4f},{ro:.4f} 0 {big} 0 {p(ro, a1)} L{p(ri, a1)} '
                     f'A{ri:.4f},{ri:.4f} 0 {big} 1 {p(ri, a0)} Z"/>')
    parts.append(f'<text x="{x:.4f}" y="{y + r * codes.QUIET_RADIUS + LABEL_MM * 0.7:.4f}" '
                 f'text-anchor="middle" font-size="{LABEL_MM * 0.7:.2f}">{code_id}</text>')
    return "".join(parts)


def svg_page(lay: Layout, page: int) -> str:
    w, h = lay.page_mm
    m = 10.0
    out = [f'<?xml version="1.0" encoding="UTF-8"?>\n'
           f'<svg xmlns="http://www.w3.org/2000/svg" width="{w:g}mm" height="{h:g}mm" viewBox="0 0 {w:g} {h:g}">\n'
           f'<rect width="{w:g}" height="{h:g}" fill="white"/>\n'
           f'<g font-family="Helvetica, Arial, sans-serif" fill="black">\n'
           f'<text x="{m}" y="{m + 3}" font-size="3">{_header(lay)}</text>\n'
           f'<text x="{w - m}" y="{m + 3}" font-size="3" text-anchor="end">page {page + 1} of {len(lay.pages)}</text>\n'
           f'<rect x="{m}" y="{m + 6}" width="{SCALE_BAR_MM:g}" height="1.5"/>\n']
    for t in range(0, int(SCALE_BAR_MM) + 1, 10):
        out.append(f'<rect x="{m + t - 0.15:.2f}" y="{m + 5}" width="0.3" height="3.5"/>\n')
    for code_id, x, y in lay.pages[page]:
        out.append(_svg_target(code_id, x, y, lay.radius_mm) + "\n")
    out.append("</g>\n</svg>\n")
    return "".join(out)


# -- PDF ---------------------------------------------------------------------------------------------
def _arc(cx, cy, rad, a0, a1):
    """Cubic Bezier segments (each <= 90 degrees) of a circular arc from a0 to a1
    (radians, counter-clockwise; y up), without the starting point."""
    n = max(1, int(math.ceil(abs(a1 - a0) / (math.pi / 2) - 1e-9)))
    out = []
    step = (a1 - a0) / n
    k = 4.0 / 3.0 * math.tan(step / 4)
    for i in range(n):
        t0, t1 = a0 + i * step, a0 + (i + 1) * step
        p0 = (cx + rad * math.cos(t0), cy + rad * math.sin(t0))
        p3 = (cx + rad * math.cos(t1), cy + rad * math.sin(t1))
        c1 = (p0[0] - k * rad * math.sin(t0), p0[1] + k * rad * math.cos(t0))
        c2 = (p3[0] + k * rad * math.sin(t1), p3[1] - k * rad * math.cos(t1))
        out.append(f"{c1[0]:.3f} {c1[1]:.3f} {c2[0]:.3f} {c2[1]:.3f} {p3[0]:.3f} {p3[1]:.3f} c")
    return out


def _pdf_text(s: str) -> str:
    return s.replace("\\", "\\\\").replace("(", "\\(").replace(")", "\\)")


def _pdf_page(lay: Layout, page: int) -> str:
    w, h = (v * PT_PER_MM for v in lay.page_mm)
    s = PT_PER_MM
    m = 10.0 * s
    ops = ["0 g"]
    ops.append(f"BT /F1 {3 * s:.2f} Tf {m:.2f} {h - m - 3 * s:.2f} Td ({_pdf_text(_header(lay))}) Tj ET")
    ops.append(f"BT /F1 {3 * s:.2f} Tf {w - m - 22 * s:.2f} {h - m - 3 * s:.2f} Td "
               f"(page {page + 1} of {len(lay.pages)}) Tj ET")
    ops.append(f"{m:.3f} {h - m - 7.5 * s:.3f} {SCALE_BAR_MM * s:.3f} {1.5 * s:.3f} re f")
    for t in range(0, int(SCALE_BAR_MM) + 1, 10):
        ops.append(f"{m + (t - 0.15) * s:.3f} {h - m - 8.5 * s:.3f} {0.3 * s:.3f} {3.5 * s:.3f} re f")
    r = lay.radius_mm * s
    for code_id, x_mm, y_mm in lay.pages[page]:
        cx, cy = x_mm * s, h - y_mm * s
        rd = r * codes.DOT_RADIUS
        ops.append(f"{cx + rd:.3f} {cy:.3f} m " + " ".join(_arc(cx, cy, rd, 0.0, 2 * math.pi)) + " h f")
        ri, ro = r * codes.RING_INNER, r * codes.RING_OUTER
        for a0, a1 in codes.dark_sectors(code_id):
            path = [f"{cx + ro * math.cos(a0):.3f} {cy + ro * math.sin(a0):.3f} m"] + _arc(cx, cy, ro, a0, a1)
            path.append(f"{cx + ri * math.cos(a1):.3f} {cy + ri * math.sin(a1):.3f} l")
            path += _arc(cx, cy, ri, a1, a0)
            ops.append(" ".join(path) + " h f")
        label = str(code_id)
        size = LABEL_MM * 0.7 * s
        tx = cx - 0.28 * size * len(label)  # Helvetica digits are 0.556 em wide
        ty = cy - r * codes.QUIET_RADIUS - LABEL_MM * 0.7 * s
        ops.append(f"BT /F1 {size:.2f} Tf {tx:.3f} {ty:.3f} Td ({label}) Tj ET")
    return "\n".join(ops)


def pdf_document(lay: Layout) -> bytes:
    w, h = (v * PT_PER_MM for v in lay.page_mm)
    objs = []  # object bodies, numbered from 1
    n_pages = len(lay.pages)
    page_ids = [4 + 2 * k for k in range(n_pages)]
    objs.append("<< /Type /Catalog /Pages 2 0 R >>")
    objs.append(f"<< /Type /Pages /Kids [{' '.join(f'{p} 0 R' for p in page_ids)}] /Count {n_pages} >>")
    objs.append("<< /Type /Font /Subtype /Type1 /BaseFont /Helvetica >>")
    for k in range(n_pages):
        content = _pdf_page(lay, k).encode("latin-1")
        objs.append(f"<< /Type /Page /Parent 2 0 R /MediaBox [0 0 {w:.2f} {h:.2f}] "
                    f"/Resources << /Font << /F1 3 0 R >> >> /Contents {page_ids[k] + 1} 0 R >>")
        objs.append(content)
    out = bytearray(b"%PDF-1.4\n")
    offsets = []
    for i, body in enumerate(objs, start=1):
        offsets.append(len(out))
        if isinstance(body, bytes):
            out += f"{i} 0 obj\n<< /Length {len(body)} >>\nstream\n".encode() + body + b"\nendstream\nendobj\n"
        else:
            out += f"{i} 0 obj\n{body}\nendobj\n".encode()
    xref = len(out)
    out += f"xref\n0 {len(objs) + 1}\n0000000000 65535 f \n".encode()
    for o in offsets:
        out += f"{o:010d} 00000 n \n".encode()
    out += f"trailer\n<< /Size {len(objs) + 1} /Root 1 0 R >>\nstartxref\n{xref}\n%%EOF\n".encode()
    return bytes(out)


def write_sheet(path, ids, diameter_mm: float, page: str = "A4", margin_mm: float = 10.0) -> list:
    """Write the sheet (``.svg``: one file per page; ``.pdf``: one file); returns the paths written."""
    path = os.fspath(path)
    lay = layout(list(ids), diameter_mm, page_size(page), margin_mm)
    ext = os.path.splitext(path)[1].lower()
    if ext not in (".svg", ".pdf"):
        raise ProjectError(f"{path}: the sheet is written as .svg or .pdf")
    if ext == ".pdf":
        files = [(path, pdf_document(lay))]
    else:
        stem = path[:-4]
        files = [(path if k == 0 else f"{stem}-{k + 1}.svg", svg_page(lay, k).encode("utf-8"))
                 for k in range(len(lay.pages))]
    for name, _ in files:
        check_output_path(name, what="the sheet")
    with Staging() as st:
        for name, data in files:
            st.write_bytes(name, data)
    return [name for name, _ in files]
