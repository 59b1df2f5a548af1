"""The generic Levenberg-Marquardt (solver/numerics/lm.py) on a problem that is
not photogrammetry: a curve fit given as functions, against scipy's
least_squares, and every termination status."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from solver.numerics import lm

T_OBS = np.linspace(0, 4, 40)
TRUE = np.array([2.0, 1.3, 0.4])  # y = a exp(-b t) + c


def _model(x, t=T_OBS):
    return x[0] * np.exp(-x[1] * t) + x[2]


def _data(seed=0):
    return _model(TRUE) + np.random.default_rng(seed).normal(0, 0.01, len(T_OBS))


@dataclass
class Lin:
    J: np.ndarray
    r: np.ndarray
    cost: float
    violations: int = 0


def _functions(y, veto=None):
    """The four functions of the iteration for the curve fit; ``veto(x)`` counts
    broken side conditions."""

    def residual(x):
        return _model(x) - y

    def linearise(x):
        e = np.exp(-x[1] * T_OBS)
        J = np.column_stack([e, -x[0] * T_OBS * e, np.ones_like(T_OBS)])
        r = residual(x)
        return Lin(J, r, float(r @ r), veto(x) if veto else 0)

    def solve(lin, lam):
        N = lin.J.T @ lin.J
        g = -lin.J.T @ lin.r
        D = np.diag(N)
        d = np.linalg.solve(N + lam * np.diag(D), g)
        return lm.Step(d, float(d @ g + lam * np.sum(D * d * d)), float(np.max(np.abs(d) * np.sqrt(D))))

    def update(x, step):
        return x + step.increment

    def evaluate(x):
        r = residual(x)
        return float(r @ r), (veto(x) if veto else 0)

    return linearise, solve, update, evaluate


def test_converges_to_the_least_squares_solution():
    y = _data()
    x0 = np.array([1.0, 0.5, 0.0])
    run = lm.levenberg_marquardt(x0, *_functions(y), max_iterations=50, tolerance=1e-8, lambda0=1e-3)
    assert run.status == lm.Termination.CONVERGED and run.converged
    ref = least_squares(lambda x: _model(x) - y, x0, xtol=1e-15, ftol=1e-15, gtol=1e-15).x
    assert np.allclose(run.state, ref, rtol=1e-9, atol=1e-12)
    assert run.first_cost > run.lin.cost and 2 < run.iterations < 50
    assert x0[0] == 1.0  # the start is not changed in place


def test_termination_statuses():
    y = _data()
    x0 = np.array([1.0, 0.5, 0.0])
    lin_f, solve, update, evaluate = _functions(y)
    kw = dict(tolerance=1e-8, lambda0=1e-3)
    run = lm.levenberg_marquardt(x0, lin_f, solve, update, evaluate, max_iterations=2, **kw)
    assert run.status == lm.Termination.MAX_ITERATIONS and run.iterations == 2 and not run.converged
    calls = []
    run = lm.levenberg_marquardt(x0, lin_f, solve, update, evaluate, max_iterations=50,
                                 should_stop=lambda: len(calls) > 2, progress=calls.append, **kw)
    assert run.status == lm.Termination.CANCELLED and run.iterations == 3
    assert calls == sorted(calls) and max(calls) <= lm.PROGRESS_MAX
    run = lm.levenberg_marquardt(np.array([np.nan, 0.5, 0.0]), lin_f, solve, update, evaluate, max_iterations=50,
                                 **kw)
    assert run.status == lm.Termination.NON_FINITE_START and run.iterations == 0
    run = lm.levenberg_marquardt(x0, lin_f, lambda lin, lam: None, update, evaluate, max_iterations=50, **kw)
    assert run.status == lm.Termination.NO_DESCENT and run.lam > lm.LAMBDA_CEILING
    assert run.state is x0  # the last consistent state: no step was taken
    # the start is a minimum: the first step is below the tolerance, converged at once
    best = lm.levenberg_marquardt(x0, lin_f, solve, update, evaluate, max_iterations=50, **kw).state
    run = lm.levenberg_marquardt(best, lin_f, solve, update, evaluate, max_iterations=50, **kw)
    assert run.status == lm.Termination.CONVERGED and run.iterations == 1
    # a last(state) replaces the final linearisation when the iterations run out
    run = lm.levenberg_marquardt(x0, lin_f, solve, update, evaluate, max_iterations=1, last=lambda x: "residuals",
                                 **kw)
    assert run.lin == "residuals"


def test_steps_that_break_more_side_conditions_than_the_start_are_refused():
    y = _data()
    # the condition b < 1.0 (broken by the solution, b = 1.3): from a start that keeps it,
    # no step may break it, and the iteration ends where the damping cannot help
    run = lm.levenberg_marquardt(np.array([1.0, 0.5, 0.0]), *_functions(y, veto=lambda x: int(x[1] >= 1.0)),
                                 max_iterations=100, tolerance=1e-8, lambda0=1e-3)
    assert run.state[1] < 1.0
    assert run.status in (lm.Termination.NO_DESCENT, lm.Termination.CONVERGED, lm.Termination.MAX_ITERATIONS)


def test_reweighting_delays_convergence_until_the_weights_settle():
    y = _data()
    y[7] += 1.0  # one outlier
    w = np.ones(len(y))
    rounds = []

    def reweight(x):
        r = _model(x) - y
        s = 1.4826 * np.median(np.abs(r))
        new = np.minimum(1.0, (2.5 * s / np.maximum(np.abs(r), 1e-12)) ** 2)
        moving = bool(np.max(np.abs(new - w)) > 1e-6)
        w[:] = new
        rounds.append(moving)
        return moving

    lin_f, solve, update, evaluate = _functions(y)

    def lin_w(x):
        lin = lin_f(x)
        sw = np.sqrt(w)
        return Lin(lin.J * sw[:, None], lin.r * sw, float(np.sum(w * lin.r ** 2)))

    def eval_w(x):
        r = _model(x) - y
        return float(np.sum(w * r * r)), 0

    run = lm.levenberg_marquardt(np.array([1.0, 0.5, 0.0]), lin_w, solve, update, eval_w, max_iterations=100,
                                 tolerance=1e-8, lambda0=1e-3, reweight=reweight)
    assert run.converged and rounds[-1] is False and any(rounds)
    assert w[7] < 0.01  # the outlier weighted down
    assert np.allclose(run.state, TRUE, atol=0.05)


def _chord(y):
    """resolve(lin, x): the step from lin's normal matrix and the gradient at x."""
    lin_f = _functions(y)[0]

    def resolve(lin, x):
        now = lin_f(x)
        N = lin.J.T @ lin.J
        g = -now.J.T @ now.r
        d = np.linalg.solve(N, g)
        return lm.Step(d, float(d @ g), float(np.max(np.abs(d) * np.sqrt(np.diag(N)))))

    return resolve


def test_chord_steps_reach_the_same_solution_with_fewer_linearisations():
    y = _data()
    x0 = np.array([1.0, 0.5, 0.0])
    kw = dict(max_iterations=50, tolerance=1e-10, lambda0=1e-3)
    plain = lm.levenberg_marquardt(x0, *_functions(y), **kw)
    chord = lm.levenberg_marquardt(x0, *_functions(y), resolve=_chord(y), **kw)
    ref = least_squares(lambda x: _model(x) - y, x0, xtol=1e-15, ftol=1e-15, gtol=1e-15).x
    assert plain.converged and chord.converged
    assert np.allclose(chord.state, ref, rtol=1e-9, atol=1e-12)
    assert chord.linearisations < plain.linearisations <= plain.iterations + 1
    # convergence is verified on a linearisation of the solution: its step is below the tolerance
    lin_f, solve = _functions(y)[:2]
    assert solve(lin_f(chord.state), 0.0).size < kw["tolerance"] * 10


def test_gauss_newton_once_the_model_holds_and_damping_when_it_fails():
    """After a step whose gain ratio says the linear model holds, the next step is
    undamped (solve called with lam = 0); a start far off still converges."""
    y = _data()
    lams = []
    lin_f, solve, update, evaluate = _functions(y)

    def solve_logged(lin, lam):
        lams.append(lam)
        return solve(lin, lam)

    run = lm.levenberg_marquardt(np.array([1.0, 0.5, 0.0]), lin_f, solve_logged, update, evaluate,
                                 max_iterations=50, tolerance=1e-8, lambda0=1e-3)
    assert run.converged and lams[0] == 1e-3 and 0.0 in lams
    far = lm.levenberg_marquardt(np.array([20.0, 5.0, -3.0]), *_functions(y), max_iterations=200,
                                 tolerance=1e-8, lambda0=1e-3)
    ref = least_squares(lambda x: _model(x) - y, np.array([1.0, 0.5, 0.0]), xtol=1e-15, ftol=1e-15, gtol=1e-15).x
    assert far.converged and np.allclose(far.state, ref, rtol=1e-6)
