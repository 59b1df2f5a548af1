"""A readable report of a solve: one self-contained HTML file.

``write_report(result, path)`` writes the summary (sigma0, RMS, redundancy,
datum, iterations, time), the warnings, each camera's calibration with
precisions, correlations and distortion plots, the photos with their RMS (a
table and a bar chart), a residual vector plot per photo, the worst
residuals, the flagged marks, the check point differences and the weakest
points.  Plots are SVG drawn here; no script, no external file, print-ready.

Residual signs: a residual is measured minus computed (pixels, x right, y
down on the photo), as in the result.  The distortion plots show the
correction of the camera model (ideal minus measured image position).
"""
from __future__ import annotations

import datetime as _dt
import html
import math
import os

import numpy as np

from ..project import PARAM_NAMES
from ..sensor import camera as cm
from ..geometry import rotation
from .outputs import Staging, staged

#: unit of each parameter in the report
PARAM_UNITS = {"c": "mm", "x0": "mm", "y0": "mm", "k1": "mm⁻²", "k2": "mm⁻⁴", "k3": "mm⁻⁶", "p1": "mm⁻¹",
               "p2": "mm⁻¹", "b1": "", "b2": ""}
#: the critical value of the normalised residuals when the result does not say (solver.adjustment's default)
DEFAULT_CRITICAL_VALUE = 4.0
PARAM_LABELS = {"c": "principal distance c", "x0": "principal point x0", "y0": "principal point y0",
                "k1": "radial k1", "k2": "radial k2", "k3": "radial k3", "p1": "decentring p1",
                "p2": "decentring p2", "b1": "affinity b1", "b2": "shear b2"}

CSS = """
:root { --ink:#1a202c; --mute:#5a6473; --line:#d5dbe3; --head:#eef2f7; --ok:#2f855a; --warn:#b7791f; --bad:#c53030; }
* { box-sizing: border-box; }
body { font: 14px/1.45 system-ui, -apple-system, "Segoe UI", Roboto, sans-serif; color: var(--ink);
       max-width: 1100px; margin: 24px auto; padding: 0 20px; }
h1 { font-size: 24px; margin: 0 0 4px; }
h2 { font-size: 18px; margin: 28px 0 8px; padding-bottom: 4px; border-bottom: 2px solid var(--line); }
h3 { font-size: 15px; margin: 16px 0 6px; }
p.sub { color: var(--mute); margin: 0 0 12px; }
table { border-collapse: collapse; margin: 6px 0 10px; font-variant-numeric: tabular-nums; }
th, td { padding: 3px 8px; border-bottom: 1px solid var(--line); text-align: right; vertical-align: top; }
th { background: var(--head); font-weight: 600; }
th:first-child, td:first-child { text-align: left; }
td.t { text-align: left; }
table.kv td:first-child { color: var(--mute); }
table.kv td { text-align: left; }
.badge { display: inline-block; padding: 1px 8px; border-radius: 10px; color: #fff; font-size: 12px; }
.ok { background: var(--ok); } .warn { background: var(--warn); } .bad { background: var(--bad); }
ul.warnings li { color: var(--warn); }
.note { color: var(--mute); font-size: 12px; }
.grid { display: flex; flex-wrap: wrap; gap: 10px; }
.grid figure { margin: 0; width: 250px; }
figure figcaption { font-size: 12px; color: var(--mute); }
.row { display: flex; flex-wrap: wrap; gap: 24px; align-items: flex-start; }
.row figure { margin: 0; max-width: 440px; }
table.photos { font-size: 12px; }
table.photos td, table.photos th { padding: 2px 5px; white-space: nowrap; }
table.photos td.method { white-space: normal; min-width: 160px; text-align: left; }
section#photos figure { margin: 8px 0; }
svg { font: 11px system-ui, sans-serif; }
svg text { fill: var(--ink); }
.strong { font-weight: 700; }
@media print {
  body { max-width: none; margin: 0; font-size: 11px; }
  h2 { break-after: avoid; }
  section, figure, table { break-inside: avoid; }
  .grid figure { width: 31%; }
  svg { max-width: 100%; height: auto; }
  table.photos { font-size: 8.5px; }
  table.photos td, table.photos th { padding: 1px 3px; }
  table.photos .method { display: none; }
}
"""


# -- formatting --------------------------------------------------------------------------------
def _e(s) -> str:
    return html.escape(str(s), quote=True)


def _ok(v) -> bool:
    return v is not None and np.isfinite(v)


def _g(v, digits=4) -> str:
    """A number with ``digits`` significant digits, '–' when not determined."""
    if not _ok(v):
        return "–"
    v = float(v)
    if v == 0:
        return "0"
    if 1e-3 <= abs(v) < 1e5:
        dec = max(0, digits - 1 - int(math.floor(math.log10(abs(v)))))
        return f"{v:.{dec}f}"
    return f"{v:.{digits - 1}e}"


def _f(v, dec=3) -> str:
    return f"{float(v):.{dec}f}" if _ok(v) else "–"


def _colour(t: float) -> str:
    """Green - yellow - red for t in [0, 1]."""
    stops = [(0.0, (47, 133, 90)), (0.5, (214, 158, 46)), (1.0, (197, 48, 48))]
    t = min(1.0, max(0.0, float(t)))
    for (t0, c0), (t1, c1) in zip(stops, stops[1:]):
        if t <= t1:
            a = (t - t0) / (t1 - t0)
            return "#%02x%02x%02x" % tuple(int(round(x + (y - x) * a)) for x, y in zip(c0, c1))
    return "#c53030"


def _nice_ticks(lo, hi, n=5):
    if not (np.isfinite(lo) and np.isfinite(hi)) or hi <= lo:
        return [lo]
    step = 10 ** math.floor(math.log10((hi - lo) / n))
    for m in (1, 2, 2.5, 5, 10):
        if (hi - lo) / (step * m) <= n:
            step *= m
            break
    start = math.ceil(lo / step) * step
    return [start + k * step for k in range(int((hi - start) / step + 1e-9) + 1)]


def _residual_colour(size: float, typical: float) -> str:
    """Green up to the typical residual, yellow at twice, red from three times."""
    t = size / typical if typical > 0 else 0.0
    return _colour(0.0 if t <= 1 else min(1.0, (t - 1) / 2))


def _tick(v) -> str:
    return f"{v:g}" if abs(v) >= 1e-3 or v == 0 else f"{v:.1e}"


def _svg(w, h, body, label="") -> str:
    return (f'<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" viewBox="0 0 {w} {h}" role="img"'
            f' aria-label="{_e(label)}">{body}</svg>')


# -- derived figures -------------------------------------------------------------------------------
def _mark_arrays(result):
    P = result.project
    m = P.marks
    res = result.residuals_px if result.residuals_px is not None else np.full((len(m), 2), np.nan)
    used = result.used_marks if result.used_marks is not None else np.isfinite(res).all(axis=1)
    size = np.linalg.norm(res, axis=1)
    return m, res, used, size


def _sigma_px(result) -> float:
    s = result.project.marks.sigma_px
    return float(np.median(s)) if len(s) else float("nan")


# -- sections ----------------------------------------------------------------------------------------
def _summary(result) -> str:
    P = result.project
    m, res, used, size = _mark_arrays(result)
    n_used = int(np.sum(used & np.isfinite(size)))
    status = ("ok", "converged") if result.converged else ("bad", "not converged")
    if result.stage != "adjustment":
        status = ("warn", result.stage)
    s0 = result.sigma0
    spx = _sigma_px(result)
    t = result.timing or {}
    times = ", ".join(f"{k} {_g(v, 3)} s" for k, v in t.items() if _ok(v) and k != "total")
    rows = [
        ("status", f'<span class="badge {status[0]}">{_e(status[1])}</span> {_e(result.message)}'),
        ("σ0 (a-posteriori, relative to the marks' σ)", f'<span id="sigma0" class="strong">{_g(s0, 4)}</span>'
         + (f" &nbsp;(≈ {_g(s0 * spx, 3)} px for marks of σ {_g(spx, 3)} px)" if _ok(s0) and _ok(spx) else "")),
        ("RMS of the residuals", f'<span id="rms">{_g(result.rms_px, 4)}</span> px'),
        ("redundancy", f'<span id="redundancy">{int(result.redundancy)}</span>'),
        ("datum", _e(result.datum or "–")),
        ("iterations", f'<span id="iterations">{int(result.iterations)}</span>'),
        ("time", f'<span id="time">{_g(t.get("total"), 3)}</span> s' + (f" ({_e(times)})" if times else "")),
        ("photos oriented", f"{int(np.sum(result.photo_ok))} of {P.n_photos}"),
        ("points solved", f"{int(np.sum(result.point_ok))} of {P.n_points}"),
        ("marks used", f"{n_used} of {len(m)}"),
        ("flagged marks", f'<span id="n-flagged">{len(result.flagged)}</span>'),
        ("control / check points", f"{len(P.control)} / {len(P.checkpoints)}"),
    ]
    body = "".join(f"<tr><td>{k}</td><td>{v}</td></tr>" for k, v in rows)
    return f'<section id="summary"><h2>Summary</h2><table class="kv">{body}</table></section>'


def _warnings(result) -> str:
    items = [_e(w) for w in result.warnings]
    items += [f"photo {_e(k)} not oriented: {_e(v)}" for k, v in result.unoriented.items()]
    items += [f"point {_e(k)} not positioned: {_e(v)}" for k, v in result.unpositioned.items()]
    if result.screened:
        items.append(f"{len(result.screened)} marks were set aside while approximating")
    body = "".join(f"<li>{w}</li>" for w in items) if items else "<li class='note'>none</li>"
    return f'<section id="warnings"><h2>Warnings</h2><ul class="warnings">{body}</ul></section>'


def _distortion_plot(cam, p) -> str:
    """Radial and decentring correction (px) against the radius (mm)."""
    W, H = cam.sensor_mm
    rmax = 0.5 * math.hypot(W, H)
    r = np.linspace(0, rmax, 121)
    r2 = r * r
    radial = r * r2 * (p[3] + r2 * (p[4] + r2 * p[5])) / cam.pixel_mm
    decent = 3 * math.hypot(p[6], p[7]) * r2 / cam.pixel_mm  # the largest over the direction
    lo = min(0.0, float(radial.min()), 0.0)
    hi = max(float(radial.max()), float(decent.max()), 1e-9)
    if hi - lo < 1e-9:
        hi = lo + 1
    lo, hi = lo - 0.04 * (hi - lo) * (lo < 0), hi + 0.06 * (hi - lo)
    w, h, L, R_, T, B = 420, 240, 52, 12, 14, 36
    X = lambda v: L + (w - L - R_) * v / rmax  # noqa: E731
    Y = lambda v: T + (h - T - B) * (hi - v) / (hi - lo)  # noqa: E731
    g = []
    for tv in _nice_ticks(lo, hi, 5):
        g.append(f'<line x1="{L}" x2="{w - R_}" y1="{Y(tv):.1f}" y2="{Y(tv):.1f}" stroke="#e2e8f0"/>'
                 f'<text x="{L - 4}" y="{Y(tv) + 4:.1f}" text-anchor="end">{_tick(tv)}</text>')
    for tv in _nice_ticks(0, rmax, 6):
        g.append(f'<line x1="{X(tv):.1f}" x2="{X(tv):.1f}" y1="{T}" y2="{h - B}" stroke="#e2e8f0"/>'
                 f'<text x="{X(tv):.1f}" y="{h - B + 14}" text-anchor="middle">{_tick(tv)}</text>')
    for edge, name in ((H / 2, "top"), (W / 2, "side")):
        g.append(f'<line x1="{X(edge):.1f}" x2="{X(edge):.1f}" y1="{T}" y2="{h - B}" stroke="#a0aec0"'
                 f' stroke-dasharray="3 3"/><text x="{X(edge) + 3:.1f}" y="{T + 10}" fill="#5a6473">{name}</text>')
    g.append(f'<line x1="{L}" x2="{w - R_}" y1="{Y(0):.1f}" y2="{Y(0):.1f}" stroke="#4a5568"/>')
    for vals, col, dash in ((radial, "#2b6cb0", ""), (decent, "#c05621", ' stroke-dasharray="6 3"')):
        pts = " ".join(f"{X(a):.1f},{Y(b):.1f}" for a, b in zip(r, vals))
        g.append(f'<polyline points="{pts}" fill="none" stroke="{col}" stroke-width="2"{dash}/>')
    g.append(f'<text x="{(L + w - R_) / 2}" y="{h - 4}" text-anchor="middle">radius from the principal point (mm)'
             '</text>')
    g.append(f'<text transform="translate(12 {(T + h - B) / 2}) rotate(-90)" text-anchor="middle">correction (px)'
             '</text>')
    g.append(f'<rect x="{L + 8}" y="{T + 4}" width="12" height="3" fill="#2b6cb0"/><text x="{L + 24}" y="{T + 9}">'
             f'radial</text><rect x="{L + 8}" y="{T + 18}" width="12" height="3" fill="#c05621"/>'
             f'<text x="{L + 24}" y="{T + 23}">decentring (largest)</text>')
    return _svg(w, h, "".join(g), "distortion against radius")


def _field_grid(cam, p):
    W, H = cam.sensor_mm
    nx, ny = 13, max(2, int(round(13 * H / W)))
    xs = (np.arange(nx) + 0.5) / nx * W - W / 2
    ys = (np.arange(ny) + 0.5) / ny * H - H / 2
    xx, yy = np.meshgrid(xs, ys)
    dx, dy = cm.correction(xx - p[1], yy - p[2], p)
    return nx, xx, yy, dx, dy


def largest_grid(cam, p) -> float:
    """The longest arrow of the vector field, in pixels."""
    _, _, _, dx, dy = _field_grid(cam, p)
    return float(np.max(np.hypot(dx, dy))) / cam.pixel_mm


def _distortion_field(cam, p) -> str:
    """The correction over the image as a vector field (exaggerated)."""
    W, H = cam.sensor_mm
    w = 300
    h = int(round(w * H / W))
    nx, xx, yy, dx, dy = _field_grid(cam, p)
    mag = np.hypot(dx, dy)
    big = float(mag.max()) if mag.size else 0.0
    scale = (0.8 * W / nx) / big if big > 0 else 0.0  # the longest arrow fills 80 % of a cell
    sx = w / W
    g = [f'<rect x="0.5" y="0.5" width="{w - 1}" height="{h - 1}" fill="#fff" stroke="#4a5568"/>']
    ppx, ppy = (p[1] + W / 2) * sx, (H / 2 - p[2]) * sx
    g.append(f'<path d="M{ppx - 5:.1f},{ppy:.1f}h10M{ppx:.1f},{ppy - 5:.1f}v10" stroke="#c53030"/>')
    for x, y, u, v, mg in zip(xx.ravel(), yy.ravel(), dx.ravel(), dy.ravel(), mag.ravel()):
        x0, y0 = (x + W / 2) * sx, (H / 2 - y) * sx
        x1, y1 = x0 + u * scale * sx, y0 - v * scale * sx
        col = _colour(mg / big if big > 0 else 0)
        g.append(f'<line x1="{x0:.1f}" y1="{y0:.1f}" x2="{x1:.1f}" y2="{y1:.1f}" stroke="{col}" stroke-width="1.6"/>'
                 f'<circle cx="{x0:.1f}" cy="{y0:.1f}" r="1.2" fill="#4a5568"/>')
    return _svg(w, h, "".join(g), "distortion vector field")


def _camera(result, k) -> str:
    P = result.project
    cam = P.cameras[k]
    p = np.asarray(result.camera_params[k], float)
    std = result.camera_std[k] if result.camera_std is not None else np.full(len(PARAM_NAMES), np.nan)
    est = set(cam.estimate)
    rows = []
    for i, n in enumerate(PARAM_NAMES):
        s = std[i] if n in est else np.nan
        t = abs(p[i] / s) if _ok(s) and s > 0 else np.nan
        rows.append(f"<tr><td>{PARAM_LABELS[n]}</td><td>{_g(p[i], 6)}</td><td>{_g(s, 3)}</td>"
                    f"<td class='t'>{PARAM_UNITS[n]}</td><td>{'estimated' if n in est else 'fixed'}</td>"
                    f"<td>{_g(t, 3) if n in est else ''}</td></tr>")
    photos = [i for i, ph in enumerate(P.photos) if ph.camera == k]
    f_px = p[0] / cam.pixel_mm
    pp_px = cm.image_to_pixel(p[1:3], cam)
    W, H = cam.sensor_mm
    hfov = 2 * math.degrees(math.atan(W / 2 / p[0])) if p[0] > 0 else float("nan")
    vfov = 2 * math.degrees(math.atan(H / 2 / p[0])) if p[0] > 0 else float("nan")
    corners = np.array([[W / 2, H / 2], [-W / 2, H / 2], [W / 2, -H / 2], [-W / 2, -H / 2]])
    dx, dy = cm.correction(corners[:, 0] - p[1], corners[:, 1] - p[2], p)
    largest = float(np.max(np.hypot(dx, dy))) / cam.pixel_mm
    # DBAT's "largest distortion": the radial part alone, as |dx| + |dy|, at the worst corner
    radial = p.copy()
    radial[6:] = 0.0
    rdx, rdy = cm.correction(corners[:, 0] - p[1], corners[:, 1] - p[2], radial)
    largest_dbat = float(np.max(np.abs(rdx) + np.abs(rdy))) / cam.pixel_mm
    half_diag_px = 0.5 * math.hypot(cam.width_px, cam.height_px)
    pp_mm = pp_px * cam.pixel_mm
    facts = (f"{cam.width_px} × {cam.height_px} px, pixel {_g(cam.pixel_mm, 5)} mm, sensor {_g(W, 4)} × {_g(H, 4)}"
             f" mm; {len(photos)} photos. Focal length {_g(f_px, 6)} px, principal point ({_f(pp_px[0], 2)},"
             f" {_f(pp_px[1], 2)}) px = ({_f(pp_mm[0], 4)}, {_f(pp_mm[1], 4)}) mm from the top-left corner (y down,"
             f" as PhotoModeler and DBAT give it); angle of view {_f(hfov, 1)}° × {_f(vfov, 1)}°."
             f" Largest correction {_g(largest, 3)} px in the corners"
             f" ({_f(100 * largest / half_diag_px, 1)} % of the half-diagonal; DBAT's “largest distortion”,"
             f" |dx| + |dy| of the radial part, is {_g(largest_dbat, 4)} px).")
    table = ("<table><tr><th>parameter</th><th>value</th><th>σ</th><th>unit</th><th></th><th>|value|/σ</th></tr>"
             + "".join(rows) + "</table>")
    corr = ""
    if k in result.camera_corr:
        names, mat = result.camera_corr[k]
        mat = np.asarray(mat, float)
        head = "".join(f"<th>{_e(n)}</th>" for n in names)
        body = []
        for a, na in enumerate(names):
            cells = []
            for b in range(len(names)):
                v = mat[a, b]
                if b > a or not _ok(v):
                    cells.append("<td></td>")
                    continue
                shade = int(255 - 140 * min(1.0, abs(v))) if a != b else 255
                cls = " class='strong'" if abs(v) >= 0.9 and a != b else ""
                cells.append(f"<td{cls} style='background:rgb(255,{shade},{shade})'>{v:+.2f}</td>" if a != b
                             else "<td>1</td>")
            body.append(f"<tr><th>{_e(na)}</th>{''.join(cells)}</tr>")
        high = [(names[b], names[a], mat[a, b]) for a in range(len(names)) for b in range(a)
                if _ok(mat[a, b]) and abs(mat[a, b]) >= 0.9]
        note = ("Correlations of 0.9 or more: " + ", ".join(f"{x}–{y} {v:+.3f}" for x, y, v in high) + "."
                if high else "No correlation reaches 0.9.")
        corr = (f"<h3>Correlations of the estimated parameters</h3><table class='corr'><tr><th></th>{head}</tr>"
                f"{''.join(body)}</table><p class='note'>{_e(note)}</p>")
    plots = (f"<div class='row'><figure>{_distortion_plot(cam, p)}<figcaption>Correction against the radius: radial"
             " (signed, positive outward) and decentring (its largest value over the direction). Dashed lines: the"
             " top/bottom and side edges of the image.</figcaption></figure>"
             f"<figure>{_distortion_field(cam, p)}<figcaption>The correction over the image (ideal minus measured,"
             f" arrows exaggerated, the longest = {_g(largest_grid(cam, p), 3)} px); red cross: principal point."
             "</figcaption></figure></div>")
    return (f"<section class='camera' id='camera-{_e(cam.id)}'><h2>Camera {_e(cam.id)}</h2><p class='sub'>{facts}</p>"
            f"{table}{corr}<h3>Distortion</h3>{plots}</section>")


def _photos(result) -> str:
    P = result.project
    m, res, used, size = _mark_arrays(result)
    rms = result.photo_rms_px()
    rows = []
    ok = used & np.isfinite(size)
    has_std = result.X0_std is not None and bool(np.isfinite(result.X0_std[result.photo_ok]).any())
    ncol = 15 if has_std else 12
    for i, ph in enumerate(P.photos):
        sel = (m.photo == i) & ok
        n = int(sel.sum())
        mx = float(size[sel].max()) if n else float("nan")
        if result.photo_ok[i]:
            X0 = result.X0[i]
            s = result.X0_std[i] if result.X0_std is not None else np.full(3, np.nan)
            a = rotation.angles(result.R[i])
            star = "*" if a["order"].startswith("phi") else ""
            ang = "".join(f"<td>{_f(a[k], 3)}{star if j < 2 else ''}</td>" for j, k in enumerate(a["order"].split("-")))
            pos = "".join(f"<td>{_g(v, 6)}</td>" for v in X0)
            spos = "".join(f"<td>{_g(v, 2)}</td>" for v in s) if has_std else ""
            rows.append(f"<tr><td>{_e(ph.id)}</td><td class='t'>{_e(os.path.basename(ph.path))}</td><td>{n}</td>"
                        f"<td>{_f(rms[i], 3)}</td><td>{_f(mx, 3)}</td>{pos}{spos}"
                        f"{ang}<td class='method'>{_e(result.method[i] if i < len(result.method) else '')}"
                        "</td></tr>")
        else:
            why = result.unoriented.get(ph.id, "not oriented")
            rows.append(f"<tr><td>{_e(ph.id)}</td><td class='t'>{_e(os.path.basename(ph.path))}</td><td>{n}</td>"
                        f"<td colspan='{ncol - 3}' class='t'>{_e(why)}</td></tr>")
    order_note = "ω, φ, κ (or φ, ω, κ, marked *, when φ is near ±90°)"
    head = ("<tr><th>photo</th><th>file</th><th>marks</th><th>RMS px</th><th>max px</th><th>X0</th><th>Y0</th>"
            "<th>Z0</th>" + ("<th>σX0</th><th>σY0</th><th>σZ0</th>" if has_std else "")
            + "<th>ω / φ*</th><th>φ / ω*</th><th>κ</th><th class='method'>method</th></tr>")
    table = ("<table class='photos'>" + head + "".join(rows)
             + f"</table><p class='note'>Angles in degrees, {order_note}; RMS and largest residual of the marks used"
             " by the adjustment.</p>")
    # bar chart
    vals = [(ph.id, rms[i]) for i, ph in enumerate(P.photos) if _ok(rms[i])]
    chart = ""
    if vals:
        top = max(v for _, v in vals)
        overall = result.rms_px
        bh, L, w = 16, 70, 520
        h = 20 + bh * len(vals) + 24
        X = lambda v: L + (w - L - 50) * v / (top * 1.05 if top > 0 else 1)  # noqa: E731
        g = []
        for tv in _nice_ticks(0, top * 1.05, 5):
            g.append(f'<line x1="{X(tv):.1f}" x2="{X(tv):.1f}" y1="14" y2="{h - 22}" stroke="#e2e8f0"/>'
                     f'<text x="{X(tv):.1f}" y="{h - 8}" text-anchor="middle">{_tick(tv)}</text>')
        for k, (pid, v) in enumerate(vals):
            y = 16 + k * bh
            col = _colour((v / overall - 1) / 1.5 if _ok(overall) and overall > 0 else 0)
            g.append(f'<text x="{L - 6}" y="{y + bh - 4}" text-anchor="end">{_e(pid)}</text>'
                     f'<rect x="{L}" y="{y + 2}" width="{max(0.5, X(v) - L):.1f}" height="{bh - 4}" fill="{col}"/>'
                     f'<text x="{X(v) + 4:.1f}" y="{y + bh - 4}">{v:.3f}</text>')
        if _ok(overall):
            g.append(f'<line x1="{X(overall):.1f}" x2="{X(overall):.1f}" y1="10" y2="{h - 22}" stroke="#2d3748"'
                     f' stroke-dasharray="4 3"/><text x="{X(overall) + 3:.1f}" y="10">all {overall:.3f}</text>')
        chart = (f"<figure>{_svg(w, h, ''.join(g), 'RMS per photo')}<figcaption>RMS of the residuals per photo (px);"
                 " dashed: all photos.</figcaption></figure>")
    return f"<section id='photos'><h2>Photos</h2>{table}{chart}</section>"


def _residual_plots(result) -> str:
    P = result.project
    m, res, used, size = _mark_arrays(result)
    ok = used & np.isfinite(size)
    if not ok.any():
        return "<section id='residuals'><h2>Residuals per photo</h2><p class='note'>No residuals.</p></section>"
    ref = float(np.percentile(size[ok], 99)) or 1.0
    rms = result.rms_px if _ok(result.rms_px) and result.rms_px > 0 else float(np.sqrt(np.mean(size[ok] ** 2) / 2))
    typical = rms * math.sqrt(2)  # the RMS length of a residual vector
    flagged = {int(f["mark"]) for f in result.flagged if "mark" in f}
    figs = []
    for i, ph in enumerate(P.photos):
        if not result.photo_ok[i]:
            continue
        cam = P.cameras[ph.camera]
        w = 248
        h = int(round(w * cam.height_px / cam.width_px))
        s = w / cam.width_px
        exag = 0.07 * cam.width_px / ref  # the 99th percentile residual = 7 % of the width
        sel = np.flatnonzero(m.photo == i)
        g = [f'<rect x="0.5" y="0.5" width="{w - 1}" height="{h - 1}" fill="#fff" stroke="#4a5568"/>']
        for t in sel:
            x, y = m.xy_px[t] * s
            if not ok[t]:
                g.append(f'<path d="M{x - 2:.1f},{y - 2:.1f}l4,4M{x - 2:.1f},{y + 2:.1f}l4,-4" stroke="#a0aec0"/>')
                continue
            vx, vy = res[t] * exag * s
            col = _residual_colour(size[t], typical)
            g.append(f'<line x1="{x:.1f}" y1="{y:.1f}" x2="{x + vx:.1f}" y2="{y + vy:.1f}" stroke="{col}"'
                     f' stroke-width="1.4"/>')
            g.append(f'<circle cx="{x:.1f}" cy="{y:.1f}" r="1.1" fill="#2d3748"/>')
            if t in flagged:
                g.append(f'<circle cx="{x:.1f}" cy="{y:.1f}" r="5" fill="none" stroke="#c53030" stroke-width="1.2"/>')
        figs.append(f"<figure>{_svg(w, h, ''.join(g), f'residuals of photo {ph.id}')}<figcaption>photo"
                    f" {_e(ph.id)} {_e(os.path.basename(ph.path))}</figcaption></figure>")
    legend = "".join(f'<rect x="{8 + 46 * k}" y="4" width="40" height="8" fill="{_residual_colour(v, 1.0)}"/>'
                     f'<text x="{28 + 46 * k}" y="24" text-anchor="middle">≤ {_g(v * typical, 2)}</text>'
                     for k, v in enumerate((1.0, 1.5, 2.0, 2.5, 3.0)))
    legend = _svg(260, 30, legend + '<text x="238" y="12">px</text>', "colour scale of the residuals (px)")
    return (f"<section id='residuals'><h2>Residuals per photo</h2><p class='sub'>Each mark (dot) with its residual"
            f" (measured minus computed), exaggerated: a residual of {_g(ref, 3)} px (the 99th percentile) is drawn"
            f" as 7 % of the image width; colour by length: green up to"
            f" the RMS length {_g(typical, 3)} px, red from three times it; red rings: flagged marks; grey crosses:"
            " marks not used.</p>"
            f"{legend}<div class='grid'>{''.join(figs)}</div></section>")


def _worst(result, n=20) -> str:
    P = result.project
    m, res, used, size = _mark_arrays(result)
    ok = np.flatnonzero(used & np.isfinite(size))
    top = ok[np.argsort(-size[ok])][:n]
    rows = "".join(f"<tr><td>{_e(P.photos[m.photo[t]].id)}</td><td class='t'>{_e(P.point_ids[m.point[t]])}</td>"
                   f"<td>{res[t, 0]:+.3f}</td><td>{res[t, 1]:+.3f}</td><td class='strong'>{size[t]:.3f}</td>"
                   f"<td>{size[t] / m.sigma_px[t]:.1f}</td></tr>" for t in top)
    return (f"<section id='worst'><h2>Largest residuals</h2><table><tr><th>photo</th><th>point</th><th>vx px</th>"
            f"<th>vy px</th><th>|v| px</th><th>|v|/σ</th></tr>{rows}</table></section>")


def _critical_value(result) -> float:
    """The critical value the blunder detection used (the result's, else the adjustment's default)."""
    v = getattr(result, "critical_value", None)
    if v is None:
        v = getattr(getattr(result, "options", None), "critical_value", None)
    return float(v) if v is not None else DEFAULT_CRITICAL_VALUE


def _flagged(result) -> str:
    """The flagged marks with residuals against the solution this report shows (the same
    residuals as the plots and the largest-residuals table), w explained, and each
    flag's w set against the critical value in force."""
    crit = _critical_value(result)
    m, res, used, size = _mark_arrays(result)
    if not result.flagged:
        body = f"<p class='note'>No mark is flagged (critical value k = {_g(crit, 3)}).</p>"
    else:
        skip = ("photo", "point", "residual_px", "mark", "w")
        keys = []
        for f in result.flagged:
            for k in f:
                if k not in keys and k not in skip:
                    keys.append(k)
        head = "".join(f"<th>{_e(k)}</th>" for k in keys)
        rows, below = [], 0
        for f in result.flagged:
            t = f.get("mark")
            own = np.asarray(f.get("residual_px", (np.nan, np.nan)), float).reshape(-1)[:2]
            v = res[t] if t is not None and 0 <= t < len(m) and np.all(np.isfinite(res[t])) else np.full(2, np.nan)
            in_solution = bool(t is not None and 0 <= t < len(m) and used[t])
            w = f.get("w")
            if isinstance(w, (int, float)) and _ok(w) and w < crit:
                below += 1
            verdict = ("–" if not isinstance(w, (int, float)) or not _ok(w) else
                       (f"above k" if w >= crit else "below k"))
            extra = "".join(f"<td>{_g(f[k], 3) if isinstance(f.get(k), (int, float)) else _e(f.get(k, ''))}</td>"
                            for k in keys)
            rows.append(f"<tr><td>{_e(f.get('photo', ''))}</td><td>{_e(f.get('point', ''))}</td>"
                        f"<td>{_f(v[0], 3)}</td><td>{_f(v[1], 3)}</td><td>{_f(float(np.hypot(*v)), 3)}</td>"
                        f"<td>{'yes' if in_solution else 'no'}</td>"
                        f"<td>{_f(float(np.hypot(*own)) if own.size == 2 else np.nan, 3)}</td>"
                        f"<td class='strong'>{_g(w, 3) if isinstance(w, (int, float)) else '–'}</td>"
                        f"<td class='t'>{verdict}</td>{extra}</tr>")
        note = (f"<p class='note'>vx, vy, |v|: the residual of the mark (measured minus computed, px) against the"
                f" solution this report shows, as in the plots and the largest residuals; “used”: whether the mark"
                f" takes part in that solution. “|v| clean”: its residual against the solution without the flagged"
                f" marks (the size of the blunder). w: the normalised residual of the mark’s worse coordinate, the"
                f" residual divided by its standard deviation σ0·σ·√r (σ the mark’s a-priori precision, r its"
                f" redundancy number, σ0 estimated robustly): Baarda’s w-test statistic, or Pope’s τ. A mark is"
                f" flagged when w exceeds the critical value k = {_g(crit, 3)}"
                + (f"; {below} flag(s) have w below k: they were found by the robust passes and kept flagged by the"
                   " final check of their predicted residual" if below else "") + ".</p>")
        body = (f"<table><tr><th>photo</th><th>point</th><th>vx px</th><th>vy px</th><th>|v| px</th><th>used</th>"
                f"<th>|v| clean px</th><th>w</th><th>w vs k</th>{head}</tr>{''.join(rows)}</table>{note}")
    return (f"<section id='flagged'><h2>Flagged marks</h2><p class='sub'>{len(result.flagged)} marks flagged;"
            f" critical value k = <span id='critical-value'>{_g(crit, 3)}</span>.</p>{body}</section>")


def _checkpoints(result) -> str:
    P = result.project
    q = P.checkpoints
    if not len(q):
        return ("<section id='checkpoints'><h2>Check points</h2><p class='note'>The project has no check points."
                "</p></section>")
    rows, d_all = [], []
    for k in range(len(q)):
        j = q.point[k]
        if not result.point_ok[j]:
            rows.append(f"<tr><td>{_e(P.point_ids[j])}</td><td colspan='4' class='t'>not solved</td></tr>")
            continue
        d = result.xyz[j] - q.xyz[k]
        d_all.append(d)
        rows.append(f"<tr><td>{_e(P.point_ids[j])}</td>" + "".join(f"<td>{_g(v, 3)}</td>" for v in d)
                    + f"<td class='strong'>{_g(np.linalg.norm(d), 3)}</td></tr>")
    if d_all:
        r = np.sqrt(np.mean(np.square(d_all), axis=0))
        rows.append("<tr><th>RMS</th>" + "".join(f"<th>{_g(v, 3)}</th>" for v in r)
                    + f"<th>{_g(np.linalg.norm(r), 3)}</th></tr>")
    return (f"<section id='checkpoints'><h2>Check points</h2><p class='sub'>Solved minus known (object units)."
            f"</p><table><tr><th>point</th><th>dX</th><th>dY</th><th>dZ</th><th>|d|</th></tr>{''.join(rows)}"
            "</table></section>")


def _points(result, n=10) -> str:
    P = result.project
    ok = np.flatnonzero(result.point_ok)
    if result.xyz_std is None or not len(ok):
        return f"<section id='points'><h2>Points</h2><p>{len(ok)} points solved; no precisions.</p></section>"
    s = result.xyz_std[ok]
    good = np.isfinite(s).all(axis=1)
    ok, s = ok[good], s[good]
    if not len(ok):
        return f"<section id='points'><h2>Points</h2><p>No point precisions.</p></section>"
    vec = np.linalg.norm(s, axis=1)
    rms = np.sqrt(np.mean(s ** 2, axis=0))
    rays = result.point_rays()
    worst = ok[np.argsort(-vec)][:n]
    rows = "".join(f"<tr><td>{_e(P.point_ids[j])}</td>" + "".join(f"<td>{_g(v, 6)}</td>" for v in result.xyz[j])
                   + "".join(f"<td>{_g(v, 2)}</td>" for v in result.xyz_std[j])
                   + f"<td>{int(rays[j])}</td></tr>" for j in worst)
    return (f"<section id='points'><h2>Points</h2><p class='sub'>{len(ok)} points with precisions: RMS σ"
            f" X {_g(rms[0], 3)}, Y {_g(rms[1], 3)}, Z {_g(rms[2], 3)} (object units); largest σ vector"
            f" {_g(vec.max(), 3)} at point {_e(P.point_ids[ok[np.argmax(vec)]])}. The {len(worst)} least precise:</p>"
            f"<table><tr><th>point</th><th>X</th><th>Y</th><th>Z</th><th>σX</th><th>σY</th><th>σZ</th><th>rays</th>"
            f"</tr>{rows}</table><p class='note'>All points with their precisions: export the points CSV.</p>"
            "</section>")


# -- the report ----------------------------------------------------------------------------------------
def render_report(result, title: str | None = None) -> str:
    """The report as one HTML string."""
    P = result.project
    name = title or (os.path.basename(os.path.normpath(P.root)) if P.root else "project")
    date = _dt.datetime.now().strftime("%Y-%m-%d %H:%M")
    parts = [_summary(result), _warnings(result)]
    parts += [_camera(result, k) for k in range(len(P.cameras))]
    parts += [_photos(result), _residual_plots(result), _worst(result), _flagged(result), _checkpoints(result),
              _points(result)]
    return ("<!DOCTYPE html>\n<html lang='en'><head><meta charset='utf-8'>"
            f"<title>Photogrammetry report: {_e(name)}</title><style>{CSS}</style></head><body>"
            f"<h1>Photogrammetry report: {_e(name)}</h1><p class='sub'>{_e(result.stage)} of {P.n_photos} photos,"
            f" {P.n_points} points, {len(P.marks)} marks; written {date} by Close-Range Photogrammetry.</p>"
            + "".join(parts) + "</body></html>\n")


def write_report(result, path, staging: Staging | None = None) -> None:
    """Write the HTML report of a solve to ``path`` (atomically, or into ``staging``)."""
    text = render_report(result)
    with staged(staging) as st:
        st.write_text(path, text)
