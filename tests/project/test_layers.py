"""The imports of ``pipeline`` run one way, and ``stages`` never imports ``pipeline``.

Every import is counted, also those inside functions (the package imports
heavy libraries lazily, but a lazy import is a dependency all the same).  The
layers, from the bottom (``pipeline/store/__init__.py`` and its siblings say what
each holds):

- the base: ``pipeline`` itself, ``errors``, ``seeds``, ``config``, ``cores``;
- ``store``: the log, its schemas, the manifest, run and sweep directories;
- ``analysis``: tables, bound checks, sweep statistics, reports, from the store;
- ``measurement``: the readers of a machine's files (CSV, ROS 2 bags), beside ``analysis``;
- ``outputs`` (figures, timeline, viewer) and ``audit`` (replay, check), beside
  each other, neither importing the other;
- ``execution``: the trial loop, resume, post-run work, helpers, sweeps;
- ``cli`` on top: the package ``pipeline.cli`` (one module per command, and
  ``options``, what several share), ``__main__``, and ``campaign``, the Python
  API of a campaign.

A module may import its own layer or one below it, never one above, and the
module graph has no circle.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from tests.helpers import ROOT

#: layer -> rank; equal ranks of different layers may not import each other
RANKS = {"base": 0, "store": 1, "analysis": 2, "measurement": 2, "outputs": 3, "audit": 3, "execution": 4, "cli": 5}
BASE = {"pipeline", "pipeline.errors", "pipeline.seeds", "pipeline.config", "pipeline.resources"}


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def modules(package: str) -> dict[str, Path]:
    return {module_name(p): p for p in sorted((ROOT / package).rglob("*.py")) if "__pycache__" not in p.parts}


def imports(path: Path, known: set[str]) -> set[str]:
    """The modules of ``known`` that the file at ``path`` imports anywhere (also inside functions)."""
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            # ``from pipeline.analysis import bounds`` imports pipeline.analysis.bounds
            names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
        else:
            continue
        for name in names:
            while name and name not in known:
                name = name.rpartition(".")[0]
            if name:
                found.add(name)
    return found


def layer(module: str) -> str:
    if module in BASE:
        return "base"
    if module in ("pipeline.__main__", "pipeline.campaign"):
        return "cli"
    parts = module.split(".")
    if len(parts) >= 2 and parts[1] in RANKS:
        return parts[1]
    raise AssertionError(f"{module}: in no layer; add it to one (tests/project/test_layers.py)")


def graph() -> dict[str, set[str]]:
    mods = {**modules("pipeline"), **modules("stages")}
    known = set(mods)
    return {m: imports(p, known) - {m} for m, p in mods.items()}


def upward_imports(g: dict[str, set[str]]) -> list[str]:
    bad = []
    for m, deps in g.items():
        for d in deps:
            if m.startswith("stages"):
                if d.startswith("pipeline"):
                    bad.append(f"{m} imports {d}: the stages never import the pipeline")
                continue
            if d.startswith("stages") or d == "pipeline":
                continue
            a, b = layer(m), layer(d)
            if RANKS[b] > RANKS[a] or (RANKS[b] == RANKS[a] and a != b):
                bad.append(f"{m} ({a}) imports {d} ({b})")
    return sorted(bad)


def circles(g: dict[str, set[str]]) -> list[list[str]]:
    """Every strongly connected component of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(g.get(v, ())):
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
                out.append(sorted(comp))

    for v in sorted(g):
        if v not in index:
            visit(v)
    return out


def test_every_pipeline_module_is_in_a_layer():
    for m in modules("pipeline"):
        layer(m)


def test_the_command_line_package_is_the_top_layer():
    commands = [m for m in modules("pipeline") if m == "pipeline.cli" or m.startswith("pipeline.cli.")]
    assert {"pipeline.cli", "pipeline.cli.options", "pipeline.cli.run"} <= set(commands)
    assert {m: layer(m) for m in commands} == dict.fromkeys(commands, "cli")


def test_no_import_runs_up_a_layer_or_across_siblings():
    assert upward_imports(graph()) == []


def test_the_module_graph_has_no_circle():
    assert circles(graph()) == []


@pytest.mark.parametrize(
    "edge, message",
    [
        (
            ("pipeline.store.log", "pipeline.analysis.tables"),
            "pipeline.store.log (store) imports pipeline.analysis.tables (analysis)",
        ),
        (
            ("pipeline.outputs.figures", "pipeline.audit.check"),
            "pipeline.outputs.figures (outputs) imports pipeline.audit.check (audit)",
        ),
        (
            ("pipeline.analysis.tables", "pipeline.execution.trials"),
            "pipeline.analysis.tables (analysis) imports pipeline.execution.trials (execution)",
        ),
        (
            ("pipeline.execution.recording", "pipeline.cli.options"),
            "pipeline.execution.recording (execution) imports pipeline.cli.options (cli)",
        ),
        (
            ("pipeline.measurement.csv", "pipeline.analysis.tables"),
            "pipeline.measurement.csv (measurement) imports pipeline.analysis.tables (analysis)",
        ),
        (
            ("pipeline.store.log", "pipeline.measurement.ros2"),
            "pipeline.store.log (store) imports pipeline.measurement.ros2 (measurement)",
        ),
        (
            ("stages.laws.poilc", "pipeline.config"),
            "stages.laws.poilc imports pipeline.config: the stages never import the pipeline",
        ),
    ],
)
def test_the_checks_catch_an_upward_import(edge, message):
    g = graph()
    g[edge[0]] = g[edge[0]] | {edge[1]}
    assert message in upward_imports(g)


def test_the_checks_catch_a_circle():
    g = graph()
    g["pipeline.store.schema"] = g["pipeline.store.schema"] | {"pipeline.store.log"}  # log imports schema
    assert ["pipeline.store.log", "pipeline.store.schema"] in circles(g)


def test_imports_inside_functions_count(tmp_path):
    f = tmp_path / "m.py"
    f.write_text("def f():\n    from pipeline.analysis import bounds as bc\n    import pipeline.store.log\n")
    assert imports(f, set(modules("pipeline"))) == {
        "pipeline.analysis",
        "pipeline.analysis.bounds",
        "pipeline.store.log",
    }
