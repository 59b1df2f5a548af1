"""Close-range photogrammetry solver: automatic approximations (Hattori & Myint),
the DLT family (Bopp & Krauss, Okamoto) and a self-calibrating bundle adjustment.

numpy and scipy only; no bpy.  Frames and units: see ``solver.project``.
"""
import os as _os
import sys as _sys

if _sys.argv[:1] == ["-m"]:  # ``python -m solver``: before numpy loads, one BLAS thread unless the
    # environment says otherwise (the adjustment's dense systems are small; on a loaded machine
    # a second BLAS thread makes their factorisations many times slower, see solver/cli.py)
    for _name in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        _os.environ.setdefault(_name, "1")
    # and freed arrays kept for reuse rather than returned to the system (solver/numerics/allocator.py)
    from .numerics.allocator import keep_freed_memory as _keep_freed_memory
    _keep_freed_memory()
from .project import Camera, Photo, Marks, Project, ProjectError, PARAM_NAMES  # noqa: F401
from .io.tables import read_project, write_project  # noqa: F401
from .result import Result  # noqa: F401

__version__ = "0.1.0"


def solve(project, **options):
    """Approximate and adjust a project; see solver.pipeline.solve."""
    from .pipeline import solve as _solve
    return _solve(project, **options)
