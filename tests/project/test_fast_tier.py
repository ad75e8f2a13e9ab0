"""The fast tier (``python -m pytest -m "not slow"``) reaches every module of ``stages/`` and
``pipeline/``: each module is imported by a test file that has at least one test not marked slow,
or by a module such a file imports (at the top of the module, so that importing it runs it).

Which tests are slow is read from the test files themselves (``@pytest.mark.slow`` on a test, or a
module's ``pytestmark``), as pytest reads it.  docs/performance.md records the line coverage of the
fast tier, measured with coverage.py, that this static check stands in for between measurements.
"""

from __future__ import annotations

import ast
from pathlib import Path

from tests.helpers import ROOT

PACKAGES = ("stages", "pipeline")


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _package(path: Path) -> str:
    """The package a relative import in the file ``path`` starts from."""
    return _module_name(path) if path.name == "__init__.py" else _module_name(path).rpartition(".")[0]


def _imports(tree: ast.Module, package: str, top_only: bool) -> set[str]:
    """The modules a module of ``package`` whose source is ``tree`` imports: ``import a.b``, and
    for ``from a import b`` both ``a`` and ``a.b`` (the caller keeps those that are modules), relative
    imports resolved; only those at the top level of the module (not in a function) when ``top_only``."""
    nodes = tree.body if top_only else list(ast.walk(tree))
    found: set[str] = set()
    for node in nodes:
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                start = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*start, *([base] if base else [])])
            found.add(base)
            found.update(f"{base}.{alias.name}" for alias in node.names)
    return found


def _is_slow(decorators: list[ast.expr]) -> bool:
    return any(ast.unparse(d).endswith("mark.slow") for d in decorators)


def _fast_tests(tree: ast.Module) -> int:
    """The number of test functions of a test module that the fast tier runs."""
    marked = any(
        isinstance(node, ast.Assign)
        and any(isinstance(t, ast.Name) and t.id == "pytestmark" for t in node.targets)
        and "mark.slow" in ast.unparse(node.value)
        for node in tree.body
    )
    if marked:
        return 0
    tests = [n for n in tree.body if isinstance(n, ast.FunctionDef) and n.name.startswith("test")]
    for cls in (n for n in tree.body if isinstance(n, ast.ClassDef) and n.name.startswith("Test")):
        if not _is_slow(cls.decorator_list):
            tests += [n for n in cls.body if isinstance(n, ast.FunctionDef) and n.name.startswith("test")]
    return sum(not _is_slow(t.decorator_list) for t in tests)


def test_every_module_is_reached_by_a_fast_test():
    modules = {
        _module_name(p): p
        for package in PACKAGES
        for p in sorted((ROOT / package).rglob("*.py"))
        if p.name != "__main__.py"
    }
    graph = {
        m: _imports(ast.parse(p.read_text()), _package(p), top_only=True) & modules.keys() for m, p in modules.items()
    }
    reached: set[str] = set()
    for path in sorted((ROOT / "tests").rglob("test_*.py")):
        tree = ast.parse(path.read_text())
        if _fast_tests(tree):
            reached |= _imports(tree, _package(path), top_only=False) & modules.keys()
    todo = list(reached)
    while todo:
        for m in graph[todo.pop()] - reached:
            reached.add(m)
            todo.append(m)
    # a package is reached with its modules
    reached |= {m.rsplit(".", 1)[0] for m in reached if "." in m} & modules.keys()
    assert sorted(modules.keys() - reached) == []


def test_the_reader_of_marks_sees_what_pytest_sees():
    tree = ast.parse(
        "import pytest\n"
        "@pytest.mark.slow\ndef test_a(): pass\n"
        "@pytest.mark.parametrize('x', [1])\ndef test_b(x): pass\n"
        "def helper(): pass\n"
        "@pytest.mark.slow\nclass TestC:\n    def test_d(self): pass\n"
        "class TestE:\n    def test_f(self): pass\n    @pytest.mark.slow\n    def test_g(self): pass\n"
    )
    assert _fast_tests(tree) == 2  # test_b and TestE.test_f
    assert _fast_tests(ast.parse("import pytest\npytestmark = pytest.mark.slow\ndef test_a(): pass\n")) == 0
    tree = ast.parse("from . import b\nfrom .c import d\nimport e.f\ndef g():\n    import h\n")
    assert _imports(tree, "pkg.sub", top_only=True) == {"pkg.sub", "pkg.sub.b", "pkg.sub.c", "pkg.sub.c.d", "e.f"}
    assert "h" in _imports(tree, "pkg.sub", top_only=False)
    assert _imports(ast.parse("from ..x import y\n"), "pkg.sub", top_only=True) == {"pkg.x", "pkg.x.y"}
