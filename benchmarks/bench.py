"""Benchmark of the bundle adjustment: camcal and synthetic self-calibrating networks.

    .venv/bin/python benchmarks/bench.py                       # all sizes
    .venv/bin/python benchmarks/bench.py --sizes camcal 20 200 --lsq-cap 120
    .venv/bin/python benchmarks/bench.py --ceres-python /tmp/venv-colmap/bin/python

Prints one table: for every network the time and peak memory (resident set of
a fresh worker process) of the approximation, our adjustment, its precision
and the blunder detection (networks up to ``--blunders-max-marks``), the sum
of them (a complete solve), and from the same start the same adjustment done with
``scipy.optimize.least_squares`` (jac_sparsity, 'trf', lsmr: how a Python user
would do it) and with Ceres through pycolmap's bundle adjuster (OPENCV camera),
with the ratios.  Every measurement runs in its own process (clean memory
figures, and a time cap for the slow ones: ``--lsq-cap`` seconds); runs
shorter than a second are repeated from the same start (up to 5 times within
2 s) and the fastest kept, for ours, least_squares and Ceres alike.

pycolmap is a benchmark-only dependency: give the Python of a separate venv
that has it (``python -m venv /tmp/venv-colmap && /tmp/venv-colmap/bin/pip
install pycolmap==4.2.1``) with ``--ceres-python``; without it the Ceres
column is left empty.

Networks: ``camcal`` (../shared/data/camcal, the real 21-photo calibration,
complete solve from our own approximations) and ``grid N``: N photos over a
field with relief, tilted +-15 deg and rolled by 0/90/180/270 deg, about 8 rays
per point, c x0 y0 k1 k2 p1 p2 estimated, free network (minimal datum of seven
coordinates, the same fixed coordinates for least_squares).  The synthetic
adjustments start from the truth perturbed (1 cm, 0.3 deg, no distortion), so
that all three solvers start from the same place whatever the approximation
does; the approximation of the synthetic networks is timed on its own.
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


def start_for(name):
    P, T = load(name)
    if T is None:  # camcal: our own approximation
        from solver.approximation import approximate
        return P, approximate(P)
    return P, perturbed_start(P, T)


def peak_mb():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


# -- workers (each in its own process) -------------------------------------------------------
def work_approx(name):
    from solver.approximation import approximate
    P, T = load(name)
    t = time.perf_counter()
    a = approximate(P)
    dt = time.perf_counter() - t
    return {"time": dt, "mb": peak_mb(), "ok": int(a.photo_ok.sum()), "n": P.n_photos}


def work_ours(name):
    from solver.adjustment.bundle import adjust
    P, st = start_for(name)
    datum = None if name == "camcal" else "minimal"

    def once():
        r = adjust(P, st, datum=datum, blunders=False, precision=True)
        return r.timing["adjustment"], r

    _, r = best_of(once)
    return {"time": r.timing["adjustment"], "precision": r.timing.get("precision", float("nan")),
            "mb": peak_mb(), "converged": bool(r.converged), "iterations": r.iterations, "sigma0": r.sigma0,
            "c": float(r.camera_params[0, 0]), "marks": int(r.used_marks.sum()), "photos": P.n_photos,
            "points": int(r.point_ok.sum())}


def work_blunders(name):
    """The adjustment with blunder detection (robust reweighting and the clean
    pass), as ``python -m solver solve`` runs it: the time of the detection alone."""
    from solver.adjustment.bundle import adjust
    P, st = start_for(name)
    datum = None if name == "camcal" else "minimal"

    def once():
        r = adjust(P, st, datum=datum, blunders=True, precision=True)
        return r.timing.get("blunders", 0.0), r

    _, r = best_of(once)
    return {"time": r.timing.get("blunders", 0.0), "adjustment": r.timing.get("adjustment"),
            "precision": r.timing.get("precision"), "flagged": len(r.flagged), "mb": peak_mb()}


def _lsq_problem(name):
    """Parameter vector, residual function and sparsity of the same adjustment."""
    import scipy.sparse as sp
    from solver.adjustment import collinearity as col
    from solver.adjustment.problem import Problem
    from solver.geometry.rotation import exp_so3
    P, st = start_for(name)
    prob = Problem(P, st, datum=None if name == "camcal" else "minimal")
    S = prob.st
    m, n = P.n_photos, P.n_points
    cam_sel = np.flatnonzero(P.cameras[0].estimated_mask())
    free_pt = ~prob.fixed_all  # (n,3) coordinates that are unknowns
    n_free = int(free_pt.sum())
    k = len(cam_sel)
    x0 = np.concatenate([np.zeros(3 * m), st.X0.ravel(), prob.xyz0[free_pt], st.camera_params[0, cam_sel]])
    R0 = st.R.copy()
    ph, pt = S.mk_photo, S.mk_point
    base_xyz = prob.xyz0.copy()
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
    return {"time": dt, "mb": peak_mb(), "nfev": int(r.nfev), "status": int(r.status), "sigma0": s0,
            "converged": bool(r.status > 0)}


def best_of(run, repeat=5, budget=2.0):
    """Short runs are noisy on a shared machine: repeat a run (each from the same
    start) while it is short, up to ``repeat`` times within ``budget`` seconds,
    and keep the fastest.  ``run()`` returns (seconds, extra)."""
    t_all = time.perf_counter()
    best = None
    for k in range(repeat):
        dt, extra = run()
        if best is None or dt < best[0]:
            best = (dt, extra)
        if time.perf_counter() - t_all + dt > budget:
            break
    return best


def work_ceres(name):
    """Runs inside the venv with pycolmap (numpy 2): the same network and start."""
    P, st = start_for(name)
    dt, (e0, e1) = best_of(lambda: _ceres_once(P, st))
    return {"time": dt, "mb": peak_mb(), "err0_px": float(e0), "err_px": float(e1)}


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
        Rc = flip @ st.R[i]
        pose = pycolmap.Rigid3d(pycolmap.Rotation3d(Rc), -Rc @ st.X0[i])
        img = pycolmap.Image(name=f"{i}", keypoints=mk.xy_px[sel].astype(float), camera_id=1, image_id=i + 1)
        rec.add_image_with_trivial_frame(img, pose)
    by_pt = np.argsort(mk.point, kind="stable")
    pstarts = np.searchsorted(mk.point[by_pt], np.arange(P.n_points + 1))
    for j in range(P.n_points):
        sel = by_pt[pstarts[j]:pstarts[j + 1]]
        if len(sel) < 2:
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
    ap.add_argument("--sizes", nargs="*", default=["camcal", "20", "200", "600"])
    ap.add_argument("--lsq-cap", type=float, default=300.0, help="time cap (s) of a least_squares run")
    ap.add_argument("--approx-cap", type=float, default=300.0, help="time cap (s) of an approximation run")
    ap.add_argument("--lsq-max-nfev", type=int, default=100)
    ap.add_argument("--ceres-python", default=None, help="python of a venv with pycolmap 4.2.1")
    ap.add_argument("--skip", nargs="*", default=[], help="stages to skip: approx lsq ceres blunders")
    ap.add_argument("--blunders-max-marks", type=int, default=200_000,
                    help="time the blunder detection on networks up to this many marks")
    ap.add_argument("--worker", nargs="+", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.worker:
        stage, name, *rest = a.worker
        fn = {"approx": work_approx, "ours": work_ours, "lsq": work_lsq, "ceres": work_ceres,
              "blunders": work_blunders}[stage]
        out = fn(name, *map(int, rest))
        print(json.dumps(out))
        return 0
    py = sys.executable
    rows = []
    for s in a.sizes:
        name = "camcal" if s == "camcal" else f"grid-{s}"
        load(name)  # build and cache the network once
        approx = None if "approx" in a.skip else run_worker(py, "approx", name, a.approx_cap)
        ours = run_worker(py, "ours", name, 3600)
        blund = None
        if "blunders" not in a.skip and ours.get("marks", 0) <= a.blunders_max_marks:
            blund = run_worker(py, "blunders", name, 3600)
        lsq = None if "lsq" in a.skip else run_worker(py, "lsq", name, a.lsq_cap, [a.lsq_max_nfev])
        ceres = None
        if a.ceres_python and "ceres" not in a.skip:
            ceres = run_worker(a.ceres_python, "ceres", name, 3600)
        rows.append((name, approx, ours, lsq, ceres, blund))
        print(f"[{name}] approx {approx} ours {ours} blunders {blund} lsq {lsq} ceres {ceres}", file=sys.stderr,
              flush=True)
    hdr = ("network", "photos", "marks", "approx s", "approx MB", "adjust s", "iter", "precision s", "ours MB",
           "sigma0", "blunders s", "complete s", "lsq s", "lsq/ours", "ceres s", "ceres/ours")
    print(" | ".join(hdr))
    print(" | ".join("---" for _ in hdr))
    for name, approx, ours, lsq, ceres, blund in rows:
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
                          _complete(approx, ours, blund), fmt_t(lsq), ratio(lsq), fmt_t(ceres), ratio(ceres)]))
    print("\nadjust s: the adjustment (setup, iterations, rank check) without precision and blunders; "
          "complete s: approximation + adjustment + precision + blunder detection (a full solve); "
          "lsq/ours, ceres/ours: their time over our adjust s.")
    return 0


if __name__ == "__main__":
    sys.exit(main())
