"""The solver's layers: no import circles, no import that runs back up a layer,
no bpy, and the add-on reaching the solver through its bridge only."""
from __future__ import annotations

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
SOLVER = REPO / "solver"

#: the layers, bottom first: a module may import its own layer's package and the layers below
LAYERS = {
    "numerics": 0,  # generic numerical methods: import nothing of the solver
    "project": 0,
    "sensor": 1,
    "geometry": 2,
    "result": 3,
    "estimators": 4,
    "simulate": 4,
    "approximation": 5,
    "adjustment": 5,
    "pipeline": 6,
    "measure": 6,
    "live": 7,  # above the pipeline it composes (solver/live.py: warm re-solves for the GUI)
    "io": 6,
    "referencing": 6.5,  # detected targets to named marks: calls the pipeline, used by the command line
    "cli": 7,
    "__main__": 8,
    "worker": 8,  # solver/worker.py: the solver's own process for the GUI
    "__init__": 8,
}


def _module_name(path: Path) -> str:
    rel = path.relative_to(REPO).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _imports(path: Path) -> set:
    """Absolute names of the solver modules (or packages) that ``path`` imports, at any depth."""
    mod = _module_name(path)
    is_pkg = path.name == "__init__.py"
    pkg = mod.split(".") if is_pkg else mod.split(".")[:-1]
    out = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg[: len(pkg) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if not target.startswith("solver"):
                continue
            for a in node.names:
                sub = f"{target}.{a.name}"
                out.add(sub if _exists(sub) else target)
        elif isinstance(node, ast.Import):
            out.update(a.name for a in node.names if a.name.startswith("solver"))
    return out


def _exists(mod: str) -> bool:
    p = REPO / Path(*mod.split("."))
    return p.with_suffix(".py").is_file() or (p / "__init__.py").is_file()


def _layer(mod: str) -> tuple:
    parts = mod.split(".")
    key = parts[1] if len(parts) > 1 else "__init__"
    assert key in LAYERS, f"{mod}: not in a layer of tests/solver/test_layers.py (add it there and to the README)"
    return LAYERS[key], key


def _graph():
    return {_module_name(p): _imports(p) for p in SOLVER.rglob("*.py")}


def test_every_import_goes_down_or_stays_in_its_package():
    bad = []
    for mod, deps in _graph().items():
        lm, km = _layer(mod)
        for d in deps:
            if d == "solver":
                if km not in ("__main__", "__init__", "cli"):
                    bad.append(f"{mod} imports the top-level package solver")
                continue
            ld, kd = _layer(d)
            if ld > lm or (ld == lm and kd != km):
                bad.append(f"{mod} (layer {km}) imports {d} (layer {kd})")
    assert not bad, "\n".join(sorted(bad))


def test_no_import_circles():
    g = _graph()

    def deps(m):
        out = set()
        for d in g.get(m, ()):
            out.add(d)
            if d not in g:  # a package imported by name: its __init__
                out |= g.get(d, set())
        return {d for d in out if d in g}

    state, stack, cycles = {}, [], []

    def visit(m):
        state[m] = 1
        stack.append(m)
        for d in deps(m):
            if state.get(d) == 1:
                cycles.append(" -> ".join(stack[stack.index(d):] + [d]))
            elif d not in state:
                visit(d)
        stack.pop()
        state[m] = 2

    for m in sorted(g):
        if m not in state:
            visit(m)
    assert not cycles, "\n".join(cycles)


def test_the_solver_never_imports_blender():
    for p in SOLVER.rglob("*.py"):
        for node in ast.walk(ast.parse(p.read_text(encoding="utf-8"))):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            assert not any(n.split(".")[0] in ("bpy", "bmesh", "mathutils", "gpu", "blf") for n in names), p


def test_the_add_on_reaches_the_solver_through_the_bridge_only():
    offenders = []
    for p in (REPO / "addon").rglob("*.py"):
        if p.name == "bridge.py":
            continue
        text = p.read_text(encoding="utf-8")
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, ast.ImportFrom) and node.module and "solver" in node.module.split("."):
                offenders.append(f"{p.name}: from {'.' * node.level}{node.module} import ...")
            if isinstance(node, ast.Import) and any("solver" in a.name.split(".") for a in node.names):
                offenders.append(f"{p.name}: import {', '.join(a.name for a in node.names)}")
        if "import_module" in text:
            offenders.append(f"{p.name}: loads modules by name (importlib.import_module)") if p.name != "__init__.py" else None
    assert not offenders, "\n".join(offenders)
