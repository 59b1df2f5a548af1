"""DBAT script projects: the camcal script is the camcal project."""
import os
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



def _r(v) -> str:
    """The shortest text that reads back as the same float (numpy 2 reprs show the type)."""
    return repr(float(v))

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
    from io_support import writable_copy
    return writable_copy(CAMCAL / "dbat", tmp_path / "dbat")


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


MARKS, CTRL = "measurements/markpts.txt", "reference/camcal-fixed.txt"
MARK = " 1,    4, 1638.5148, 1454.0811, 0.1"  # line 5 of the mark list


@pytest.mark.parametrize("file, old, new, expect", [
    ("camcaldemo.xml", "<operations>", "<operations", r"camcaldemo.xml, line \d+, column \d+: not well-formed XML"),
    ("camcaldemo.xml", '<document dbat_script_version="1.0.0">', "<document>", r"line 2, column 1: not a DBAT script"),
    ("camcaldemo.xml", "<image>2272,1704</image>", "<image>2272;1704</image>",
     r"camcaldemo.xml, line \d+, column \d+: <image> '2272;1704' is not a number"),
    ("camcaldemo.xml", "<focal>7.5</focal>", "", r"camcaldemo.xml, line \d+, column \d+: <camera> has neither <focal>"),
    ("camcaldemo.xml", 'format="im,id,x,y,sxy"', 'format="im,id,x,sxy"', r"lacks y"),
    (MARKS, MARK, " 1,    4, 1638.5148", r"markpts.txt, line 5: 3 values, but the format 'im,id,x,y,sxy' has 5"),
    (MARKS, MARK, MARK.replace("1454.0811", "1454.O811"), r"markpts.txt, line 5, column 4 \(y\): '1454.O811' is not"),
    (MARKS, MARK, MARK.replace(" 1,", " 99,"), r"markpts.txt, line 5, column 1 \(im\): image 99 is not in the image"),
    (MARKS, MARK, MARK.replace("0.1", "-0.1"), r"markpts.txt, line 5, column 5 \(sxy\): must be positive"),
    (MARKS, MARK, MARK.replace("1638", "2638"), r"markpts.txt, line 5, column 3 \(x\): point 4 on image 1 at 2638.51"
                                               r" px is outside the 2272 x 1704 px"),
    (MARKS, MARK, MARK.replace("4,", "4a,"), r"markpts.txt, line 5, column 2 \(id\): '4a' is not a whole number"),
    (CTRL, "1003,CP3,0,0,0", "1003,CP3,0,0", r"camcal-fixed.txt, line 6: 4 values"),
    (CTRL, "1003,CP3,0,0,0", "1003,CP3,0,0,O", r"camcal-fixed.txt, line 6, column 5 \(z\)"),
    (CTRL, "1003,CP3,0,0,0", "1002,CP3,0,0,0", r"camcal-fixed.txt, line 6: point 1002 is listed twice \(line 5\)"),
    ("camcaldemo.xml", 'format="im,id,x,y,sxy"', 'format="im,id,x,y,sigma"', r"unknown part\(s\) sigma"),
    ("camcaldemo.xml", "<model>3</model>", "<model>-3</model>", r"only DBAT's backward"),
    ("camcaldemo.xml", "<skew>false</skew>", "<skew>maybe</skew>", r"<skew> must be true or false"),
    ("camcaldemo.xml", "<nK>3</nK>", "<nK>3</nK><lens>x</lens>", r"unknown element <lens> in <camera>"),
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


def test_check_points_from_the_same_file_with_filters(tmp_path):
    """sxb.xml's way: one file, <filter> keeps some points as check points and removes them from the control."""
    d = _copy(tmp_path)
    _edit(d / "camcaldemo.xml", '<file format="id,label,x,y,z">reference/camcal-fixed.txt</file>',
          '<file format="id,label,x,y,z">reference/camcal-fixed.txt</file><filter id="1002,1004">remove</filter>')
    _edit(d / "camcaldemo.xml", "<images image_base_dir", '<check_pts><file format="id,label,x,y,z">'
          'reference/camcal-fixed.txt</file><filter id="1002,1004">keep</filter></check_pts>\n    <images image_base_dir')
    P = read_dbat(d / "camcaldemo.xml")
    assert sorted(P.point_ids[j] for j in P.control.point) == ["1001", "1003"]
    assert sorted(P.point_ids[j] for j in P.checkpoints.point) == ["1002", "1004"]
    # the same point as control and check point is refused, as DBAT refuses it
    _edit(d / "camcaldemo.xml", '<filter id="1002,1004">remove</filter>', "")
    with pytest.raises(ProjectError, match="1002, 1004 are both control and check points"):
        read_dbat(d / "camcaldemo.xml")


# -- DBAT's script features, built from its documented format ---------------------------------------
from solver import simulate  # noqa: E402
from solver.project import PARAM_INDEX  # noqa: E402


def _network():
    """A synthetic calibrated project: camera (our model), photos, marks, 'control'."""
    P, truth = simulate.ring_network(10, 60, sigma_px=0.3, rng=11)
    cam = P.cameras[0]
    p = cam.params.copy()
    p[[PARAM_INDEX[k] for k in ("x0", "y0", "k1", "k2", "p1", "p2")]] = (0.03, -0.02, -2e-4, 1e-7, 1e-5, -2e-5)
    return P, truth, cam, p


def _dbat_camera_xml(cam, p, *, internal=True, with_id=True, cc=True):
    """A <camera> as DBAT writes it: principal point from the top-left corner; in its
    camera-file convention y up (negative) with K and P negated."""
    W, H = cam.sensor_mm
    x_pm, y_pm = W / 2 + p[1], H / 2 - p[2]
    s = -1.0 if internal else 1.0
    K = ",".join(_r(s * v) for v in p[3:6])
    Pv = ",".join(_r(s * v) for v in p[6:8])
    return (f"<camera>{'<id>1</id>' if with_id else ''}<name>synthetic</name><unit>mm</unit>"
            f"<sensor>auto,{_r(H)}</sensor><image>{cam.width_px},{cam.height_px}</image><aspect>1</aspect>"
            f"<focal>{_r(p[0] * 0.97)}</focal>" + (f"<cc>{_r(p[0])}</cc>" if cc else "")
            + f"<pp>{_r(x_pm)},{_r(-y_pm if internal else y_pm)}</pp><model>3</model><nK>3</nK><nP>2</nP>"
            f"<K>{K}</K><P>{Pv}</P><skew>0</skew></camera>")


def _write_script(d, P, cam_xml, *, marks_split=1, external_camera=False, ops_io="<all>false</all>",
                  initial="loaded", ctrl_filter="", check=""):
    d.mkdir(parents=True, exist_ok=True)
    (d / "images.txt").write_text("# id, path\n" + "".join(f"{i + 1}, $DBAT/photos/{ph.id}.jpg\n"
                                                           for i, ph in enumerate(P.photos)))
    m = P.marks
    rows = [f"{m.photo[t] + 1}, {P.point_ids[m.point[t]]}, {_r(m.xy_px[t, 0])}, {_r(m.xy_px[t, 1])}\n"
            for t in range(len(m))]
    files = ""
    for k in range(marks_split):
        (d / f"marks{k}.txt").write_text("# im, id, x, y\n" + "".join(rows[k::marks_split]))
        files += f'<file format="im,id,x,y" sxy="{0.3 + 0.1 * k}">marks{k}.txt</file>'
    ctrl = "".join(f"{pid},P{pid},{_r(x)},{_r(y)},{_r(z)},0.001,0.001,0.002\n" for pid, (x, y, z) in
                   zip(P.point_ids[:8], simulate_xyz(P)[:8]))
    (d / "ctrl.txt").write_text("# id,label,x,y,z,sx,sy,sz\n" + ctrl)
    if external_camera:
        (d / "cameras").mkdir(exist_ok=True)
        (d / "cameras" / "cam.xml").write_text('<?xml version="1.0"?>\n<document dbat_camera_version="1.0">'
                                               f"<cameras>{cam_xml}</cameras></document>\n")
        cams = "<cameras><file>cameras/cam.xml</file></cameras>"
    else:
        cams = f"<cameras>{cam_xml}</cameras>"
    (d / "s.xml").write_text(f"""<?xml version="1.0" encoding="UTF-8"?>
<document dbat_script_version="1.0">
  <c>comments <!-- --> are c blocks</c>
  <input base_dir="$HERE">
    <ctrl_pts><file format="id,label,x,y,z,sx,sy,sz">ctrl.txt</file>{ctrl_filter}</ctrl_pts>
    {check}
    <images><file format="id,path">images.txt</file></images>
    <image_pts>{files}</image_pts>
    {cams}
  </input>
  <operations>
    <operation min_rays="2">check_ray_count</operation>
    <operation><set_initial_values><io><all>{initial}</all></io><op><all>loaded</all></op></set_initial_values></operation>
    <operation><set_bundle_estimate_params><io>{ops_io}</io><eo><all>true</all></eo><op><all>default</all></op>
    </set_bundle_estimate_params></operation>
    <operation>bundle_adjustment</operation>
  </operations>
</document>
""")
    return d / "s.xml"


def simulate_xyz(P):
    """The true points of a simulated project (its marks are of these)."""
    return _TRUTH["xyz"]


_TRUTH = {}


@pytest.fixture()
def network():
    P, truth, cam, p = _network()
    _TRUTH["xyz"] = truth["xyz"]
    return P, truth, cam, p


@pytest.mark.parametrize("internal", [True, False])
def test_camera_values_cc_pp_K_P(tmp_path, network, internal):
    """<cc>, <pp>, <K>, <P> are the camera (not the <focal> guess), in either of DBAT's conventions."""
    P, truth, cam, p = network
    xml = _write_script(tmp_path / "d", P, _dbat_camera_xml(cam, p, internal=internal))
    Q = read_dbat(xml)
    assert np.allclose(Q.cameras[0].params, p, rtol=1e-12, atol=1e-15), (Q.cameras[0].params, p)
    assert Q.cameras[0].estimate == ()  # <io><all>false</all>: calibrated
    assert any(("negative" if internal else "positive") in n for n in Q.notes), Q.notes
    # no <cc>: c starts at the focal length
    xml = _write_script(tmp_path / "e", P, _dbat_camera_xml(cam, p, cc=False))
    assert read_dbat(xml).cameras[0].params[0] == pytest.approx(p[0] * 0.97)
    # set_initial_values default: c = focal, the principal point in the centre, no distortion
    xml = _write_script(tmp_path / "f", P, _dbat_camera_xml(cam, p), initial="default", ops_io="<all>true</all>")
    Q = read_dbat(xml)
    assert np.allclose(Q.cameras[0].params, [p[0] * 0.97] + [0.0] * 9)
    assert set(Q.cameras[0].estimate) == {"c", "x0", "y0", "k1", "k2", "k3", "p1", "p2", "b1", "b2"}


def test_external_camera_file_several_marks_files_sxy_and_dbat_paths(tmp_path, network):
    P, truth, cam, p = network
    xml = _write_script(tmp_path / "d", P, _dbat_camera_xml(cam, p, with_id=False), marks_split=2,
                        external_camera=True)
    Q = read_dbat(xml)
    assert Q.cameras[0].id == "1" and np.allclose(Q.cameras[0].params, p, rtol=1e-12, atol=1e-15)
    assert len(Q.marks) == len(P.marks)  # both lists, not only the first
    sig = dict(zip(zip(Q.marks.photo, Q.marks.point), Q.marks.sigma_px))
    assert sorted(set(np.round(Q.marks.sigma_px, 12))) == [0.3, 0.4]  # each file's sxy attribute
    assert len(sig) == len(P.marks)
    # $DBAT: the photos are not there, and nothing keeps a literal "$DBAT"
    assert not any("$DBAT" in ph.path for ph in Q.photos)
    assert any("$DBAT" in n and "not found" in n for n in Q.notes), Q.notes
    (tmp_path / "dbat" / "photos").mkdir(parents=True)
    for ph in P.photos:
        (tmp_path / "dbat" / "photos" / f"{ph.id}.jpg").write_bytes(b"")
    Q = read_dbat(xml, dbat_dir=str(tmp_path / "dbat"))
    assert all(os.path.exists(os.path.join(Q.root, ph.path)) for ph in Q.photos)


def test_estimate_settings_override_in_order(tmp_path, network):
    P, truth, cam, p = network
    xml = _write_script(tmp_path / "d", P, _dbat_camera_xml(cam, p),
                        ops_io="<all>true</all><skew>false</skew><K3>false</K3><aspect>false</aspect>")
    assert read_dbat(xml).cameras[0].estimate == ("c", "x0", "y0", "k1", "k2", "p1", "p2")
    xml = _write_script(tmp_path / "e", P, _dbat_camera_xml(cam, p), ops_io="true")  # abbreviated
    assert len(read_dbat(xml).cameras[0].estimate) == 10


def test_control_filter_and_solve(tmp_path, network):
    """Weighted control with a filter, check points from the same file; the solve of the
    calibrated camera finds sigma0 near 1 (the marks' sxy is their true noise)."""
    from solver.pipeline import solve
    P, truth, cam, p = network
    flt = '<filter id="%s">remove</filter>' % ",".join(P.point_ids[:2])
    chk = ('<check_pts><file format="id,label,x,y,z,sx,sy,sz">ctrl.txt</file><filter id="%s">keep</filter>'
           "</check_pts>" % ",".join(P.point_ids[:2]))
    P2 = simulate.ring_network(10, 60, sigma_px=0.3, rng=11)[0]  # the same marks, for the given camera below
    xml = _write_script(tmp_path / "d", P2, _dbat_camera_xml(cam, P2.cameras[0].params), ctrl_filter=flt, check=chk)
    Q = read_dbat(xml)
    assert len(Q.control) == 6 and len(Q.checkpoints) == 2
    assert np.all(Q.control.sigma == [0.001, 0.001, 0.002])
    r = solve(Q)
    assert r.converged and 0.8 < r.sigma0 / 1.0 < 1.2, r.sigma0


def test_camcal_reproduces_dbats_sigma0():
    """DBAT 0.9.2 on camcaldemo.xml: sigma0 1.6148 (its report); ours within 1 %."""
    from solver.pipeline import solve
    try:
        r = solve(read_dbat(XML), keep_flagged=True)
    except TypeError as e:
        if "keep_flagged" not in str(e):
            raise
        r = solve(read_dbat(XML))
    assert r.converged
    assert r.redundancy == 3725
    assert r.sigma0 == pytest.approx(1.6148, rel=0.01)


# -- hostile files -------------------------------------------------------------------------------------
def test_billion_laughs_is_refused_fast(tmp_path):
    import time
    d = _copy(tmp_path)
    ents = "".join(f'<!ENTITY l{i} "&l{i - 1};&l{i - 1};&l{i - 1};&l{i - 1};&l{i - 1};&l{i - 1};&l{i - 1};'
                   f'&l{i - 1};&l{i - 1};&l{i - 1};">' for i in range(1, 10))
    text = (d / "camcaldemo.xml").read_text()
    text = text.replace('<?xml version="1.0" encoding="UTF-8"?>', '<?xml version="1.0" encoding="UTF-8"?>\n'
                        f'<!DOCTYPE document [<!ENTITY l0 "ha">{ents}]>')
    text = text.replace("<name>Camcaldemo</name>", "<name>&l9;</name>")
    (d / "camcaldemo.xml").write_text(text)
    assert len(text) < 5000
    t0 = time.perf_counter()
    with pytest.raises(ProjectError, match=r"camcaldemo.xml, line \d+, column \d+: a document type declaration"):
        read_dbat(d / "camcaldemo.xml")
    assert time.perf_counter() - t0 < 1.0


@pytest.mark.parametrize("decl", ['<!DOCTYPE document SYSTEM "/etc/passwd">',
                                  '<!DOCTYPE document [<!ENTITY x SYSTEM "file:///etc/passwd">]>'])
def test_external_entities_are_refused(tmp_path, decl):
    d = _copy(tmp_path)
    text = (d / "camcaldemo.xml").read_text().replace('encoding="UTF-8"?>', 'encoding="UTF-8"?>\n' + decl, 1)
    (d / "camcaldemo.xml").write_text(text)
    with pytest.raises(ProjectError, match="refused"):
        read_dbat(d / "camcaldemo.xml")
