"""The house's layers: imports go downward only, and no module imports itself back.

Read from the source (function-level imports included), so an import hidden inside a
function counts as much as one at the top of a file. The layers, bottom up:

    vocabulary, errors, io, …  →  domains  →  problem  →  hjb  →  simulate, selfcheck
    →  outer  →  registry  →  diagnostics  →  plots  →  runs  →  compare, sweep, export  →  cli
"""

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "codesign"

#: Each module's layer, by the first entry whose prefix names it (a module may import
#: modules of its own layer or lower ones; the ordering within a layer is left to the
#: cycle check).
LAYERS = [
    ("codesign.errors", 0), ("codesign.vocabulary", 0), ("codesign.interrupts", 0),
    ("codesign.io", 0), ("codesign.backend", 0), ("codesign.cpus", 0),
    ("codesign.parsing", 0), ("codesign.settings", 0), ("codesign.sizes", 0), ("codesign.signals", 0), ("codesign.heartbeat", 0),
    ("codesign.domains", 1),
    ("codesign.problem", 2), ("codesign.loading", 2),
    ("codesign.hjb", 3),
    ("codesign.integrators", 4), ("codesign.simulation", 4), ("codesign.simulation_result", 4), ("codesign.selfcheck", 4),
    ("codesign.openloop_check", 4), ("codesign.control_variates", 4), ("codesign.design_gradient", 4),
    ("codesign.check_step", 4), ("codesign.optimality_check", 4),
    ("codesign.outer", 5),
    ("codesign.registry", 6),
    ("codesign.diagnostics", 7),
    ("codesign.plots", 8),
    ("codesign.runs", 9),
    ("codesign.compare", 10), ("codesign.sweep", 10), ("codesign.sweep_summary", 10), ("codesign.export", 10), ("codesign.front", 10),
    ("codesign.cli", 11), ("codesign.arguments", 11), ("codesign.entry", 11), ("codesign.__main__", 11),
    ("codesign", 12),  # the package's own __init__: the public names
]

#: What the solvers and the problem model must never import.
UPPER = ("codesign.outer", "codesign.cli", "codesign.compare", "codesign.sweep", "codesign.simulation",
         "codesign.selfcheck", "codesign.check_step", "codesign.runs", "codesign.registry", "codesign.diagnostics", "codesign.plots")
LOWER = ("codesign.hjb", "codesign.problem", "codesign.domains", "codesign.backend")


def _modules() -> dict[str, Path]:
    mods = {}
    for path in PACKAGE.rglob("*.py"):
        rel = path.relative_to(PACKAGE.parent).with_suffix("")
        name = ".".join(rel.parts)
        mods[name[: -len(".__init__")] if name.endswith(".__init__") else name] = path
    return mods


def _imports(name: str, path: Path, mods: dict) -> set[str]:
    is_pkg = path.name == "__init__.py"
    out = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                parts = name.split(".") if is_pkg else name.split(".")[:-1]
                parts = parts[: len(parts) - (node.level - 1)]
                base = ".".join(parts + ([node.module] if node.module else []))
            else:
                base = node.module or ""
            targets = [base] + [f"{base}.{a.name}" for a in node.names]
        else:
            continue
        for t in targets:
            while t and t not in mods:  # the deepest module of the package that t names
                t = t.rsplit(".", 1)[0] if "." in t else ""
            if t and t != name and not name.startswith(t + "."):
                out.add(t)
    return out


def _layer(name: str) -> int:
    for prefix, layer in LAYERS:
        if name == prefix or name.startswith(prefix + "."):
            return layer
    raise AssertionError(f"{name} has no layer in tests/test_layers.py: add it where it belongs")


@pytest.fixture(scope="module")
def graph():
    mods = _modules()
    return {m: _imports(m, p, mods) for m, p in mods.items()}


def test_every_import_goes_to_the_same_or_a_lower_layer(graph):
    upward = [f"{m} (layer {_layer(m)}) -> {t} (layer {_layer(t)})"
              for m, ts in graph.items() for t in ts if _layer(t) > _layer(m)]
    assert not upward, "imports that reach up:\n" + "\n".join(sorted(upward))


def test_solvers_and_the_problem_model_import_nothing_above_them(graph):
    bad = [f"{m} -> {t}" for m, ts in graph.items() if m.startswith(LOWER)
           for t in ts if t.startswith(UPPER)]
    assert not bad, "\n".join(sorted(bad))


#: One package per inner solver. The closed-form LQR is the one they may share (Galerkin's and
#: trajopt's LQR start, the PINN's Riccati head); no other solver package uses another.
SOLVER_PACKAGES = ("codesign.hjb.galerkin", "codesign.hjb.lqr", "codesign.hjb.pinn", "codesign.hjb.trajopt")
SHARED_SOLVER = "codesign.hjb.lqr"


def test_each_solver_is_a_package_that_uses_no_other_but_the_lqr(graph):
    def package(name):
        return next((p for p in SOLVER_PACKAGES if name == p or name.startswith(p + ".")), None)

    assert all(any(m == p for m in graph) for p in SOLVER_PACKAGES), "a solver package is missing"
    flat = [m for m in graph if m.startswith("codesign.hjb.") and m.count(".") == 2 and package(m) is None
            and m not in ("codesign.hjb.base",)]
    assert not flat, f"solver modules outside a solver package: {flat}"
    bad = [f"{m} -> {t}" for m, ts in graph.items() for t in ts
           if package(m) and package(t) and package(t) != package(m)
           and not (package(t) == SHARED_SOLVER and package(m) != SHARED_SOLVER)]
    assert not bad, "solver packages that use each other:\n" + "\n".join(sorted(bad))


def test_there_is_no_import_cycle(graph):
    index, low, stack, on, cycles = {}, {}, [], set(), []

    def visit(v):  # Tarjan's strongly connected components
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                cycles.append(" <-> ".join(sorted(comp)))

    for v in graph:
        if v not in index:
            visit(v)
    assert not cycles, "import cycles:\n" + "\n".join(cycles)


def test_the_checker_sees_function_level_imports(tmp_path):
    """The graph is not fooled by an import inside a function (how the old cycles hid)."""
    pkg = tmp_path / "codesign"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("def f():\n    from .b import g\n    return g\n")
    (pkg / "b.py").write_text("from . import a\n")
    mods = {"codesign": pkg / "__init__.py", "codesign.a": pkg / "a.py", "codesign.b": pkg / "b.py"}
    assert _imports("codesign.a", pkg / "a.py", mods) == {"codesign.b"}
    assert _imports("codesign.b", pkg / "b.py", mods) == {"codesign.a"}
