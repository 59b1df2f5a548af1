"""The C allocator is set only in processes the solver owns (``python -m solver``)."""
import platform
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
PROBE = ("import sys; sys.argv[:1] = {argv!r}; import solver; "
         "from solver.numerics import allocator; print(allocator._done)")


def _probe(argv):
    out = subprocess.run([sys.executable, "-c", PROBE.format(argv=argv)], cwd=REPO, capture_output=True,
                         text=True, check=True)
    return out.stdout.strip()


def test_an_importing_process_keeps_its_allocator():
    # Blender's own process imports the solver as a library: nothing process-wide may change
    assert _probe(["-c"]) == "None"


@pytest.mark.skipif(not (sys.platform.startswith("linux") and platform.libc_ver()[0] == "glibc"),
                    reason="mallopt is glibc's")
def test_python_m_solver_sets_it():
    assert _probe(["-m"]) == "True"
