"""A generic Levenberg-Marquardt iteration (DBAT's design: the problem's
functions are arguments, the iteration knows nothing of photos or points).

The caller supplies four functions over its own state and linearisation types:

* ``linearise(state) -> lin``: the linearisation at ``state``; ``lin.cost`` is
  the weighted sum of squared residuals, ``lin.violations`` how many side
  conditions the state breaks (e.g. points behind their cameras);
* ``solve(lin, lam) -> Step | None``: the damped step (None when the damped
  normal equations cannot be solved); ``Step.predicted`` is the decrease of
  the cost the linear model predicts, ``Step.size`` the largest change of any
  estimated quantity in units of its standard deviation (the convergence test);
* ``update(state, step) -> state``: the state after the step (a new object);
* ``evaluate(state) -> (cost, violations)``.

Damping: Marquardt's, the caller scales it (the bundle by the diagonal of its
normal matrix); its update is Nielsen's (lam times max(1/3, 1 - (2 rho - 1)^3)
after a successful step, times nu = 2, 4, 8 ... after a failed one), rho the
gain ratio of actual to predicted decrease.  A step is taken when it lowers the
cost without breaking more side conditions than the start, or when it is below
the tolerance and does not raise the cost (the last, tiny steps of a converged
run).  Convergence: the step below ``tolerance`` standard deviations, or the
relative decrease of the cost below ``COST_RTOL``.

Termination is reported as a :class:`Termination` status (an IntEnum like
scipy's ``OptimizeResult.status`` or Ceres' ``TerminationType``); the caller
words the message.
"""
from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum
from typing import Any, Callable, Optional, Protocol

import numpy as np

#: relative decrease of the cost below which the iteration has converged
COST_RTOL = 1e-12
#: a step below the tolerance is taken if the cost rises by at most this fraction
TINY_STEP_COST_SLACK = 1e-10
#: the damping never grows from below this value (a tiny lam would double forever)
LAMBDA_FLOOR = 1e-9
#: damping above which no step reduces the cost any more: the iteration has diverged
LAMBDA_CEILING = 1e10
#: smallest factor of Nielsen's damping decrease after a successful step
NIELSEN_MIN_FACTOR = 1.0 / 3.0
#: growth factor of the damping after the first failed step (doubles after each further one)
NU0 = 2.0
#: the largest share of the progress bar the iteration reports (the rest is for what follows)
PROGRESS_MAX = 0.95
_TINY = 1e-300


class Termination(IntEnum):
    """Why the iteration (or the adjustment around it) stopped."""

    CONVERGED = 0
    MAX_ITERATIONS = 1  # the iteration limit reached before convergence
    NO_DESCENT = 2  # no damping gives a step that lowers the cost: diverged
    NON_FINITE_START = 3  # the start's cost is not finite
    CANCELLED = 4  # should_stop() answered True
    REJECTED = 5  # converged, but the caller's final check rejects the solution (set by the caller)
    SINGULAR = 6  # the normal equations at the solution are singular (set by the caller)

    @property
    def converged(self) -> bool:
        return self is Termination.CONVERGED


@dataclass
class Step:
    """A solved damped step: the caller's increment and what the iteration needs of it."""

    increment: Any
    predicted: float  # decrease of the cost the linear model predicts
    size: float  # largest change in units of its standard deviation


class Linearised(Protocol):
    cost: float
    violations: int


@dataclass
class LMRun:
    """The outcome: the last consistent state (never a half-updated one) and its linearisation."""

    state: Any
    lin: Any
    iterations: int
    status: Termination
    lam: float  # the damping when the iteration stopped
    first_cost: float

    @property
    def converged(self) -> bool:
        return self.status.converged


def levenberg_marquardt(state, linearise: Callable, solve: Callable, update: Callable, evaluate: Callable, *,
                        max_iterations: int, tolerance: float, lambda0: float,
                        reweight: Optional[Callable] = None, should_stop: Optional[Callable[[], bool]] = None,
                        progress: Optional[Callable[[float], None]] = None,
                        last: Optional[Callable] = None) -> LMRun:
    """Levenberg-Marquardt from ``state`` (see the module docstring).

    reweight(state) -> bool: called after every accepted step (iteratively
        reweighted least squares: it may change the weights the other functions
        use); True while the weights still change, and the iteration converges
        only once they have settled.
    should_stop() -> bool: checked before every iteration (cancel).
    progress(fraction): after every iteration.
    last(state) -> lin: if given and the iteration limit is reached without
        convergence, the returned ``lin`` is ``last(state)`` instead of a new
        linearisation (a caller that changes the weights next needs only residuals).
    """
    lam = float(lambda0)
    nu = NU0
    tol = float(tolerance)
    maxit = int(max_iterations)
    lin = linearise(state)
    if not np.isfinite(lin.cost):
        return LMRun(state, lin, 0, Termination.NON_FINITE_START, lam, lin.cost)
    violations0 = lin.violations
    first_cost = lin.cost
    it = 0
    status = Termination.MAX_ITERATIONS
    while it < maxit:
        if should_stop is not None and should_stop():
            status = Termination.CANCELLED
            break
        it += 1
        accepted = False
        while True:
            step = solve(lin, lam)
            if step is not None:
                new = update(state, step)
                c_new, violations = evaluate(new)
                tiny = (step.size < tol and np.isfinite(c_new)
                        and c_new <= lin.cost * (1 + TINY_STEP_COST_SLACK))
                if tiny or (np.isfinite(c_new) and violations <= violations0 and c_new < lin.cost):
                    rho = (lin.cost - c_new) / max(step.predicted, _TINY)
                    lam *= max(NIELSEN_MIN_FACTOR, 1.0 - (2.0 * rho - 1.0) ** 3)
                    nu = NU0
                    accepted = True
                    break
            lam = max(lam, LAMBDA_FLOOR) * nu
            nu *= 2.0
            if lam > LAMBDA_CEILING:
                break
        if not accepted:
            status = Termination.NO_DESCENT
            break
        rel = (lin.cost - c_new) / max(lin.cost, _TINY)
        state = new
        moving = reweight(state) if reweight is not None else False
        small = step.size < tol or 0 <= rel < COST_RTOL
        if last is not None and it >= maxit and not moving and not small:
            lin = last(state)
            status = Termination.MAX_ITERATIONS
            break
        lin = linearise(state)
        if progress is not None:
            progress(min(PROGRESS_MAX, it / maxit))
        if not moving and small:
            status = Termination.CONVERGED
            break
    return LMRun(state, lin, it, status, lam, first_cost)
