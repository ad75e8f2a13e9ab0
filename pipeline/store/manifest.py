"""``manifest.json``: what a run was, so it can be checked and reproduced.

It records the resolved parameters, the seeds and streams used, the versions of
every package that can change a result, the platform and BLAS fingerprint, the
git commit of the code when there is one, and per design the log file, the number
of complete trials and the outcome.  It is written atomically (temporary file,
then rename).
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
import subprocess
import sys
from collections.abc import Mapping, Sequence
from datetime import UTC, datetime
from enum import StrEnum
from importlib import metadata
from pathlib import Path
from typing import Annotated, Any

from pydantic import AfterValidator, BaseModel, ConfigDict, Field, ValidationError, model_validator

from pipeline import LOG_FORMAT_VERSION, __version__
from pipeline.config import EXTERNAL, LOCATION_KEYS, config_from_params, nesting_problem
from pipeline.errors import ConfigError, ManifestError
from pipeline.store.atomic import atomic_path

MANIFEST = "manifest.json"
PACKAGES = (
    "numpy",
    "scipy",
    "mcap",
    "mcap-protobuf-support",
    "protobuf",
    "pydantic",
    "polars",
    "zstandard",
    "matplotlib",
    "rerun-sdk",
    "threadpoolctl",
)
BLAS_ENV = (
    "OPENBLAS_NUM_THREADS",
    "OMP_NUM_THREADS",
    "MKL_NUM_THREADS",
    "OPENBLAS_CORETYPE",
    "POILC_BLAS_AUTO",
    "POILC_WORKERS",
)


def versions() -> dict[str, str | None]:
    out: dict[str, str | None] = {"python": platform.python_version(), "poilc-pipeline": __version__}
    for name in PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def blas_fingerprint() -> dict[str, Any]:
    """The BLAS/LAPACK numpy was built with, and the environment that steers it."""
    import numpy as np

    info: dict[str, Any] = {}
    try:
        deps: Mapping[str, Any] = np.show_config(mode="dicts").get("Build Dependencies", {})
        for lib in ("blas", "lapack"):
            d = deps.get(lib, {})
            info[lib] = {k: d.get(k) for k in ("name", "version", "openblas configuration") if d.get(k) is not None}
    except Exception as exc:  # show_config's layout is not a stable API
        info["error"] = repr(exc)
    info["env"] = {k: os.environ[k] for k in BLAS_ENV if k in os.environ}
    info["cpu_count"] = os.cpu_count()
    from pipeline.resources import BLAS_THREADS_FROM, blas_policy_applies, cores

    info["threads"] = (
        f"1, or {cores()} for lifted sizes from {BLAS_THREADS_FROM}"
        if blas_policy_applies()
        else "as the environment sets"
    )
    return info


def blas_threads_difference(manifest: Manifest) -> str:
    """``""``, or a sentence saying how the BLAS threads the run computed with differ from this
    process's (what changes the last bits of a large problem's results)."""
    recorded, current = manifest.blas.get("threads"), blas_fingerprint()["threads"]
    if recorded is None or recorded == current:
        return ""
    env = manifest.blas.get("env") or {}
    if env.get("POILC_BLAS_AUTO") == "1":
        advice = "set no BLAS thread variable, and give the command as many cores as the run had"
    else:
        chosen = {k: v for k, v in env.items() if k.endswith("_NUM_THREADS")}
        advice = "set " + (", ".join(f"{k}={v}" for k, v in chosen.items()) or "what the run's environment set")
    return f"; the run computed with BLAS threads '{recorded}', this process with '{current}' ({advice})"


def git_commit() -> str | None:
    """The commit of the checkout this package runs from, with ``+dirty`` if modified."""
    root = Path(__file__).resolve().parent.parent.parent
    # GIT_OPTIONAL_LOCKS=0: `git status` then reads the checkout without refreshing (writing) its index
    env = {**os.environ, "GIT_OPTIONAL_LOCKS": "0"}
    try:
        head = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5, env=env
        )
        if head.returncode != 0:
            return None
        dirty = subprocess.run(
            ["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=5,
            env=env,
        )
        return head.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        return None


def platform_info() -> dict[str, str]:
    return {
        "system": platform.system(),
        "release": platform.release(),
        "machine": platform.machine(),
        "python_implementation": platform.python_implementation(),
        "executable": sys.executable,
    }


def utc_now() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds")


def fingerprint() -> dict[str, Any]:
    """What can change a result's last bits: package versions, BLAS build and threads, platform; and its digest."""
    parts = {"versions": versions(), "blas": blas_fingerprint(), "platform": platform_info()}
    digest = hashlib.sha256(json.dumps(parts, sort_keys=True).encode()).hexdigest()
    return {"digest": digest, **parts}


class Status(StrEnum):
    """The state of a run, or of one design in it."""

    PENDING = "pending"
    RUNNING = "running"
    COMPLETE = "complete"
    FAILED = "failed"
    #: a campaign's design (``plant.name: external``) waiting for its next measured trial: its log is
    #: closed and holds ``trials_completed`` trials; ``python -m pipeline record`` appends the next
    WAITING = "waiting"


#: the states of a design whose log is closed and holds the trials the manifest says (complete, failed,
#: or a campaign's design waiting for its next measured trial): it can be read, analysed and replayed
ENDED = (Status.COMPLETE, Status.FAILED, Status.WAITING)


class _Record(BaseModel):
    """Strict about what it holds (unknown fields are errors), checked again on every assignment."""

    # ser_json_inf_nan="constants": an infinite value stays one in to_json(), so that encoding it fails
    # (allow_nan=False) instead of pydantic's default silently writing null
    model_config = ConfigDict(extra="forbid", validate_assignment=True, ser_json_inf_nan="constants")


Finite = Annotated[float, Field(allow_inf_nan=False)]


def _plain_file_name(value: str) -> str:
    if Path(value).name != value or value in ("", ".", ".."):
        raise ValueError("a file name in the run directory (no directory part)")
    return value


class HandedOut(_Record):
    """The input file a campaign handed to the machine for its next trial: ``trial`` and the SHA-256
    of ``inputs/<design>/u_KKKK.csv`` and ``.npy`` as written (:mod:`pipeline.store.inputs`)."""

    trial: Annotated[int, Field(ge=0)]
    csv_sha256: str
    npy_sha256: str


class DesignEntry(_Record):
    """One design of the run: its log, how far it got, and how it ended."""

    log: Annotated[str, AfterValidator(_plain_file_name)]
    trials_completed: Annotated[int, Field(ge=0)] = 0
    trials_requested: Annotated[int, Field(ge=0)]
    status: Status = Status.PENDING
    error: str | None = None
    #: the traceback of the error that ended the design when the stages did not raise it on purpose
    #: (a user plant's own error, a numerical failure); absent otherwise (older manifests have none)
    traceback: str | None = None
    #: wall time of the design's trials (after a resume: of the resumed trials), and per stage
    seconds: Annotated[Finite, Field(ge=0)] | None = None
    stage_seconds: dict[str, Annotated[Finite, Field(ge=0)]] | None = None
    #: a campaign's design: the input file of its next trial, as handed to the machine (None once complete)
    next_input: HandedOut | None = None

    @property
    def ended(self) -> bool:
        return self.status in ENDED


class Seeds(_Record):
    """The root seed, the run's place below it, and the entropy of every named stream used."""

    root: Annotated[int, Field(ge=0)]
    spawn_key: list[Annotated[int, Field(ge=0)]]
    streams: dict[str, list[int]]


class Fingerprint(_Record):
    digest: str


class InputFile(_Record):
    """A file the run read: its absolute path and SHA-256."""

    path: str
    sha256: str


class Resumed(_Record):
    """One resume of an interrupted run: when, in which environment, and from which trial per design;
    ``trials``: the ``trials`` the resume extended the run from and to (absent when it only continued)."""

    at: str
    fingerprint: str
    from_trial: dict[str, Annotated[int, Field(ge=0)]]
    trials: Annotated[list[Annotated[int, Field(ge=1)]], Field(min_length=2, max_length=2)] | None = None


class Manifest(_Record):
    """``manifest.json``: what a run was (see the module docstring).

    ``params`` is the resolved configuration as JSON (:func:`read_manifest` also
    checks it against :data:`pipeline.config.Config`, :meth:`config` gives it
    typed).  Fields never set (``seconds`` of a pending design, ``resumed`` of a
    run never resumed) are left out of the file.
    """

    format_version: int
    created: str
    command: list[str]
    params_source: str
    params: dict[str, Any]
    seeds: Seeds
    versions: dict[str, str | None]
    platform: dict[str, str]
    blas: dict[str, Any]
    fingerprint: Fingerprint
    git_commit: str | None
    designs: dict[str, DesignEntry]
    status: Status
    inputs: dict[str, InputFile] = Field(default_factory=dict)
    resumed: list[Resumed] = Field(default_factory=list)
    #: a campaign's record has logged its trial but not yet written the tables, figures and timeline
    #: it was asked for (true while it writes them; a record killed then leaves it set)
    outputs_pending: bool = False

    @model_validator(mode="after")
    def _designs_of_the_params(self) -> Manifest:
        """Every design entry is one of the run's designs, logged to ``<design>.mcap`` (so the files a
        manifest names are always a run's own: ``--force`` deletes them)."""
        listed = self.params.get("designs")
        for name, entry in self.designs.items():
            if isinstance(listed, list) and name not in listed:
                raise ValueError(f"designs.{name}: not one of the run's designs (params.designs = {listed!r})")
            if entry.log != f"{name}.mcap":
                raise ValueError(f"designs.{name}.log = {entry.log!r}: expected {name + '.mcap'!r}")
        return self

    def config(self, source: str = MANIFEST, overrides: Sequence[str] = ()):
        """The run's parameters as a typed configuration (with ``--set`` overrides)."""
        return config_from_params(self.params, source, list(overrides))

    def to_json(self) -> dict[str, Any]:
        """The manifest as the JSON object written to ``manifest.json``."""
        return self.model_dump(mode="json", exclude_unset=True)

    @property
    def ended(self) -> bool:
        """Every design has ended (complete or failed)."""
        return all(entry.ended for entry in self.designs.values())

    @property
    def campaign(self) -> bool:
        """Whether the run is a campaign on a machine (``plant.name: external``, docs/rig.md)."""
        plant = self.params.get("plant")
        return isinstance(plant, dict) and plant.get("name") == EXTERNAL


def new_manifest(params: dict, source: str, seed: int, spawn_key: Sequence[int] = ()) -> Manifest:
    fp = fingerprint()
    return Manifest(
        format_version=LOG_FORMAT_VERSION,
        created=utc_now(),
        command=sys.argv,
        params_source=source,
        params=params,
        seeds=Seeds(root=seed, spawn_key=list(spawn_key), streams={}),
        versions=fp["versions"],
        platform=fp["platform"],
        blas=fp["blas"],
        fingerprint=Fingerprint(digest=fp["digest"]),
        git_commit=git_commit(),
        designs={},
        status=Status.RUNNING,
    )


def encode_manifest(manifest: Manifest) -> str:
    """The JSON text of ``manifest``; :class:`ManifestError` when it cannot be written (a value JSON
    cannot hold), raised before anything is written."""
    try:
        return json.dumps(manifest.to_json(), indent=2, sort_keys=False, allow_nan=False) + "\n"
    except (TypeError, ValueError) as exc:
        raise ManifestError(f"{MANIFEST}: cannot be written as JSON ({exc})") from None


def write_manifest(run_dir: Path, manifest: Manifest) -> None:
    """Write ``run_dir/manifest.json`` atomically."""
    text = encode_manifest(manifest)
    with atomic_path(Path(run_dir) / MANIFEST) as tmp:
        with open(tmp, "x") as f:
            f.write(text)


#: log metadata key: the SHA-256 of the run's parameters (:func:`params_digest`)
PARAMS_DIGEST = "params_sha256"


def params_digest(params: dict[str, Any]) -> str:
    """SHA-256 of a run's resolved parameters as canonical JSON, where it is written (``out``) aside:
    it is recorded in every log's metadata, and a log whose digest differs from its manifest's
    parameters is not that run's log."""
    body = {k: v for k, v in params.items() if k not in LOCATION_KEYS}
    return hashlib.sha256(json.dumps(body, sort_keys=True, separators=(",", ":"), allow_nan=False).encode()).hexdigest()


def write_json_atomic(path: Path, data: Any) -> None:
    """Write ``data`` as JSON to ``path`` through a temporary file and a rename."""
    with atomic_path(Path(path)) as tmp:
        with open(tmp, "w") as f:
            json.dump(data, f, indent=2, sort_keys=False, allow_nan=False)
            f.write("\n")


def read_manifest(run_dir: Path) -> Manifest:
    """The manifest of the run at ``run_dir``, validated: :class:`ManifestError` naming the file and
    the first invalid field (``designs.poilc.status``, ``params.N``, ...), or saying that there is no
    run directory or no manifest, or that it is of another format version."""
    path = Path(run_dir) / MANIFEST
    from pipeline.errors import NotRegularFile
    from pipeline.store.regular_files import read_regular

    if not Path(run_dir).is_dir():
        raise ManifestError(f"{run_dir}: run directory not found")
    try:
        data = json.loads(read_regular(path))  # a FIFO or a device there is refused, never opened
    except FileNotFoundError:
        raise ManifestError(f"{path}: manifest not found: {run_dir} is not a run directory") from None
    except NotRegularFile as exc:
        raise ManifestError(f"{path}: the manifest is {exc.kind}, not a regular file") from None
    except RecursionError:
        raise ManifestError(f"{path}: not a manifest (nested too deep to read)") from None
    except (OSError, ValueError) as exc:
        raise ManifestError(f"{path}: cannot read the manifest ({exc})") from None
    problem = nesting_problem(data)
    if problem:
        raise ManifestError(f"{path}: not a manifest ({problem})")
    return manifest_from_json(data, path)


def manifest_from_json(data: Any, path: Path | str = MANIFEST) -> Manifest:
    """A :class:`Manifest` from its decoded JSON; errors as :func:`read_manifest`'s."""
    if not isinstance(data, dict):
        raise ManifestError(f"{path}: not a manifest (a JSON {type(data).__name__}, expected an object)")
    version = data.get("format_version")
    if version != LOG_FORMAT_VERSION:
        raise ManifestError(
            f"{path}: run directory of format version {version!r}, this package reads version "
            f"{LOG_FORMAT_VERSION} (made by another version of poilc-pipeline)"
        )
    try:
        manifest = Manifest.model_validate(data)
    except ValidationError as exc:
        raise ManifestError(_one_line(exc, path)) from None
    try:
        config_from_params(manifest.params, f"{path}: params")
    except ConfigError as exc:
        raise ManifestError(str(exc)) from None
    return manifest


def _one_line(exc: ValidationError, path: Path | str) -> str:
    err = exc.errors()[0]
    field = ".".join(str(part) for part in err["loc"])
    more = f" (and {exc.error_count() - 1} more)" if exc.error_count() > 1 else ""
    if not field:  # a check of the whole manifest: its message names the field
        return f"{path}: {err['msg'].removeprefix('Value error, ')}{more}"
    if err["type"] == "missing":
        return f"{path}: no {field!r} entry{more}"
    if err["type"] == "extra_forbidden":
        return f"{path}: unknown entry {field!r}{more}"
    found = err.get("input")
    shown = repr(found) if not isinstance(found, (dict, list)) or len(repr(found)) < 80 else type(found).__name__
    return f"{path}: {field} = {shown}: {err['msg'].removeprefix('Value error, ')}{more}"
