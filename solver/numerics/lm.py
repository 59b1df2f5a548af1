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
* ``evaluate(state) -> (cost, violations)``;

and optionally

* ``resolve(lin, state) -> Step | None``: a simplified Newton (chord) step for
  ``state``, just evaluated, from the factor of ``lin`` (the normal matrix of
  an earlier state, its last undamped solve) and the residuals of ``state``:
  a fraction of the cost of a linearisation and a solve.

Damping: Marquardt's, the caller scales it (the bundle by the diagonal of its
normal matrix); its update is Nielsen's (lam times max(1/3, 1 - (2 rho - 1)^3)
after a successful step, times nu = 2, 4, 8 ... after a failed one), rho the
gain ratio of actual to predicted decrease.  When a step's gain ratio says the
linear model was right (|rho - 1| < RHO_GAUSS_NEWTON) the next step is an
undamped Gauss-Newton step (a damping that stays on slows the ill-conditioned
directions of a self-calibration for many iterations: a network of 90,000
marks took 9 instead of 4); a Gauss-Newton step that fails falls back to the
damping.  When even the model of an undamped step was exact to
RHO_CHORD, the next steps are chord steps (``resolve``) while they shrink
fast (CHORD_CONTRACTION), and the iteration linearises anew only to verify
convergence (as soon as the next chord step is predicted below the tolerance:
the last one times their contraction) or when they stop shrinking.

A step is taken when it lowers the cost without breaking more side conditions
than the start.  Convergence is tested on the step solved at a fresh
linearisation BEFORE it is taken: when it is below ``tolerance`` standard
deviations, or its predicted decrease below ``COST_RTOL`` of the cost (or a
step taken decreased the cost by less than that), the current state is the
solution and its linearisation is the one returned (no extra linearisation for
a step that changes nothing).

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
#: a step below the tolerance is taken (while the weights still move) if the cost rises by at most this fraction
TINY_STEP_COST_SLACK = 1e-10
#: the damping never grows from below this value (a tiny lam would double forever)
LAMBDA_FLOOR = 1e-9
#: damping above which no step reduces the cost any more: the iteration has diverged
LAMBDA_CEILING = 1e10
#: smallest factor of Nielsen's damping decrease after a successful step
NIELSEN_MIN_FACTOR = 1.0 / 3.0
#: growth factor of the damping after the first failed step (doubles after each further one)
NU0 = 2.0
#: a gain ratio above this: the linear model holds, the next step is an undamped Gauss-Newton step
#: (a problem with residuals has gain ratios below 1 even for exact Gauss-Newton steps)
RHO_GAUSS_NEWTON = 0.75
#: ... above this after a chord step (its gain ratio measures its stale normal matrix)
RHO_CHORD_GAUSS_NEWTON = 0.25
#: a gain ratio this close to 1 after an undamped step: the next step reuses its factor (a chord step)
RHO_CHORD = 0.1
#: a chord step must be at most this fraction of the step before it (else: linearise anew)
CHORD_CONTRACTION = 0.5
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
    iterations: int  # steps taken (full and chord steps)
    status: Termination
    lam: float  # the damping when the iteration stopped
    first_cost: float
    linearisations: int = 0  # linearisations formed (the expensive part of an iteration)

    @property
    def converged(self) -> bool:
        return self.status.converged


def levenberg_marquardt(state, linearise: Callable, solve: Callable, update: Callable, evaluate: Callable, *,
                        max_iterations: int, tolerance: float, lambda0: float,
                        reweight: Optional[Callable] = None, should_stop: Optional[Callable[[], bool]] = None,
                        progress: Optional[Callable[[float], None]] = None,
                        last: Optional[Callable] = None, resolve: Optional[Callable] = None,
                        refresh: Optional[Callable] = None, gauss_newton: bool = False) -> LMRun:
    """Levenberg-Marquardt from ``state`` (see the module docstring).

    reweight(state) -> bool: called after every accepted step (iteratively
        reweighted least squares: it may change the weights the other functions
        use); True while the weights still change, and the iteration converges
        only once they have settled (no chord steps then).
    should_stop() -> bool: checked before every iteration (cancel).
    progress(fraction): after every iteration.
    last(state) -> lin: if given and the iteration limit is reached without
        convergence, the returned ``lin`` is ``last(state)`` instead of a new
        linearisation (a caller that changes the weights next needs only residuals).
    resolve(lin, state) -> Step | None: the chord step (module docstring).
    refresh(lin, state) -> lin: ``lin`` (of the state before the last, converged step)
        with the residuals and cost of ``state``: returned instead of a new
        linearisation after that step (default: a new linearisation).
    gauss_newton: the first step undamped (a warm start near the solution; a step
        that fails falls back to the damping ``lambda0``).
    """
    lam = float(lambda0)
    nu = NU0
    tol = float(tolerance)
    maxit = int(max_iterations)
    lin = linearise(state)
    n_lin = 1
    if not np.isfinite(lin.cost):
        return LMRun(state, lin, 0, Termination.NON_FINITE_START, lam, lin.cost, n_lin)
    violations0 = lin.violations
    first_cost = cost = lin.cost
    fresh = True  # lin is the linearisation of state
    gauss_newton = bool(gauss_newton)  # the next solve undamped
    chord = False  # the next step a chord step (resolve)
    near = False  # the cost cannot decrease measurably any more: chord steps polish below the tolerance
    prev_size = np.inf
    moving = False
    it = 0
    status = Termination.MAX_ITERATIONS
    if resolve is not None and reweight is not None:
        resolve = None

    def relinearise():
        """A new linearisation of ``state`` in ``lin``, the old one released first (on a
        large network the two side by side would add a linearisation to the peak memory)."""
        nonlocal lin, n_lin, fresh
        lin = None
        lin = linearise(state)
        n_lin += 1
        fresh = True

    def finish():
        """The linearisation returned for ``state``: lin itself if fresh, else lin with
        the residuals of state (refresh) or a new one."""
        if not fresh:
            if refresh is not None:
                return refresh(lin, state)
            relinearise()
        return lin

    while True:
        if it >= maxit:
            # no step left: converged if the step from here is below the tolerance
            if fresh and last is None and not moving and it > 0:
                step = solve(lin, 0.0 if gauss_newton else lam)
                if step is not None and (step.size < tol or step.predicted < COST_RTOL * cost):
                    status = Termination.CONVERGED
            lin = finish()
            break
        if should_stop is not None and should_stop():
            status = Termination.CANCELLED
            lin = finish()
            break
        accepted = converged = False
        while True:
            if chord:
                step = resolve(lin, state)
                if step is None or (not near and step.size > CHORD_CONTRACTION * prev_size):
                    chord = False  # not shrinking fast enough: linearise anew
                    relinearise()
                    continue
                if near and step.size > CHORD_CONTRACTION * prev_size:
                    converged = True  # polishing does not help: the state stands
                    break
            else:
                step = solve(lin, 0.0 if gauss_newton else lam)
            small = False
            if step is not None and not moving:
                small = step.size < tol
                if small and chord and not near:  # verified on a fresh linearisation
                    chord = False
                    relinearise()
                    continue
                if not small and fresh and step.predicted < COST_RTOL * cost:
                    near = True
            if step is not None:
                new = update(state, step)
                c_new, violations = evaluate(new)
                ok = np.isfinite(c_new) and violations <= violations0
                tiny = step.size < tol or near
                if ok and (c_new < cost or (tiny and c_new <= cost * (1 + TINY_STEP_COST_SLACK))):
                    rho = (cost - c_new) / max(step.predicted, _TINY)
                    if not chord and not tiny:  # (a tiny step's gain ratio is rounding noise)
                        lam *= max(NIELSEN_MIN_FACTOR, 1.0 - (2.0 * rho - 1.0) ** 3)
                    nu = NU0
                    accepted = True
                    break
            if small or near:  # the step below the tolerance does not lower the cost: the state stands
                converged = True
                break
            if chord:  # a chord step that fails: linearise anew
                chord = False
                relinearise()
                continue
            if gauss_newton:  # the undamped step failed: back to the damping
                gauss_newton = False
                continue
            lam = max(lam, LAMBDA_FLOOR) * nu
            nu *= 2.0
            if lam > LAMBDA_CEILING:
                break
        if converged:
            status = Termination.CONVERGED
            lin = finish()
            break
        if not accepted:
            status = Termination.NO_DESCENT
            if not fresh:
                relinearise()
            break
        it += 1
        was_gn, was_chord = gauss_newton, chord
        state, cost = new, c_new
        fresh = False
        moving = reweight(state) if reweight is not None else False
        if progress is not None:
            progress(min(PROGRESS_MAX, it / maxit))
        if small or (near and (resolve is None or it >= maxit)):
            # converged: the step below the tolerance taken without a new linearisation (its
            # normal equations would differ by a negligible amount)
            status = Termination.CONVERGED
            lin = finish()
            break
        if near:
            chord = True
            prev_size = step.size
            continue
        # a chord step's gain ratio measures its stale normal matrix, not the need of damping; a
        # step whose decrease is below the cost's resolution has a gain ratio of rounding noise
        negligible = step.predicted < COST_RTOL * cost
        gauss_newton = negligible or rho > (RHO_CHORD_GAUSS_NEWTON if was_chord else RHO_GAUSS_NEWTON)
        chord = (resolve is not None and (was_gn or was_chord) and it < maxit
                 and (negligible or abs(rho - 1.0) < RHO_CHORD))
        if chord and was_chord and step.size * step.size < tol * prev_size:
            # chord steps converge linearly: the next one (this one times their contraction) would be
            # below the tolerance, which only a fresh linearisation verifies: linearise now
            chord = False
        prev_size = step.size
        if chord:
            continue
        if last is not None and it >= maxit:
            lin = last(state)
            fresh = True
            break
        relinearise()
        cost = lin.cost  # the weights may have changed (reweight)
    return LMRun(state, lin, it, status, lam, first_cost, n_lin)
