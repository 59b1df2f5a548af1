"""Benchmark of the bundle adjustment: camcal and synthetic self-calibrating networks.

    .venv/bin/python benchmarks/bench.py                       # all networks
    .venv/bin/python benchmarks/bench.py --sizes camcal 20 200 --lsq-cap 120
    .venv/bin/python benchmarks/bench.py --sizes camcal ring36 200 roma --ceres-python /tmp/venv-colmap/bin/python

Prints one table: for every network the time and peak memory (resident set of
a fresh worker process) of the approximation, our adjustment, its precision
and the blunder detection (networks up to ``--blunders-max-marks``), the
complete solve (``solver.pipeline.solve`` as the command line runs it:
approximation, adjustment, precision, blunders; its own run), and from the same
start the same adjustment done with ``scipy.optimize.least_squares``
(jac_sparsity, 'trf', lsmr: how a Python user would do it) and with Ceres
through pycolmap's bundle adjuster (OPENCV camera), with the ratios.  Every
measurement runs in its own process (clean memory figures, and a time cap for
the slow ones: ``--lsq-cap`` seconds); runs shorter than a second are repeated
from the same start (up to 5 times within 2 s) and the fastest kept, for ours,
least_squares and Ceres alike.  Our workers set the C allocator as ``python -m
solver`` does (solver/numerics/allocator.py: freed arrays kept for reuse).

pycolmap is a benchmark-only dependency: give the Python of a separate venv
that has it (``python3.11 -m venv /tmp/venv-colmap && /tmp/venv-colmap/bin/pip
install pycolmap==4.2.1``) with ``--ceres-python``; without it the Ceres
column is left empty.

Networks (every adjustment starts from our own approximation, computed once by
the approximation worker and cached, so that all three solvers start from the
same place): ``camcal`` (../shared/data/camcal, the real 21-photo
calibration, fixed control); ``ring36``: 36 photos on two rings around a
target field with relief, rolled, 600 points; ``grid N``: N photos over a
field with relief, tilted +-15 deg and rolled by 0/90/180/270 deg, about 8 rays
per point; ``roma``: the shape of DBAT's ROMA project, 60 photos in two strips
along a 40 m facade, about 90,000 marks on 26,000 points whose tracks are
short (many two-ray points), c x0 y0 k1 k2 k3 p1 p2 estimated; ``jaicov``:
JAICOV's industrial example (../shared/data/jaicov-example) when an importer
for it is there.  The synthetic networks estimate c x0 y0 k1 k2 p1 p2 and are
free networks (a minimal datum of seven coordinates, the same fixed
coordinates for least_squares).
"""
from __future__ import annotations

import argparse
import json
import os
import pickle
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

MARKS = {20: 1_000, 200: 100_000, 600: 500_000}
ROMA = dict(n_photos=60, n_marks=90_000, mean_rays=3.5)
EST = ("c", "x0", "y0", "k1", "k2", "p1", "p2")
CACHE = Path(tempfile.gettempdir()) / "crp-bench"


# -- networks ---------------------------------------------------------------------------
def grid_network(n_photos, n_marks, rays=8.0, seed=0):
    """About n_marks marks: a trial with a tenth of the points sets the density."""
    P, _ = _grid(n_photos, max(500, n_marks // 4), rays, seed)
    return _grid(n_photos, int(round(n_marks * max(500, n_marks // 4) / max(len(P.marks), 1))), rays, seed)


def _grid(n_photos, n_marks, rays, seed):
    from solver import simulate
    from solver.geometry.rotation import exp_so3
    g = np.random.default_rng(seed)
    cam = simulate.default_camera(width_px=3000, height_px=2000, pixel_mm=0.005, c=12.0, estimate=EST,
                                  x0=0.02, y0=-0.03, k1=-2e-4, k2=1e-7, p1=1e-5, p2=-1e-5)
    nx = int(np.ceil(np.sqrt(n_photos * 1.5)))
    ny = int(np.ceil(n_photos / nx))
    per_photo = n_marks / n_photos
    # footprint (about 1.25 h x 0.83 h) holds per_photo points; a point is in ~rays photos
    spacing = 1.0
    area = rays * spacing ** 2
    h = np.sqrt(area / 1.04)
    n_points = int(round(n_marks / rays))
    lo = np.array([-0.5, -0.5]) * h
    hi = np.array([(nx - 1) * spacing, (ny - 1) * spacing]) + 0.5 * h
    xy = g.uniform(lo, hi, (n_points, 2))
    xyz = np.column_stack([xy, 0.25 * h * g.random(n_points)])
    X0, R = [], []
    for k in range(n_photos):
        i, j = k % nx, k // nx
        pos = np.array([i * spacing, j * spacing, h]) + g.normal(0, 0.05 * spacing, 3)
        target = pos - [0, 0, h] + np.r_[g.normal(0, 0.25 * h, 2), 0]
        R.append(simulate.look_at(pos, target, up=(0, 1, 0), roll_deg=90.0 * (k % 4)))
        X0.append(pos)
    P, T = simulate.build([cam], [0] * n_photos, np.array(R), np.array(X0), xyz, sigma_px=0.5, rng=g)
    return P, T


def roma_network(seed=0, n_photos=60, n_marks=90_000, mean_rays=3.5):
    """The shape of DBAT's ROMA project: 60 photos in two strips along a 40 m x 16 m
    facade with 1 m relief, 15 m away, convergent (some rolled), 5616 x 3744 px,
    c 24 mm with distortion; every point is seen from every photo in front of it,
    but its track (the photos it is marked on) is short, as matching leaves it:
    2 + a geometric number of consecutive photos, 3.5 on average (40 % of the
    points on two photos)."""
    from solver import simulate
    from solver.project import Photo, make_project
    g = np.random.default_rng(seed)
    est = ("c", "x0", "y0", "k1", "k2", "k3", "p1", "p2")
    cam = simulate.default_camera(width_px=5616, height_px=3744, pixel_mm=0.0064, c=24.0, estimate=est,
                                  x0=0.05, y0=-0.04, k1=-1.2e-4, k2=2e-7, k3=-1e-10, p1=2e-6, p2=-3e-6)
    n_points = int(n_marks / mean_rays)
    W, H = 40.0, 16.0
    x, z = g.uniform(0, W, n_points), g.uniform(0, H, n_points)
    xyz = np.column_stack([x, 1.0 * np.sin(x / 3.0) * np.cos(z / 4.0) + 0.3 * g.random(n_points), z])
    X0, R = [], []
    per = n_photos // 2
    for s_, h in enumerate((5.0, 11.0)):
        for k in range(per):
            px = -2.0 + (W + 4.0) * k / (per - 1)
            pos = np.array([px, -15.0 + g.normal(0, 0.3), h + g.normal(0, 0.3)])
            target = np.array([np.clip(px + g.normal(0, 3.0), 2, W - 2), 0.0, H / 2 + g.normal(0, 1.5)])
            R.append(simulate.look_at(pos, target, up=(0, 0, 1), roll_deg=90.0 if k % 5 == s_ else 0.0))
            X0.append(pos)
    R, X0 = np.array(R), np.array(X0)
    rows = simulate.observe([cam], [0] * n_photos, R, X0, xyz, sigma_px=0.5, rng=g)
    ph = np.array([r_[0] for r_ in rows])
    pt = np.array([r_[1] for r_ in rows])
    order = np.lexsort((ph, pt))
    ph, pt = ph[order], pt[order]
    xy = np.array([rows[t][2:] for t in order])
    # short tracks: per point a run of consecutive visible photos
    starts = np.searchsorted(pt, np.arange(n_points + 1))
    vis = np.diff(starts)
    length = np.minimum(2 + g.geometric(1.0 / (mean_rays - 1.0), n_points) - 1, vis)
    first = starts[:-1] + (g.random(n_points) * np.maximum(vis - length + 1, 1)).astype(int)
    pos_in = np.arange(len(pt)) - starts[pt]
    keep = (pos_in >= first[pt] - starts[pt]) & (pos_in < first[pt] - starts[pt] + length[pt]) & (length[pt] >= 2)
    names = [str(j + 1) for j in range(n_points)]
    photos = [Photo(str(i + 1), 0, "") for i in range(n_photos)]
    marks = [(photos[i].id, names[j], x_, y_, 0.5) for i, j, (x_, y_) in zip(ph[keep], pt[keep], xy[keep])]
    P = make_project([cam], photos, marks)
    idx = [int(pid) - 1 for pid in P.point_ids]
    T = {"R": R, "X0": X0, "xyz": xyz[idx], "camera_params": np.array([cam.params])}
    return P, T


def ring36():
    from solver import simulate
    return simulate.ring_network(36, 600, sigma_px=0.5, rng=36)


def load(name):
    CACHE.mkdir(exist_ok=True)
    f = CACHE / f"{name}.pkl"
    if f.exists():
        with open(f, "rb") as fh:
            return pickle.load(fh)
    if name == "camcal":
        from solver.io.tables import read_project
        P = read_project(str(REPO / ".." / "shared" / "data" / "camcal"))
        data = (P, None)
    elif name == "jaicov":
        data = (jaicov_project(), None)
    elif name == "roma":
        data = roma_network(**ROMA)
    elif name == "ring36":
        data = ring36()
    else:
        n = int(name.split("-")[1])
        data = grid_network(n, MARKS[n])
    with open(f, "wb") as fh:
        pickle.dump(data, fh)
    return data


def perturbed_start(P, T, seed=1):
    from solver.result import empty_result
    from solver.geometry.rotation import exp_so3
    g = np.random.default_rng(seed)
    r = empty_result(P)
    r.R[:] = exp_so3(g.normal(0, np.radians(0.3), T["X0"].shape)) @ T["R"]
    r.X0[:] = T["X0"] + g.normal(0, 0.01, T["X0"].shape)
    r.xyz[:] = T["xyz"] + g.normal(0, 0.01, T["xyz"].shape)
    r.photo_ok[:] = True
    r.point_ok[:] = True
    r.camera_params[:] = T["camera_params"]
    r.camera_params[:, 1:] = 0.0
    return r


def jaicov_project():
    """JAICOV's industrial example through an importer of its formats, if one exists."""
    import importlib
    for mod in ("solver.io.jaicov", "solver.io.aicon"):
        try:
            m = importlib.import_module(mod)
        except ImportError:
            continue
        for fn in ("read_jaicov", "read_project", "read"):
            if hasattr(m, fn):
                return getattr(m, fn)(str(REPO / ".." / "shared" / "data" / "jaicov-example" / "example"))
    raise RuntimeError("no importer of JAICOV's formats (solver.io.jaicov) yet")


def start_for(name):
    """The project and its start: our own approximation (cached by the approximation worker)."""
    P, T = load(name)
    f = CACHE / f"{name}-start.pkl"
    if f.exists():
        with open(f, "rb") as fh:
            return P, pickle.load(fh)
    from solver.approximation import approximate
    st = approximate(P)
    _save_start(name, st)
    return P, st


def _save_start(name, st):
    from dataclasses import replace
    with open(CACHE / f"{name}-start.pkl", "wb") as fh:
        pickle.dump(replace(st, project=None, adjustment=None), fh)


def peak_mb():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


# -- workers (each in its own process) -------------------------------------------------------
def work_approx(name):
    from solver.approximation import approximate
    P, T = load(name)

    def once():
        t = time.perf_counter()
        a = approximate(P)
        return time.perf_counter() - t, a

    dt, a = best_of(once)  # (the runs are the same: a short one repeated, as the other stages)
    _save_start(name, a)
    return {"time": dt, "mb": FIRST_PEAK_MB[0], "ok": int(a.photo_ok.sum()), "n": P.n_photos}


def _datum(name):
    return None if name in ("camcal", "jaicov") else "minimal"


def work_complete(name):
    """A complete solve as the command line runs it (approximation, adjustment,
    precision, blunders), the fastest of a few when short."""
    from solver.pipeline import solve
    P, T = load(name)
    kw = {} if name in ("camcal", "jaicov") else {"datum": "minimal"}

    def once():
        r = solve(P, **kw)
        return r.timing["total"], r

    _, r = best_of(once)
    return {"time": r.timing["total"], "timing": r.timing, "converged": bool(r.converged),
            "flagged": len(r.flagged), "sigma0": r.sigma0, "mb": FIRST_PEAK_MB[0]}


def work_ours(name):
    from solver.adjustment.bundle import adjust
    P, st = start_for(name)
    st.project = P
    datum = _datum(name)

    def once():
        r = adjust(P, st, datum=datum, blunders=False, precision=True)
        return r.timing["adjustment"], r

    _, r = best_of(once)
    return {"time": r.timing["adjustment"], "precision": r.timing.get("precision", float("nan")),
            "mb": FIRST_PEAK_MB[0], "converged": bool(r.converged), "iterations": r.iterations, "sigma0": r.sigma0,
            "c": float(r.camera_params[0, 0]), "marks": int(r.used_marks.sum()), "photos": P.n_photos,
            "points": int(r.point_ok.sum())}


def work_blunders(name):
    """The adjustment with blunder detection (robust reweighting and the clean
    pass), as ``python -m solver solve`` runs it: the time of the detection alone."""
    from solver.adjustment.bundle import adjust
    P, st = start_for(name)
    st.project = P
    datum = _datum(name)

    def once():
        r = adjust(P, st, datum=datum, blunders=True, precision=True)
        return r.timing.get("blunders", 0.0), r

    _, r = best_of(once)
    return {"time": r.timing.get("blunders", 0.0), "adjustment": r.timing.get("adjustment"),
            "precision": r.timing.get("precision"), "flagged": len(r.flagged), "mb": FIRST_PEAK_MB[0]}


def _lsq_problem(name):
    """Parameter vector, residual function and sparsity of the same adjustment."""
    import scipy.sparse as sp
    from solver.adjustment import collinearity as col
    from solver.adjustment.problem import Problem
    from solver.geometry.rotation import exp_so3
    P, st = start_for(name)
    st.project = P
    prob = Problem(P, st, datum=_datum(name))
    S = prob.st
    m, n = P.n_photos, P.n_points
    cam_sel = np.flatnonzero(P.cameras[0].estimated_mask())
    free_pt = ~prob.fixed_all & prob.adj_pt[:, None]  # (n,3) coordinates that are unknowns
    n_free = int(free_pt.sum())
    k = len(cam_sel)
    x0 = np.concatenate([np.zeros(3 * m), np.nan_to_num(st.X0).ravel(), prob.xyz0[free_pt],
                         st.camera_params[0, cam_sel]])
    R0 = np.where(np.isfinite(st.R), st.R, np.eye(3))
    ph, pt = S.mk_photo, S.mk_point
    base_xyz = np.nan_to_num(prob.xyz0)
    base_cam = st.camera_params[0].copy()
    obs, wt = prob.obs_mm, prob.wt

    def unpack(x):
        R = exp_so3(x[: 3 * m].reshape(m, 3)) @ R0
        X0 = x[3 * m: 6 * m].reshape(m, 3)
        xyz = base_xyz.copy()
        xyz[free_pt] = x[6 * m: 6 * m + n_free]
        cp = base_cam.copy()
        cp[cam_sel] = x[6 * m + n_free:]
        return R, X0, xyz, cp

    def fun(x):
        R, X0, xyz, cp = unpack(x)
        v, _ = col.residuals(obs, np.broadcast_to(cp, (len(ph), 10)), R[ph], X0[ph], xyz[pt])
        return (v * wt[:, None]).ravel()

    # sparsity: each residual pair depends on its photo (6), point (free coords), camera (k)
    nm = len(ph)
    rows, cols = [], []
    r2 = np.repeat(np.arange(nm) * 2, 1)
    for dr in (0, 1):
        rr = r2 + dr
        for c in range(3):
            rows.append(rr), cols.append(3 * ph + c)
            rows.append(rr), cols.append(3 * m + 3 * ph + c)
        pos = np.cumsum(free_pt.ravel()) - 1
        for c in range(3):
            ok = free_pt[pt, c]
            rows.append(rr[ok]), cols.append(6 * m + pos[3 * pt[ok] + c])
        for c in range(k):
            rows.append(rr), cols.append(np.full(nm, 6 * m + n_free + c))
    rows, cols = np.concatenate(rows), np.concatenate(cols)
    J = sp.coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(2 * nm, len(x0))).tocsr()
    return x0, fun, J, prob


def work_lsq(name, max_nfev):
    from scipy.optimize import least_squares
    x0, fun, J, prob = _lsq_problem(name)

    def once():
        t = time.perf_counter()
        r = least_squares(fun, x0, jac_sparsity=J, method="trf", tr_solver="lsmr", x_scale="jac", max_nfev=max_nfev)
        return time.perf_counter() - t, r

    dt, r = best_of(once)
    s0 = float(np.sqrt(2 * r.cost / prob.redundancy))
    return {"time": dt, "mb": FIRST_PEAK_MB[0], "nfev": int(r.nfev), "status": int(r.status), "sigma0": s0,
            "converged": bool(r.status > 0)}


#: the peak memory (MB) of the worker's process after the first run of best_of (later runs
#: overlap the result kept of an earlier one: their peak is not one solve's)
FIRST_PEAK_MB = [float("nan")]


def best_of(run, repeat=5, budget=2.0):
    """Short runs are noisy on a shared machine: repeat a run (each from the same
    start) while it is short, up to ``repeat`` times within ``budget`` seconds,
    and keep the fastest.  ``run()`` returns (seconds, extra)."""
    t_all = time.perf_counter()
    best = None
    for k in range(repeat):
        dt, extra = run()
        if k == 0:
            FIRST_PEAK_MB[0] = peak_mb()
        if best is None or dt < best[0]:
            best = (dt, extra)
        if time.perf_counter() - t_all + dt > budget:
            break
    return best


def work_ceres(name):
    """Runs inside the venv with pycolmap (numpy 2): the same network and start."""
    P, st = start_for(name)
    dt, (e0, e1) = best_of(lambda: _ceres_once(P, st))
    return {"time": dt, "mb": FIRST_PEAK_MB[0], "err0_px": float(e0), "err_px": float(e1)}


def _ceres_once(P, st):
    import pycolmap
    cam = P.cameras[0]
    rec = pycolmap.Reconstruction()
    p = st.camera_params[0]
    f = p[0] / cam.pixel_mm
    colmap_cam = pycolmap.Camera(model="OPENCV", width=cam.width_px, height=cam.height_px,
                                 params=[f, f, cam.width_px / 2 + p[1] / cam.pixel_mm,
                                         cam.height_px / 2 - p[2] / cam.pixel_mm, 0, 0, 0, 0], camera_id=1)
    rec.add_camera_with_trivial_rig(colmap_cam)
    mk = P.marks
    flip = np.diag([1.0, -1.0, -1.0])  # our camera frame (y up, z back) -> COLMAP's (y down, z forward)
    order = np.argsort(mk.photo, kind="stable")
    starts = np.searchsorted(mk.photo[order], np.arange(P.n_photos + 1))
    local = np.empty(len(mk), int)
    for i in range(P.n_photos):
        sel = order[starts[i]:starts[i + 1]]
        local[sel] = np.arange(len(sel))
        if not st.photo_ok[i]:
            continue
        Rc = flip @ st.R[i]
        pose = pycolmap.Rigid3d(pycolmap.Rotation3d(Rc), -Rc @ st.X0[i])
        img = pycolmap.Image(name=f"{i}", keypoints=mk.xy_px[sel].astype(float), camera_id=1, image_id=i + 1)
        rec.add_image_with_trivial_frame(img, pose)
    by_pt = np.argsort(mk.point, kind="stable")
    pstarts = np.searchsorted(mk.point[by_pt], np.arange(P.n_points + 1))
    for j in range(P.n_points):
        sel = by_pt[pstarts[j]:pstarts[j + 1]]
        sel = sel[st.photo_ok[mk.photo[sel]]]
        if len(sel) < 2 or not st.point_ok[j]:
            continue
        track = pycolmap.Track([pycolmap.TrackElement(int(mk.photo[a]) + 1, int(local[a])) for a in sel])
        rec.add_point3D(st.xyz[j], track)
    opts = pycolmap.BundleAdjustmentOptions()
    opts.refine_principal_point = True
    opts.refine_focal_length = True
    opts.refine_extra_params = True
    opts.print_summary = False
    rec.update_point_3d_errors()
    e0 = rec.compute_mean_reprojection_error()
    t = time.perf_counter()
    pycolmap.bundle_adjustment(rec, opts)
    dt = time.perf_counter() - t
    rec.update_point_3d_errors()
    e1 = rec.compute_mean_reprojection_error()
    return dt, (e0, e1)


def run_worker(python, stage, name, timeout, extra=()):
    cmd = [python, str(Path(__file__).resolve()), "--worker", stage, name, *map(str, extra)]
    env = dict(os.environ, PYTHONPATH=str(REPO))
    try:
        out = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env)
    except subprocess.TimeoutExpired:
        return {"time": float("inf"), "capped": timeout}
    if out.returncode != 0:
        return {"error": (out.stderr.strip().splitlines() or ["?"])[-1]}
    return json.loads(out.stdout.strip().splitlines()[-1])


def fmt_t(d, key="time"):
    if d is None or "error" in d:
        return "error" if d else "-"
    v = d.get(key)
    if v is None:
        return "-"
    if v == float("inf"):
        return f">{d['capped']:.0f} s"
    return f"{v:.3f}" if v < 10 else f"{v:.1f}"


def _complete(approx, ours, blund):
    parts = [approx.get("time") if approx else None, ours.get("time"), ours.get("precision"),
             blund.get("time") if blund else None]
    if any(p is None or not np.isfinite(p) for p in parts):
        return "-"
    return fmt_t({"time": float(sum(parts))})


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", nargs="*", default=["camcal", "ring36", "20", "200", "roma", "jaicov"],
                    help="networks: camcal, ring36, roma, jaicov, or a number of photos of a grid")
    ap.add_argument("--lsq-cap", type=float, default=300.0, help="time cap (s) of a least_squares run")
    ap.add_argument("--approx-cap", type=float, default=300.0, help="time cap (s) of an approximation run")
    ap.add_argument("--lsq-max-nfev", type=int, default=100)
    ap.add_argument("--ceres-python", default=None, help="python of a venv with pycolmap 4.2.1")
    ap.add_argument("--skip", nargs="*", default=[], help="stages to skip: approx lsq ceres blunders complete")
    ap.add_argument("--blunders-max-marks", type=int, default=200_000,
                    help="time the blunder detection on networks up to this many marks")
    ap.add_argument("--worker", nargs="+", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.worker:
        stage, name, *rest = a.worker
        if stage != "ceres":  # our solver's process as ``python -m solver`` sets it up
            from solver.numerics.allocator import keep_freed_memory
            keep_freed_memory()
        fn = {"approx": work_approx, "ours": work_ours, "lsq": work_lsq, "ceres": work_ceres,
              "blunders": work_blunders, "complete": work_complete}[stage]
        out = fn(name, *map(int, rest))
        print(json.dumps(out))
        return 0
    py = sys.executable
    rows = []
    for s in a.sizes:
        name = s if not s.isdigit() else f"grid-{s}"
        try:
            load(name)  # build and cache the network once
        except (RuntimeError, ImportError, ValueError) as e:
            print(f"[{name}] skipped: {e}", file=sys.stderr)
            continue
        approx = None if "approx" in a.skip else run_worker(py, "approx", name, a.approx_cap)
        ours = run_worker(py, "ours", name, 3600)
        blund = None
        if "blunders" not in a.skip and ours.get("marks", 0) <= a.blunders_max_marks:
            blund = run_worker(py, "blunders", name, 3600)
        lsq = None if "lsq" in a.skip else run_worker(py, "lsq", name, a.lsq_cap, [a.lsq_max_nfev])
        ceres = None
        if a.ceres_python and "ceres" not in a.skip:
            ceres = run_worker(a.ceres_python, "ceres", name, 3600)
        comp = None if "complete" in a.skip else run_worker(py, "complete", name, 3600)
        rows.append((name, approx, ours, lsq, ceres, blund, comp))
        print(f"[{name}] approx {approx} ours {ours} blunders {blund} complete {comp} lsq {lsq} ceres {ceres}",
              file=sys.stderr, flush=True)
    hdr = ("network", "photos", "marks", "approx s", "approx MB", "adjust s", "iter", "precision s", "ours MB",
           "sigma0", "blunders s", "sum s", "complete s", "lsq s", "lsq/ours", "ceres s", "ceres/ours")
    print(" | ".join(hdr))
    print(" | ".join("---" for _ in hdr))
    for name, approx, ours, lsq, ceres, blund, comp in rows:
        t_ours = ours.get("time", float("nan")) if "error" not in ours else float("nan")
        ratio = lambda d: (f"{d['time'] / t_ours:.1f}" if d and "time" in d and np.isfinite(t_ours) and
                           d["time"] != float("inf") else (f">{d['capped'] / t_ours:.0f}" if d and "capped" in d
                                                           else "-"))
        print(" | ".join([name, str(ours.get("photos", "")), str(ours.get("marks", "")), fmt_t(approx),
                          f"{approx['mb']:.0f}" if approx and "mb" in approx else "-", fmt_t(ours),
                          str(ours.get("iterations", "")), fmt_t(ours, "precision"),
                          f"{ours.get('mb', float('nan')):.0f}",
                          f"{ours.get('sigma0', float('nan')):.4f}" + ("" if ours.get("converged") else " (NOT conv.)"),
                          fmt_t(blund) + (f" ({blund['flagged']} fl.)" if blund and "flagged" in blund else ""),
                          _complete(approx, ours, blund), fmt_t(comp), fmt_t(lsq), ratio(lsq), fmt_t(ceres),
                          ratio(ceres)]))
    print("\nadjust s: the adjustment (setup, iterations, rank check) without precision and blunders; "
          "sum s: approx + adjust + precision + blunders of the columns; complete s: one complete solve "
          "(solver.pipeline.solve, as the command line runs it, its own timing_s total); "
          "lsq/ours, ceres/ours: their time over our adjust s.")
    return 0


if __name__ == "__main__":
    sys.exit(main())
