"""The house rules on imports (checked on the source, by ast): data flows
down the layers, no import circle between modules, and no function-local
import of the package's own modules (the way circles used to be dodged)."""

import ast
from pathlib import Path

import pytest

from wmrslip import paths

SRC = paths.PACKAGE
# Bottom to top. A module may import modules of its own layer or below.
LAYERS = ("paths", "figures", "design", "program", "config", "verification", "codegen", "checks",
          "harness", "api", "cli", "docs_reference")
DATA = ("scenarios", "schemas")


def _module(path: Path) -> str:
    rel = path.relative_to(SRC.parent).with_suffix("")
    parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
    return ".".join(parts)


MODULES = {_module(p): p for p in sorted(SRC.rglob("*.py"))}


def _layer(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if parts[0] == "wmrslip" and len(parts) > 1 else None


def _imports(path: Path, local_only: bool = False) -> set[str]:
    """The wmrslip modules `path` imports (each `from X import Y` counted as
    X.Y when that is a module, else X); `local_only`: inside functions only."""
    tree = ast.parse(path.read_text())
    nodes = []
    if local_only:
        for fn in ast.walk(tree):
            if isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
                nodes += [n for n in ast.walk(fn) if isinstance(n, (ast.Import, ast.ImportFrom))]
    else:
        nodes = [n for n in ast.walk(tree) if isinstance(n, (ast.Import, ast.ImportFrom))]
    out = set()
    for node in nodes:
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name.startswith("wmrslip")}
        elif node.level == 0 and node.module and node.module.startswith("wmrslip"):
            for a in node.names:
                sub = f"{node.module}.{a.name}"
                out.add(sub if sub in MODULES else node.module)
        elif node.level:
            out.add("relative import")
    return out - {"wmrslip"}


GRAPH = {m: _imports(p) for m, p in MODULES.items()}


def test_every_module_sits_in_a_layer():
    for m in MODULES:
        assert m == "wmrslip" or _layer(m) in LAYERS + DATA, m


@pytest.mark.parametrize("module", sorted(GRAPH))
def test_imports_only_its_own_layer_or_below(module):
    if module == "wmrslip":
        return
    rank = LAYERS.index(_layer(module)) if _layer(module) in LAYERS else -1
    for target in GRAPH[module]:
        assert target != "relative import", f"{module}: relative import (use the full name)"
        assert LAYERS.index(_layer(target)) <= rank, f"{module} imports {target} (upward)"


def test_no_import_circle():
    """Tarjan's strongly connected components of the module graph: each is
    a single module."""
    index, low, stack, on, circles = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in GRAPH.get(v, ()):
            if w not in GRAPH:
                continue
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
                circles.append(sorted(comp))

    for v in sorted(GRAPH):
        if v not in index:
            visit(v)
    assert circles == []


def test_the_circle_detector_finds_one():
    """The detector itself: a two-module loop added to the graph is found."""
    saved = dict(GRAPH)
    try:
        GRAPH["wmrslip.harness.sim"] = GRAPH["wmrslip.harness.sim"] | {"wmrslip.harness.cli_x"}
        GRAPH["wmrslip.harness.cli_x"] = {"wmrslip.harness.sim"}
        with pytest.raises(AssertionError):
            test_no_import_circle()
    finally:
        GRAPH.clear()
        GRAPH.update(saved)


@pytest.mark.parametrize("module", sorted(MODULES))
def test_no_function_local_import_of_the_package(module):
    if module == "wmrslip":  # PEP 562 lazy names (importlib, not an import statement)
        return
    assert _imports(MODULES[module], local_only=True) == set(), module


def test_no_command_imports_another_command():
    for m, deps in GRAPH.items():
        if _layer(m) == "cli" and m not in ("wmrslip.cli.__main__",):
            others = {d for d in deps if _layer(d) == "cli"} - {"wmrslip.cli.options"}
            if m != "wmrslip.cli.__main__":
                assert others == set(), f"{m} imports {sorted(others)}"


def test_design_uses_sympy_not_numeric_libraries():
    for p in sorted((SRC / "design").glob("*.py")):
        tree = ast.parse(p.read_text())
        names = {a.name.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.Import)
                 for a in n.names}
        names |= {n.module.split(".")[0] for n in ast.walk(tree)
                  if isinstance(n, ast.ImportFrom) and n.module}
        assert not names & {"numpy", "casadi", "jinja2"}, p.name
