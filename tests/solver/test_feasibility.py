"""Feasibility before arithmetic (solver.approximation.feasibility): a project
that cannot be oriented is refused with the reason in words and the numbers,
never with a traceback from the normal equations; what can be oriented is
solved, and what cannot is named."""
import csv
import os
import shutil
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from solver import simulate
from solver.approximation import approximate
from solver.pipeline import solve
from solver.project import Photo, ProjectError, make_project

REPO = Path(__file__).resolve().parents[2]


def _refused(project) -> str:
    """The message of the ProjectError that solve() raises (and the approximation alone too)."""
    with pytest.raises(ProjectError) as e:
        solve(project)
    with pytest.raises(ProjectError):
        approximate(project)
    return str(e.value)


def test_no_marks():
    project, _ = simulate.hattori_convergent()
    msg = _refused(project.with_marks(project.marks.subset(np.zeros(len(project.marks), bool))))
    assert "no usable marks" in msg and "0 marks on 10 photos" in msg and "8 common points" in msg


def test_marks_all_unusable_are_counted_by_reason():
    project, _ = simulate.hattori_convergent()
    mk = project.marks
    xy = mk.xy_px.copy()
    xy[::2] = -500.0  # half outside the image
    xy[1::2] = np.nan  # the other half not numbers
    msg = _refused(project.with_marks(replace(mk, xy_px=xy)))
    assert "no usable marks" in msg
    n = len(mk)
    assert f"outside the image: {(n + 1) // 2}" in msg and f"coordinates are not numbers: {n // 2}" in msg


def test_one_photo():
    project, _ = simulate.hattori_convergent()
    keep = project.marks.photo == 0
    msg = _refused(replace(project.with_marks(project.marks.subset(keep)), photos=project.photos[:1]))
    assert "only photo 1 has usable marks (63)" in msg and "two photos or more" in msg
    assert "calibrate-photo" in msg


def test_two_photos_sharing_six_points():
    project, _ = simulate.hattori_stereo()
    mk = project.marks
    on2 = mk.point[mk.photo == 1]
    drop = (mk.photo == 1) & np.isin(mk.point, on2[6:])
    msg = _refused(project.with_marks(mk.subset(~drop)))
    assert msg == "the first pair needs at least 8 common points; the best pair, 1 and 2, shares 6"
    # with control points that no two photos see six of, the start from the control is named too
    from solver.project import Control
    ctrl = Control(np.arange(4), np.zeros((4, 3)) + np.arange(4)[:, None], np.zeros((4, 3)))
    msg = _refused(replace(project.with_marks(mk.subset(~drop)), control=ctrl))
    assert msg.endswith("shares 6, and fewer than two photos see 6 full control points")


def test_pure_rotation_pair():
    g = np.random.default_rng(1)
    cam = simulate.default_camera(c=24.0)
    xyz = g.uniform([-5, -5, -20], [5, 5, -10], (40, 3))
    R = [simulate.look_at([0, 0, 0], [0, 0, -15]), simulate.look_at([0, 0, 0], [1.5, 0.5, -15])]
    project = simulate.build([cam], [0, 0], np.array(R), np.zeros((2, 3)), xyz, rng=g)[0]
    msg = _refused(project)
    assert "photos 1-2" in msg and "from (almost) one spot" in msg and "intersection angle 0.0" in msg


def test_camera_a_fraction_of_a_pixel_wide():
    project, _ = simulate.hattori_convergent()
    msg = _refused(replace(project, cameras=[replace(project.cameras[0], width_px=0.4)]))
    assert msg.startswith("camera 1: the image is 0.4 x 5000 px") and "16 px" in msg


@pytest.mark.parametrize("field, value, words", [("pixel_mm", 0.0, "pixel size"), ("c", -5.0, "principal distance")])
def test_camera_without_a_size_or_principal_distance(field, value, words):
    project, _ = simulate.hattori_convergent()
    cam = project.cameras[0]
    if field == "c":
        p = cam.params.copy()
        p[0] = value
        cam = replace(cam, params=p)
    else:
        cam = replace(cam, pixel_mm=value)
    msg = _refused(replace(project, cameras=[cam]))
    assert msg.startswith("camera 1:") and words in msg and f"{value:g}" in msg


def _random_marks(m, n, per, seed=0):
    g = np.random.default_rng(seed)
    photos = [Photo(f"IMG_{i:04d}", 0, "") for i in range(m)]
    rows = [(photos[i].id, f"P{j}", g.uniform(0, 4000), g.uniform(0, 3000), 0.5)
            for i in range(m) for j in g.choice(n, per, replace=False)]
    return make_project([simulate.default_camera()], photos, rows)


@pytest.mark.parametrize("m, n, per", [(200, 100, 60), (200, 500, 60), (2000, 2000, 30)])
def test_random_marks_are_refused(m, n, per):
    # nonsense of any density: no pair of photos gives a model (before: 200 photos came
    # back after minutes with photos "oriented" at an rms of hundreds of pixels)
    msg = _refused(_random_marks(m, n, per))
    assert (msg.startswith("no pair of photos gives a model") and "photos IMG_" in msg
            or msg.startswith("the first pair needs at least 8 common points; the best pair, IMG_"))


def _two_blocks(control_every=5, a_ring=False):
    """Two blocks of photos that share no point (photo ids A.., B..), the control on block B only."""
    pa, _ = simulate.ring_network(24, 150, rng=1) if a_ring else simulate.hattori_convergent(rng=1)
    pb, tb = simulate.hattori_convergent(rng=2)
    rows = []
    for p, tag in ((pa, "A"), (pb, "B")):
        mk = p.marks
        rows += [(tag + p.photos[mk.photo[k]].id, tag + p.point_ids[mk.point[k]], *mk.xy_px[k], 0.5)
                 for k in range(len(mk))]
    photos = [Photo("A" + ph.id, 0, "") for ph in pa.photos] + [Photo("B" + ph.id, 1, "") for ph in pb.photos]
    ctrl = [("B" + pb.point_ids[j], *tb["xyz"][j], 0.0, 0.0, 0.0) for j in range(0, pb.n_points, control_every)]
    cams = [pa.cameras[0], replace(pb.cameras[0], id="2")]
    return make_project(cams, photos, rows, ctrl), tb


@pytest.mark.parametrize("control_every, a_ring", [(5, False), (16, True)])
def test_two_blocks_the_one_with_control_is_solved_and_the_other_named(control_every, a_ring):
    # (16, True): block A is larger (24 photos, 150 points) and block B's 4 control points are
    # too few for a start from the control: before, block A was solved as a free network and
    # the control dropped without a word
    project, tb = _two_blocks(control_every, a_ring)
    r = solve(project)
    assert r.converged
    oriented = {project.photos[i].id for i in np.flatnonzero(r.photo_ok)}
    assert oriented == {f"B{k}" for k in range(1, 11)}
    assert "control" in r.datum and "free network" not in r.datum
    n_a = 24 if a_ring else 10
    assert set(r.unoriented) == {f"A{k}" for k in range(1, n_a + 1)}
    why = r.unoriented["A1"]
    assert f"in block 2 ({n_a} photos" in why and "sees 0 of the solved block's positioned points (5 needed)" in why
    assert "shares at most 0 points with one of its photos (8 needed for a model)" in why
    w = [w_ for w_ in r.warnings if "blocks" in w_]
    assert w and "2 blocks" in w[0] and "with the control" in w[0] and f"block 2, {n_a} photos (A1" in w[0]
    # the solved block is in the control's frame: its centres where they are
    err = np.linalg.norm(r.X0[r.photo_ok] - tb["X0"], axis=1)
    assert err.max() < 0.05


def test_a_photo_that_joins_no_block_is_named_with_its_numbers():
    project, _ = simulate.hattori_convergent()
    m, n = project.n_photos, project.n_points
    mk = project.marks
    # a photo with 7 marks: 4 points of the network (from photo 1), 3 that no other photo sees
    sel = np.flatnonzero(mk.photo == 0)[:4]
    photos = list(project.photos) + [Photo("LONE", 0, "")]
    ids = list(project.point_ids) + ["X1", "X2", "X3"]
    xy = np.r_[mk.xy_px[sel], [[100.0, 100.0], [900.0, 400.0], [2500.0, 3000.0]]]
    marks = replace(mk, photo=np.r_[mk.photo, np.full(7, m)], point=np.r_[mk.point, mk.point[sel], [n, n + 1, n + 2]],
                    xy_px=np.r_[mk.xy_px, xy], sigma_px=np.r_[mk.sigma_px, np.full(7, 0.5)])
    r = solve(replace(project, photos=photos, point_ids=ids, marks=marks))
    assert r.converged and r.photo_ok[:m].all() and not r.photo_ok[m]
    assert r.unoriented["LONE"] == ("not joined to the solved block, nor to any other: it sees 4 of the solved "
                                    "block's positioned points (5 needed) and shares at most 4 points with one of "
                                    "its photos (8 needed for a model)")
    assert any("1 photo(s) join no block" in w and "LONE" not in w for w in r.warnings)


def test_cli_exit_2_with_the_message(tmp_path):
    src = REPO / "sample"
    dst = tmp_path / "proj"
    # the camera, photo and mark tables only (the control and the scale bars name points left out)
    shutil.copytree(src, dst, ignore=shutil.ignore_patterns("photos", "control.csv", "scalebars.csv",
                                                            "checkpoints.csv"))
    with open(src / "marks.csv", newline="", encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    a = [r_ for r_ in rows if r_["photo"] == "IMG_01"]
    b = [r_ for r_ in rows if r_["photo"] == "IMG_02" and r_["point"] in {x["point"] for x in a}][:6]
    with open(dst / "marks.csv", "w", newline="", encoding="utf-8") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(a + b)
    env = dict(os.environ, PYTHONPATH=str(REPO))
    p = subprocess.run([sys.executable, "-m", "solver", "solve", str(dst), "-o", str(tmp_path / "r.json")],
                       cwd=REPO, env=env, capture_output=True, text=True, timeout=120)
    assert p.returncode == 2, p.stderr
    assert "Traceback" not in p.stderr
    assert p.stderr.strip() == ("error: the first pair needs at least 8 common points; the best pair, IMG_01 and "
                                "IMG_02, shares 6")
    assert not (tmp_path / "r.json").exists()
