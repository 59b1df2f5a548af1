"""Approximations of every photo and point, with or without control (Hattori & Myint).

``approximate(project)`` is the entry; the procedure reads top to bottom in
network.py.  The modules, in the order a network meets them:

    observations.py  the marks checked and turned into reduced image vectors (frames, units)
    state.py         the growing network: poses and points in the working frame
    control.py       the start from control: DLT (Bopp & Krauss, Okamoto) or resection
    seed.py          the start without control: the datum model of the best pair
    models.py        independent models of pairs: candidates, scores, model connection
    growth.py        growth by space resection, batch by batch
    triangulation.py robust intersection of the points
    polish.py        Levenberg-Marquardt on the whole network (reduced camera system)
    lens.py          first values of the lens (radial distortion) from the residuals
    screening.py     thresholds, and the marks screened out with their reasons
    frame.py         into the object frame: control, user frame or a stated arbitrary frame
    reasons.py       the result, and why each photo or point was left out
"""
from .network import approximate  # noqa: F401
