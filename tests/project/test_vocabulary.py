"""One validation vocabulary, read from the source of ``pipeline/``, ``stages/`` and ``examples/``:

- ``refuse_*`` (and ``_refuse_*``) raises the package's error naming what is wrong, and returns
  nothing or the value it checked (a shape);
- ``*_problem`` returns why something is wrong as one line, or None; ``*_problems`` a list of them;
- ``*_findings`` returns the audit's findings (``check`` and ``check_sweep``, the ``check``
  command's own functions, too); nothing else is named ``check_*``.
"""

from __future__ import annotations

import ast
from pathlib import Path

from tests.helpers import ROOT


def functions() -> list[tuple[str, ast.FunctionDef]]:
    out = []
    for package in ("pipeline", "stages", "examples"):
        for path in sorted((ROOT / package).rglob("*.py")):
            tree = ast.parse(path.read_text(), str(path))
            out += [
                (f"{path.relative_to(ROOT)}:{n.lineno}", n) for n in ast.walk(tree) if isinstance(n, ast.FunctionDef)
            ]
    return out


def violations(found: list[tuple[str, ast.FunctionDef]]) -> list[str]:
    bad = []
    for where, f in found:
        name = f.name.lstrip("_")
        returns = ast.unparse(f.returns) if f.returns else None
        if name.startswith("refuse_"):
            raises = any(isinstance(n, ast.Raise) for n in ast.walk(f))
            delegates = any(
                isinstance(n, ast.Call) and "refuse_" in ast.unparse(n.func) for n in ast.walk(f) if n is not f
            )
            if not (raises or delegates):
                bad.append(f"{where}: {f.name} neither raises nor calls a refuse_* function")
        elif name.endswith("_problem") and returns != "str | None":
            bad.append(f"{where}: {f.name} -> {returns}, not str | None")
        elif name.endswith("_problems") and returns != "list[str]":
            bad.append(f"{where}: {f.name} -> {returns}, not list[str]")
        elif name.endswith("_findings") and returns != "list[Finding]":
            bad.append(f"{where}: {f.name} -> {returns}, not list[Finding]")
        elif name.startswith("check_") and where.split(":")[0] != "pipeline/audit/check.py":
            bad.append(f"{where}: {f.name}: check_* is the audit's; refuse_* raises, *_problem returns why")
    return bad


def test_the_validation_functions_follow_the_vocabulary():
    assert violations(functions()) == []


def test_the_rules_catch_each_kind_of_misnamed_function(tmp_path: Path):
    source = (
        "def refuse_nothing(x) -> None:\n    return None\n"
        "def size_problem(x) -> bool:\n    return True\n"
        "def check_size(x) -> None:\n    raise ValueError\n"
        "def refuse_via(x) -> None:\n    refuse_nothing(x)\n"
        "def log_findings(x) -> list[str]:\n    return []\n"
    )
    found = [(f"m.py:{n.lineno}", n) for n in ast.walk(ast.parse(source)) if isinstance(n, ast.FunctionDef)]
    assert violations(found) == [
        "m.py:1: refuse_nothing neither raises nor calls a refuse_* function",
        "m.py:3: size_problem -> bool, not str | None",
        "m.py:5: check_size: check_* is the audit's; refuse_* raises, *_problem returns why",
        "m.py:9: log_findings -> list[str], not list[Finding]",
    ]
