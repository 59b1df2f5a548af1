"""The HTML report: structure, well-formed SVG, and the numbers of the result."""
import html.parser
import re
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from solver.sensor import camera as cm
from solver import simulate
from solver.io.report import render_report, write_report
from solver.project import PARAM_NAMES
from solver.result import empty_result


def rich_result():
    """A ring network with truth as the 'solution', every diagnostic filled in."""
    P, truth = simulate.ring_network(n_photos=8, n_points=40, sigma_px=0.3, rng=3)
    # a check point and a photo that could not be oriented
    from solver.project import Checkpoints
    P.checkpoints = Checkpoints(np.array([5]), truth["xyz"][[5]] + [0.001, -0.002, 0.0005])
    r = empty_result(P)
    r.stage, r.converged, r.iterations, r.message = "adjustment", True, 5, "converged after 5 iterations"
    r.datum = "inner constraints (free network)"
    r.R, r.X0, r.xyz = truth["R"].copy(), truth["X0"].copy(), truth["xyz"].copy()
    r.photo_ok[:] = True
    r.photo_ok[7] = False
    r.unoriented = {P.photos[7].id: "too few marks of positioned points (3)"}
    r.point_ok[:] = True
    r.camera_params = np.array([c.params for c in P.cameras])
    m = P.marks
    comp = np.full((len(m), 2), np.nan)
    for i in range(P.n_photos):
        sel = m.photo == i
        if r.photo_ok[i]:
            comp[sel] = cm.project_to_pixel(P.cameras[0], r.R[i], r.X0[i], r.xyz[m.point[sel]])
    r.residuals_px = m.xy_px - comp
    r.used_marks = np.isfinite(r.residuals_px).all(axis=1)
    r.used_marks[3] = False
    r.residuals_px[3] = np.nan
    ok = r.used_marks
    r.rms_px = float(np.sqrt(np.nanmean(r.residuals_px[ok] ** 2)))
    r.sigma0 = r.rms_px / 0.5
    r.redundancy = 2 * int(ok.sum()) - 6 * 7 - 3 * 40 - 7
    r.camera_std = np.full((1, 10), np.nan)
    est = P.cameras[0].estimated_mask()
    r.camera_std[0, est] = np.abs(r.camera_params[0, est]) * 0.01 + 1e-6
    names = [n for n, e in zip(PARAM_NAMES, est) if e]
    C = np.eye(len(names))
    C[3, 4] = C[4, 3] = -0.97
    r.camera_corr = {0: (names, C)}
    r.X0_std = np.full((8, 3), 2e-4)
    r.xyz_std = np.abs(np.random.default_rng(0).normal(1e-4, 3e-5, (40, 3)))
    big = int(np.nanargmax(np.linalg.norm(r.residuals_px, axis=1)))
    r.flagged = [{"photo": P.photos[m.photo[big]].id, "point": P.point_ids[m.point[big]],
                  "residual_px": r.residuals_px[big], "mark": big, "w": 4.2}]
    r.warnings = ["k3 is weakly determined (correlation -0.97 with k2)", "a <warning> & its escapes"]
    r.timing = {"approximation": 0.12, "adjustment": 0.34, "total": 0.46}
    return r


class _Balance(html.parser.HTMLParser):
    VOID = {"meta", "br", "img", "input", "hr", "link", "col"}

    def __init__(self):
        super().__init__()
        self.stack, self.errors, self.ids = [], [], {}
        self._cur = None

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if "id" in a:
            self.ids[a["id"]] = ""
            self._cur = a["id"]
        if tag not in self.VOID and not tag in ("rect", "line", "circle", "path", "polyline"):
            self.stack.append(tag)

    def handle_startendtag(self, tag, attrs):
        pass

    def handle_endtag(self, tag):
        if tag in ("rect", "line", "circle", "path", "polyline"):
            return
        if not self.stack or self.stack[-1] != tag:
            self.errors.append(f"</{tag}> closes <{self.stack[-1] if self.stack else None}>")
        else:
            self.stack.pop()

    def handle_data(self, data):
        if self._cur is not None:
            self.ids[self._cur] += data
            self._cur = None


def test_structure_and_numbers(tmp_path):
    r = rich_result()
    path = tmp_path / "report.html"
    write_report(r, path)
    text = path.read_text(encoding="utf-8")
    # self-contained: no script, no external reference
    assert "<script" not in text and "http://" not in text.replace('xmlns="http://www.w3.org/2000/svg"', "")
    assert "https://" not in text and "src=" not in text
    # balanced tags
    b = _Balance()
    b.feed(text)
    assert not b.errors and b.stack == [], (b.errors[:3], b.stack[:5])
    # every section
    for sec in ("summary", "warnings", "camera-1", "photos", "residuals", "worst", "flagged", "checkpoints", "points"):
        assert f"id='{sec}'" in text or f'id="{sec}"' in text, sec
    # every SVG is well-formed XML
    svgs = re.findall(r"<svg .*?</svg>", text, flags=re.S)
    for s in svgs:
        ET.fromstring(s)
    # one residual plot per oriented photo, a distortion plot and field, the bar chart
    labels = [ET.fromstring(s).get("aria-label") for s in svgs]
    assert sum(lab.startswith("residuals of photo") for lab in labels) == int(r.photo_ok.sum()) == 7
    assert {"distortion against radius", "distortion vector field", "RMS per photo"} <= set(labels)
    # the numbers of the summary are the result's
    assert b.ids["sigma0"] == f"{r.sigma0:.4f}" or float(b.ids["sigma0"]) == pytest.approx(r.sigma0, rel=1e-3)
    assert float(b.ids["rms"]) == pytest.approx(r.rms_px, rel=1e-3)
    assert int(b.ids["redundancy"]) == r.redundancy
    assert int(b.ids["iterations"]) == 5 and int(b.ids["n-flagged"]) == 1
    assert float(b.ids["time"]) == pytest.approx(0.46)
    # per-photo RMS in the table and chart
    rms = r.photo_rms_px()
    for i in range(7):
        assert f"<td>{rms[i]:.3f}</td>" in text
        assert f">{rms[i]:.3f}</text>" in text
    # camera: value and sigma of c, the strong correlation, the warnings escaped
    cam = text[text.index("id='camera-1'"):text.index("id='photos'")]
    assert "<td>principal distance c</td><td>12.0000</td><td>0.120</td>" in cam
    assert "k1–k2 -0.970" in text
    assert "a &lt;warning&gt; &amp; its escapes" in text
    assert "too few marks of positioned points (3)" in text
    # the largest residual heads the worst table, and is the flagged one
    size = np.linalg.norm(r.residuals_px, axis=1)
    worst = text[text.index("id='worst'"):]
    assert f"<td class='strong'>{np.nanmax(size):.3f}</td>" in worst[:3000]
    flagged = text[text.index("id='flagged'"):text.index("id='checkpoints'")]
    assert r.flagged[0]["point"] in flagged and "4.2" in flagged
    # the check point difference
    chk = text[text.index("id='checkpoints'"):text.index("id='points'")]
    d = r.xyz[5] - r.project.checkpoints.xyz[0]
    assert "-0.00100" in chk and "0.00200" in chk and f"{np.linalg.norm(d):.5f}" in chk


def test_report_of_an_approximation_without_statistics():
    """Only what a result has: no residuals, no precisions, nothing oriented."""
    P, truth = simulate.hattori_stereo()
    r = empty_result(P)
    r.message = "the datum pair could not be oriented"
    text = render_report(r)
    assert "No residuals." in text and "approximation" in text
    for s in re.findall(r"<svg .*?</svg>", text, flags=re.S):
        ET.fromstring(s)


CAMCAL = __import__("pathlib").Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "camcal"


@pytest.mark.skipif(not (CAMCAL / "marks.csv").exists(), reason=f"shared data not found at {CAMCAL}")
def test_camcal_report(tmp_path):
    """The report of the real camcal solve carries its figures."""
    from solver.pipeline import solve
    from solver.io.tables import read_project
    r = solve(read_project(CAMCAL), keep_flagged=True)  # as DBAT: every mark
    path = tmp_path / "camcal.html"
    write_report(r, path)
    text = path.read_text(encoding="utf-8")
    b = _Balance()
    b.feed(text)
    assert not b.errors
    assert float(b.ids["sigma0"]) == pytest.approx(r.sigma0, rel=1e-3)
    assert int(b.ids["redundancy"]) == r.redundancy == 3725  # DBAT's redundancy for this project
    assert text.count("aria-label=\"residuals of photo") == 21
    for s in re.findall(r"<svg .*?</svg>", text, flags=re.S):
        ET.fromstring(s)
    # DBAT's report: "Largest distortion: 0.37 mm (116.2 px, 8.2% of half-diagonal)",
    # which is |dx| + |dy| of the radial part at the worst corner; ours gives both
    m = re.search(r"Largest correction ([\d.]+) px.*?radial part, is ([\d.]+) px", text, flags=re.S)
    assert m is not None
    assert float(m.group(2)) == pytest.approx(116.2, abs=0.5)
    assert 80 < float(m.group(1)) < 90  # the length of the correction vector is smaller


def test_flagged_table_uses_the_solution_shown_and_the_critical_value():
    """The flagged marks' residuals are those of the solution the report shows (the
    plots' and the largest residuals'), w is explained, and a flag whose w is below
    the critical value is not presented as above it."""
    r = rich_result()
    big = r.flagged[0]["mark"]
    other = int(np.nanargmin(np.linalg.norm(r.residuals_px, axis=1)))
    r.flagged[0]["residual_px"] = np.array([9.0, -9.0])  # against the clean solution: the blunder's size
    r.flagged.append({"photo": r.project.photos[r.project.marks.photo[other]].id,
                      "point": r.project.point_ids[r.project.marks.point[other]],
                      "residual_px": np.array([0.5, 0.1]), "mark": other, "w": 3.85})
    r.critical_value = 4.0
    text = render_report(r)
    flagged = text[text.index("id='flagged'"):text.index("id='checkpoints'")]
    v = r.residuals_px[big]
    assert f"<td>{v[0]:.3f}</td><td>{v[1]:.3f}</td><td>{np.hypot(*v):.3f}</td><td>yes</td><td>12.728</td>" in flagged
    assert "<td class='strong'>4.20</td><td class='t'>above k</td>" in flagged
    assert "<td class='strong'>3.85</td><td class='t'>below k</td>" in flagged
    assert "1 flag(s) have w below k" in flagged
    assert "normalised residual" in flagged and "redundancy number" in flagged and "k = 4" in flagged
    worst = text[text.index("id='worst'"):text.index("id='flagged'")]
    assert f"<td class='strong'>{np.hypot(*v):.3f}</td>" in worst  # the same residual in both tables
