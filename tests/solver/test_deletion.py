"""Leaving marks out of a factored adjustment, or putting them back, by Woodbury's
identity (solver/adjustment/deletion.py): the marks' cofactors and the Newton
step must be those of the same problem linearised and factored anew with that
set of marks left out (the blunder detection decides its clean set by them)."""
from __future__ import annotations

import numpy as np
import pytest

from solver import simulate
from solver.adjustment import blunders, deletion
from solver.adjustment.bundle import adjust
from solver.adjustment.deletion import Deletion
from solver.adjustment.precision import covariance

from adjustment_support import truth_start

#: the points of the state the updates are tried at moved this much from the solution (m)
POINT_NOISE_M = 2e-3


@pytest.fixture(scope="module")
def solved():
    P, T = simulate.ring_network(12, 60, rng=3)
    adj = adjust(P, truth_start(P, T), datum="minimal", blunders=False, precision=False).adjustment
    cam_params, R, X0, xyz = adj.run.state
    g = np.random.default_rng(0)  # a state away from the solution: the Newton steps are not zero
    return adj.problem, (cam_params, R, X0, xyz + g.normal(0, POINT_NOISE_M, xyz.shape))


def _factored(prob, state):
    """The problem as it stands (its marks left out) linearised and factored at ``state``:
    (lin, reduced, factor, every mark's cofactors q, every mark's Jacobian rows)."""
    lin = prob.linearise(state)
    assert prob.damped_step(lin, 0.0) is not None
    red, fac = prob.undamped(lin)
    cov = covariance(prob, lin, state, red, fac)
    _, _, q, J = blunders.mark_statistics(prob, state, cov, prob.wt0, jacobians=True)
    return lin, red, fac, q, J


def _marks(prob, k, rng):
    """k marks of distinct points and photos (none left undetermined without them)."""
    st = prob.st
    g = np.random.default_rng(rng)
    out, pts, phs = [], set(), set()
    for a in g.permutation(len(st.mk_photo)):
        if st.mk_point[a] not in pts and st.mk_photo[a] not in phs:
            out.append(a)
            pts.add(st.mk_point[a])
            phs.add(st.mk_photo[a])
        if len(out) == k:
            break
    m = np.zeros(len(st.mk_photo), bool)
    m[out] = True
    return m


@pytest.mark.parametrize("case", ["out", "back", "both"])
def test_updated_factor_matches_a_new_one(solved, case):
    prob, state = solved
    a, b = _marks(prob, 6, 1), _marks(prob, 6, 2)
    base_out, want = {"out": (np.zeros_like(a), a), "back": (a, np.zeros_like(a)), "both": (a, b)}[case]
    prob.leave_out(base_out)
    lin, red, fac, q, J = _factored(prob, state)
    dl = Deletion(prob, lin, red, fac, base_out=base_out, J0=J)
    prob.leave_out(want)
    assert not (prob.frozen_photo.any() or prob.frozen_point.any())
    dl.prepare(want)
    assert len(dl.marks) == np.count_nonzero(base_out != want) > 0
    lin2, _, _, q2, _ = _factored(prob, state)
    # the cofactors of every mark (used: 1 - redundancy number; left out: of its predicted residual)
    np.testing.assert_allclose(dl.cofactors(q), q2, rtol=1e-7, atol=1e-9)
    # the Newton step of the problem wanted, at a state away from its solution
    s = deletion.step(prob, dl, state)
    s2 = prob.damped_step(lin2, 0.0)
    assert s.size > 1.0
    for x, y in zip(s.increment, s2.increment):
        np.testing.assert_allclose(x, y, rtol=1e-6, atol=1e-9 * np.abs(y).max())
    assert s.predicted == pytest.approx(s2.predicted, rel=1e-6)
    prob.leave_out(np.zeros_like(a))
