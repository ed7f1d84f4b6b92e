"""The house rule: data flows down. design/ imports nothing from codegen/ or
harness/, codegen/ nothing from harness/ (checked on the source, by ast)."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
FORBIDDEN = {"design": {"codegen", "harness"}, "codegen": {"harness"}}


def _top(module: str) -> str:
    """The package a module belongs to: wmrslip.design.model -> design."""
    parts = module.split(".")
    return parts[1] if parts[0] == "wmrslip" and len(parts) > 1 else parts[0]


def _imports(path: Path) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names |= {_top(a.name) for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(_top(node.module))
    return names


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_package_imports_only_downstream(package):
    files = sorted((ROOT / package).glob("*.py"))
    assert files
    for f in files:
        bad = _imports(f) & FORBIDDEN[package]
        assert not bad, f"{f.relative_to(ROOT)} imports {sorted(bad)}"


def test_design_uses_sympy_not_numeric_libraries():
    for f in sorted((ROOT / "design").glob("*.py")):
        assert not _imports(f) & {"numpy", "casadi", "jinja2"}, f.name
