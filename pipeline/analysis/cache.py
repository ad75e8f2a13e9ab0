"""The analysis cache: what :mod:`pipeline.analysis.tables` computed from a design's log, kept so
that a log that grew (``run --resume --set trials=K2``, a campaign's ``record``) is analysed only
where it is new.

One file per design in the run directory, ``<design>.cache.npz``
(:func:`pipeline.store.rundir.cache_path`), written atomically, read with ``allow_pickle=False``
(a number array and a JSON document, never code).  It holds the per-trial rows of
``metrics.parquet``, the signals of ``samples.parquet``, the span norms of the bound checks (the
first products, the exact worst of each span up to the horizon in each group of start trials, and
the running product that the next trial extends) and, as its key:

- the SHA-256 of every trial's messages in the log (:attr:`pipeline.store.log.DesignLog.digests`):
  the cache serves a log only as far as its trials are the same bytes, trial by trial, so that a
  changed or foreign log is never read through it (any differing trial: the design is analysed
  afresh);
- the analysis code's version (:func:`code_version`: a digest of the source of
  ``pipeline/analysis``, ``pipeline/store/log.py`` and ``schema.py`` and ``stages``, and of the
  environment fingerprint that can change a result's last bits), ``analysis.horizon`` and the
  run's ``update.*`` (the learning matrix the bound checks use).

Every value in it is what a fresh analysis computes, bit for bit, so deleting the file changes
no result (``tests/analysis/test_analysis_cache.py``).  A file that cannot be read, or of another key, is
ignored and replaced.  The key protects against a log that changed and against other code; it
does not authenticate the numbers: a file whose rows were altered under a valid key would be
served, and ``check`` recomputes every design's analysis afresh and reports such a cache
(:func:`pipeline.analysis.tables.derived_problems`).
"""

from __future__ import annotations

import hashlib
import io
import json
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from pipeline.analysis.spans import SpanNorms
from pipeline.store.atomic import atomic_path
from pipeline.store.log import log_path
from pipeline.store.rundir import cache_path

#: bumped when the file's layout changes (the code version covers the computation)
CACHE_FORMAT = 2
ROOT = Path(__file__).resolve().parent.parent.parent


@lru_cache(maxsize=1)
def code_version() -> str:
    """A digest of the code and environment an analysis result depends on: the source of the
    analysis package, of the log's decoding (``pipeline/store/log.py``, ``schema.py``, ``rundir.py``, ``reading.py``)
    and of ``stages`` (the designs' ``lifted`` and ``predict`` hooks, the artifacts, the design stage
    that restores digest-only gains), the package version and the environment fingerprint
    (:func:`pipeline.store.manifest.fingerprint`: numpy, scipy, BLAS, platform)."""
    from pipeline import __version__
    from pipeline.store.manifest import fingerprint

    h = hashlib.sha256(f"{CACHE_FORMAT}\0{__version__}\0{fingerprint()['digest']}\0".encode())
    files = sorted((ROOT / "pipeline" / "analysis").glob("*.py")) + sorted((ROOT / "stages").rglob("*.py"))
    files += [ROOT / "pipeline" / "store" / name for name in ("log.py", "schema.py", "rundir.py", "reading.py")]
    for path in files:
        h.update(f"{path.relative_to(ROOT)}\0".encode())
        h.update(path.read_bytes())
    return h.hexdigest()


@dataclass
class DesignState:
    """What a design's analysis keeps (and a cache file holds): see the module docstring.

    ``rows``: the metrics rows; ``signals``: ``r``, ``y``, ``e``, ``u`` of every trial stacked
    ``(K, N, m)`` / ``(K, N, l)``; ``x0`` of trial 0; ``spans``: condition label -> span norms
    (``{}`` for measured trials, ``None`` for a design without a ``lifted`` hook); ``same``:
    conditions (42) and (50) are the same products; ``plant``: the trials have the plant's Jacobian.
    """

    design: str
    horizon: int
    digests: list[str]
    rows: list[dict]
    signals: dict[str, np.ndarray]
    x0: np.ndarray | None
    spans: dict[str, SpanNorms] | None
    same: bool
    plant: bool
    #: the other parameters the results depend on (the run's ``update.*``), as JSON
    context: str = ""

    @property
    def trials(self) -> int:
        return len(self.digests)


def _plain(value):
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"not JSON: {type(value).__name__}")


def save(run_dir: Path, state: DesignState) -> None:
    """Write ``state`` as the design's cache file (atomically)."""
    meta = {
        "format": CACHE_FORMAT,
        "version": code_version(),
        "design": state.design,
        "horizon": state.horizon,
        "context": state.context,
        "digests": state.digests,
        "rows": state.rows,
        "same": state.same,
        "plant": state.plant,
        "spans": None
        if state.spans is None
        else {label: {"exact": s.exact_spans, "running": s.running is not None} for label, s in state.spans.items()},
    }
    arrays = {"meta": np.frombuffer(json.dumps(meta, default=_plain).encode(), dtype=np.uint8)}
    arrays.update({f"signal_{k}": v for k, v in state.signals.items()})
    if state.x0 is not None:
        arrays["x0"] = state.x0
    for label, s in (state.spans or {}).items():
        arrays[f"first_{label}"] = s.first
        arrays[f"worst_{label}"] = s.worst
        arrays[f"argmax_{label}"] = s.argmax
        if s.running is not None:
            arrays[f"running_{label}"] = s.running
        if s.groups is not None:
            arrays[f"groups_{label}"] = s.groups
    buffer = io.BytesIO()
    # mypy matches **arrays against the flag allow_pickle too (no key of arrays is that name)
    np.savez_compressed(buffer, **arrays)  # type: ignore[arg-type]
    path = cache_path(run_dir, state.design)
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            f.write(buffer.getvalue())


#: a cache unpacks to at most this many bytes per byte of its log (the log holds every signal the cache
#: does, and the plant's Jacobians besides; the case study's caches unpack to about 0.3 bytes per log
#: byte), or MIN_UNPACKED, whichever is larger: a file declaring more is not a cache of this log
UNPACKED_PER_LOG_BYTE = 16
MIN_UNPACKED = 64 << 20


def _unpacked_size(data: bytes) -> int:
    """What the ``.npz`` (a zip) in ``data`` declares its members unpack to (zip reads no more than
    that); a file that is not a zip: 0 (``np.load`` then refuses it)."""
    import zipfile

    try:
        with zipfile.ZipFile(io.BytesIO(data)) as z:
            return sum(info.file_size for info in z.infolist())
    except (zipfile.BadZipFile, ValueError, OSError):
        return 0


def _log_size(run_dir: Path, design: str) -> int:
    try:
        return log_path(run_dir, design).stat().st_size
    except OSError:
        return 0


def load(run_dir: Path, design: str, horizon: int, context: str = "") -> DesignState | None:
    """The design's cache, or None when there is none usable: missing, not a regular file, not
    readable as this package's cache, or of another code version, design, horizon or context (the
    run's ``update.*``)."""
    from pipeline.store.regular_files import NotRegularFile, read_regular

    path = cache_path(run_dir, design)
    try:
        data = read_regular(path)
    except (NotRegularFile, OSError):
        return None
    if _unpacked_size(data) > max(MIN_UNPACKED, UNPACKED_PER_LOG_BYTE * _log_size(run_dir, design)):
        return None  # more than a cache of this log can hold (a zip bomb): never unpacked
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as npz:
            arrays = {k: npz[k] for k in npz.files}
        meta = json.loads(arrays.pop("meta").tobytes())
        if (
            meta.get("format") != CACHE_FORMAT
            or meta.get("version") != code_version()
            or meta.get("design") != design
            or meta.get("horizon") != horizon
            or meta.get("context") != context
        ):
            return None
        K = len(meta["digests"])
        spans = None
        if meta["spans"] is not None:
            spans = {}
            for label, info in meta["spans"].items():
                first, worst, argmax = (arrays[f"{a}_{label}"] for a in ("first", "worst", "argmax"))
                if not len(first) == len(worst) == len(argmax) == K or not 0 <= int(info["exact"]) <= K:
                    return None
                spans[label] = SpanNorms(
                    first=first,
                    worst=worst,
                    argmax=argmax,
                    exact=int(info["exact"]),
                    running=arrays[f"running_{label}"] if info["running"] else None,
                    groups=arrays.get(f"groups_{label}"),
                )
        signals = {k[len("signal_") :]: v for k, v in arrays.items() if k.startswith("signal_")}
        if len(meta["rows"]) != K or any(len(v) != K for v in signals.values()):
            return None
        return DesignState(
            design=design,
            horizon=horizon,
            digests=list(meta["digests"]),
            rows=meta["rows"],
            signals=signals,
            x0=arrays.get("x0"),
            spans=spans,
            same=bool(meta["same"]),
            plant=bool(meta["plant"]),
            context=context,
        )
    except (ValueError, KeyError, TypeError, OSError, EOFError, json.JSONDecodeError, UnicodeDecodeError):
        return None
    except Exception:  # zipfile's BadZipFile and the like: a damaged cache is only a cache
        return None
