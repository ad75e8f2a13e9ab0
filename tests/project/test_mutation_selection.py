"""The mutmut test selection holds every test file that imports a mutated module (docs/mutation-testing.md).

``[tool.mutmut]`` of ``pyproject.toml`` names the mutated files (``only_mutate``) and the tests mutmut
runs on them (``pytest_add_cli_args_test_selection``).  A test file under ``tests/`` (searched
recursively) that imports a mutated module must be in the selection, or in ``NOT_SELECTED`` below
with its reason; otherwise the mutants it would kill are reported as survivors (or as having no
test), as happened to ``tests/stages/test_edmd_regularised.py``.

A file imports a mutated module ``stages.a.b`` when, anywhere in it (a function's body included), it has
``import stages.a.b``, ``from stages.a.b import ...``, ``from stages.a import b``, or imports from a
package a name that the package's ``__init__.py`` re-exports from ``stages.a.b`` (followed through
packages that re-export from packages), or ``import``s such a package.  Read from the source
(``ast``): nothing is imported.
"""

from __future__ import annotations

import ast
import fnmatch
import tomllib
from pathlib import Path

import pytest

from tests.helpers import ROOT

# Test files that import a mutated module but are left out of the selection on purpose: they test
# something else and use the mutated code only to build their inputs or oracles, through whole
# pipelines that would make every mutant they reach slow.
NOT_SELECTED = {
    "tests/analysis/test_analysis.py": "the analysis of logged runs; rollout only replays a model for an oracle",
    "tests/stages/test_baselines.py": "DDOILC/DDPILC; toeplitz(markov_blocks) only builds the true lifted matrix",
    "tests/stages/test_delays.py": "the delay coordinates and their runs (a CLI run and replay of 8 s)",
    "tests/analysis/test_large_norms.py": "the norms of the bound checks; solve_exact only makes the gains measured",
    "tests/stages/test_uncertainty.py": "the noise and update models, through whole runs (about 50 s)",
    "tests/outputs/test_view.py": "the rerun file of a CLI run; toeplitz only rebuilds the logged matrix",
}


def mutmut_config() -> dict:
    with open(ROOT / "pyproject.toml", "rb") as f:
        return tomllib.load(f)["tool"]["mutmut"]


def module_name(path: str) -> str:
    parts = list(Path(path).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def mutated_modules(config: dict, root: Path = ROOT) -> set[str]:
    """The dotted names of the files of ``only_mutate`` (mutmut matches them as ``fnmatch`` patterns)."""
    sources = {
        p.relative_to(root).as_posix()
        for source in config["source_paths"]
        for p in ((root / source).rglob("*.py") if (root / source).is_dir() else [root / source])
    }
    files = {s for s in sources for pattern in config["only_mutate"] if fnmatch.fnmatch(s, pattern)}
    return {module_name(f) for f in files}


def module_file(module: str, root: Path = ROOT) -> Path | None:
    base = root.joinpath(*module.split("."))
    for candidate in (base / "__init__.py", base.with_suffix(".py")):
        if candidate.is_file():
            return candidate
    return None


def is_package(module: str, root: Path = ROOT) -> bool:
    return (root.joinpath(*module.split(".")) / "__init__.py").is_file()


def reexports(package: str, mutated: set[str], root: Path = ROOT, seen: frozenset = frozenset()) -> dict[str, str]:
    """The names ``package`` re-exports from a mutated module, each with that module (through sub-packages)."""
    path = module_file(package, root)
    if path is None or not is_package(package, root) or package in seen:
        return {}
    found = {}
    for node in ast.walk(ast.parse(path.read_text("utf-8"))):
        if not isinstance(node, ast.ImportFrom) or node.module is None or node.level:
            continue
        for alias in node.names:
            hit = reaches(node.module, alias.name, mutated, root, seen | {package})
            if hit:
                found[alias.asname or alias.name] = hit
    return found


def reaches(module: str, name: str, mutated: set[str], root: Path = ROOT, seen: frozenset = frozenset()) -> str | None:
    """The mutated module that ``from module import name`` reaches, if any."""
    if module in mutated:
        return module
    if f"{module}.{name}" in mutated:
        return f"{module}.{name}"
    exported = reexports(module, mutated, root, seen)
    if name == "*":
        return next(iter(sorted(exported.values())), None)
    return exported.get(name)


def imported_mutated_modules(source: str, mutated: set[str], root: Path = ROOT) -> set[str]:
    """The mutated modules a test file's source imports (as the module docstring says)."""
    hits = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name in mutated:
                    hits.add(alias.name)
                hits.update(reexports(alias.name, mutated, root).values())
        elif isinstance(node, ast.ImportFrom) and node.module is not None and not node.level:
            for alias in node.names:
                hit = reaches(node.module, alias.name, mutated, root)
                if hit:
                    hits.add(hit)
    return hits


def files_importing(config: dict, root: Path = ROOT) -> dict[str, set[str]]:
    mutated = mutated_modules(config, root)
    found = {}
    for path in sorted((root / "tests").glob("**/test_*.py")):
        hits = imported_mutated_modules(path.read_text("utf-8"), mutated, root)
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
    importing = files_importing(config)
    missing = sorted(set(importing) - selected_files(config) - set(NOT_SELECTED))
    assert not missing, (
        "test files that import a mutated module but are not in [tool.mutmut] pytest_add_cli_args_test_selection "
        "(add them, or to NOT_SELECTED in tests/project/test_mutation_selection.py with the reason): "
        + ", ".join(f"{f} ({', '.join(sorted(importing[f]))})" for f in missing)
    )


def test_the_files_left_out_on_purpose_still_import_a_mutated_module_and_are_not_selected():
    config = mutmut_config()
    importing = files_importing(config)
    stale = sorted(set(NOT_SELECTED) - set(importing))
    assert not stale, f"NOT_SELECTED names files that import no mutated module (or do not exist): {stale}"
    both = sorted(set(NOT_SELECTED) & selected_files(config))
    assert not both, f"NOT_SELECTED names files that are in the selection: {both}"


# The detector itself, on a tree made for it: a package that re-exports from a mutated module
# and from a module that is not mutated, and a package that re-exports that package's names.
@pytest.fixture
def tree(tmp_path):
    (tmp_path / "pkg" / "sub").mkdir(parents=True)
    (tmp_path / "pkg" / "__init__.py").write_text("")
    (tmp_path / "pkg" / "sub" / "__init__.py").write_text(
        "from pkg.sub.core import solve, TABLE as TABLE\nfrom pkg.sub.other import helper\n"
    )
    (tmp_path / "pkg" / "sub" / "core.py").write_text("TABLE = {}\ndef solve(): pass\n")
    (tmp_path / "pkg" / "sub" / "other.py").write_text("def helper(): pass\n")
    (tmp_path / "pkg" / "top.py").write_text("")
    (tmp_path / "pkg" / "front").mkdir()
    (tmp_path / "pkg" / "front" / "__init__.py").write_text("from pkg.sub import solve as go\n")
    return tmp_path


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
        ("from pkg.front import go", {"pkg.sub.core"}),
        ("from pkg import top", {"pkg.top"}),
        ("def test():\n    from pkg.sub import solve as s\n", {"pkg.sub.core"}),
        ("from pkg.sub import helper", set()),
        ("from pkg.sub.other import helper", set()),
        ("import pkg", set()),
        ("from pkg.front import go as solve_not", {"pkg.sub.core"}),
        ("from . import core", set()),
        ("'from pkg.sub import solve'", set()),
    ],
)
def test_the_import_detector_on_a_made_tree(tree, source, hits):
    assert imported_mutated_modules(source, {"pkg.sub.core", "pkg.top"}, tree) == hits


def test_the_detector_finds_test_files_in_subfolders_and_only_mutate_patterns(tree):
    (tree / "pkg" / "sub" / "extra.py").write_text("")
    (tree / "tests" / "deep" / "er").mkdir(parents=True)
    (tree / "tests" / "deep" / "er" / "test_a.py").write_text("from pkg.sub import solve\n")
    (tree / "tests" / "test_b.py").write_text("from pkg.sub.extra import x\n")
    (tree / "tests" / "test_c.py").write_text("from pkg.sub import helper\n")
    (tree / "tests" / "helper_d.py").write_text("from pkg.sub import solve\n")
    config = {"source_paths": ["pkg/"], "only_mutate": ["pkg/sub/c*.py", "pkg/sub/extra.py"]}
    assert mutated_modules(config, tree) == {"pkg.sub.core", "pkg.sub.extra"}
    assert files_importing(config, tree) == {
        "tests/deep/er/test_a.py": {"pkg.sub.core"},
        "tests/test_b.py": {"pkg.sub.extra"},
    }
    config["pytest_add_cli_args_test_selection"] = ["tests/deep/", "tests/test_c.py::test_x"]
    assert selected_files(config, tree) == {"tests/deep/er/test_a.py", "tests/test_c.py"}
