"""The mutmut test selection holds every test file that imports a mutated module (docs/mutation-testing.md).

``[tool.mutmut]`` of ``pyproject.toml`` names the mutated files (``only_mutate``) and the tests mutmut
runs on them (``pytest_add_cli_args_test_selection``).  Every test file under ``tests/`` (searched
recursively, ``tests/**/test_*.py``) that imports a mutated module must be in the selection, with no
exception: otherwise the mutants it would kill are reported as survivors (or as having no test), as
happened to ``tests/stages/test_edmd_regularised.py``.  Mutmut runs, for each mutant, only the tests
of the selection that call the mutated function, fastest first, so a file that imports a mutated
module without calling it costs one run of its tests, not one per mutant.

A file imports a module when it executes it the way Python does: ``import a.b.c`` and
``from a.b.c import x`` execute ``a``, ``a.b`` and ``a.b.c``; ``from a.b import c`` also executes the
submodule ``a.b.c``.  A file imports a mutated module when one of the modules it executes is mutated
or, recursively, imports one; the recursion follows the modules of ``source_paths`` (``stages/``),
their package ``__init__.py`` files included, and nothing else (``pipeline`` is not followed).  Every
import statement counts, also one inside a function, except those under ``if TYPE_CHECKING:``,
which never run.  Read from the source (``ast``): nothing is imported.
"""

from __future__ import annotations

import ast
import fnmatch
import tomllib
from functools import cache
from pathlib import Path

import pytest

from tests.helpers import ROOT


def mutmut_config() -> dict:
    with open(ROOT / "pyproject.toml", "rb") as f:
        return tomllib.load(f)["tool"]["mutmut"]


def module_name(path: str) -> str:
    parts = list(Path(path).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def source_files(config: dict, root: Path) -> set[str]:
    return {
        p.relative_to(root).as_posix()
        for source in config["source_paths"]
        for p in ((root / source).rglob("*.py") if (root / source).is_dir() else [root / source])
        if "__pycache__" not in p.parts
    }


def mutated_modules(config: dict, root: Path = ROOT) -> set[str]:
    """The dotted names of the files of ``only_mutate`` (mutmut matches them as ``fnmatch`` patterns)."""
    files = {s for s in source_files(config, root) for pattern in config["only_mutate"] if fnmatch.fnmatch(s, pattern)}
    return {module_name(f) for f in files}


def is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def import_nodes(tree: ast.AST) -> list[ast.Import | ast.ImportFrom]:
    """Every import statement of ``tree``, in functions too, but not in the body of ``if TYPE_CHECKING:``."""
    found: list[ast.Import | ast.ImportFrom] = []
    stack: list[ast.AST] = [tree]
    while stack:
        node = stack.pop()
        if isinstance(node, ast.Import | ast.ImportFrom):
            found.append(node)
        elif isinstance(node, ast.If) and is_type_checking(node.test):
            stack.extend(node.orelse)
            continue
        stack.extend(ast.iter_child_nodes(node))
    return found


def with_parents(module: str) -> list[str]:
    parts = module.split(".")
    return [".".join(parts[: i + 1]) for i in range(len(parts))]


def executed(node: ast.Import | ast.ImportFrom, package: str | None) -> set[str]:
    """The dotted names an import statement makes Python execute (modules or not; ``package`` resolves
    a relative import, ``None`` where the importing file is not in a package that is followed)."""
    if isinstance(node, ast.Import):
        return {name for alias in node.names for name in with_parents(alias.name)}
    if node.level:
        if package is None:
            return set()
        base = package.split(".")[: len(package.split(".")) - node.level + 1]
        module = ".".join(base + ([node.module] if node.module else []))
    else:
        assert node.module is not None
        module = node.module
    return set(with_parents(module)) | {f"{module}.{alias.name}" for alias in node.names if alias.name != "*"}


class Modules:
    """The modules of ``source_paths`` under ``root``, the ones each executes, and the mutated ones each reaches."""

    def __init__(self, config: dict, root: Path = ROOT):
        self.files = {module_name(f): root / f for f in source_files(config, root)}
        self.mutated = mutated_modules(config, root)
        self._executes: dict[str, set[str]] = {}
        self._reached: dict[str, set[str]] = {}

    def package_of(self, module: str) -> str:
        return module if self.files[module].name == "__init__.py" else module.rpartition(".")[0]

    def imports(self, source: str, package: str | None = None) -> set[str]:
        """The modules of ``source_paths`` a source executes directly."""
        names = set().union(*(executed(node, package) for node in import_nodes(ast.parse(source))))
        return names & set(self.files)

    def reached(self, source: str, package: str | None = None) -> set[str]:
        """The mutated modules a source executes, directly or through the modules it executes."""
        return set().union(*(self.reach(m) for m in self.imports(source, package)))

    def reach(self, module: str) -> set[str]:
        """The mutated modules among ``module`` and those it executes, recursively (cycles allowed)."""
        if module not in self._reached:
            seen, todo = {module}, [module]
            while todo:
                current = todo.pop()
                for other in self.executes(current) - seen:
                    seen.add(other)
                    todo.append(other)
            self._reached[module] = seen & self.mutated
        return self._reached[module]

    def executes(self, module: str) -> set[str]:
        """The modules of ``source_paths`` that the module ``module`` executes directly."""
        if module not in self._executes:
            source = self.files[module].read_text("utf-8")
            self._executes[module] = self.imports(source, self.package_of(module)) - {module}
        return self._executes[module]


def files_importing(config: dict, root: Path = ROOT) -> dict[str, set[str]]:
    """Each test file (``tests/**/test_*.py``) that imports a mutated module, with the mutated modules."""
    modules = Modules(config, root)
    found = {}
    for path in sorted((root / "tests").glob("**/test_*.py")):
        hits = modules.reached(path.read_text("utf-8"))
        if hits:
            found[path.relative_to(root).as_posix()] = hits
    return found


def selected_files(config: dict, root: Path = ROOT) -> set[str]:
    """The test files the selection runs: a file, a node id's file, or every test file under a folder."""
    files = set()
    for entry in config["pytest_add_cli_args_test_selection"]:
        path = root / entry.split("::")[0]
        if path.is_dir():
            files.update(p.relative_to(root).as_posix() for p in path.glob("**/test_*.py"))
        else:
            files.add(path.relative_to(root).as_posix())
    return files


@cache
def real_files_importing() -> dict[str, set[str]]:
    """:func:`files_importing` of the repository (read once for the tests below)."""
    return files_importing(mutmut_config())


def test_the_selection_names_existing_paths():
    missing = [
        e for e in mutmut_config()["pytest_add_cli_args_test_selection"] if not (ROOT / e.split("::")[0]).exists()
    ]
    assert not missing, f"pytest_add_cli_args_test_selection names paths that do not exist: {missing}"


def test_only_mutate_names_existing_files():
    config = mutmut_config()
    mutated = mutated_modules(config)
    assert len(mutated) >= len(config["only_mutate"]), (config["only_mutate"], mutated)
    assert {"stages.identify.edmd", "stages.design.riccati", "stages.design.lifted", "stages._checks"} <= mutated


def test_every_test_file_importing_a_mutated_module_is_in_the_mutmut_selection():
    config = mutmut_config()
    importing = real_files_importing()
    missing = sorted(set(importing) - selected_files(config))
    assert not missing, (
        "test files that import a mutated module but are not in [tool.mutmut] pytest_add_cli_args_test_selection "
        "of pyproject.toml (add them): " + ", ".join(f"{f} ({', '.join(sorted(importing[f]))})" for f in missing)
    )


def test_the_selection_holds_only_test_files_that_import_a_mutated_module():
    """A file that imports none cannot kill a mutant; it would only slow mutmut's first runs."""
    config = mutmut_config()
    extra = sorted(selected_files(config) - set(real_files_importing()))
    assert not extra, f"the mutmut selection runs test files that import no mutated module: {extra}"


def test_the_imports_of_the_real_tree_are_followed_through_stages():
    """Spot checks on the real modules: the laws reach the mutated numerics through their package."""
    modules = Modules(mutmut_config())
    assert modules.reached("from stages.laws.base import Dims") == {
        "stages.design.riccati",
        "stages.design.lifted",
        "stages.identify.edmd",
        "stages._checks",
    }
    assert modules.reached("from stages.errors import ShapeError") == set()
    assert modules.reached("from stages.update import update_rule") == set()  # laws.base only for the type checker
    assert modules.reached("from pipeline.config import load_config") == set()  # pipeline is not followed


# The detector itself, on a tree made for it.
@pytest.fixture
def tree(tmp_path):
    files = {
        "pkg/__init__.py": "",
        "pkg/top.py": "",  # mutated
        "pkg/sub/__init__.py": "from pkg.sub.core import solve, TABLE as TABLE\nfrom pkg.sub.other import helper\n",
        "pkg/sub/core.py": "TABLE = {}\ndef solve(): pass\n",  # mutated
        "pkg/sub/other.py": "def helper(): pass\n",
        "pkg/plain/__init__.py": "",
        "pkg/plain/leaf.py": "import numpy\nfrom pipeline import thing\n",
        "pkg/plain/chain.py": "from pkg.plain.link import go\n",
        "pkg/plain/link.py": "def go():\n    from pkg import top\n",
        "pkg/plain/relative.py": "from . import leaf\nfrom .. import top\n",
        "pkg/plain/typed.py": (
            "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from pkg import top\nelse:\n    import pkg.plain.leaf\n"
        ),
        "pkg/plain/typed2.py": "import typing\nif typing.TYPE_CHECKING:\n    import pkg.top\n",
        "pkg/plain/cycle_a.py": "import pkg.plain.cycle_b\n",
        "pkg/plain/cycle_b.py": "import pkg.plain.cycle_a\nfrom pkg.plain import chain\n",
        "pkg/front/__init__.py": "from pkg.sub import solve as go\n",
        "pipeline/__init__.py": "import pkg.top\n",  # not in source_paths: never followed
    }
    for name, text in files.items():
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text(text)
    return tmp_path


CONFIG = {"source_paths": ["pkg/"], "only_mutate": ["pkg/sub/c*.py", "pkg/top.py"]}


@pytest.mark.parametrize(
    ("source", "hits"),
    [
        ("import pkg.sub.core", {"pkg.sub.core"}),
        ("import pkg.sub.core as c", {"pkg.sub.core"}),
        ("from pkg.sub.core import solve", {"pkg.sub.core"}),
        ("from pkg.sub.core import *", {"pkg.sub.core"}),
        ("from pkg.sub import core", {"pkg.sub.core"}),
        ("from pkg.sub import solve", {"pkg.sub.core"}),
        ("from pkg.sub import TABLE", {"pkg.sub.core"}),
        ("from pkg.sub import *", {"pkg.sub.core"}),
        ("import pkg.sub", {"pkg.sub.core"}),
        ("from pkg.sub import helper", {"pkg.sub.core"}),  # pkg/sub/__init__.py runs, and imports core
        ("from pkg.sub.other import helper", {"pkg.sub.core"}),  # the same
        ("from pkg.front import go", {"pkg.sub.core"}),
        ("from pkg.front import go as solve_not", {"pkg.sub.core"}),
        ("from pkg import top", {"pkg.top"}),
        ("import pkg.top, pkg.sub", {"pkg.top", "pkg.sub.core"}),
        ("def test():\n    from pkg.sub import solve as s\n", {"pkg.sub.core"}),
        ("from pkg.plain.chain import go", {"pkg.top"}),  # chain -> link -> (in a function) top
        ("from pkg.plain import chain", {"pkg.top"}),
        ("import pkg.plain.relative", {"pkg.top"}),  # `from .. import top` in pkg.plain
        ("import pkg.plain.cycle_a", {"pkg.top"}),  # through a cycle, to chain
        ("import pkg", set()),
        ("import pkg.plain", set()),
        ("from pkg.plain import leaf", set()),
        ("from pkg.plain.typed import x", set()),  # its import of top is for the type checker only
        ("import pkg.plain.typed2", set()),
        ("import pipeline", set()),  # pipeline imports top, but is not in source_paths
        ("import numpy", set()),
        ("from . import core", set()),  # a test's relative import: not a module of source_paths
        ("'from pkg.sub import solve'", set()),
        ("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    import pkg.top\n", set()),
    ],
)
def test_the_import_detector_on_a_made_tree(tree, source, hits):
    assert Modules(CONFIG, tree).reached(source) == hits


def test_the_detector_finds_test_files_in_subfolders_and_only_mutate_patterns(tree):
    (tree / "pkg" / "sub" / "extra.py").write_text("")
    (tree / "tests" / "deep" / "er").mkdir(parents=True)
    (tree / "tests" / "deep" / "er" / "test_a.py").write_text("from pkg.sub import solve\n")
    (tree / "tests" / "test_b.py").write_text("from pkg.plain.chain import go\n")
    (tree / "tests" / "test_c.py").write_text("from pkg.plain import leaf\n")
    (tree / "tests" / "helper_d.py").write_text("from pkg.sub import solve\n")
    config = {"source_paths": ["pkg/"], "only_mutate": ["pkg/sub/c*.py", "pkg/sub/extra.py", "pkg/top.py"]}
    assert mutated_modules(config, tree) == {"pkg.sub.core", "pkg.sub.extra", "pkg.top"}
    assert files_importing(config, tree) == {
        "tests/deep/er/test_a.py": {"pkg.sub.core"},
        "tests/test_b.py": {"pkg.top"},
    }
    config["pytest_add_cli_args_test_selection"] = ["tests/deep/", "tests/test_c.py::test_x"]
    assert selected_files(config, tree) == {"tests/deep/er/test_a.py", "tests/test_c.py"}
