"""One call from a project to a solution: approximation, then adjustment."""
from __future__ import annotations

import time

from .project import Project


def solve(project: Project, *, no_control: bool = False, approx_only: bool = False,
          drop_flagged: bool = False, progress=None, should_stop=None, **adjust_options):
    """Approximate every photo and point, then run the bundle adjustment.

    no_control: ignore the control table (a free network in the solver's frame,
        or the user frame of ``project.frame``).
    approx_only: stop after the automatic approximation.
    drop_flagged: after the adjustment, remove the flagged marks and solve again
        (the default adjustment already leaves them out; this matters only with
        ``keep_flagged``).
    progress(stage: str, fraction: float): optional callback for user interfaces.
    should_stop(): optional callback; a True answer cancels the solve
        (the result then says so and keeps the last consistent state).
    adjust_options: passed to :func:`solver.adjustment.bundle.adjust` (e.g.
        ``keep_flagged=True``: the least-squares solution of every mark, the
        blunders only reported).

    ``result.timing``: approximation, adjustment (the least-squares iteration),
    precision, blunders, total (seconds).
    """
    from .approximation.network import approximate
    from .adjustment.bundle import adjust

    t0 = time.perf_counter()
    if no_control:
        project = project.without_control()
    approx = approximate(project, progress=progress)
    t1 = time.perf_counter()
    if approx_only:
        approx.timing = {"approximation": t1 - t0, "total": t1 - t0}
        return approx
    result = adjust(project, approx, progress=progress, should_stop=should_stop, **adjust_options)
    if drop_flagged and result.flagged and not all(f.get("excluded") for f in result.flagged):
        keep = result.used_marks.copy()
        for fl in result.flagged:
            keep[fl["mark"]] = False
        result = adjust(project, result, progress=progress, should_stop=should_stop,
                        mark_mask=keep, **adjust_options)
    t2 = time.perf_counter()
    result.timing = {"approximation": t1 - t0, **result.timing, "total": t2 - t0}
    result.screened = approx.screened + result.screened
    result.warnings = approx.warnings + result.warnings
    return result
