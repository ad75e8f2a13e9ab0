"""The input files a run reads (``initial_input.file``, ``poilc.lifting.centers_file``, ...):
their absolute paths and SHA-256 digests, recorded in the manifest and checked before a
resume, a replay or a sweep re-uses the run."""

from __future__ import annotations

import hashlib
from pathlib import Path

from pipeline.errors import ConfigError


def input_files(params: dict, prefix: str = "") -> dict[str, dict[str, str]]:
    """Every file a run reads (parameters named ``file`` or ``*_file``): its absolute path and SHA-256."""
    out: dict[str, dict[str, str]] = {}
    for key, value in params.items():
        dotted = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(input_files(value, f"{dotted}."))
        elif (key == "file" or key.endswith("_file")) and isinstance(value, str):
            path = Path(value).resolve()
            try:
                digest = hashlib.sha256(path.read_bytes()).hexdigest()
            except OSError as exc:
                raise ConfigError(f"{dotted}: cannot read {value!r} ({exc.strerror or exc})") from None
            out[dotted] = {"path": str(path), "sha256": digest}
    return out


def check_inputs(recorded: dict) -> list[str]:
    """The input files of a run that are missing or changed since (``key: why``)."""
    changed = []
    for key, info in (recorded or {}).items():
        path = Path(info.get("path", ""))
        try:
            digest = hashlib.sha256(path.read_bytes()).hexdigest()
        except OSError:
            changed.append(f"{key} ({path} is gone)")
            continue
        if digest != info.get("sha256"):
            changed.append(f"{key} ({path} changed since the run)")
    return changed
