"""DBAT script projects: the camcal script is the camcal project."""
import os
import shutil
from pathlib import Path

import numpy as np
import pytest

from solver.io.dbat import read_dbat
from solver.project import ProjectError
from solver.io.tables import read_project

CAMCAL = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "camcal"
XML = CAMCAL / "dbat" / "camcaldemo.xml"
if not XML.exists():
    pytest.skip(f"shared data not found at {CAMCAL} (../shared beside the repository)", allow_module_level=True)


def _marks(P):
    return {(P.photos[P.marks.photo[i]].id, P.point_ids[P.marks.point[i]]): (*P.marks.xy_px[i], P.marks.sigma_px[i])
            for i in range(len(P.marks))}


def test_camcal_script_is_the_camcal_project():
    P, Q = read_dbat(XML), read_project(CAMCAL)
    # cameras
    assert len(P.cameras) == len(Q.cameras) == 1
    a, b = P.cameras[0], Q.cameras[0]
    assert (a.id, a.width_px, a.height_px) == (b.id, b.width_px, b.height_px)
    assert a.pixel_mm == pytest.approx(b.pixel_mm, abs=1e-10)  # the table rounds to 10 decimals
    assert np.allclose(a.params, b.params, atol=1e-12)
    assert set(a.estimate) == set(b.estimate)
    # photos, with their files
    assert [(p.id, p.camera) for p in P.photos] == [(p.id, p.camera) for p in Q.photos]
    for p, q in zip(P.photos, Q.photos):
        assert os.path.samefile(Path(P.root) / p.path, Path(Q.root) / q.path)
    # marks
    mp, mq = _marks(P), _marks(Q)
    assert mp.keys() == mq.keys() and len(mp) == 2074
    assert max(max(abs(u - v) for u, v in zip(mp[k], mq[k])) for k in mp) == 0.0
    assert sorted(P.point_ids) == sorted(Q.point_ids)
    # control
    cp = {P.point_ids[j]: (tuple(P.control.xyz[i]), tuple(P.control.sigma[i])) for i, j in enumerate(P.control.point)}
    cq = {Q.point_ids[j]: (tuple(Q.control.xyz[i]), tuple(Q.control.sigma[i])) for i, j in enumerate(Q.control.point)}
    assert cp == cq and len(cp) == 4


def _copy(tmp_path):
    d = tmp_path / "dbat"
    shutil.copytree(CAMCAL / "dbat", d)
    for p in d.rglob("*"):
        p.chmod(0o644 if p.is_file() else 0o755)
    return d


def _edit(path, old, new):
    text = path.read_text()
    assert old in text
    path.write_text(text.replace(old, new, 1))


def test_weighted_control(tmp_path):
    d = _copy(tmp_path)
    _edit(d / "camcaldemo.xml", 'format="id,label,x,y,z">reference/camcal-fixed.txt',
          'format="id,label,x,y,z,sxyz">reference/camcal-weighted.txt')
    P = read_dbat(d / "camcaldemo.xml", images_dir=CAMCAL / "images")
    assert np.all(P.control.sigma == 0.001)
    assert os.path.exists(Path(P.root) / P.photos[0].path)


@pytest.mark.parametrize("file, old, new, expect", [
    ("camcaldemo.xml", "<operations>", "<operations", r"camcaldemo.xml, line \d+, column \d+: not well-formed XML"),
    ("camcaldemo.xml", '<document dbat_script_version="1.0.0">', "<document>", r"line 2, column 1: not a DBAT script"),
    ("camcaldemo.xml", "<image>2272,1704</image>", "<image>2272;1704</image>",
     r"camcaldemo.xml, line \d+, column \d+: <image> '2272;1704' is not a number"),
    ("camcaldemo.xml", "<focal>7.5</focal>", "", r"camcaldemo.xml, line \d+, column \d+: <camera> has no <focal>"),
    ("camcaldemo.xml", 'format="im,id,x,y,sxy"', 'format="im,id,x,sxy"', r"lacks y"),
    ("measurements/markpts.txt", " 1,    4, 1638.5148, 1454.0811, 0.1", " 1,    4, 1638.5148",
     r"markpts.txt, line 5, column 4 \(y\): a value is required"),
    ("measurements/markpts.txt", " 1,    4, 1638.5148, 1454.0811, 0.1", " 1,    4, 1638.5148, 1454.O811, 0.1",
     r"markpts.txt, line 5, column 4 \(y\): '1454.O811' is not a number"),
    ("measurements/markpts.txt", " 1,    4, 1638.5148, 1454.0811, 0.1", " 99,    4, 1638.5148, 1454.0811, 0.1",
     r"markpts.txt, line 5, column 1 \(im\): image 99 is not in the image list"),
    ("reference/camcal-fixed.txt", "1003,CP3,0,0,0", "1003,CP3,0,0", r"camcal-fixed.txt, line 6, column 5 \(z\)"),
])
def test_corrupt(tmp_path, file, old, new, expect):
    d = _copy(tmp_path)
    _edit(d / file, old, new)
    with pytest.raises(ProjectError, match=expect):
        read_dbat(d / "camcaldemo.xml")


def test_empty_and_missing(tmp_path):
    d = _copy(tmp_path)
    (d / "measurements" / "markpts.txt").write_text("")
    with pytest.raises(ProjectError, match="markpts.txt: the file is empty"):
        read_dbat(d / "camcaldemo.xml")
    (d / "measurements" / "markpts.txt").unlink()
    with pytest.raises(ProjectError, match=r"camcaldemo.xml, line \d+, column \d+: measurements/markpts.txt not found"):
        read_dbat(d / "camcaldemo.xml")
    (d / "camcaldemo.xml").write_text("")
    with pytest.raises(ProjectError, match="camcaldemo.xml: the file is empty"):
        read_dbat(d / "camcaldemo.xml")


def test_check_points(tmp_path):
    d = _copy(tmp_path)
    _edit(d / "camcaldemo.xml", "<images image_base_dir", '<check_pts><file format="id,label,x,y,z">'
          "reference/camcal-fixed.txt</file></check_pts>\n    <images image_base_dir")
    P = read_dbat(d / "camcaldemo.xml")
    assert len(P.checkpoints) == 4 and len(P.control) == 4
    assert sorted(P.point_ids[j] for j in P.checkpoints.point) == ["1001", "1002", "1003", "1004"]
