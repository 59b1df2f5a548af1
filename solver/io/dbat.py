"""DBAT's script projects (the Damped Bundle Adjustment Toolbox, Börlin and
Grussenmeyer), read as DBAT's own script parser (``code/script/parse*.m``)
reads them.

The script is one XML file (``<document dbat_script_version=...>``):

* ``<input base_dir="$HERE">``: ``<cameras>`` (``<camera>`` elements, or a
  ``<file>`` naming a DBAT camera file ``<document dbat_camera_version=...>``),
  ``<images>`` (a list ``id,path`` with ``image_base_dir``), ``<image_pts>``
  (one or several lists, formats of ``id im x y sx sy sxy ignored``, with
  ``sxy`` / ``sx`` / ``sy`` attributes that override the lists' values),
  ``<ctrl_pts>`` and ``<check_pts>`` (formats of ``id label dummy x y z sx sy
  sz sxy sxyz``, each with optional ``<filter id="351,410">remove|keep</filter>``:
  one file can give both the control and the check points), ``<prior_eo>``;
  paths may start with ``$DBAT`` (DBAT's installation folder), ``$HOME`` or
  ``$HERE`` (the script's folder); relative paths are taken from base_dir;
* ``<operations>``: ``set_initial_values`` (``<io>``: ``loaded`` values of the
  camera or ``default`` ones -- c = the focal length, the principal point in
  the centre, no distortion -- per parameter or for all) and
  ``set_bundle_estimate_params`` (which interior parameters are estimated:
  all, cc, pp, px, py, K, P, K1.., P1.., aspect, skew), both as
  ``<operation>`` children or (older scripts) directly;
* ``<c>`` elements are comments anywhere; ``<meta>`` and ``<output>`` are
  DBAT's own business.

DBAT's camera (``<camera>``): ``<sensor>`` the format in camera units
(``auto`` for the width, which then follows from ``<aspect>`` = pixel width /
pixel height), ``<image>`` the size in pixels, ``<focal>`` the nominal focal
length, ``<cc>`` the camera constant (or ``focal``), ``<pp>`` the principal
point, ``<K>``/``<P>`` the radial and decentring coefficients (``nK``/``nP`` of
them), ``<skew>``; models 1-3 are DBAT's "backward" (photogrammetric) ones,
ours.  DBAT holds the camera internally with y up from the top-left corner and
the correction subtracted, so a camera file gives the principal point y as a
negative number (``<pp>26.577,-38.811</pp>`` on a 77.976 mm high sensor) and
K and P with the signs opposite to DBAT's report and PhotoModeler (DBAT's
report flips them: ``code/bundle/bundle_result_file.m``).  A camera whose
principal point y is positive is taken as written in the report's convention
(y down, K and P as printed); the import says which it assumed.  The
conversion to our model is then PhotoModeler's (:func:`.photomodeler.pm_camera`:
a pixel that is not square is our b1; DBAT's skew is our b2).

DBAT's ids are whole numbers: ``007`` and ``7`` are the same point, as in DBAT.
What the script does not say is assumed and said in ``Project.notes``.
"""
from __future__ import annotations

import math
import os
import xml.parsers.expat

from ..project import PARAM_NAMES, Camera, Photo, Project, ProjectError, make_project
from .photomodeler import pm_camera
from .text import TextFile, decode, read_bytes

#: an XML script or camera file larger than this is refused before it is parsed (bytes)
MAX_XML_BYTES = 64 * 2 ** 20
#: the precision of a mark when neither its list nor the script gives one (px)
DEFAULT_SIGMA_PX = 1.0
#: the format keywords DBAT's list readers know
IMAGE_PTS_KEYS = ("id", "im", "ignored", "x", "y", "sx", "sy", "sxy")
POINTS_KEYS = ("id", "label", "dummy", "x", "y", "z", "sx", "sy", "sz", "sxy", "sxyz")
IMAGES_KEYS = ("id", "label", "path", "dummy", "cam")
#: what <input> may hold (DBAT refuses anything else)
INPUT_TAGS = ("c", "ctrl_pts", "check_pts", "images", "prior_eo", "image_pts", "cameras")
#: what a <camera> may hold
CAMERA_TAGS = ("c", "id", "name", "unit", "sensor", "image", "aspect", "nK", "nP", "focal", "model", "cc", "pp",
               "K", "P", "skew", "all", "calibrated")


class _Node:
    __slots__ = ("tag", "attrib", "children", "parts", "line", "col", "file")

    def __init__(self, tag, attrib, line, col, file):
        self.tag, self.attrib, self.line, self.col, self.file = tag, attrib, line, col, file
        self.children, self.parts = [], []

    def find(self, tag):
        return next((c for c in self.children if c.tag == tag), None)

    def findall(self, tag):
        return [c for c in self.children if c.tag == tag]

    def elements(self):
        """The children that are not comments (<c>)."""
        return [c for c in self.children if c.tag != "c"]

    def value(self) -> str:
        return "".join(self.parts).strip()

    def where(self) -> str:
        return f"{self.file}, line {self.line}, column {self.col}"


def _parse_xml(path, root_attr: str, what: str) -> _Node:
    """A small element tree with line numbers (ElementTree keeps none).  A
    document type declaration or an entity is refused (no entity expansion, no
    external file: the work is bounded by the size of the file)."""
    path = os.fspath(path)
    name = os.path.basename(path)
    raw = read_bytes(path)
    if len(raw) > MAX_XML_BYTES:
        raise ProjectError(f"{name}: {len(raw)} bytes; a DBAT {what} over {MAX_XML_BYTES >> 20} MB is refused")
    text = decode(raw, name)
    if not text.strip():
        raise ProjectError(f"{name}: the file is empty")
    p = xml.parsers.expat.ParserCreate()
    p.SetParamEntityParsing(xml.parsers.expat.XML_PARAM_ENTITY_PARSING_NEVER)
    stack, root = [], []

    def refuse(kind):
        def handler(*_):
            raise ProjectError(f"{name}, line {p.CurrentLineNumber}, column {p.CurrentColumnNumber + 1}: {kind} is"
                               f" refused (a DBAT {what} has none; entities can make a small file expand without"
                               " bound or read other files)")
        return handler

    def start(tag, attrib):
        node = _Node(tag, attrib, p.CurrentLineNumber, p.CurrentColumnNumber + 1, name)
        (stack[-1].children if stack else root).append(node)
        stack.append(node)

    def end(tag):
        stack.pop()

    def chars(data):
        if stack:
            stack[-1].parts.append(data)  # joined once: no quadratic growth

    p.StartDoctypeDeclHandler = refuse("a document type declaration (<!DOCTYPE ...>)")
    p.EntityDeclHandler = refuse("an entity declaration")
    p.ExternalEntityRefHandler = refuse("an external entity")
    p.SkippedEntityHandler = refuse("an entity reference")
    p.StartElementHandler, p.EndElementHandler, p.CharacterDataHandler = start, end, chars
    try:
        p.Parse(text, True)
    except xml.parsers.expat.ExpatError as e:
        raise ProjectError(f"{name}, line {e.lineno}, column {e.offset + 1}: not well-formed XML"
                           f" ({xml.parsers.expat.ErrorString(e.code)})") from None
    doc = root[0]
    if doc.tag != "document" or root_attr not in doc.attrib:
        raise ProjectError(f"{doc.where()}: not a DBAT {what} (the root element is <{doc.tag}>, not <document"
                           f" {root_attr}=...>)")
    return doc


# -- paths -------------------------------------------------------------------------------------------
def _is_absolute(path: str) -> bool:
    return path.startswith(("/", "\\")) or (len(path) > 1 and path[0].isalpha() and path[1] == ":")


def _guess_dbat_dir(here: str) -> str | None:
    """DBAT's installation folder when the script lies inside it (``$DBAT/data/script/NAME/``)."""
    d = os.path.abspath(here)
    while True:
        if os.path.isdir(os.path.join(d, "code")) and os.path.isdir(os.path.join(d, "data")):
            return d
        parent = os.path.dirname(d)
        if parent == d:
            return None
        d = parent


class _Paths:
    """DBAT's path rules (``parsepath``, ``getattrbasedir``): $DBAT, $HOME and $HERE as
    the first component, absolute paths start with / or \\ or a drive letter."""

    def __init__(self, here: str, dbat_dir: str | None, notes: list):
        self.here, self.notes = here, notes
        self.dbat = dbat_dir or os.environ.get("DBAT") or _guess_dbat_dir(here)
        self.dbat_unknown = False

    def expand(self, path: str, base: str) -> str:
        path = path.strip()
        for key, val in (("$DBAT", None), ("$HOME", os.path.expanduser("~")), ("$HERE", self.here)):
            if path == key or path.startswith((key + "/", key + "\\")):
                if key == "$DBAT":
                    val = self.dbat
                    if val is None:
                        self.dbat_unknown = True
                        val = self.here
                path = os.path.join(val, path[len(key) + 1:])
                break
        if not path or _is_absolute(path):
            return path
        return os.path.join(base, path)


def _need(node: _Node, tag: str) -> _Node:
    c = node.find(tag)
    if c is None:
        raise ProjectError(f"{node.where()}: <{node.tag}> has no <{tag}>")
    return c


def _check_tags(node: _Node, known) -> None:
    for c in node.children:
        if c.tag not in known:
            raise ProjectError(f"{c.where()}: unknown element <{c.tag}> in <{node.tag}> (DBAT knows"
                               f" {', '.join('<' + k + '>' for k in known if k != 'c')})")


# -- the lists ------------------------------------------------------------------------------------------
class _List:
    """One list file of the script: its format keywords, its rows (as long as the format)."""

    def __init__(self, file_node: _Node, paths: _Paths, base: str, known, required):
        fmt = file_node.attrib.get("format")
        if fmt is None:
            raise ProjectError(f"{file_node.where()}: <file> has no format attribute (e.g. format=\"im,id,x,y\")")
        self.keys = [s.strip().lower() for s in fmt.split(",")]
        bad = [k for k in self.keys if k not in known]
        if bad:
            raise ProjectError(f"{file_node.where()}: the format {fmt!r} has unknown part(s) {', '.join(bad)}"
                               f" (DBAT knows {', '.join(known)})")
        missing = [r for r in required if r not in self.keys and not (r == "sxyz" and "x" in self.keys)]
        if missing:
            raise ProjectError(f"{file_node.where()}: the format {fmt!r} of <{file_node.tag}> lacks"
                               f" {', '.join(missing)}")
        self.col = {k: j for j, k in enumerate(self.keys) if k not in ("ignored", "dummy")}
        path = paths.expand(file_node.value(), base)
        if not os.path.isfile(path):
            raise ProjectError(f"{file_node.where()}: {file_node.value()} not found (looked for {path})")
        self.t = t = TextFile(path)
        t.end_check("DBAT's lists")
        self.rows = []
        for no, line in t.data_lines():
            f = t.split(no, line)
            if len(f) != len(self.keys):
                raise ProjectError(f"{t.name}, line {no}: {len(f)} values, but the format {fmt!r} has"
                                   f" {len(self.keys)}{t.separator_hint(line)}")
            self.rows.append((no, f))
        if not self.rows:
            raise ProjectError(f"{t.name}: no data lines")

    @property
    def name(self):
        return self.t.name

    def has(self, key):
        return key in self.col

    def id(self, no, f, key) -> str:
        s = self.t.cell(no, f, self.col[key], key)
        try:
            v = int(s)
        except ValueError:
            raise ProjectError(f"{self.t.where(no, f'{self.col[key] + 1} ({key})')}: {s!r} is not a whole number;"
                               " DBAT's ids are whole numbers") from None
        return str(v)

    def text(self, no, f, key) -> str:
        return self.t.cell(no, f, self.col[key], key, required=False)

    def number(self, no, f, key, **kw) -> float:
        return self.t.number(no, f, self.col[key], key, **kw)


def _ids(text: str, node: _Node) -> set:
    out = set()
    for s in text.split(","):
        s = s.strip()
        if not s:
            continue
        try:
            out.add(str(int(s)))
        except ValueError:
            raise ProjectError(f"{node.where()}: filter id {s!r} is not a whole number") from None
    return out


def _points(node: _Node, paths: _Paths, base: str, with_sigma: bool) -> list:
    """The rows (id, X, Y, Z, sX, sY, sZ) of ctrl_pts / check_pts, filtered as DBAT filters them."""
    _check_tags(node, ("c", "file", "filter"))
    lst = _List(_need(node, "file"), paths, base, POINTS_KEYS, ("id", "x", "y", "z"))
    out, seen = [], {}
    for no, f in lst.rows:
        pid = lst.id(no, f, "id")
        if pid in seen:
            raise ProjectError(f"{lst.name}, line {no}: point {pid} is listed twice (line {seen[pid]})")
        seen[pid] = no
        xyz = [lst.number(no, f, c) for c in "xyz"]
        sig = [0.0, 0.0, 0.0]
        if with_sigma:
            if lst.has("sxyz"):
                sig = [lst.number(no, f, "sxyz", nonnegative=True)] * 3
            if lst.has("sxy"):
                sig[0] = sig[1] = lst.number(no, f, "sxy", nonnegative=True)
            for k, c in enumerate("xyz"):
                if lst.has("s" + c):
                    sig[k] = lst.number(no, f, "s" + c, nonnegative=True)
        out.append((pid, *xyz, *sig))
    for flt in node.findall("filter"):
        if "id" not in flt.attrib:
            raise ProjectError(f"{flt.where()}: <filter> has no id attribute (id=\"351,410\")")
        ids = _ids(flt.attrib["id"], flt)
        how = flt.value()
        if how == "remove":
            out = [r for r in out if r[0] not in ids]
        elif how == "keep":
            out = [r for r in out if r[0] in ids]
        else:
            raise ProjectError(f"{flt.where()}: unknown filter {how!r} (remove or keep)")
    return out


# -- the camera -----------------------------------------------------------------------------------------
def _numbers(node: _Node, n=None, allow=()) -> list:
    out = []
    for s in node.value().split(","):
        s = s.strip()
        if s.lower() in allow:
            out.append(s.lower())
            continue
        try:
            v = float(s)
        except ValueError:
            raise ProjectError(f"{node.where()}: <{node.tag}> {s!r} is not a number") from None
        if not math.isfinite(v):
            raise ProjectError(f"{node.where()}: <{node.tag}> {s!r} is not a finite number")
        out.append(v)
    if n is not None and len(out) != n:
        raise ProjectError(f"{node.where()}: <{node.tag}> needs {n} comma-separated value(s), not {len(out)}"
                           f" ({node.value()!r})")
    return out


class _DbatCamera:
    """A <camera> element as DBAT's parsedbatxmlcamstruct reads it (values as written)."""

    def __init__(self, node: _Node):
        _check_tags(node, CAMERA_TAGS)
        self.node = node
        get = node.find
        self.id = None
        if get("id") is not None:
            v = _numbers(get("id"), 1)[0]
            if v != int(v):
                raise ProjectError(f"{get('id').where()}: <id> {get('id').value()!r} is not a whole number")
            self.id = str(int(v))
        self.name = get("name").value() if get("name") is not None else ""
        unit = get("unit")
        if unit is not None and unit.value().lower() not in ("mm", ""):
            raise ProjectError(f"{unit.where()}: camera unit {unit.value()!r}; only mm is supported")
        model = get("model")
        if model is not None and _numbers(model, 1)[0] not in (1, 2, 3):
            raise ProjectError(f"{model.where()}: lens model {model.value()}; only DBAT's backward"
                               " (photogrammetric) models 1-3 are supported, not the forward (computer vision) ones")
        W, H = _numbers(_need(node, "image"), 2)
        if W != int(W) or H != int(H) or W <= 0 or H <= 0:
            raise ProjectError(f"{get('image').where()}: <image> must be two positive whole numbers of pixels")
        self.W, self.H = int(W), int(H)
        sw, sh = _numbers(_need(node, "sensor"), 2, allow=("auto",))
        if sh == "auto" or (sw != "auto" and sw <= 0) or sh <= 0:
            raise ProjectError(f"{get('sensor').where()}: <sensor> needs the width (or auto) and a positive height"
                               " in mm")
        asp = get("aspect")
        aspect = _numbers(asp, 1, allow=("auto",))[0] if asp is not None else 1.0
        if aspect != "auto" and not aspect > 0:
            raise ProjectError(f"{asp.where()}: <aspect> must be positive (pixel width / pixel height)")
        self.aspect_note = ""
        if sw == "auto":
            if aspect == "auto":
                raise ProjectError(f"{get('sensor').where()}: the sensor width and the aspect cannot both be auto")
            sw = aspect * sh * self.W / self.H
        elif aspect != "auto" and asp is not None:
            implied = (sw / self.W) / (sh / self.H)
            if abs(implied - aspect) > 1e-6 * aspect:
                self.aspect_note = (f"{asp.where()}: <aspect> {aspect:g} differs from the pixel aspect of <sensor>"
                                    f" ({implied:.9g}); the sensor size is used")
        self.sensor = (float(sw), float(sh))
        self.focal = _numbers(get("focal"), 1)[0] if get("focal") is not None else None
        cc = get("cc")
        self.cc = None
        if cc is not None:
            v = _numbers(cc, 1, allow=("focal", "default"))[0]
            self.cc = None if isinstance(v, str) else v
        if self.focal is None and self.cc is None:
            raise ProjectError(f"{node.where()}: <camera> has neither <focal> nor <cc>")
        for tag, v in (("focal", self.focal), ("cc", self.cc)):
            if v is not None and not v > 0:
                raise ProjectError(f"{get(tag).where()}: <{tag}> must be positive")
        self.nK = int(_numbers(get("nK"), 1)[0]) if get("nK") is not None else None
        self.nP = int(_numbers(get("nP"), 1)[0]) if get("nP") is not None else None
        self.K = _numbers(get("K")) if get("K") is not None else None
        self.P = _numbers(get("P")) if get("P") is not None else None
        for tag, vals, n, most in (("K", self.K, self.nK, 3), ("P", self.P, self.nP, 2)):
            if vals is not None and n is not None and len(vals) != n:
                raise ProjectError(f"{get(tag).where()}: <{tag}> has {len(vals)} values but n{tag} is {n}")
            if vals is not None and any(v != 0 for v in vals[most:]):
                raise ProjectError(f"{get(tag).where()}: <{tag}> has {len(vals)} terms; the camera model has"
                                   f" {most} ({tag}1..{tag}{most})")
        pp = get("pp")
        self.pp = None
        if pp is not None:
            v = _numbers(pp, None, allow=("default",))
            if v != ["default"]:
                if len(v) != 2 or any(isinstance(x, str) for x in v):
                    raise ProjectError(f"{pp.where()}: <pp> needs x,y in mm or default")
                self.pp = (float(v[0]), float(v[1]))
        self.skew = _numbers(get("skew"), 1)[0] if get("skew") is not None else 0.0
        if get("all") is not None:
            if get("all").value() != "default":
                raise ProjectError(f"{get('all').where()}: <all> {get('all').value()!r}; only default is known")
            self.cc, self.pp, self.K, self.P, self.skew = None, None, None, None, 0.0
        if self.id is None:
            self.id = "1"

    def n_terms(self):
        nK = self.nK if self.nK is not None else (len(self.K) if self.K is not None else 0)
        nP = self.nP if self.nP is not None else (len(self.P) if self.P is not None else 0)
        return min(nK, 3), min(nP, 2)

    def camera(self, initial: dict, estimate: dict, notes: list) -> Camera:
        """Our Camera: the values set_initial_values chooses, the parameters set_bundle_estimate_params estimates."""
        loaded = {"cc": self.cc, "pp": self.pp, "K": self.K, "P": self.P, "skew": self.skew}
        use = {k: initial.get(k, initial.get("all", "loaded")) for k in loaded}
        where = self.node.where()
        c = self.cc if (use["cc"] == "loaded" and self.cc is not None) else self.focal
        if c is None:
            raise ProjectError(f"{where}: the initial camera constant is the focal length, but <camera> has no"
                               " <focal>")
        if use["cc"] == "loaded" and self.cc is None:
            notes.append(f"camera {self.id}: no <cc>: c starts at the focal length {c:g} mm")
        pp = self.pp if use["pp"] == "loaded" else None
        K = self.K if use["K"] == "loaded" else None
        P = self.P if use["P"] == "loaded" else None
        skew = self.skew if use["skew"] == "loaded" else 0.0
        sign = 1.0
        if pp is not None:
            if pp[1] <= 0:  # DBAT's internal frame: y up from the top-left corner, correction subtracted
                pp, sign = (pp[0], -pp[1]), -1.0
                if any(v != 0 for v in (K or []) + (P or [])) or pp[1] != 0:
                    notes.append(f"camera {self.id}: principal point y {-pp[1]:g} mm (negative): DBAT's camera-file"
                                 " convention, y up from the top-left corner; K and P taken with their signs"
                                 " flipped, as DBAT's report prints them")
            else:
                notes.append(f"camera {self.id}: principal point y {pp[1]:g} mm (positive): taken as DBAT's report"
                             " convention, y down from the top-left corner, K and P as written")
        K = [sign * v for v in (K or [])][:3]
        P = [sign * v for v in (P or [])][:2]
        nK, nP = self.n_terms()
        est = set()
        for k, on in estimate.items():  # in the script's order: a later setting overrides
            if k == "K":
                names = [f"k{i}" for i in range(1, nK + 1)]
            elif k == "P":
                names = [f"p{i}" for i in range(1, nP + 1)]
            elif k[0] in "kp" and k[1:].isdigit():
                n = int(k[1:])
                if on and n > (nK if k[0] == "k" else nP):
                    raise ProjectError(f"{where}: {k.upper()} is estimated but the camera has n{k[0].upper()}"
                                       f" = {nK if k[0] == 'k' else nP}")
                names = [k] if n <= 3 else []
            else:
                names = [k]
            est = est | set(names) if on else est - set(names)
        cam = pm_camera(self.W, self.H, c, pp, self.sensor, K, P, id=self.id,
                        estimate=tuple(e for e in PARAM_NAMES if e in est))
        if skew:
            cam.params[PARAM_NAMES.index("b2")] = skew
            notes.append(f"camera {self.id}: DBAT's skew {skew:g} is our shear b2 (DBAT applies it after the lens"
                         " distortion: equal to first order)")
        if self.aspect_note:
            notes.append(self.aspect_note)
        return cam


def _cameras(node: _Node, paths: _Paths, base: str) -> list:
    _check_tags(node, ("c", "camera", "file"))
    cams = [_DbatCamera(c) for c in node.findall("camera")]
    for f in node.findall("file"):
        path = paths.expand(f.value(), base)
        if not os.path.isfile(path):
            raise ProjectError(f"{f.where()}: camera file {f.value()} not found (looked for {path})")
        doc = _parse_xml(path, "dbat_camera_version", "camera file")
        _check_tags(doc, ("c", "cameras"))
        inner = _need(doc, "cameras")
        _check_tags(inner, ("c", "camera"))
        cams += [_DbatCamera(c) for c in inner.findall("camera")]
    if not cams:
        raise ProjectError(f"{node.where()}: <cameras> lists no <camera> and no camera <file>")
    seen = {}
    for c in cams:
        if c.id in seen:
            raise ProjectError(f"{c.node.where()}: camera {c.id} is defined twice (also {seen[c.id]})")
        seen[c.id] = c.node.where()
    return cams


# -- the operations -----------------------------------------------------------------------------------
_IO_ESTIMATE = {"cc": ("c",), "pp": ("x0", "y0"), "px": ("x0",), "py": ("y0",), "k": ("K",), "p": ("P",),
                "aspect": ("b1",), "as": ("b1",), "skew": ("b2",), "sk": ("b2",)}
_IO_INITIAL = ("cc", "pp", "K", "P", "aspect", "skew")


def _operations(doc: _Node) -> list:
    ops = doc.find("operations")
    if ops is None:
        return []
    out = []
    for op in ops.elements():
        if op.tag == "operation":
            out += [(c.tag, c) for c in op.elements()] or [(op.value(), op)]
        else:  # the older form: the operation's element directly
            out.append((op.tag, op))
    return out


def _io_block(op: _Node):
    io = op.find("io")
    if io is None:
        return None
    if not io.elements():  # the abbreviated form <io>true</io>
        return [("all", io.value(), io)]
    return [(c.tag, c.value(), c) for c in io.elements()]


def _estimate_and_initial(doc: _Node) -> tuple:
    """Which interior parameters the bundle estimates (set_bundle_estimate_params, in
    order: a later one overrides), and the initial values set_initial_values chooses."""
    est, initial, seen_est = {}, {}, False
    for kind, op in _operations(doc):
        if kind == "set_bundle_estimate_params":
            block = _io_block(op)
            if block is None:
                continue
            seen_est = True
            for tag, v, node in block:
                if v not in ("true", "false"):
                    raise ProjectError(f"{node.where()}: <{tag}> must be true or false, not {v!r}")
                on = v == "true"
                low = tag.lower()
                if tag == "all":
                    keys = ("c", "x0", "y0", "K", "P", "b1", "b2")
                elif low in _IO_ESTIMATE:
                    keys = _IO_ESTIMATE[low]
                elif low[:1] in "kp" and low[1:].isdigit():
                    keys = (low,)
                else:
                    raise ProjectError(f"{node.where()}: unknown interior parameter <{tag}> (DBAT knows all, cc,"
                                       " pp, px, py, K, P, K1.., P1.., aspect, skew)")
                for k in keys:
                    est.pop(k, None)  # re-insert: the order of the settings is kept
                    est[k] = on
        elif kind == "set_initial_values":
            block = _io_block(op)
            for tag, v, node in block or []:
                if tag not in ("all",) + _IO_INITIAL:
                    raise ProjectError(f"{node.where()}: unknown element <{tag}> in set_initial_values/io")
                if v in ("loaded", "default") or (tag == "cc" and v == "focal"):
                    initial[tag] = "loaded" if v == "loaded" else "default"
                else:
                    raise ProjectError(f"{node.where()}: set_initial_values <{tag}> {v!r}: only loaded and default"
                                       " (the camera's values or DBAT's defaults) are read")
        elif kind == "set_camera_values":  # older scripts: <cc>focal</cc>, <others>default</others>
            for c in op.elements():
                if c.tag == "cc" and c.value() == "focal":
                    initial["cc"] = "default"
                elif c.tag == "others" and c.value() == "default":
                    for k in ("pp", "K", "P", "aspect", "skew"):
                        initial[k] = "default"
    return est, initial, seen_est


def _find_image(path: str, here: str, images_dir: str | None) -> str:
    if os.path.exists(path):
        return path
    base = os.path.basename(path.replace("\\", "/"))
    for d in filter(None, (images_dir, here, os.path.join(here, "images"), os.path.join(here, "..", "images"))):
        cand = os.path.join(d, base)
        if os.path.exists(cand):
            return os.path.normpath(cand)
    return path


# -- the whole script ---------------------------------------------------------------------------------
def read_dbat(path, *, dbat_dir: str | None = None, images_dir: str | None = None) -> Project:
    """A Project from a DBAT script (XML), with the camera, marks, control, check
    points and settings DBAT would use.

    dbat_dir: DBAT's installation folder (for ``$DBAT`` in paths; default: the
    environment variable DBAT, or the folder holding the script when it lies
    in DBAT's tree).  An image that is not where the script says is looked for
    by name in images_dir, the script's folder, its ``images`` folder and
    ``../images``.  Photo paths are relative to the script's folder
    (``Project.root``); what was assumed is in ``Project.notes``.
    """
    path = os.path.abspath(os.fspath(path))
    name = os.path.basename(path)
    here = os.path.dirname(path)
    notes = []
    doc = _parse_xml(path, "dbat_script_version", "script")
    inp = _need(doc, "input")
    _check_tags(inp, INPUT_TAGS)
    paths = _Paths(here, dbat_dir, notes)
    base = paths.expand(inp.attrib.get("base_dir", "$HERE"), here)

    dcams = _cameras(_need(inp, "cameras"), paths, base)
    est, initial, seen_est = _estimate_and_initial(doc)
    if not seen_est:
        notes.append("the script sets no set_bundle_estimate_params/io: the camera is held fixed")
    cameras = [c.camera(initial, est, notes) for c in dcams]
    cam_of = {c.id: k for k, c in enumerate(cameras)}

    # images
    im = _need(inp, "images")
    _check_tags(im, ("c", "file"))
    im_base = paths.expand(im.attrib["image_base_dir"], here) if "image_base_dir" in im.attrib else base
    lst = _List(_need(im, "file"), paths, base, IMAGES_KEYS, ("id", "path"))
    photos, seen, missing = [], {}, 0  # seen: image id -> line
    for no, f in lst.rows:
        pid = lst.id(no, f, "id")
        if pid in seen:
            raise ProjectError(f"{lst.name}, line {no}: image {pid} is listed twice (line {seen[pid]})")
        seen[pid] = no
        cam = lst.id(no, f, "cam") if lst.has("cam") else cameras[0].id
        if cam not in cam_of:
            raise ProjectError(f"{lst.name}, line {no}, column {lst.col['cam'] + 1} (cam): camera {cam} is not in"
                               f" {name}")
        file = _find_image(paths.expand(lst.text(no, f, "path"), im_base), here, images_dir)
        if not os.path.exists(file):
            missing += 1
        rel = os.path.relpath(file, here) if os.path.isabs(file) else file
        photos.append(Photo(pid, cam_of[cam], rel))
    if missing:
        notes.append(f"{missing} of {len(photos)} photo files not found"
                     + (" ($DBAT, DBAT's installation folder, is not known: give dbat_dir / --dbat-dir or the"
                        " photos' folder)" if paths.dbat_unknown else "") + "; the marks do not need them")

    photo_cam = {p.id: p.camera for p in photos}
    # marks, from every list of <image_pts>
    ip = _need(inp, "image_pts")
    _check_tags(ip, ("c", "file"))
    files = ip.findall("file")
    if not files:
        raise ProjectError(f"{ip.where()}: <image_pts> has no <file>")
    marks, where, no_sigma = [], {}, 0
    for fnode in files:
        lst = _List(fnode, paths, base, IMAGE_PTS_KEYS, ("im", "id", "x", "y"))
        over = {k: _numbers_attr(fnode, k) for k in ("sxy", "sx", "sy") if k in fnode.attrib}
        for no, f in lst.rows:
            ph = lst.id(no, f, "im")
            if ph not in seen:
                raise ProjectError(f"{lst.name}, line {no}, column {lst.col['im'] + 1} (im): image {ph} is not in"
                                   " the image list")
            pt = lst.id(no, f, "id")
            if (ph, pt) in where:
                raise ProjectError(f"{lst.name}, line {no}: point {pt} is marked twice on image {ph}"
                                   f" (also {where[ph, pt]})")
            where[ph, pt] = f"{lst.name}, line {no}"
            x = lst.number(no, f, "x")
            y = lst.number(no, f, "y")
            sx = sy = None
            if lst.has("sxy"):
                sx = sy = lst.number(no, f, "sxy", positive=True)
            if lst.has("sx"):
                sx = lst.number(no, f, "sx", positive=True)
            if lst.has("sy"):
                sy = lst.number(no, f, "sy", positive=True)
            sx = over.get("sxy", over.get("sx", sx)) if ("sxy" in over or "sx" in over) else sx
            sy = over.get("sxy", over.get("sy", sy)) if ("sxy" in over or "sy" in over) else sy
            if sx is None and sy is None:
                s = DEFAULT_SIGMA_PX
                no_sigma += 1
            else:
                sx, sy = (sx if sx is not None else sy), (sy if sy is not None else sx)
                s = math.sqrt(sx * sy)  # one precision per mark: the geometric mean of DBAT's two
            cam = cameras[photo_cam[ph]]
            for key, v, size in (("x", x, cam.width_px), ("y", y, cam.height_px)):
                if not 0.0 <= v <= size:
                    raise ProjectError(f"{lst.name}, line {no}, column {lst.col[key] + 1} ({key}): point {pt} on"
                                       f" image {ph} at {v:g} px is outside the {cam.width_px} x {cam.height_px} px"
                                       f" image of camera {cam.id}")
            marks.append((ph, pt, x, y, s))
    if no_sigma:
        notes.append(f"{no_sigma} marks without a precision (no sxy, sx or sy): {DEFAULT_SIGMA_PX:g} px assumed")
    anis = [f for f in files if "sx" in f.attrib and "sy" in f.attrib and f.attrib["sx"] != f.attrib["sy"]]
    if anis:
        notes.append("marks with different sx and sy: one precision per mark, their geometric mean")

    marked = {m[1] for m in marks}
    cnode, knode = inp.find("ctrl_pts"), inp.find("check_pts")
    control = _points(cnode, paths, base, True) if cnode is not None else []
    checks = [r[:4] for r in _points(knode, paths, base, False)] if knode is not None else []
    both = sorted({r[0] for r in control} & {r[0] for r in checks}, key=int)
    if both:
        raise ProjectError(f"{name}: point(s) {', '.join(both)} are both control and check points (DBAT refuses"
                           " this too: filter them with <filter id=...>)")
    unmarked = [r[0] for r in control if r[0] not in marked]
    if unmarked:
        notes.append(f"control point(s) never marked, left out: {', '.join(unmarked)}")
    control = [r for r in control if r[0] in marked]
    checks = [r for r in checks if r[0] in marked]
    if inp.find("prior_eo") is not None:
        notes.append("<prior_eo> is not used: the solver computes its own first orientations")
    rays = {}
    for m in marks:
        rays[m[1]] = rays.get(m[1], 0) + 1
    for kind, op in _operations(doc):
        if kind == "check_ray_count":
            need = int(_numbers_attr(op, "min_rays")) if "min_rays" in op.attrib else 2
            ctrl_ids = {r[0] for r in control}
            few = sorted((p for p, n in rays.items() if n < need and p not in ctrl_ids), key=int)
            if few:
                notes.append(f"{len(few)} point(s) have fewer than {need} rays (DBAT's check_ray_count would stop):"
                             f" {', '.join(few[:10])}{' ...' if len(few) > 10 else ''}")
    P = make_project(cameras, photos, marks, control, checkpoint_rows=checks, root=here)
    P.notes = notes
    return P


def _numbers_attr(node: _Node, key: str) -> float:
    s = node.attrib[key]
    try:
        v = float(s)
    except ValueError:
        raise ProjectError(f"{node.where()}: attribute {key}={s!r} is not a number") from None
    if not (math.isfinite(v) and v > 0):
        raise ProjectError(f"{node.where()}: attribute {key}={s!r} must be a positive number")
    return v
