"""One exception tree: every error class of the package derives from ``stages.errors.PoilcError``,
is defined in ``stages/errors.py`` or ``pipeline/errors.py``, and is drawn in the docstring of
``pipeline/errors.py`` under its parent; each pickles and keeps its exit code."""

from __future__ import annotations

import ast
import inspect
import pickle
import re
from pathlib import Path

import pytest

import pipeline.errors as pipeline_errors
import stages.errors as stage_errors
from stages.errors import PoilcError
from tests.helpers import ROOT

HOMES = {"stages/errors.py", "pipeline/errors.py"}


def error_classes() -> dict[str, type[BaseException]]:
    classes = {}
    for module in (stage_errors, pipeline_errors):
        for name, obj in vars(module).items():
            if inspect.isclass(obj) and issubclass(obj, BaseException) and obj.__module__ == module.__name__:
                classes[name] = obj
    return classes


#: ``path: Class`` -> why it is an exception class outside the two homes
NOT_ERRORS = {
    "pipeline/execution/helper_processes.py: RemoteTraceback": "never raised: the __cause__ that carries a helper's traceback",
}


def exception_classes(source: str, where: str) -> list[str]:
    """``where: Class`` for each public class in ``source`` whose base is named as an exception."""
    found = []
    for node in ast.walk(ast.parse(source, where)):
        if isinstance(node, ast.ClassDef) and not node.name.startswith("_"):
            bases = [ast.unparse(b) for b in node.bases]
            if any(re.search(r"(Error|Exception|Warning|Died|Complete|File)\b", b) for b in bases):
                found.append(f"{where}: {node.name}")
    return found


def public_exception_classes_elsewhere() -> list[str]:
    found = []
    for package in ("pipeline", "stages"):
        for path in sorted((ROOT / package).rglob("*.py")):
            rel = str(path.relative_to(ROOT))
            if rel not in HOMES:
                found += exception_classes(path.read_text(), rel)
    return [f for f in found if f not in NOT_ERRORS]


def test_every_error_of_the_package_has_the_one_root():
    classes = error_classes()
    assert {"PoilcError", "StageError", "PipelineError", "UserError", "RunFileError"} <= set(classes)
    for name, cls in classes.items():
        if issubclass(cls, Warning):
            continue
        assert issubclass(cls, PoilcError), name
    assert pipeline_errors.PoilcError is PoilcError


def test_no_public_exception_class_is_defined_outside_the_two_error_modules():
    assert public_exception_classes_elsewhere() == []


def test_the_tree_in_the_docstring_is_the_class_tree():
    doc = pipeline_errors.__doc__ or ""
    drawn: dict[str, str] = {}
    stack: list[tuple[int, str]] = []
    for line in doc.splitlines():
        m = re.match(r"^    ([ |+-]*?)(\w+)(?: \(\w+\))?\s{2,}\S", line)
        if not m or not m.group(2)[0].isupper():
            continue
        depth, name = len(m.group(1)), m.group(2)
        while stack and stack[-1][0] >= depth:
            stack.pop()
        drawn[name] = stack[-1][1] if stack else ""
        stack.append((depth, name))
    classes = error_classes()
    assert set(drawn) == set(classes), set(drawn) ^ set(classes)
    for name, parent in drawn.items():
        if parent:
            assert classes[name].__bases__[0] is classes[parent], (name, parent)


def test_the_exit_codes():
    assert PoilcError.exit_code == stage_errors.StageError.exit_code == pipeline_errors.PipelineError.exit_code == 1
    for name in (
        "UserError",
        "ConfigError",
        "LogError",
        "ManifestError",
        "TableError",
        "ViewError",
        "MeasurementError",
    ):
        assert getattr(pipeline_errors, name).exit_code == 2, name
    assert pipeline_errors.HelperDied.exit_code == 1


@pytest.mark.parametrize(
    "error",
    [
        stage_errors.ParameterError("poilc.Q", "a matrix of shape (2, 2)", "a matrix of shape (3, 3)"),
        stage_errors.PlantError(3, 7, "step", "raised ValueError", "Traceback ..."),
        stage_errors.AlignmentError("/plant/y: no messages"),
        pipeline_errors.ManifestError("manifest.json: not a manifest"),
        pipeline_errors.CampaignComplete("the campaign is complete"),
        pipeline_errors.NotRegularFile(Path("/run/manifest.json"), "a FIFO"),
    ],
)
def test_each_error_pickles_with_its_message_class_and_attributes(error):
    back = pickle.loads(pickle.dumps(error))
    assert type(back) is type(error) and str(back) == str(error) and vars(back) == vars(error)
    if isinstance(error, OSError):
        assert (back.filename, back.strerror) == (error.filename, error.strerror)


def test_the_scan_finds_a_public_exception_class():
    source = "class Trouble(ValueError):\n    pass\nclass _Private(Exception):\n    pass\nclass Plain:\n    pass\n"
    assert exception_classes(source, "m.py") == ["m.py: Trouble"]
    assert exception_classes("class Gone(HelperDied):\n    pass\n", "m.py") == ["m.py: Gone"]
