"""Blunder handling that ends in a clean solution (solver/adjustment/blunders.py),
tried as a user would: the bundled sample with one mark 600 px off, 10 % of the
marks off by 5-40 px, two point ids swapped on a photo, x and y swapped on a
photo.  The default solve must return the answer without the wrong marks:
check points within 0.1 mm of sample/truth.json, c within 0.01 mm, the injected
blunders flagged (at least 90 %) with at most 0.5 % false alarms, each flag
with its reason, normalised residual and residual in the solution returned."""
from __future__ import annotations

import json

import numpy as np
import pytest

from solver import simulate, solve
from solver.adjustment.bundle import adjust
from solver.geometry.similarity import similarity_transform
from solver.project import replace
from solver.result import to_json

from adjustment_support import truth_start

CHECK_MM = 0.1
C_MM = 0.01
CRIT = 4.0


def _check(P, r, truth):
    """Check point errors (mm) and the error of c (mm) of a solve against the truth."""
    err = []
    for q in range(len(P.checkpoints)):
        j = P.checkpoints.point[q]
        err.append(1000 * np.linalg.norm(r.xyz[j] - np.array(truth["points"][P.point_ids[j]]["xyz"])))
    return np.array(err), abs(r.camera_params[0, 0] - truth["camera"]["c_mm"])


def _flag_stats(r, injected):
    """(share of the injected marks flagged, false alarms); the marks of a point named
    unpositioned because its rays do not meet count as found (none of them is flagged:
    which are wrong cannot be told)."""
    flagged = {f["mark"] for f in r.flagged}
    P = r.project
    apart = [P.point_index(p) for p, why in r.unpositioned.items() if "do not meet" in why]
    named = set(np.flatnonzero(np.isin(P.marks.point, apart)).tolist())
    inj = set(np.flatnonzero(injected).tolist())
    good = len(injected) - len(inj)
    return len((flagged | named) & inj) / max(len(inj), 1), len(flagged - inj) / good


def _assert_flags_consistent(r):
    """Every flag: reason, excluded, strict-JSON numbers, above the critical value
    in the solution returned; left out of it (unused, no residual in the arrays)."""
    for f in r.flagged:
        assert f["reason"] and f["excluded"] is True
        assert np.all(np.isfinite(f["residual_px"]))
        assert not r.used_marks[f["mark"]] and np.all(np.isnan(r.residuals_px[f["mark"]]))
        if np.isfinite(f["w"]):
            assert f["w"] > CRIT
    json.loads(to_json(r.to_dict()), parse_constant=lambda c: pytest.fail(f"{c} in the result JSON"))


def _assert_the_rules(P, r, truth, injected):
    """The issue's rules for a solve of the sample with the marks ``injected`` wrong:
    converged, check points within CHECK_MM and c within C_MM of the truth, at least
    90 % of them found with at most 0.5 % false alarms, every flag consistent."""
    assert r.converged, r.message
    ck, dc = _check(P, r, truth)
    assert ck.max() < CHECK_MM and dc < C_MM, (ck, dc)
    hit, false = _flag_stats(r, injected)
    assert hit >= 0.9 and false <= 0.005, (hit, false)
    _assert_flags_consistent(r)


def _with_xy(P, xy):
    return P.with_marks(replace(P.marks, xy_px=xy))


#: the sample's mark moved by 600 px in x (a gross blunder)
BAD_MARK = 17


def _one_mark_600_px_off(P, k=BAD_MARK):
    return simulate.with_marks_moved(P, [k], [600.0, 0.0])


@pytest.mark.parametrize("k", [BAD_MARK, 58, 173], ids=["mark-17", "three-ray-control-point", "three-ray-point"])
def test_one_mark_600_px_off(sample_project, sample_truth, k):
    # (mark 58: point 7, a control point seen on three photos; mark 173: point 35, seen on three:
    # the least-squares solution with such a mark in it is bent beyond recovery, or converges slowly)
    P = sample_project
    r = solve(_one_mark_600_px_off(P, k))
    assert r.converged, r.message
    ck, dc = _check(P, r, sample_truth)
    assert ck.max() < CHECK_MM and dc < C_MM, (ck, dc)
    assert [f["mark"] for f in r.flagged] == [k]
    f = r.flagged[0]
    # in the image plane of the measured point (the correction form): 600 px times the local scale
    assert f["residual_px"][0] == pytest.approx(600, rel=0.02) and f["w"] > 100
    _assert_flags_consistent(r)


@pytest.mark.parametrize("seed", [0, 1, 2, 16, 19, 21, 23, 40])
def test_ten_percent_blunders(sample_project, sample_truth, seed):
    # (seed 23: a pair of rays left out in a bent solution meets again in the clean one; seed 40:
    # a point with two of its three rays wrong)
    P = sample_project
    Q, injected = simulate.with_random_blunders(P, 0.1, (5, 40), seed)
    r = solve(Q)
    _assert_the_rules(P, r, sample_truth, injected)
    # the returned sigma0 is the clean solution's (the blunders no longer inflate it)
    clean = solve(P)
    assert r.sigma0 == pytest.approx(clean.sigma0, rel=0.15)


@pytest.mark.parametrize("kind, seed", [
    ("anywhere", 500), ("anywhere", 502), ("anywhere", 503), ("anywhere", 509), ("anywhere", 515),
    ((40, 200), 1010), ((40, 200), 1015), ((3, 8), 1000), ((1, 3), 1000)])
def test_ten_percent_wrong_marks_of_other_kinds(sample_project, sample_truth, kind, seed):
    """10 % of the marks clicked anywhere in the image, or 40-200, 3-8, 1-3 px off.
    Before: no pair gave a model, or a control check failed (the linear relative
    orientation bent by the wrong marks: 500, 509, 502, 515); a point with none of its
    three rays fitting kept two in the least squares (503: check points 350 mm off);
    the candidates left a photo undetermined, which predicted anything for its other
    marks (1010); the two wrong rays of a point met and bent a photo (1015); a photo
    oriented anew put back a wrong mark that swamped the next test (1000, 3-8 px); the
    passes ran out with good marks left out (1000, 1-3 px)."""
    P = sample_project
    if kind == "anywhere":
        Q, injected = simulate.with_marks_anywhere(P, 0.1, seed)
    else:
        Q, injected = simulate.with_random_blunders(P, 0.1, kind, seed)
    r = solve(Q)
    _assert_the_rules(P, r, sample_truth, injected)


def test_a_point_whose_rays_do_not_meet_is_named_not_flagged(sample_project):
    """Two of point 40's three marks clicked anywhere (seed 502): no two of its rays
    meet, so none is flagged (which are wrong cannot be told); the point is named
    with why, and its marks are not used."""
    Q, injected = simulate.with_marks_anywhere(sample_project, 0.1, 502)
    r = solve(Q)
    on = np.flatnonzero(Q.marks.point == Q.point_index("40"))
    assert "do not meet" in r.unpositioned["40"]
    assert not r.used_marks[on].any() and not {f["mark"] for f in r.flagged} & set(on.tolist())
    assert np.isnan(r.xyz[Q.point_index("40")]).all()


def test_ten_percent_blunders_free_network(sample_project, sample_truth):
    # without control (seed 7): the robust reweighting followed a wrong ray of control point 23's three
    # (its two good marks candidates, the wrong one not): the intersection from the good pair put
    # them back beside the wrong one, whose 244-sigma residual then made every mark a candidate;
    # the solve returned the least-squares solution with the blunders in it (sigma0 25)
    P = sample_project
    Q, injected = simulate.with_random_blunders(P, 0.1, (5, 40), 7)
    r = solve(Q, no_control=True)
    assert r.converged, r.message
    assert not any("did not converge" in w for w in r.warnings), r.warnings
    assert abs(r.camera_params[0, 0] - sample_truth["camera"]["c_mm"]) < C_MM
    hit, false = _flag_stats(r, injected)
    assert hit >= 0.9 and false <= 0.005, (hit, false)
    assert r.sigma0 == pytest.approx(solve(P, no_control=True).sigma0, rel=0.15)
    _assert_flags_consistent(r)


def test_swapped_point_ids_are_named(sample_project, sample_truth):
    P = sample_project
    mk = P.marks
    sel = np.flatnonzero(mk.photo == 3)
    a, b = sel[2], sel[7]
    r = solve(simulate.with_ids_swapped(P, a, b))
    assert r.converged, r.message
    ck, dc = _check(P, r, sample_truth)
    assert ck.max() < CHECK_MM and dc < C_MM, (ck, dc)
    assert sorted(f["mark"] for f in r.flagged) == sorted([a, b])
    ids = sorted([P.point_ids[mk.point[a]], P.point_ids[mk.point[b]]])
    for f in r.flagged:
        assert f"point ids {ids[0]} and {ids[1]} swapped on photo {P.photos[3].id}" in f["reason"], f["reason"]
    _assert_flags_consistent(r)


@pytest.mark.parametrize("select", [False, True], ids=["every-point", "near-points"])
def test_a_wrong_point_id_is_named(sample_project, sample_truth, monkeypatch, select):
    """A mark labelled with a point not seen on its photo: flagged, and named as
    lying where its true point is seen.  With ``select`` only the points whose
    projection lies near a flagged mark go through the distortion (what networks
    of more than blunders.NEAR_ALL_POINTS points do): the true point is among them."""
    if select:
        from solver.adjustment import blunders
        monkeypatch.setattr(blunders, "NEAR_ALL_POINTS", 0)
    P = sample_project
    mk = P.marks
    i = 3
    sel = np.flatnonzero(mk.photo == i)
    elsewhere = np.setdiff1d(np.arange(P.n_points), mk.point[sel])
    a = sel[2]
    pt = mk.point.copy()
    pt[a] = elsewhere[0]
    r = solve(P.with_marks(replace(mk, point=pt)))
    assert r.converged, r.message
    ck, dc = _check(P, r, sample_truth)
    assert ck.max() < CHECK_MM and dc < C_MM, (ck, dc)
    assert [f["mark"] for f in r.flagged] == [a]
    assert f"wrong point id? the mark lies where point {P.point_ids[mk.point[a]]} is seen" in r.flagged[0]["reason"]
    _assert_flags_consistent(r)


@pytest.mark.parametrize("i", [2, 3, 7], ids=["IMG_03", "IMG_04", "IMG_08"])
def test_x_and_y_swapped_on_a_photo_are_named(sample_project, sample_truth, i):
    # (IMG_03: oriented, its marks flagged by the adjustment; IMG_04 and IMG_08: no resection and
    # no model connection accepts the photo; before, a model connection fitted IMG_08's mirrored
    # image: the check of its pose counted every mark in front of it as agreeing)
    P = sample_project
    Q, sel = simulate.with_xy_swapped(P, i)
    r = solve(Q)
    assert r.converged, r.message
    ck, dc = _check(P, r, sample_truth)
    assert ck.max() < CHECK_MM and dc < C_MM, (ck, dc)
    # none of the photo's marks is used: flagged, or outside the image (screened)
    assert not r.used_marks[sel].any()
    photo = P.photos[i].id
    assert photo in r.unoriented
    had = sel[r.adjustment.problem.used[sel]]
    if len(had):
        # the adjustment had the photo: every mark of it the adjustment had is flagged with that
        # reason (the others are outside the image, or on points the approximation could not position)
        reasons = {f["reason"] for f in r.flagged}
        assert reasons and all(f"x and y swapped on photo {photo}" in why for why in reasons), reasons
        assert {f["mark"] for f in r.flagged} == set(had.tolist())
    else:  # the approximation could not orient it (no resection accepts it): its reason names the swap
        assert not r.flagged
        assert r.unoriented[photo].startswith(f"x and y swapped on photo {photo}?"), r.unoriented[photo]
    _assert_flags_consistent(r)


def test_x_and_y_swapped_on_every_photo_is_refused_with_the_fix(sample_project):
    # a project built by other means than the tables (whose reader refuses the first mark outside
    # its image): with the whole table transposed it converged to a mirror image of the object,
    # sigma0 230 and c 16.5 mm, 'converged'
    from solver.project import ProjectError

    P = sample_project
    with pytest.raises(ProjectError, match=r"41 of the 284 marks lie outside their image as given \(photo IMG_01, "
                       r"point 26: x 698.8, y 1348.6 px on a 1600 x 1200 px image\), all inside with x and y "
                       r"exchanged: are the x and y columns of the marks swapped"):
        solve(_with_xy(P, P.marks.xy_px[:, ::-1].copy()))


def test_x_and_y_swapped_on_a_photo_the_approximation_could_not_orient_is_named(sample_project, sample_truth):
    # IMG_07: with x and y swapped only 4 of its 14 marks agree with any orientation, so the photo
    # never reaches the adjustment; its marks fit one with x and y exchanged, and the reason says so
    P = sample_project
    i = 6
    Q, sel = simulate.with_xy_swapped(P, i)
    r = solve(Q)
    assert r.converged, r.message
    ck, dc = _check(P, r, sample_truth)
    assert ck.max() < CHECK_MM and dc < C_MM, (ck, dc)
    photo = P.photos[i].id
    assert not r.used_marks[sel].any()
    assert r.unoriented[photo].startswith(f"x and y swapped on photo {photo}?"), r.unoriented[photo]
    assert "agree with any orientation" in r.unoriented[photo]


@pytest.mark.parametrize("network, seed, photo", [
    ("ring", 2, 6), ("ring", 0, 3), ("ring", 3, 0),
    # a flat target: the mirror image fits three quarters of the marks (named only once the outliers
    # halve); an aerial block: the photo left with three marks on two-ray points, singular; another
    # resected with 62 % of its marks inside the image agreeing, which bent its points 770 sigmas
    ("planar-ring", 1, 2), ("aerial", 0, 20), ("aerial", 3, 2)],
    ids=["model-connection", "eighteen-false-flags", "datum-model-photo", "planar", "aerial",
         "aerial-resected"])
def test_x_and_y_swapped_on_a_photo_of_a_network(network, seed, photo):
    # a 20-photo ring whose marks all stay inside the image with x and y swapped: the photo that no
    # resection accepts was connected through a mirrored model (checked at the generous threshold
    # of the models), or it was one of the datum model's pair and the network grew around its
    # mirror image (c 3.6 times too long, every residual 10-25 px): 300-450 false flags, points
    # 500-3,000 sigmas off, no convergence
    P, T = {"ring": lambda: simulate.ring_network(20, 150, sigma_px=0.3, rng=seed),
            "planar-ring": lambda: simulate.ring_network(20, 120, planar=True, rng=seed),
            "aerial": lambda: simulate.aerial_block(rng=seed)}[network]()
    clean = solve(P)
    Q, sel = simulate.with_xy_swapped(P, photo)
    r = solve(Q)
    assert r.converged, r.message
    flagged = {f["mark"] for f in r.flagged}
    assert flagged <= set(sel.tolist()) | {f["mark"] for f in clean.flagged} and not r.used_marks[sel].any()
    assert r.unoriented[P.photos[photo].id].startswith(f"x and y swapped on photo {P.photos[photo].id}?")
    ok = r.point_ok & clean.point_ok
    s, R, t = similarity_transform(r.xyz[ok], clean.xyz[ok])
    dev = np.linalg.norm(s * r.xyz[ok] @ R.T + t - clean.xyz[ok], axis=1) / np.nanmax(clean.xyz_std[ok], axis=1)
    assert dev.max() < 3.0, dev.max()


@pytest.mark.parametrize("network, seed", [("facade", 0), ("facade", 1), ("ring", 2), ("planar-ring", 1)])
def test_ten_percent_of_a_networks_marks_clicked_anywhere(network, seed):
    # a 28-photo facade: points seen 13-17 times with 3 or 4 marks clicked anywhere were
    # intersected 20,000 px off their rays (dropping the worst ray, pass by pass, dropped good
    # ones) and left out whole: 107 good marks flagged (seed 0); the points the approximation put
    # behind the photos, their marks all left out, made every step a 'diverged' one (seed 1)
    P, T = {"ring": lambda: simulate.ring_network(20, 150, sigma_px=0.3, rng=seed),
            "planar-ring": lambda: simulate.ring_network(20, 120, planar=True, rng=seed),
            "facade": lambda: simulate.facade_network(rng=seed)}[network]()
    clean = solve(P)
    Q, injected = simulate.with_marks_anywhere(P, 0.1, 700 + seed)
    r = solve(Q)
    assert r.converged, r.message
    # found: flagged, screened by the approximation, or on a point named unpositioned
    named = np.isin(Q.marks.point, [P.point_index(p) for p in r.unpositioned])
    flagged = {f["mark"] for f in r.flagged}
    found = flagged | {s["mark"] for s in r.screened} | set(np.flatnonzero(named).tolist())
    wrong = set(np.flatnonzero(injected).tolist())
    assert len(found & wrong) >= 0.9 * len(wrong), len(found & wrong) / len(wrong)
    extra = flagged - wrong - {f["mark"] for f in clean.flagged}
    assert len(extra) <= 0.005 * (len(injected) - len(wrong)), len(extra)
    ok = r.point_ok & clean.point_ok
    s, R, t = similarity_transform(r.xyz[ok], clean.xyz[ok])
    dev = np.linalg.norm(s * r.xyz[ok] @ R.T + t - clean.xyz[ok], axis=1) / np.nanmax(clean.xyz_std[ok], axis=1)
    assert dev.max() < 5.0, dev.max()


def test_a_point_behind_its_photos_is_left_out_whole():
    # an aerial block, 10 % of the marks clicked anywhere (seed 704): a point with two of its three
    # marks wrong was intersected behind the photos, where its marks' residuals came out small,
    # so not all counted as gross and two stayed in: 'diverged: 2 marks have their point behind
    # the camera'
    P, T = simulate.aerial_block(rng=4)
    Q, injected = simulate.with_marks_anywhere(P, 0.1, 704)
    r = solve(Q)
    assert r.converged, r.message
    assert r.sigma0 < 1.5, r.sigma0


def test_a_least_squares_stalled_by_wrong_marks_still_ends_clean():
    # an aerial block, 10 % of the marks 5-40 px off (seed 802): the least squares with the 16 wrong
    # marks the approximation did not screen held its cost (sigma0 22) for the last of 50 iterations
    # and the solve ended 'did not converge'; the detection starts from there now
    P, T = simulate.aerial_block(rng=2)
    Q, injected = simulate.with_random_blunders(P, 0.1, (5 * P.cameras[0].width_px / 1500,
                                                         40 * P.cameras[0].width_px / 1500), 802)
    r = solve(Q)
    assert r.converged, r.message
    assert "every mark did not converge within 50" in r.message and r.sigma0 < 1.5, (r.message, r.sigma0)


def test_a_model_connection_needs_its_pose_checked():
    # an aerial block, 10 % of the marks 5-40 px off (seed 804): photos connected through models with
    # a scale from one or two common points, their poses unchecked (fewer than three known points),
    # ended 130 m off; the detection then flagged 8.8 % of the good marks beyond the clean solve's
    P, T = simulate.aerial_block(rng=4)
    clean = solve(P)
    Q, injected = simulate.with_random_blunders(P, 0.1, (5 * P.cameras[0].width_px / 1500,
                                                         40 * P.cameras[0].width_px / 1500), 804)
    r = solve(Q)
    assert r.converged, r.message
    wrong = set(np.flatnonzero(injected).tolist())
    extra = {f["mark"] for f in r.flagged} - wrong - {f["mark"] for f in clean.flagged}
    assert len(extra) <= 0.005 * (len(injected) - len(wrong)), len(extra)


def test_keep_flagged_returns_the_least_squares_solution(sample_project):
    Q = _one_mark_600_px_off(sample_project)
    kept = solve(Q, keep_flagged=True)
    clean = solve(Q)
    assert kept.used_marks.sum() == clean.used_marks.sum() + 1
    assert [f["mark"] for f in kept.flagged] == [BAD_MARK] and kept.flagged[0]["excluded"] is False
    assert kept.sigma0 > 50 * clean.sigma0  # the blunder is in it
    # the flag is the same: residual and w from the clean solution (the default solve left the mark,
    # screened by the approximation, out from the start; w's sigma0 is the first clean pass's, reached
    # from the other start: the same to a pass's tolerance)
    assert kept.flagged[0]["residual_px"] == pytest.approx(clean.flagged[0]["residual_px"], rel=1e-6)
    assert kept.flagged[0]["w"] == pytest.approx(clean.flagged[0]["w"], rel=1e-2)
    assert not clean.used_marks[BAD_MARK] and clean.flagged[0]["excluded"] is True


def test_least_squares_of_every_mark_with_swapped_ids_ends_in_a_message(sample_project):
    # ids swapped on IMG_02 (a three-ray point among them): with every mark in the least squares
    # (keep_flagged) a Gauss-Newton step met a singular point block, and the LinAlgError escaped
    Q = simulate.with_ids_swapped(sample_project, 36, 17)
    r = solve(Q, keep_flagged=True)
    assert r.message and r.stage == "adjustment"
    if not r.converged:
        assert "rank deficient" in r.message or "converge" in r.message, r.message
    assert sorted(f["mark"] for f in solve(Q).flagged) == [17, 36]  # (the default solve: clean)


def test_no_clean_solution_returns_the_least_squares_solution_with_its_precision(sample_project, monkeypatch):
    # when the clean passes reach no converged solution the flags are kept in the least-squares
    # solution, with that solution's covariance (formed again: the detection does not keep it
    # beside the clean passes)
    from solver.adjustment import blunders

    Q = _one_mark_600_px_off(sample_project)
    kept = solve(Q, keep_flagged=True)
    monkeypatch.setattr(blunders, "_clean_passes", lambda *a, **k: None)
    monkeypatch.setattr(blunders, "screened_start", lambda *a, **k: None)  # (every mark in the least squares)
    r = solve(Q)
    assert any("did not converge: they are kept" in w for w in r.warnings)
    # (the candidates of the robust solution, the blunder among them, all kept in the solution)
    assert BAD_MARK in [f["mark"] for f in r.flagged] and not any(f["excluded"] for f in r.flagged)
    assert r.used_marks.sum() == kept.used_marks.sum() and r.sigma0 == kept.sigma0
    assert r.xyz_std is not None and np.isfinite(r.xyz_std[r.point_ok]).all()
    assert np.array_equal(r.xyz_std, kept.xyz_std) and np.array_equal(r.camera_std, kept.camera_std, equal_nan=True)


def test_no_clean_solution_after_the_least_squares_linearisation_was_released(sample_project, monkeypatch):
    # the detection releases the least-squares linearisation before it linearises the clean
    # solution; should that solution then fail (here: its covariance), the least-squares
    # solution is returned with its precision from a new linearisation at its state
    from solver.adjustment import blunders

    Q = _one_mark_600_px_off(sample_project)
    kept = solve(Q, keep_flagged=True)
    real_cov, real_passes = blunders.covariance, blunders._clean_passes
    released = []

    def passes(*args):  # the detection's release, noted
        *rest, release = args
        assert release is not None
        return real_passes(*rest, lambda: (release(), released.append(1)))

    def failing(*a, **k):  # the clean solution's covariance fails once the release is done
        if released:
            raise np.linalg.LinAlgError("test")
        return real_cov(*a, **k)

    monkeypatch.setattr(blunders, "_clean_passes", passes)
    monkeypatch.setattr(blunders, "covariance", failing)
    monkeypatch.setattr(blunders, "screened_start", lambda *a, **k: None)  # (every mark in the least squares)
    r = solve(Q)
    assert released
    assert any("did not converge: they are kept" in w for w in r.warnings)
    assert r.adjustment.run.lin is not None and r.sigma0 == kept.sigma0
    assert BAD_MARK in [f["mark"] for f in r.flagged] and not any(f["excluded"] for f in r.flagged)
    ok = r.point_ok
    assert np.allclose(r.xyz_std[ok], kept.xyz_std[ok], rtol=1e-6, atol=0)


def test_marks_the_approximation_screened_stay_out_of_the_least_squares_solution(sample_project, monkeypatch):
    # the 600 px mark is screened by the approximation: the least-squares solution leaves it out from
    # the start (a mark that far off can keep the least squares from converging); the detection
    # tests it by its predicted residual and keeps it out.  Should no clean solution be reached,
    # that least-squares solution is returned, the mark still left out
    from solver.adjustment import blunders

    Q = _one_mark_600_px_off(sample_project)
    every = solve(Q, keep_flagged=True)
    r = solve(Q)
    assert [f["mark"] for f in r.flagged] == [BAD_MARK] and r.flagged[0]["excluded"] is True
    assert r.adjustment.run.iterations <= 5 < every.iterations
    monkeypatch.setattr(blunders, "_clean_passes", lambda *a, **k: None)
    fb = solve(Q)
    assert any("did not converge: they are kept" in w for w in fb.warnings)
    assert fb.used_marks.sum() == every.used_marks.sum() - 1 and not fb.used_marks[BAD_MARK]
    assert {f["mark"]: f["excluded"] for f in fb.flagged}[BAD_MARK] is True
    assert not any(f["excluded"] for f in fb.flagged if f["mark"] != BAD_MARK)
    assert fb.sigma0 == pytest.approx(r.sigma0, rel=0.05) and np.isfinite(fb.xyz_std[fb.point_ok]).all()


@pytest.mark.parametrize("photo, marks", [(0, (0, 8)), (10, (246, 220)), (8, (189, 185)), (10, (250, 254))],
                         ids=["far-apart", "three-ray-control", "three-ray-points", "on-the-datum-model"])
def test_swapped_ids_far_apart_or_on_short_tracks(sample_project, sample_truth, photo, marks):
    # two point ids swapped on a photo where the marks lie 1,000+ px apart, or on two control points of
    # three rays each (a wrong ray pulls a three-ray intersection so far that a good ray misses it
    # most), or on the photo both best datum models share (IMG_11: the model bent, three photos
    # oriented, a ProjectError): the approximation screens the two marks, the default solve names the swap
    P = sample_project
    mk = P.marks
    a, b = marks
    assert mk.photo[a] == mk.photo[b] == photo
    r = solve(simulate.with_ids_swapped(P, a, b))
    assert r.converged, r.message
    ck, dc = _check(P, r, sample_truth)
    assert ck.max() < CHECK_MM and dc < C_MM, (ck, dc)
    assert sorted(f["mark"] for f in r.flagged) == sorted([a, b])
    assert all("swapped on photo" in f["reason"] for f in r.flagged)
    _assert_flags_consistent(r)


def test_the_clean_solution_keeps_its_own_reduced_system(sample_project):
    # the state a solve leaves (result.adjustment) is the clean solution's throughout: its
    # reduced system and factor give its covariance, not the least-squares solution's
    from solver.adjustment import precision

    r = solve(_one_mark_600_px_off(sample_project))
    adj = r.adjustment
    assert [f["mark"] for f in r.flagged] == [BAD_MARK] and adj.reduced is not None
    cov = precision.covariance(adj.problem, adj.run.lin, adj.run.state, adj.reduced, adj.factor)
    assert np.allclose(cov.Q, adj.covariance.Q, rtol=1e-9, atol=1e-15)
    assert np.allclose(cov.Qp, adj.covariance.Qp, rtol=1e-9, atol=1e-15)


# -- synthetic networks -----------------------------------------------------------------------
def test_ring_blunders_flagged_and_the_solution_is_the_clean_one():
    P, T = simulate.ring_network(20, 150, sigma_px=0.3, rng=0, blunder_fraction=0.02)
    Pc, Tc = simulate.ring_network(20, 150, sigma_px=0.3, rng=0)
    r = adjust(P, truth_start(P, T), datum="inner")
    assert r.converged, r.message
    injected = T["blunder"]
    hit, false = _flag_stats(r, injected)
    assert hit == 1.0 and false <= 0.005, (hit, false)
    _assert_flags_consistent(r)
    rc = adjust(Pc, truth_start(Pc, Tc), datum="inner", blunders=False)
    assert abs(r.sigma0 - rc.sigma0) < 0.02
    dz = (r.camera_params[0] - rc.camera_params[0])[:3] / r.camera_std[0, :3]
    assert np.all(np.abs(dz) < 0.5), dz
    # the statistics are the clean solution's: redundancy without the flagged marks
    assert r.redundancy == rc.redundancy - 2 * len(r.flagged) + 2 * (len(P.marks) - len(Pc.marks))


def test_redundancy_numbers_sum_to_the_redundancy():
    """The redundancy numbers (diagonal of I - J N^-1 J^T) of all marks sum to the
    redundancy of the network (trace of the residuals' projector)."""
    P, T = simulate.ring_network(12, 60, sigma_px=0.3, rng=4, estimate=("c", "x0", "y0", "k1"))
    r = adjust(P, truth_start(P, T), datum="minimal")
    assert r.converged and not r.flagged
    rn = r.redundancy_numbers[r.used_marks]
    assert np.all((rn >= 0) & (rn <= 1))
    assert np.sum(rn) == pytest.approx(r.redundancy, rel=1e-9)


def test_two_ray_points_are_said_to_have_no_redundancy():
    """Points on two photos only: their marks share one discrepancy, so they are
    not tested (no NaN or infinite w, no flags), and the result says so."""
    P, T = simulate.ring_network(16, 120, sigma_px=0.3, rng=9, estimate=("c", "x0", "y0", "k1"))
    mk = P.marks
    keep = np.ones(len(mk), bool)
    two = np.arange(0, 40)  # the first 40 points keep only their first two marks
    for j in two:
        on = np.flatnonzero(mk.point == j)
        keep[on[2:]] = False
    Q = P.with_marks(mk.subset(keep))
    k = int(np.flatnonzero(Q.marks.point == 3)[0])
    Q = simulate.with_marks_moved(Q, [k], 30.0)  # a blunder on a two-ray point: it cannot be told from its partner
    st = truth_start(Q, T)
    r = adjust(Q, st, datum="inner")
    assert r.converged, r.message
    assert all(np.isfinite(f["w"]) for f in r.flagged)
    assert not r.flagged, r.flagged
    assert any("only two rays" in w and "no redundancy" in w for w in r.warnings), r.warnings
    _assert_flags_consistent(r)


def test_a_mark_outside_the_image_is_not_used(sample_project, sample_truth):
    P = sample_project
    xy = P.marks.xy_px.copy()
    k = 30
    xy[k] = (P.cameras[0].width_px + 50.0, 20.0)
    r = solve(_with_xy(P, xy))
    assert r.converged and not r.used_marks[k]
    ck, dc = _check(P, r, sample_truth)
    assert ck.max() < CHECK_MM and dc < C_MM
    assert any(s["mark"] == k and "outside" in s["reason"] for s in r.screened)


# -- the result: scale bars, strict JSON, timing --------------------------------------------------
def test_scale_bar_length_and_std_timing_split(sample_project, sample_truth):
    P = sample_project
    r = solve(P)
    d = json.loads(to_json(r.to_dict()))
    sb = d["scalebars"]
    key = f"{P.point_ids[P.scalebars.a[0]]}-{P.point_ids[P.scalebars.b[0]]}"
    bar = sb[key]
    assert bar["given"] == pytest.approx(P.scalebars.distance[0])
    assert 0 < bar["std"] < P.scalebars.sigma[0]  # the photos add to the bar's own sigma
    assert abs(bar["length"] - bar["given"]) < 4 * P.scalebars.sigma[0]
    a, b = (np.array(sample_truth["points"][P.point_ids[i]]["xyz"]) for i in (P.scalebars.a[0], P.scalebars.b[0]))
    assert abs(bar["length"] - np.linalg.norm(a - b)) < 4 * bar["std"]
    t = d["timing_s"]
    assert set(t) == {"approximation", "adjustment", "precision", "blunders", "total"}
    assert t["total"] >= t["approximation"] + t["adjustment"] + t["precision"] + t["blunders"] - 1e-6


# -- the gauge of free networks ---------------------------------------------------------------------
@pytest.mark.parametrize("rot, pos, pts, most", [(0.05, 0.2, 0.1, 20), (0.2, 0.5, 0.3, 40)])
def test_free_network_converges_from_a_poor_start(rot, pos, pts, most):
    """The Helmert basis of the inner constraints renewed with the state, the
    temporary datum on well-determined points: a 3 px ring from a start 0.2 rad and
    half a metre off in another scale converges (with the basis of the start it
    did not within 100 iterations)."""
    P, T = simulate.ring_network(20, 200, sigma_px=3.0, rng=5)
    st = truth_start(P, T, rot=rot, pos=pos, pts=pts)
    st.xyz *= 1.3
    st.X0 *= 1.3
    r = adjust(P, st, datum="inner", blunders=False, max_iterations=100)
    assert r.converged and r.iterations <= most, r.message
    assert 0.9 < r.sigma0 < 1.1
    D = r.adjustment.problem.datum
    rays = np.bincount(P.marks.point, minlength=P.n_points)
    assert np.all(rays[np.any(D.temp_fixed, axis=1)] >= 3)
