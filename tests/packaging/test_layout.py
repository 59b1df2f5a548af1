# SPDX-License-Identifier: GPL-3.0-or-later
"""The repository's frame: the solver stands alone, and the test suite runs
from a checkout in any folder although the root is itself a Python package."""
from __future__ import annotations

import os
import shutil
import subprocess
import sys

NO_BPY = "import sys; sys.modules['bpy'] = None\n"  # any `import bpy` now fails


def test_the_solver_imports_without_blender(repo):
    code = NO_BPY + "import solver, solver.pipeline, solver.adjustment.bundle, solver.approximation.network, solver.io.report; print('ok')"
    proc = subprocess.run([sys.executable, "-c", code], cwd=repo, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0 and "ok" in proc.stdout, proc.stderr


def test_the_solver_command_line_runs_from_the_root(repo, tmp_path):
    out = tmp_path / "result.json"
    proc = subprocess.run([sys.executable, "-c", NO_BPY + "import runpy; runpy.run_module('solver', run_name='__main__')",
                           "solve", "sample", "-o", str(out)], cwd=repo, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert '"converged": true' in out.read_text()


def test_no_test_file_makes_the_root_a_test_package(repo):
    assert not (repo / "conftest.py").exists()
    assert not (repo / "tests" / "__init__.py").exists()


def test_the_suite_runs_in_a_folder_whose_name_is_not_an_identifier(repo, tmp_path):
    """pytest imports the root __init__.py as a plain module there; it must not fail."""
    clone = tmp_path / "ci-check"
    clone.mkdir()
    for name in ("__init__.py", "pytest.ini"):
        shutil.copy(repo / name, clone / name)
    for folder in ("addon", "solver", "sample"):
        shutil.copytree(repo / folder, clone / folder, ignore=shutil.ignore_patterns("__pycache__"))
    (clone / "tests" / "solver").mkdir(parents=True)
    shutil.copy(repo / "tests" / "conftest.py", clone / "tests" / "conftest.py")
    shutil.copy(repo / "tests" / "solver" / "test_sample.py", clone / "tests" / "solver" / "test_sample.py")
    env = {k: v for k, v in os.environ.items() if not k.startswith("PYTEST")}
    proc = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider"], cwd=clone, env=env,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-3000:]
    assert "4 passed" in proc.stdout
