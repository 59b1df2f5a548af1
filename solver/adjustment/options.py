"""The options of a bundle adjustment, declared and validated (like Ceres'
``Solver::Options``): an unknown name or an invalid value is an error that
says which option and what it accepts, before anything is computed."""
from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Optional

import numpy as np

#: what ``datum`` accepts: None (from the control: control points, scale bars,
#: the user frame, inner constraints for whatever they leave free)
DATUMS = (None, "control", "inner", "minimal", "frame", "user frame")


@dataclass(frozen=True)
class AdjustOptions:
    #: iterations of the Levenberg-Marquardt at most
    max_iterations: int = 50
    #: convergence: the largest change in units of its standard deviation
    tolerance: float = 1e-5
    #: the initial damping (Marquardt's, relative to the normal matrix's diagonal)
    lambda0: float = 1e-6
    #: compute standard deviations and correlations
    precision: bool = True
    #: detect blunders (data snooping after robust reweighting); the solution returned leaves them out
    blunders: bool = True
    #: return the least-squares solution of all marks instead, the blunders only reported
    keep_flagged: bool = False
    #: None, "control", "inner", "minimal", "frame" (see solver/adjustment/datum.py)
    datum: Optional[str] = None
    #: (a, b, c) point ids or indices of the minimal datum (None: chosen automatically)
    datum_points: Optional[tuple] = None
    #: critical value of the normalised residuals (Baarda's w / Pope's tau)
    critical_value: float = 4.0
    #: per-mark factors on the weights (robust reweighting), None: all 1
    mark_weights: Optional[np.ndarray] = None

    def __post_init__(self):
        def bad(name, what):
            raise ValueError(f"adjust: option {name}={getattr(self, name)!r}: {what}")

        if isinstance(self.max_iterations, bool) or not isinstance(self.max_iterations, (int, np.integer)) \
                or self.max_iterations < 0:
            bad("max_iterations", "expected a whole number >= 0")
        for name in ("tolerance", "lambda0", "critical_value"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)) \
                    or not np.isfinite(v) or v <= 0:
                bad(name, "expected a positive number")
        for name in ("precision", "blunders", "keep_flagged"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                bad(name, "expected True or False")
        if self.datum not in DATUMS:
            bad("datum", "expected one of " + ", ".join(repr(d) for d in DATUMS))
        if self.datum_points is not None:
            try:
                ok = len(self.datum_points) == 3
            except TypeError:
                ok = False
            if not ok:
                bad("datum_points", "expected three point ids (or indices)")
        if self.mark_weights is not None:
            w = np.asarray(self.mark_weights, float)
            if w.ndim != 1 or not np.all(np.isfinite(w)) or np.any(w < 0):
                bad("mark_weights", "expected one finite weight >= 0 per mark")

    @classmethod
    def from_kwargs(cls, **options) -> "AdjustOptions":
        """The options from keyword arguments; an unknown name is a TypeError naming
        it and the known ones."""
        known = {f.name for f in fields(cls)}
        unknown = set(options) - known
        if unknown:
            raise TypeError(f"adjust: unknown option(s) {', '.join(sorted(unknown))} "
                            f"(known: {', '.join(sorted(known))})")
        return cls(**options)

    def lm(self) -> dict:
        """The keyword arguments of the iteration (solver/adjustment/problem.iterate)."""
        return dict(max_iterations=self.max_iterations, tolerance=self.tolerance, lambda0=self.lambda0)
