"""The stage sequence and the data-window rule each have one home (``stages.laws.base``).

:func:`stages.laws.base.step` runs identify -> design -> update, :meth:`Design.window` keeps the
trials identify sees; the trial loop, the recording of a measured trial and the replay use them.
This test reads the source of ``pipeline/`` and ``stages/``: a design's ``memory`` is read only by
the window, and a design's ``identify`` is called only by ``step``, by the update rule's wrapper
(which hands it on) and by the replay of the identify stage alone (which compares it with the log).
"""

from __future__ import annotations

import ast
from pathlib import Path

from tests.helpers import ROOT

#: module -> why it may call a design's ``identify`` itself
IDENTIFY_CALLERS = {
    "stages/laws/base.py": "step, the stage sequence",
    "stages/update/__init__.py": "RuledDesign hands identify on to the design it wraps",
    "pipeline/audit/replay.py": "the replay of the identify stage alone, on the window of the logged trials",
}
#: module -> why it may read a design's ``memory``
MEMORY_READERS = {"stages/laws/base.py": "Design.window, the data-window rule"}


def sources() -> list[Path]:
    return [p for package in ("pipeline", "stages") for p in sorted((ROOT / package).rglob("*.py"))]


def uses(path: Path) -> tuple[list[int], list[int]]:
    """The lines of ``path`` that call ``<something>.identify(...)`` and that read ``<something>.memory``."""
    tree = ast.parse(path.read_text(), str(path))
    calls = [
        n.lineno
        for n in ast.walk(tree)
        if isinstance(n, ast.Call) and isinstance(n.func, ast.Attribute) and n.func.attr == "identify"
    ]
    reads = [
        n.lineno
        for n in ast.walk(tree)
        if isinstance(n, ast.Attribute) and n.attr == "memory" and isinstance(n.ctx, ast.Load)
    ]
    return calls, reads


def test_only_step_and_the_replay_of_one_stage_call_identify():
    found = {str(p.relative_to(ROOT)): uses(p)[0] for p in sources()}
    callers = {path for path, lines in found.items() if lines}
    assert callers == set(IDENTIFY_CALLERS), {path: found[path] for path in callers ^ set(IDENTIFY_CALLERS)}


def test_only_the_window_reads_a_designs_memory():
    found = {str(p.relative_to(ROOT)): uses(p)[1] for p in sources()}
    readers = {path for path, lines in found.items() if lines}
    assert readers == set(MEMORY_READERS), {path: found[path] for path in readers ^ set(MEMORY_READERS)}


def test_the_scan_sees_a_call_and_a_read(tmp_path):
    f = tmp_path / "m.py"
    f.write_text("def f(design, h):\n    k = design.memory\n    return design.identify(h[-k:], None)\n")
    assert uses(f) == ([3], [2])


def test_the_command_lines_stage_names_are_the_sequences():
    # the stage command's choices are spelt out so that building the parser imports no stage; read
    # stages.laws.base.STAGES from its source (importing it would put this file in the mutmut selection)
    from pipeline.cli.options import STAGE_NAMES

    tree = ast.parse((ROOT / "stages/laws/base.py").read_text())
    (stages,) = [
        ast.literal_eval(n.value)
        for n in tree.body
        if isinstance(n, ast.Assign) and [ast.unparse(t) for t in n.targets] == ["STAGES"]
    ]
    assert STAGE_NAMES == stages == ("identify", "design", "update")
