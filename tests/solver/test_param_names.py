"""One parameter order: every list of camera parameter names in the repository
agrees with solver.project.PARAM_NAMES (the result's keys, the tables' columns,
the camera model's indices, the report, the calibration file, the formats, the
add-on's properties and the documented contract)."""
from __future__ import annotations

import ast
import json
import re
from pathlib import Path

import numpy as np

from solver.project import LENGTH_PARAMS, PARAM_INDEX, PARAM_KEYS, PARAM_NAMES, Camera

REPO = Path(__file__).resolve().parents[2]


def test_the_one_list_and_its_keys():
    assert PARAM_NAMES == ("c", "x0", "y0", "k1", "k2", "k3", "p1", "p2", "b1", "b2")
    assert list(PARAM_INDEX) == list(PARAM_NAMES) and list(PARAM_INDEX.values()) == list(range(10))
    assert len(PARAM_KEYS) == len(PARAM_NAMES)
    for n, k in zip(PARAM_NAMES, PARAM_KEYS):
        assert k == (n + "_mm" if n in LENGTH_PARAMS else n)


def test_camera_model_indices():
    """The named indices of solver.sensor.camera (C, X0, ..., B2) are PARAM_INDEX."""
    from solver.sensor import camera as cm
    for n in PARAM_NAMES:
        assert getattr(cm, n.upper()) == PARAM_INDEX[n], n
    v = cm.param_vector({n: float(i + 1) for i, n in enumerate(PARAM_NAMES)})
    assert np.array_equal(v, np.arange(1.0, 11.0))


def test_report_lists():
    from solver.io import report
    assert list(report.PARAM_UNITS) == list(PARAM_NAMES)
    assert list(report.PARAM_LABELS) == list(PARAM_NAMES)
    for n in PARAM_NAMES:  # a label names its parameter
        assert report.PARAM_LABELS[n].endswith(n)


def test_result_and_calibration_file_keys(tmp_path):
    from solver.io import calibration
    from solver.result import empty_result
    from solver import simulate
    P, _ = simulate.ring_network(4, 12, rng=1)
    d = empty_result(P).to_dict()
    cam = next(iter(d["cameras"].values()))
    assert [k for k in cam if k in PARAM_KEYS] == list(PARAM_KEYS)
    calibration.write_calibration(tmp_path / "c.json", calibration.calibration_dict(P.cameras[0]))
    data = json.loads((tmp_path / "c.json").read_text())
    assert list(data["camera"]["params"]) == list(PARAM_KEYS)
    back = calibration.load_camera(tmp_path / "c.json")
    assert np.array_equal(back.params, P.cameras[0].params)


def test_tables_columns(tmp_path):
    """cameras.csv: focal_mm for c, then the result's keys; priors prefixed with s."""
    from solver.io import tables
    from solver import simulate
    P, _ = simulate.ring_network(4, 12, rng=1)
    prior = np.full(10, np.nan)
    prior[[0, 3, 9]] = (0.1, 1e-5, 1e-4)
    cam = P.cameras[0]
    P.cameras[0] = Camera(cam.id, cam.width_px, cam.height_px, cam.pixel_mm, np.arange(1.0, 11.0), ("k1", "b2"),
                          prior)
    tables.write_project(P, tmp_path / "t")
    header = (tmp_path / "t" / "cameras.csv").read_text().splitlines()[0].split(",")
    assert header[4] == "focal_mm"
    assert header[6:15] == list(PARAM_KEYS[1:])
    assert header[15:] == ["sc_mm", "sk1", "sb2"]
    Q = tables.read_project(tmp_path / "t")
    assert np.array_equal(Q.cameras[0].params, np.arange(1.0, 11.0))
    assert np.array_equal(Q.cameras[0].prior_sigma, prior, equal_nan=True)
    assert Q.cameras[0].estimate == ("k1", "b2")


def test_documented_contract_lists_the_same_names(shared):
    text = (shared / "docs" / "project-tables.md").read_text(encoding="utf-8")
    m = re.search(r"from `([a-z0-9 ]+)`", text)
    assert m and tuple(m.group(1).split()) == PARAM_NAMES
    m = re.search(r"\| (x0_mm, [a-z0-9_, ]+) \|", text)
    assert m and tuple(s.strip() for s in m.group(1).split(",")) == PARAM_KEYS[1:]
    m = re.search(r'"cameras": \{"<id>": \{(.*?)"std"', text, flags=re.S)
    keys = re.findall(r'"(\w+)": \.\.', m.group(1))
    assert tuple(keys) == PARAM_KEYS


def _literal_lists(path: Path, names):
    """Every tuple/list literal (of four or more) of the given names in a source file."""
    names = set(names)
    out = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, (ast.Tuple, ast.List)) and len(node.elts) >= 4 and all(
                isinstance(e, ast.Constant) and isinstance(e.value, str) for e in node.elts):
            vals = [e.value for e in node.elts]
            if set(vals) <= names:
                out.append((node.lineno, vals))
    return out


def test_no_other_copy_of_the_order():
    """A literal list of (four or more) parameter names or keys anywhere in the
    repository's code is a subsequence of PARAM_NAMES / PARAM_KEYS, and the full
    list is written once, in solver/project.py."""
    full = []
    files = [p for d in ("solver", "addon", "scripts", "benchmarks", "tests") for p in (REPO / d).rglob("*.py")]
    for p in files:
        for order in (PARAM_NAMES, PARAM_KEYS):
            for line, vals in _literal_lists(p, order):
                pos = [order.index(v) for v in vals]
                where = f"{p.relative_to(REPO)}:{line}"
                assert pos == sorted(pos), f"{where}: {vals} is not in the order of {order}"
                if len(vals) == len(order) and p.name != "test_param_names.py":
                    full.append(where)
    assert len(full) == 1 and full[0].startswith("solver/project.py:"), full


def test_add_on_properties_derive_from_the_solver():
    """addon/properties.py takes PARAM_NAMES from the bridge and labels exactly those
    (the registered properties themselves: tests/addon/test_param_names_addon.py)."""
    tree = ast.parse((REPO / "addon" / "properties.py").read_text(encoding="utf-8"))
    imported = [a.name for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module == "bridge"
                for a in n.names]
    assert "PARAM_NAMES" in imported
    assigned = [t.id for n in ast.walk(tree) if isinstance(n, ast.Assign) for t in n.targets
                if isinstance(t, ast.Name)]
    assert "PARAM_NAMES" not in assigned
    labels = next(n.value for n in ast.walk(tree) if isinstance(n, ast.Assign)
                  and any(isinstance(t, ast.Name) and t.id == "PARAM_LABELS" for t in n.targets))
    assert [k.value for k in labels.keys] == list(PARAM_NAMES)
