"""The one data model of the solver: a photogrammetric project.

Frames and units, stated once for the whole package
----------------------------------------------------
* Pixel frame: origin at the top-left corner of the image, x right, y down;
  the centre of the top-left pixel is (0.5, 0.5).
* Image frame (mm): origin at the image centre, x right, y up
  (``x = (x_px - width/2) * pixel_mm``, ``y = (height/2 - y_px) * pixel_mm``).
  The principal point (x0, y0) and all distortion terms are in this frame.
* Camera frame: x right in the image, y up, z toward the viewer, so the camera
  looks along -z (the frame of a Blender camera object).
* Object frame: right-handed, in object units (metres unless the control says
  otherwise).  A photo's exterior orientation is (R, X0): ``R`` turns
  object-frame vectors into the camera frame, ``X0`` is the projection centre,
  so a point X is seen at ``(u, v, w) = R (X - X0)``.

Everything is held in numpy arrays indexed by position; ids (text) are kept in
lists beside them.  Marks are one flat table (photo index, point index, xy, sigma)
so that every hot path is vectorised over marks.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Optional

import numpy as np

#: The camera parameters, in the order used by every parameter vector: THE one
#: list; every other list of parameter names (the result's keys, the tables'
#: columns, the add-on's properties, the report, the calibration file, the
#: formats) derives from it (tests/solver/test_param_names.py checks them all).
PARAM_NAMES = ("c", "x0", "y0", "k1", "k2", "k3", "p1", "p2", "b1", "b2")
PARAM_INDEX = {name: i for i, name in enumerate(PARAM_NAMES)}
#: The parameters that are lengths in mm (the others are coefficients of mm powers, or pure numbers).
LENGTH_PARAMS = ("c", "x0", "y0")
#: Keys under which the result and the calibration file report each parameter: c_mm, x0_mm, y0_mm, k1, ...
PARAM_KEYS = tuple(n + "_mm" if n in LENGTH_PARAMS else n for n in PARAM_NAMES)


class ProjectError(ValueError):
    """Bad input: the message names the file, photo or point at fault."""


@dataclass
class Camera:
    """Interior orientation of one camera body and lens (shared by its photos)."""

    id: str
    width_px: int
    height_px: int
    pixel_mm: float
    #: values (or first guesses) of PARAM_NAMES, shape (10,)
    params: np.ndarray
    #: names of the parameters the adjustment estimates
    estimate: tuple = ()
    #: optional a-priori standard deviations, shape (10,); 0 or nan = none
    prior_sigma: Optional[np.ndarray] = None

    @property
    def c(self) -> float:
        return float(self.params[0])

    @property
    def sensor_mm(self) -> tuple:
        return (self.width_px * self.pixel_mm, self.height_px * self.pixel_mm)

    def estimated_mask(self) -> np.ndarray:
        m = np.zeros(len(PARAM_NAMES), bool)
        for name in self.estimate:
            m[PARAM_INDEX[name]] = True
        return m


@dataclass
class Photo:
    id: str
    camera: int  # index into Project.cameras
    path: str = ""


@dataclass
class Marks:
    """All image measurements as one flat table."""

    photo: np.ndarray  # (n,) int, index into Project.photos
    point: np.ndarray  # (n,) int, index into Project.point_ids
    xy_px: np.ndarray  # (n, 2) float, pixel frame
    sigma_px: np.ndarray  # (n,) float

    def __len__(self) -> int:
        return int(self.photo.shape[0])

    def subset(self, keep: np.ndarray) -> "Marks":
        return Marks(self.photo[keep], self.point[keep], self.xy_px[keep], self.sigma_px[keep])


@dataclass
class Control:
    """Control points: nan in xyz = coordinate not controlled; sigma 0 = fixed."""

    point: np.ndarray  # (k,) int, index into Project.point_ids
    xyz: np.ndarray  # (k, 3)
    sigma: np.ndarray  # (k, 3)

    def __len__(self) -> int:
        return int(self.point.shape[0])


@dataclass
class ScaleBars:
    a: np.ndarray  # (s,) int point indices
    b: np.ndarray
    distance: np.ndarray  # (s,)
    sigma: np.ndarray  # (s,), 0 = fixed

    def __len__(self) -> int:
        return int(self.a.shape[0])


@dataclass
class Checkpoints:
    point: np.ndarray  # (q,) int
    xyz: np.ndarray  # (q, 3)

    def __len__(self) -> int:
        return int(self.point.shape[0])


@dataclass
class UserFrame:
    """A frame defined without control: origin, a point on +X, a point in the
    XY plane (or on +Z when ``vertical``), and a known distance."""

    origin: Optional[int] = None
    x_axis: Optional[int] = None
    plane: Optional[int] = None
    plane_is_z: bool = False  # the third point lies on +Z (a vertical line) instead of in XY
    distance_a: Optional[int] = None
    distance_b: Optional[int] = None
    distance: Optional[float] = None


def _empty_int():
    return np.zeros(0, int)


@dataclass
class Project:
    cameras: list
    photos: list
    point_ids: list
    marks: Marks
    control: Control = field(default_factory=lambda: Control(_empty_int(), np.zeros((0, 3)), np.zeros((0, 3))))
    scalebars: ScaleBars = field(
        default_factory=lambda: ScaleBars(_empty_int(), _empty_int(), np.zeros(0), np.zeros(0)))
    checkpoints: Checkpoints = field(default_factory=lambda: Checkpoints(_empty_int(), np.zeros((0, 3))))
    frame: Optional[UserFrame] = None
    root: str = ""  # folder the project was read from (for photo paths)
    #: what an importer assumed where its files did not say (shown to the user; not part of the tables)
    notes: list = field(default_factory=list)

    # -- lookups -----------------------------------------------------------
    @property
    def n_photos(self) -> int:
        return len(self.photos)

    @property
    def n_points(self) -> int:
        return len(self.point_ids)

    def photo_index(self, photo_id: str) -> int:
        for i, p in enumerate(self.photos):
            if p.id == photo_id:
                return i
        raise KeyError(photo_id)

    def point_index(self, point_id: str) -> int:
        return self.point_ids.index(point_id)

    def photo_camera(self) -> np.ndarray:
        """(m,) camera index of every photo."""
        return np.array([p.camera for p in self.photos], int)

    def without_control(self) -> "Project":
        return replace(self, control=Control(_empty_int(), np.zeros((0, 3)), np.zeros((0, 3))))

    def with_marks(self, marks: Marks) -> "Project":
        return replace(self, marks=marks)


def make_project(cameras, photos, marks_rows, control_rows=(), scalebar_rows=(), checkpoint_rows=(),
                 frame=None, root="") -> Project:
    """Build a Project from plain rows (ids as text), checking references.

    marks_rows: iterable of (photo_id, point_id, x_px, y_px, sigma_px)
    control_rows: (point_id, X, Y, Z, sX, sY, sZ) with nan for a free coordinate
    scalebar_rows: (point_a, point_b, distance, sigma)
    checkpoint_rows: (point_id, X, Y, Z)
    """
    photo_of = {p.id: i for i, p in enumerate(photos)}
    point_ids: list = []
    point_of: dict = {}

    def pidx(pid):
        if pid not in point_of:
            point_of[pid] = len(point_ids)
            point_ids.append(pid)
        return point_of[pid]

    mp, mq, mxy, ms = [], [], [], []
    for ph, pt, x, y, s in marks_rows:
        if ph not in photo_of:
            raise ProjectError(f"mark of point {pt!r} names photo {ph!r}, which is not in the photo table")
        mp.append(photo_of[ph])
        mq.append(pidx(pt))
        mxy.append((x, y))
        ms.append(s)
    marks = Marks(np.array(mp, int), np.array(mq, int), np.array(mxy, float).reshape(-1, 2), np.array(ms, float))
    ctrl = list(control_rows)
    control = Control(np.array([pidx(r[0]) for r in ctrl], int),
                      np.array([r[1:4] for r in ctrl], float).reshape(-1, 3),
                      np.array([r[4:7] for r in ctrl], float).reshape(-1, 3))
    sb = list(scalebar_rows)
    scalebars = ScaleBars(np.array([pidx(r[0]) for r in sb], int), np.array([pidx(r[1]) for r in sb], int),
                          np.array([r[2] for r in sb], float), np.array([r[3] for r in sb], float))
    ck = list(checkpoint_rows)
    checkpoints = Checkpoints(np.array([pidx(r[0]) for r in ck], int),
                              np.array([r[1:4] for r in ck], float).reshape(-1, 3))
    return Project(list(cameras), list(photos), point_ids, marks, control, scalebars, checkpoints, frame, root)
