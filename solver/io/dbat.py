"""DBAT's script projects (the Damped Bundle Adjustment Toolbox, Börlin and
Grussenmeyer): one XML file whose ``<input>`` names the control point, image
and mark lists (comma-separated text with a ``format`` string such as
``im,id,x,y,sxy``) and describes the cameras, and whose ``<operations>`` say
which parameters the bundle estimates.

DBAT's camera (its "backward", photogrammetric lens models): image
millimetres from the top-left corner, x right, y down, ``<sensor>`` the format
in mm (``auto`` for the side that follows from the pixel aspect),
``<image>`` the size in pixels, and the correction ``ideal = measured + radial
+ decentring`` with our formula; see :mod:`.photomodeler` for the conversion
(the principal point is given from the top-left corner, y down; the aspect
term is our b1).

Only what a project needs is read (cameras, images, marks, control, check
points and the estimated parameters); plots, output files and the damping
options are DBAT's own business.
"""
from __future__ import annotations

import os
import xml.parsers.expat

from ..project import PARAM_NAMES, Camera, Photo, Project, ProjectError, make_project
from .text import TextFile, read_text
from .photomodeler import pm_camera


class _Node:
    __slots__ = ("tag", "attrib", "children", "text", "line", "col")

    def __init__(self, tag, attrib, line, col):
        self.tag, self.attrib, self.line, self.col = tag, attrib, line, col
        self.children, self.text = [], ""

    def find(self, tag):
        return next((c for c in self.children if c.tag == tag), None)

    def findall(self, tag):
        return [c for c in self.children if c.tag == tag]

    def value(self):
        return self.text.strip()


def _parse_xml(path) -> _Node:
    """A small element tree with line numbers (ElementTree keeps none)."""
    name = os.path.basename(path)
    text = read_text(path)
    if not text.strip():
        raise ProjectError(f"{name}: the file is empty")
    p = xml.parsers.expat.ParserCreate()
    stack, root = [], []

    def start(tag, attrib):
        node = _Node(tag, attrib, p.CurrentLineNumber, p.CurrentColumnNumber + 1)
        (stack[-1].children if stack else root).append(node)
        stack.append(node)

    def end(tag):
        stack.pop()

    def chars(data):
        if stack:
            stack[-1].text += data

    p.StartElementHandler, p.EndElementHandler, p.CharacterDataHandler = start, end, chars
    try:
        p.Parse(text, True)
    except xml.parsers.expat.ExpatError as e:
        raise ProjectError(f"{name}, line {e.lineno}, column {e.offset + 1}: not well-formed XML"
                           f" ({xml.parsers.expat.ErrorString(e.code)})") from None
    doc = root[0]
    if doc.tag != "document" or "dbat_script_version" not in doc.attrib:
        raise ProjectError(f"{name}, line {doc.line}, column {doc.col}: not a DBAT script (the root element is"
                           f" <{doc.tag}>, not <document dbat_script_version=...>)")
    return doc


def _expand(path: str, base: str, here: str, dbat_dir: str | None) -> str:
    path = path.replace("$HERE", here).replace("$HOME", os.path.expanduser("~"))
    if "$DBAT" in path:
        path = path.replace("$DBAT", dbat_dir or "$DBAT")
    if os.path.isabs(path) or (len(path) > 1 and path[1] == ":") or path.startswith("\\"):
        return path
    return os.path.join(base, path)


def _need(node: _Node, tag: str, name: str) -> _Node:
    c = node.find(tag)
    if c is None:
        raise ProjectError(f"{name}, line {node.line}, column {node.col}: <{node.tag}> has no <{tag}>")
    return c


def _list_file(node: _Node, base: str, here: str, dbat_dir, name: str, required_fields):
    """The (path, field index) of a list given by ``<file format="...">path</file>``."""
    f = _need(node, "file", name)
    fmt = [s.strip().lower() for s in f.attrib.get("format", "").split(",")]
    missing = [r for r in required_fields if r not in fmt]
    if missing:
        raise ProjectError(f"{name}, line {f.line}, column {f.col}: the format {f.attrib.get('format', '')!r} of"
                           f" <{node.tag}> lacks {', '.join(missing)}")
    path = _expand(f.value(), base, here, dbat_dir)
    if not os.path.exists(path):
        raise ProjectError(f"{name}, line {f.line}, column {f.col}: {f.value()} not found (looked for {path})")
    return path, {k: j for j, k in enumerate(fmt)}


def _rows(path, fmt: dict):
    t = TextFile(path)
    rows = [(no, t.split(no, line)) for no, line in t.data_lines()]
    if not rows:
        raise ProjectError(f"{t.name}: no data lines")
    return t, rows


def _camera(node: _Node, name: str, estimate) -> Camera:
    def val(tag, required=True):
        c = node.find(tag)
        if c is None:
            if required:
                raise ProjectError(f"{name}, line {node.line}, column {node.col}: <camera> has no <{tag}>")
            return None
        return c

    def numbers(c, n=None, allow_auto=False):
        out = []
        for s in c.value().split(","):
            s = s.strip()
            if allow_auto and s.lower() == "auto":
                out.append(None)
                continue
            try:
                out.append(float(s))
            except ValueError:
                raise ProjectError(f"{name}, line {c.line}, column {c.col}: <{c.tag}> {s!r} is not a number")\
                    from None
        if n is not None and len(out) != n:
            raise ProjectError(f"{name}, line {c.line}, column {c.col}: <{c.tag}> needs {n} comma-separated values")
        return out

    cid = val("id").value()
    unit = val("unit", False)
    if unit is not None and unit.value().lower() not in ("mm", ""):
        raise ProjectError(f"{name}, line {unit.line}, column {unit.col}: camera unit {unit.value()!r}; only mm is"
                           " supported")
    model = val("model", False)
    if model is not None and numbers(model, 1)[0] not in (1, 2, 3):
        raise ProjectError(f"{name}, line {model.line}, column {model.col}: lens model {model.value()}; only DBAT's"
                           " backward (photogrammetric) models 1-3 are supported")
    W, H = (int(v) for v in numbers(val("image"), 2))
    sw, sh = numbers(val("sensor"), 2, allow_auto=True)
    asp = val("aspect", False)
    aspect = numbers(asp, 1)[0] if asp is not None else 1.0  # pixel width / pixel height
    if sw is None and sh is None:
        c = val("sensor")
        raise ProjectError(f"{name}, line {c.line}, column {c.col}: <sensor> needs at least one size in mm")
    if sw is None:
        sw = sh / H * aspect * W
    if sh is None:
        sh = sw / W / aspect * H
    focal = numbers(val("focal"), 1)[0]
    nK = int(numbers(val("nK", False), 1)[0]) if val("nK", False) is not None else 3
    nP = int(numbers(val("nP", False), 1)[0]) if val("nP", False) is not None else 2
    est = []
    if estimate:
        for k, v in estimate.items():
            if v and k in ("c", "x0", "y0", "b1", "b2"):
                est.append(k)
        if estimate.get("K"):
            est += [f"k{i}" for i in range(1, min(nK, 3) + 1)]
        if estimate.get("P"):
            est += [f"p{i}" for i in range(1, min(nP, 2) + 1)]
    return pm_camera(W, H, focal, None, (sw, sh), id=cid, estimate=tuple(e for e in PARAM_NAMES if e in est))


def _io_estimate(doc: _Node, name: str) -> dict:
    """Which interior parameters ``set_bundle_estimate_params`` estimates."""
    flags = {}
    ops = doc.find("operations")
    for op in (ops.findall("operation") if ops is not None else []):
        sb = op.find("set_bundle_estimate_params")
        io = sb.find("io") if sb is not None else None
        if io is None:
            continue
        keys = {"cc": ("c",), "focal": ("c",), "pp": ("x0", "y0"), "px": ("x0",), "py": ("y0",), "k": ("K",),
                "p": ("P",), "as": ("b1",), "aspect": ("b1",), "sk": ("b2",), "skew": ("b2",)}
        for c in io.children:
            v = c.value().lower()
            if v not in ("true", "false"):
                raise ProjectError(f"{name}, line {c.line}, column {c.col}: <{c.tag}> must be true or false, not"
                                   f" {c.value()!r}")
            on = v == "true"
            if c.tag == "all":
                for k in ("c", "x0", "y0", "K", "P", "b1", "b2"):
                    flags[k] = on
            elif c.tag.lower() in keys:
                for k in keys[c.tag.lower()]:
                    flags[k] = on
            else:
                raise ProjectError(f"{name}, line {c.line}, column {c.col}: unknown interior parameter <{c.tag}>")
    return flags


def _find_image(path: str, here: str, images_dir: str | None) -> str:
    if os.path.exists(path):
        return path
    base = os.path.basename(path.replace("\\", "/"))
    for d in filter(None, (images_dir, here, os.path.join(here, "images"), os.path.join(here, "..", "images"))):
        cand = os.path.join(d, base)
        if os.path.exists(cand):
            return os.path.normpath(cand)
    return path


def read_dbat(path, *, dbat_dir: str | None = None, images_dir: str | None = None) -> Project:
    """A Project from a DBAT script (XML).

    dbat_dir: DBAT's installation folder (for ``$DBAT`` in paths).  An image
    that is not where the script says is looked for by name in images_dir,
    the script's folder, its ``images`` folder and ``../images``.  Photo paths
    are relative to the script's folder (``Project.root``).
    """
    path = os.path.abspath(os.fspath(path))
    name = os.path.basename(path)
    here = os.path.dirname(path)
    doc = _parse_xml(path)
    inp = _need(doc, "input", name)
    base = _expand(inp.attrib.get("base_dir", "$HERE"), here, here, dbat_dir)

    cams_node = _need(inp, "cameras", name)
    cam_nodes = cams_node.findall("camera")
    if not cam_nodes:
        raise ProjectError(f"{name}, line {cams_node.line}, column {cams_node.col}: <cameras> lists no <camera>")
    estimate = _io_estimate(doc, name)
    cameras = [_camera(c, name, estimate) for c in cam_nodes]
    cam_of = {c.id: k for k, c in enumerate(cameras)}
    if len(cam_of) != len(cameras):
        raise ProjectError(f"{name}, line {cams_node.line}: two cameras have the same <id>")

    # images
    im = _need(inp, "images", name)
    im_base = _expand(im.attrib.get("image_base_dir", "$HERE"), here, here, dbat_dir)
    lst, fmt = _list_file(im, base, here, dbat_dir, name, ("id", "path"))
    t, rows = _rows(lst, fmt)
    photos, seen = [], {}
    for no, f in rows:
        pid = t.cell(no, f, fmt["id"], "id")
        if pid in seen:
            raise ProjectError(f"{t.name}, line {no}: image {pid} is listed twice (line {seen[pid]})")
        seen[pid] = no
        cam = t.cell(no, f, fmt["cam"], "cam") if "cam" in fmt else cameras[0].id
        if cam not in cam_of:
            raise ProjectError(f"{t.name}, line {no}, column {fmt['cam'] + 1} (cam): camera {cam} is not in {name}")
        file = _find_image(_expand(t.cell(no, f, fmt["path"], "path"), im_base, here, dbat_dir), here, images_dir)
        rel = os.path.relpath(file, here) if os.path.isabs(file) else file
        photos.append(Photo(pid, cam_of[cam], rel))

    # marks
    ip = _need(inp, "image_pts", name)
    lst, fmt = _list_file(ip, base, here, dbat_dir, name, ("im", "id", "x", "y"))
    t, rows = _rows(lst, fmt)
    marks, seen, photo_ids = [], {}, {p.id for p in photos}
    for no, f in rows:
        ph = t.cell(no, f, fmt["im"], "im")
        if ph not in photo_ids:
            raise ProjectError(f"{t.name}, line {no}, column {fmt['im'] + 1} (im): image {ph} is not in the image"
                               " list")
        pt = t.cell(no, f, fmt["id"], "id")
        if (ph, pt) in seen:
            raise ProjectError(f"{t.name}, line {no}: point {pt} is marked twice on image {ph}"
                               f" (also line {seen[ph, pt]})")
        seen[ph, pt] = no
        x = t.number(no, f, fmt["x"], "x")
        y = t.number(no, f, fmt["y"], "y")
        s = 1.0
        for key in ("sxy", "sx"):
            if key in fmt:
                s = t.number(no, f, fmt[key], key)
                break
        if s <= 0:
            raise ProjectError(f"{t.name}, line {no}: the mark precision must be positive")
        marks.append((ph, pt, x, y, s))

    marked = {m[1] for m in marks}
    control = _points(inp, "ctrl_pts", base, here, dbat_dir, name, marked, with_sigma=True)
    checks = [r[:4] for r in _points(inp, "check_pts", base, here, dbat_dir, name, marked, with_sigma=False)]
    return make_project(cameras, photos, marks, control, checkpoint_rows=checks, root=here)


def _points(inp: _Node, tag: str, base, here, dbat_dir, name, marked, with_sigma: bool) -> list:
    node = inp.find(tag)
    if node is None:
        return []
    lst, fmt = _list_file(node, base, here, dbat_dir, name, ("id", "x", "y", "z"))
    t, rows = _rows(lst, fmt)
    out, seen = [], {}
    for no, f in rows:
        pid = t.cell(no, f, fmt["id"], "id")
        if pid in seen:
            raise ProjectError(f"{t.name}, line {no}: point {pid} is listed twice (line {seen[pid]})")
        seen[pid] = no
        xyz = [t.number(no, f, fmt[c], c) for c in "xyz"]
        sig = [0.0, 0.0, 0.0]
        if with_sigma:
            if "sxyz" in fmt:
                sig = [t.number(no, f, fmt["sxyz"], "sxyz")] * 3
            elif "sxy" in fmt:
                s = t.number(no, f, fmt["sxy"], "sxy")
                sig = [s, s, t.number(no, f, fmt["sz"], "sz") if "sz" in fmt else 0.0]
            else:
                sig = [t.number(no, f, fmt[k], k) if k in fmt else 0.0 for k in ("sx", "sy", "sz")]
            if any(s < 0 for s in sig):
                raise ProjectError(f"{t.name}, line {no}: negative precision for point {pid}")
        if pid in marked:  # an unmarked control point cannot take part
            out.append((pid, *xyz, *sig))
    return out
