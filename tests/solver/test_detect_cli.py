"""The command line of automatic targets: ``python -m solver detect`` on a small
project of rendered PNG photos (read without Pillow) and ``targets-sheet``:
the project-tables folder it writes, seed marks, bad input (exit 2, the
message names the file), and printable sheets whose geometry is the code's."""
import csv
import json
import re
import subprocess
import sys
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from solver.io.images import write_png
from solver.io.tables import read_project
from solver.project import Camera
from solver.sensor import camera as cm
from solver.sensor import codes
from targets_support import grid, look_at_plane, render, true_centres

CAM = Camera("cam", 640, 480, 0.01, cm.param_vector({"c": 9.0}))
TARGETS = grid(5, 4, 50.0, 4.5, code_ids=np.arange(1, 21))
TARGETS[[2, 9, 17], 3] = 0
VIEWS = [(620.0, 0.0, 0.0, 0.0), (640.0, 28.0, 20.0, 90.0), (650.0, 30.0, 140.0, 0.0), (630.0, 25.0, 250.0, -90.0),
         (660.0, 33.0, 320.0, 0.0)]


def _run(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "solver", *map(str, args)], capture_output=True, text=True,
                          timeout=600, cwd=cwd)


@pytest.fixture(scope="module")
def project_dir(tmp_path_factory, repo):
    d = tmp_path_factory.mktemp("detect")
    (d / "photos").mkdir()
    truth = {}
    for k, (dist, tilt, az, roll) in enumerate(VIEWS):
        R, X0 = look_at_plane(dist, tilt, az, roll)
        img = render(CAM, R, X0, TARGETS, ss=4, blur_px=0.6, noise=0.008, rng=k)
        write_png(d / "photos" / f"v{k}.png", np.clip(img, 0, 1) * 255)
        truth[f"v{k}"] = true_centres(CAM, R, X0, TARGETS)
    (d / "cameras.csv").write_text("camera,width_px,height_px,pixel_mm,focal_mm,estimate\n"
                                   "cam,640,480,0.01,8.6,c\n", encoding="utf-8")
    (d / "photos.csv").write_text("photo,camera,path\n" + "".join(f"v{k},cam,photos/v{k}.png\n"
                                                                  for k in range(len(VIEWS))), encoding="utf-8")
    (d / "marks.csv").write_text("photo,point,x_px,y_px\nv0,ignored,1,1\n", encoding="utf-8")  # not read
    return d, truth


def test_detect_writes_a_project_that_solves(project_dir, tmp_path, repo):
    d, truth = project_dir
    out = tmp_path / "out"
    proc = _run("detect", d, "-o", out, cwd=repo)
    assert proc.returncode == 0, proc.stderr
    P = read_project(out)
    assert {p.id for p in P.photos} == set(truth) and "ignored" not in P.point_ids
    coded = {str(int(i)) for i in TARGETS[:, 3] if i}
    assert coded <= set(P.point_ids)
    for t in range(len(P.marks)):  # every coded mark where its target is
        name = P.point_ids[P.marks.point[t]]
        if name in coded:
            j = int(np.flatnonzero(TARGETS[:, 3] == int(name))[0])
            xy = truth[P.photos[P.marks.photo[t]].id][j]
            assert np.hypot(*(P.marks.xy_px[t] - xy)) < 0.15
    assert np.all((P.marks.sigma_px > 0.04) & (P.marks.sigma_px < 0.2))  # from the fit
    # the plain dots became points too, seen on several photos
    plain = [n for n in P.point_ids if n.startswith("T")]
    assert len(plain) == 3 and all(np.sum(P.marks.point == P.point_index(n)) >= 3 for n in plain)
    # the photo paths still lead to the photos
    assert all((out / ph.path).resolve() == (d / "photos" / f"{ph.id}.png").resolve() for ph in P.photos)
    with open(out / "targets.csv", encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) >= len(P.marks) and {r["source"] for r in rows if r["point"]} <= {"coded", "predicted",
                                                                                       "epipolar"}
    info = json.loads((out / "referencing.json").read_text(encoding="utf-8"))
    assert info["marks"] == len(P.marks) and info["result"]["converged"]
    solved = _run("solve", out, "-o", tmp_path / "r.json", cwd=repo)
    assert solved.returncode == 0, solved.stderr


def test_seed_marks_name_targets(project_dir, tmp_path, repo):
    d, truth = project_dir
    j = 9  # a plain dot: no code
    seed = tmp_path / "seed.csv"
    seed.write_text("photo,point,x_px,y_px\n" + "".join(
        f"v{k},corner,{truth[f'v{k}'][j][0] + 1.0},{truth[f'v{k}'][j][1] - 0.5}\n" for k in (0, 1)),
        encoding="utf-8")
    out = tmp_path / "out"
    proc = _run("detect", d, "-o", out, "--seed-marks", seed, "--new-prefix", "N", cwd=repo)
    assert proc.returncode == 0, proc.stderr
    P = read_project(out)
    k = P.marks.point == P.point_index("corner")
    assert np.sum(k) == len(VIEWS)  # seeded on two photos, found on all
    for t in np.flatnonzero(k):
        assert np.hypot(*(P.marks.xy_px[t] - truth[P.photos[P.marks.photo[t]].id][j])) < 0.15
    assert all(n.isdigit() or n.startswith("N") or n == "corner" for n in P.point_ids)


def test_detect_bad_input_names_the_file(project_dir, tmp_path, repo):
    d, _ = project_dir
    bad = tmp_path / "seed.csv"
    bad.write_text("photo,point,x_px,y_px\nv0,a,12,oops\n", encoding="utf-8")
    proc = _run("detect", d, "-o", tmp_path / "o", "--seed-marks", bad, cwd=repo)
    assert proc.returncode == 2 and "seed.csv" in proc.stderr and "line 2" in proc.stderr and "Traceback" not in \
        proc.stderr
    proc = _run("detect", tmp_path / "nowhere", "-o", tmp_path / "o", cwd=repo)
    assert proc.returncode == 2 and "not found" in proc.stderr
    (tmp_path / "p").mkdir()
    (tmp_path / "p" / "cameras.csv").write_text((d / "cameras.csv").read_text())
    (tmp_path / "p" / "photos.csv").write_text("photo,camera,path\nv0,cam,missing.png\n")
    proc = _run("detect", tmp_path / "p", "-o", tmp_path / "o", cwd=repo)
    assert proc.returncode == 2 and "missing.png" in proc.stderr


def test_targets_sheet_svg_and_pdf(tmp_path, repo):
    svg = tmp_path / "sheet.svg"
    proc = _run("targets-sheet", "-o", svg, "--ids", "1-60", "--diameter-mm", "10", cwd=repo)
    assert proc.returncode == 0, proc.stderr
    pages = sorted(tmp_path.glob("sheet*.svg"))
    assert len(pages) == 3  # 20 targets of 10 mm on an A4 page
    ns = {"s": "http://www.w3.org/2000/svg"}
    seen, paths = [], 0
    for p in pages:
        root = ET.parse(p).getroot()
        assert root.get("width") == "210mm" and root.get("height") == "297mm" and root.get("viewBox") == "0 0 210 297"
        dots = root.findall(".//s:circle", ns)
        assert all(float(c.get("r")) == pytest.approx(5.0) for c in dots)
        labels = [t.text for t in root.findall(".//s:text", ns) if t.text and t.text.isdigit()]
        assert len(labels) == len(dots)
        seen += labels
        paths += len(root.findall(".//s:path", ns))
    assert sorted(map(int, seen)) == list(range(1, 61))
    assert paths == sum(len(codes.dark_sectors(i)) for i in range(1, 61))
    pdf = tmp_path / "sheet.pdf"
    assert _run("targets-sheet", "-o", pdf, "--ids", "1-3,80", "--diameter-mm", "12", "--page", "A3",
                cwd=repo).returncode == 0
    data = pdf.read_bytes()
    assert data.startswith(b"%PDF-1.4") and data.rstrip().endswith(b"%%EOF")
    assert re.search(rb"/MediaBox \[0 0 841\.89 1190\.55\]", data)  # A3 in points
    assert data.count(b"/Type /Page ") == 1 and b"(80) Tj" in data
    bad = _run("targets-sheet", "-o", tmp_path / "x.svg", "--ids", "80-90", cwd=repo)
    assert bad.returncode == 2 and "81" in bad.stderr
    bad = _run("targets-sheet", "-o", tmp_path / "x.png", cwd=repo)
    assert bad.returncode == 2 and ".svg or .pdf" in bad.stderr


def test_the_sheet_geometry_is_the_codes():
    """The SVG of a target redrawn: every dark sector of the ring where the code says."""
    from solver.io import sheet
    lay = sheet.layout([7], 10.0)
    svg = sheet.svg_page(lay, 0)
    (cid, x, y), = lay.pages[0]
    root = ET.fromstring(svg)
    ns = {"s": "http://www.w3.org/2000/svg"}
    starts = []
    for p in root.findall(".//s:path", ns):
        mx, my = map(float, re.match(r"M([-\d.]+),([-\d.]+)", p.get("d")).groups())
        a = np.arctan2(-(my - y), mx - x) % (2 * np.pi)  # the page's y runs down
        assert np.hypot(mx - x, my - y) == pytest.approx(5.0 * codes.RING_OUTER, abs=1e-3)
        starts.append(a)
    want = [a0 for a0, _ in codes.dark_sectors(7)]
    assert np.allclose(sorted(starts), sorted(want), atol=1e-3)
