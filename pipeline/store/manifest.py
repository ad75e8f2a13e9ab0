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
from datetime import datetime, timezone
from importlib import metadata
from pathlib import Path
from typing import Any

from pipeline import LOG_FORMAT_VERSION, __version__
from pipeline.store.atomic import atomic_path

MANIFEST = "manifest.json"
PACKAGES = ("numpy", "scipy", "mcap", "mcap-protobuf-support", "protobuf", "pydantic", "polars", "zstandard",
            "matplotlib", "rerun-sdk", "threadpoolctl")
BLAS_ENV = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_CORETYPE", "POILC_BLAS_AUTO", "POILC_WORKERS")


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
        deps = np.show_config(mode="dicts").get("Build Dependencies", {})
        for lib in ("blas", "lapack"):
            d = deps.get(lib, {})
            info[lib] = {k: d.get(k) for k in ("name", "version", "openblas configuration") if d.get(k) is not None}
    except Exception as exc:  # show_config's layout is not a stable API
        info["error"] = repr(exc)
    info["env"] = {k: os.environ[k] for k in BLAS_ENV if k in os.environ}
    info["cpu_count"] = os.cpu_count()
    from pipeline.cores import BLAS_THREADS_FROM, cores

    info["threads"] = (f"1, or {cores()} for lifted sizes from {BLAS_THREADS_FROM}"
                       if os.environ.get("POILC_BLAS_AUTO") == "1" else "as the environment sets")
    return info


def git_commit() -> str | None:
    """The commit of the checkout this package runs from, with ``+dirty`` if modified."""
    root = Path(__file__).resolve().parent.parent
    try:
        head = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5)
        if head.returncode != 0:
            return None
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=5)
        return head.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        return None


def platform_info() -> dict[str, str]:
    return {
        "system": platform.system(), "release": platform.release(), "machine": platform.machine(),
        "python_implementation": platform.python_implementation(), "executable": sys.executable,
    }


def utc_now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


def fingerprint() -> dict[str, Any]:
    """What can change a result's last bits: package versions, BLAS build and threads, platform; and its digest."""
    parts = {"versions": versions(), "blas": blas_fingerprint(), "platform": platform_info()}
    digest = hashlib.sha256(json.dumps(parts, sort_keys=True).encode()).hexdigest()
    return {"digest": digest, **parts}


def new_manifest(params: dict, source: str, seed: int, spawn_key: list[int] = ()) -> dict[str, Any]:
    fp = fingerprint()
    return {
        "format_version": LOG_FORMAT_VERSION,
        "created": utc_now(),
        "command": sys.argv,
        "params_source": source,
        "params": params,
        "seeds": {"root": seed, "spawn_key": list(spawn_key), "streams": {}},
        "versions": fp["versions"],
        "platform": fp["platform"],
        "blas": fp["blas"],
        "fingerprint": {"digest": fp["digest"]},
        "git_commit": git_commit(),
        "designs": {},
        "status": "running",
    }


def write_json_atomic(path: Path, data: Any) -> None:
    """Write ``data`` as JSON to ``path`` through a temporary file and a rename."""
    with atomic_path(Path(path)) as tmp:
        with open(tmp, "w") as f:
            json.dump(data, f, indent=2, sort_keys=False, allow_nan=False)
            f.write("\n")


def read_manifest(run_dir: Path) -> dict[str, Any]:
    from pipeline.errors import LogError

    path = Path(run_dir) / MANIFEST
    if not Path(run_dir).is_dir():
        raise LogError(f"{run_dir}: run directory not found")
    try:
        manifest = json.loads(path.read_text())
    except FileNotFoundError:
        raise LogError(f"{path}: manifest not found: {run_dir} is not a run directory") from None
    except (OSError, ValueError) as exc:
        raise LogError(f"{path}: cannot read the manifest ({exc})") from None
    if not isinstance(manifest, dict):
        raise LogError(f"{path}: not a manifest (a JSON {type(manifest).__name__}, expected an object)")
    version = manifest.get("format_version")
    if version != LOG_FORMAT_VERSION:
        raise LogError(f"{path}: run directory of format version {version!r}, this package reads version "
                       f"{LOG_FORMAT_VERSION} (made by another version of poilc-pipeline)")
    if not isinstance(manifest.get("designs"), dict):
        raise LogError(f"{path}: no 'designs' entry")
    if not isinstance(manifest.get("params"), dict):
        raise LogError(f"{path}: no 'params' entry")
    for name, entry in manifest["designs"].items():
        if not isinstance(entry, dict):
            raise LogError(f"{path}: designs.{name} is {entry!r}, not an entry")
        log = entry.get("log", f"{name}.mcap")
        if not isinstance(log, str) or Path(log).name != log or log in ("", ".", ".."):
            raise LogError(f"{path}: designs.{name}.log is {log!r}, not a file name in the run directory")
    return manifest
