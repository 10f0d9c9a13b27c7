"""The package's architecture, read from its imports with ``ast``.

The layer order is declared once, here. A module may import from its own
layer or from a lower one, never from a higher one, and the imports between
modules form no circle. No module of ``stap_drake/`` passes ``MAX_LINES``.

The checks read the source, not the imported modules, so they also see an
import inside a function (a "lazy" import is still a dependency).
"""

import ast
import itertools
import os
import subprocess
import sys
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "stap_drake"

#: Lowest first. A module belongs to the layer of the longest prefix listed here;
#: a seam's ``config`` module sits below the scenario that composes it, the seam's
#: systems above it.
LAYERS = (
    # what every layer may use: the ports' layout, the error type, progress bars
    # (the root package itself only; its other modules each name their layer)
    ("stap_drake", "stap_drake.ports", "stap_drake.errors", "stap_drake.progress"),
    # the compiled maths (one source) and the arm's kinematics
    ("stap_drake.numerics",),
    ("stap_drake.task", "stap_drake.kinematics", "stap_drake.models"),
    # each seam's configuration, validated where it is defined
    (
        "stap_drake.planner.config",
        "stap_drake.avoidance.config",
        "stap_drake.hardware.config",
        "stap_drake.perception.config",
        "stap_drake.sources.config",
    ),
    # composes the seams' configurations; imports nothing above them
    ("stap_drake.scenario",),
    # the seams' systems, and the scene they share (the arm and the obstacles as
    # Drake bodies: the avoidance's clearance queries and the Meshcat scene use it)
    (
        "stap_drake.scene",
        "stap_drake.planner",
        "stap_drake.avoidance",
        "stap_drake.sources",
        "stap_drake.perception",
        "stap_drake.hardware",
        "stap_drake.baselines",
    ),
    # one run: the diagram, its drawing, its summary and figures
    (
        "stap_drake.visualization",
        "stap_drake.diagram",
        "stap_drake.metrics",
        "stap_drake.plots",
        "stap_drake.simulate",
    ),
    # campaigns and studies built on runs
    ("stap_drake.experiments",),
    # the command line
    ("stap_drake.cli",),
)

#: Past about 400 lines a module is split; 450 leaves room for a docstring's growth.
MAX_LINES = 450


def _modules() -> dict[str, Path]:
    mods = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
        if parts[-1] == "__init__":
            parts = parts[:-1]
        mods[".".join(parts)] = path
    return mods


def _imports(name: str, path: Path, mods: dict[str, Path]) -> set[str]:
    """The package's modules that ``name`` imports (a ``from X import Y`` of a
    submodule ``X.Y`` counts as an import of ``X.Y`` alone)."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names if a.name in mods)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            subs = {f"{target}.{a.name}" for a in node.names} & mods.keys()
            names_only = [a for a in node.names if f"{target}.{a.name}" not in mods]
            found |= subs
            if names_only and target in mods:
                found.add(target)
    found.discard(name)
    return found


def _layer(name: str) -> int:
    best, layer = -1, None
    for i, prefixes in enumerate(LAYERS):
        for prefix in prefixes:
            inside = name == prefix or (prefix != "stap_drake" and name.startswith(prefix + "."))
            if inside and len(prefix) > best:
                best, layer = len(prefix), i
    if layer is None:
        raise AssertionError(f"{name} is in no layer of LAYERS")
    return layer


MODULES = _modules()
GRAPH = {name: _imports(name, path, MODULES) for name, path in MODULES.items()}


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on_stack, out = {}, {}, [], set(), []
    counter = itertools.count()

    def visit(v):
        index[v] = low[v] = next(counter)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_every_module_has_a_layer():
    for name in MODULES:
        _layer(name)


def test_no_import_circles():
    assert _cycles(GRAPH) == []


def test_no_import_runs_up_the_layers():
    upward = sorted(
        f"{a} (layer {_layer(a)}) imports {b} (layer {_layer(b)})"
        for a, deps in GRAPH.items()
        for b in deps
        if _layer(b) > _layer(a)
    )
    assert upward == []


def test_no_module_is_too_long():
    long = {
        name: n
        for name, path in MODULES.items()
        if (n := len(path.read_text().splitlines())) > MAX_LINES
    }
    assert long == {}


# ------------------------------------------------- the checks themselves can fail
def test_cycle_finder_finds_a_circle():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []


def test_import_reader_sees_relative_lazy_and_submodule_imports(tmp_path):
    pkg = tmp_path / "stap_drake"
    (pkg / "planner").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "planner" / "__init__.py").write_text("from .config import X\n")
    (pkg / "planner" / "config.py").write_text("X = 1\n")
    (pkg / "cli.py").write_text("def f():\n    from stap_drake.planner import config\n")
    mods = {
        "stap_drake": pkg / "__init__.py",
        "stap_drake.planner": pkg / "planner" / "__init__.py",
        "stap_drake.planner.config": pkg / "planner" / "config.py",
        "stap_drake.cli": pkg / "cli.py",
    }
    assert _imports("stap_drake.planner", mods["stap_drake.planner"], mods) == {
        "stap_drake.planner.config"
    }
    assert _imports("stap_drake.cli", mods["stap_drake.cli"], mods) == {"stap_drake.planner.config"}


@pytest.mark.parametrize(
    "low, high",
    [("stap_drake.numerics.qp", "stap_drake.planner"), ("stap_drake.scenario", "stap_drake.cli")],
)
def test_layer_order_is_what_the_test_enforces(low, high):
    assert _layer(low) < _layer(high)


if __name__ == "__main__":  # a report of what the tests above would flag
    for name in MODULES:
        try:
            _layer(name)
        except AssertionError as e:
            print("no layer:", e)
    for comp in _cycles(GRAPH):
        print("circle:", " <-> ".join(comp))
    for a, deps in sorted(GRAPH.items()):
        for b in sorted(deps):
            try:
                if _layer(b) > _layer(a):
                    print(f"upward: {a} (layer {_layer(a)}) imports {b} (layer {_layer(b)})")
            except AssertionError:
                pass
    for name, path in MODULES.items():
        if (n := len(path.read_text().splitlines())) > MAX_LINES:
            print(f"too long: {name} {n} lines")


# ------------------------------------------------- what an import runs, not only what it names
def _known_layer(name: str) -> int:
    """The layer of ``name``; a module in no layer counts as the highest (its own test fails)."""
    try:
        return _layer(name)
    except AssertionError:
        return len(LAYERS)


#: The modules below the seams' systems: importing one of them must not run a module
#: of a higher layer. Python runs a package's ``__init__`` before any of its
#: submodules, so a seam package that imports its systems eagerly would pull them
#: under the scenario although no ``import`` line says so.
BELOW_THE_SYSTEMS = sorted(m for m in MODULES if _known_layer(m) in (3, 4) and m.count(".") <= 2)


def _loaded(module: str, path: Path) -> set[str]:
    """The package's modules that importing ``module`` runs, read in a fresh interpreter."""
    code = (
        f"import sys, {module}\n"
        "print('\\n'.join(m for m in sys.modules if m.split('.')[0] == 'stap_drake'))"
    )
    env = {**os.environ, "PYTHONPATH": str(path)}
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=path, check=True
    )
    return set(out.stdout.split())


def _runs_above(module: str, path: Path = PACKAGE.parent) -> list[str]:
    """What importing ``module`` runs from a higher layer (the packages above the
    modules it runs aside: Python must run their ``__init__``)."""
    loaded = _loaded(module, path)
    packages = {".".join(m.split(".")[:i]) for m in loaded for i in range(1, m.count(".") + 1)}
    return sorted(m for m in loaded - packages if m in MODULES and _known_layer(m) > _layer(module))


@pytest.mark.parametrize("module", BELOW_THE_SYSTEMS)
def test_importing_a_config_runs_no_system(module):
    assert _runs_above(module) == []


def test_import_runner_sees_an_eager_package_init(tmp_path):
    pkg = tmp_path / "stap_drake"
    (pkg / "planner").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "planner" / "__init__.py").write_text("from stap_drake.planner import system\n")
    (pkg / "planner" / "config.py").write_text("X = 1\n")
    (pkg / "planner" / "system.py").write_text("Y = 2\n")
    assert _runs_above("stap_drake.planner.config", tmp_path) == ["stap_drake.planner.system"]
    (pkg / "planner" / "__init__.py").write_text("")
    assert _runs_above("stap_drake.planner.config", tmp_path) == []
