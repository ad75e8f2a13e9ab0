"""The input files a run reads (``initial_input.file``, ``poilc.lifting.centers_file``, ...):
their absolute paths and SHA-256 digests, recorded in the manifest and checked before a
resume, a replay or a sweep re-uses the run."""

from __future__ import annotations

import hashlib
import re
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


def input_problems(recorded: dict) -> list[str]:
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


# ------------------------------------------------------------------ a campaign's input files

#: a campaign's input files (``plant.name: external``): ``inputs/<design>/u_KKKK.csv`` and ``.npy``,
#: the input of trial ``KKKK`` for the machine to play
INPUTS_DIR = "inputs"
_INPUT_FILE = re.compile(r"^u_\d{4,}\.(csv|npy)$")


def is_input_file(name: str) -> bool:
    """Whether ``name`` is the name of a campaign's input file (``u_KKKK.csv``, ``u_KKKK.npy``)."""
    return bool(_INPUT_FILE.match(name))


def campaign_input(run_dir: Path, design: str, trial: int, suffix: str = ".csv") -> Path:
    """``RUN_DIR/inputs/<design>/u_KKKK.csv`` (or ``.npy``): the input of trial ``trial`` for the machine to play."""
    return Path(run_dir) / INPUTS_DIR / design / f"u_{trial:04d}{suffix}"


def input_csv_text(u) -> str:
    """An input file's text: a header ``t,u`` (``t,u1,..,ul`` for several inputs), then one row per
    sample ``t = 0 .. N-1``, each value as the shortest decimal that reads back to the same float."""
    import numpy as np

    u = np.asarray(u, dtype=float)
    names = ["u"] if u.shape[1] == 1 else [f"u{i}" for i in range(1, u.shape[1] + 1)]
    lines = [",".join(["t", *names])]
    lines += [",".join([str(t), *(repr(float(v)) for v in row)]) for t, row in enumerate(u)]
    return "\n".join(lines) + "\n"


def input_file_bytes(u) -> tuple[bytes, bytes]:
    """The bytes of an input's ``u_KKKK.csv`` and ``u_KKKK.npy``."""
    import io

    import numpy as np

    buffer = io.BytesIO()
    np.save(buffer, np.asarray(u, dtype=float), allow_pickle=False)
    return input_csv_text(u).encode(), buffer.getvalue()


def input_digests(u) -> tuple[str, str]:
    """The SHA-256 of an input's ``u_KKKK.csv`` and ``u_KKKK.npy`` (recorded in the manifest)."""
    csv, npy = input_file_bytes(u)
    return hashlib.sha256(csv).hexdigest(), hashlib.sha256(npy).hexdigest()


def write_campaign_input(run_dir: Path, design: str, trial: int, u) -> tuple[str, str]:
    """Write the input ``u`` (``(N, l)``) of trial ``trial`` as ``u_KKKK.csv`` and ``u_KKKK.npy``, each
    atomically (a reader never sees half a file); returns their SHA-256 (:func:`input_digests`)."""
    from pipeline.store.atomic import atomic_path

    path = campaign_input(run_dir, design, trial)
    path.parent.mkdir(parents=True, exist_ok=True)
    csv, npy = input_file_bytes(u)
    for target, data in ((path.with_suffix(".npy"), npy), (path, csv)):
        with atomic_path(target) as tmp:
            with open(tmp, "xb") as f:
                f.write(data)
    return hashlib.sha256(csv).hexdigest(), hashlib.sha256(npy).hexdigest()


def campaign_input_digests(run_dir: Path, design: str, trial: int) -> tuple[str | None, str | None]:
    """The SHA-256 of trial ``trial``'s input files as they are on disk (None for one that is missing,
    not a regular file or unreadable)."""
    from pipeline.store.regular_files import read_regular

    path = campaign_input(run_dir, design, trial)
    out: list[str | None] = []
    for target in (path, path.with_suffix(".npy")):
        try:
            out.append(hashlib.sha256(read_regular(target)).hexdigest())
        except OSError:
            out.append(None)
    return out[0], out[1]


def campaign_input_matches(run_dir: Path, design: str, trial: int, u) -> bool:
    """Whether both input files of trial ``trial`` exist and hold exactly ``u`` (byte for byte what
    :func:`write_campaign_input` writes)."""
    return campaign_input_digests(run_dir, design, trial) == input_digests(u)
