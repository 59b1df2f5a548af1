"""JAICOV's / AICON's flat files: JAICOV's industrial example imported and solved
reproduces AICON's and JAICOV's results."""
from pathlib import Path

import numpy as np
import pytest

from solver.io import jaicov
from solver.project import ProjectError

EX = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "jaicov-example"
if not (EX / "example.phc").exists():
    pytest.skip(f"shared data not found at {EX} (../shared beside the repository)", allow_module_level=True)


def test_the_example_is_read_as_jaicov_reads_it():
    P = jaicov.read_jaicov(EX / "example.ior", sigma_mm=0.0005)
    assert (P.n_photos, P.n_points, len(P.marks), len(P.scalebars)) == (115, 150, 9972, 1)
    assert P.scalebars.distance[0] == 1389.688 and P.scalebars.sigma[0] == 0.01
    cam = P.cameras[0]
    assert (cam.width_px, cam.height_px) == (8688, 5792)
    assert np.allclose(P.marks.sigma_px, 0.0005 / cam.pixel_mm)
    assert len(P.control) == 0 and any("free network" in n for n in P.notes)
    # the marks are the .phc's image coordinates (mm from the sensor centre, y up), in pixels
    from solver.sensor.camera import pixel_to_image
    first = next(ln.split() for ln in (EX / "example.phc").read_text().splitlines() if ln.strip())
    t = next(i for i in range(len(P.marks)) if P.photos[P.marks.photo[i]].id == first[0]
             and P.point_ids[P.marks.point[i]] == first[1])
    assert np.allclose(pixel_to_image(P.marks.xy_px[t], cam), [float(first[2]), float(first[3])], atol=1e-12)
    # JAICOV's own weights by default: sqrt(sx sy) of each mark
    Q = jaicov.read_jaicov(EX / "example")
    assert Q.marks.sigma_px[t] == pytest.approx(np.sqrt(float(first[4]) * float(first[5])) / cam.pixel_mm)


def test_camera_conversion_is_jaicovs_mapping():
    """Our camera (correction form) maps JAICOV's measured points back to its ideal
    points within the fit's misfit (3 um at the corners, 0.3 um RMS)."""
    ior = jaicov.read_ior(EX / "example.ior")
    cam, (rms, worst) = jaicov.camera_from_jaicov(ior["c"], ior["x0"], ior["y0"], ior["A"], ior["r0"], ior["B"],
                                                  ior["C"], ior["sensor_mm"], ior["size_px"])
    assert rms < 0.5e-3 and worst < 4e-3
    g = np.random.default_rng(1)
    xs = g.uniform(-16, 16, 500)
    ys = g.uniform(-10, 10, 500)
    dx, dy = jaicov._jaicov_distortion(xs, ys, ior["A"], ior["r0"], ior["B"], ior["C"])
    from solver.sensor.camera import correction
    p = cam.params
    bx, by = xs + dx, ys + dy  # measured, relative to the principal point
    cx, cy = correction(bx, by, p)
    K0 = sum(a * ior["r0"] ** (2 * (i + 1)) for i, a in enumerate(ior["A"]))
    ideal_ours = np.column_stack([bx + cx, by + cy]) / p[0]  # directions: ideal / c
    ideal_theirs = np.column_stack([xs, ys]) / abs(ior["c"])
    assert p[0] == pytest.approx(abs(ior["c"]) * (1 - K0))
    assert np.abs(ideal_ours - ideal_theirs).max() * p[0] < 4e-3  # mm on the image


def _solve_keeping_flags(P):
    from solver.pipeline import solve
    try:
        return solve(P, keep_flagged=True)
    except TypeError as e:
        if "keep_flagged" not in str(e):
            raise
        return solve(P)


def test_the_example_solved_agrees_with_aicon_and_jaicov():
    """A free network with the scale bar, k3 estimated: sigma0 0.82 (AICON 0.81, JAICOV
    0.811 with AICON's a-priori 0.0005 mm), and the points AICON's (the .obc) to
    about a micrometre per coordinate after a similarity transformation."""
    from solver.geometry import similarity
    P = jaicov.read_jaicov(EX / "example.phc", sigma_mm=0.0005)
    r = _solve_keeping_flags(P)
    assert r.converged
    assert r.sigma0 == pytest.approx(0.811, rel=0.03)
    obc = jaicov.read_obc(EX / "example.obc")
    ids = [pid for j, pid in enumerate(P.point_ids) if r.point_ok[j]]
    assert len(ids) == 150
    a = np.array([r.xyz[P.point_ids.index(p)] for p in ids])
    b = np.array([obc[p][0] for p in ids])
    s, R, t = similarity.similarity_transform(a, b)
    d = similarity.apply(s, R, t, a) - b
    assert s == pytest.approx(1.0, abs=1e-5)  # the scale bar gives the scale
    assert np.sqrt(np.mean(d ** 2)) < 1.4e-3  # mm: 1.07 um per coordinate (1.8 um as 3-D distance)
    assert np.abs(d).max() < 5e-3


def test_bad_files(tmp_path):
    import shutil
    for e in jaicov.EXTENSIONS:
        shutil.copy(EX / f"example.{e}", tmp_path / f"p.{e}")
    (tmp_path / "p.eor").unlink()
    with pytest.raises(ProjectError, match=r"p.eor: not found beside p.ior"):
        jaicov.read_jaicov(tmp_path / "p.ior")
    shutil.copy(EX / "example.eor", tmp_path / "p.eor")
    text = (tmp_path / "p.ior").read_text().replace("-28.78507", "-28.7B507")
    (tmp_path / "p.ior").write_text(text)
    with pytest.raises(ProjectError, match=r"p.ior, line 1, column 3 \(c\): '-28.7B507' is not a number"):
        jaicov.read_jaicov(tmp_path / "p.ior")
    shutil.copy(EX / "example.ior", tmp_path / "p.ior")
    lines = (tmp_path / "p.phc").read_text().splitlines()
    (tmp_path / "p.phc").write_text("\n".join(lines[:10] + [lines[10].rsplit(" ", 6)[0]] + lines[11:]) + "\n")
    with pytest.raises(ProjectError, match=r"p.phc, line 11: \d+ values, at least 11 expected"):
        jaicov.read_jaicov(tmp_path / "p.ior")
