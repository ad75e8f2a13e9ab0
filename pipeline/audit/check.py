"""``python -m pipeline check RUN_DIR [--against OTHER]``: is a run directory whole and consistent?

:func:`check` verifies, without changing anything:

- the manifest: readable, of this package's format version, parameters that
  validate, one entry per design of the parameters, a status for each;
- every design log: readable with every checksum valid, trials in sequence,
  as many complete trials as the manifest says (all of them for a complete
  design), finished (not cut short), metadata agreeing with the manifest;
- the derived files present: parquet tables readable and not older than the
  logs, PNG figures whole, ``run.rrd`` readable by rerun's own reader.

Each finding is a :class:`Finding` (``problem`` makes the exit code 1;
``warning`` does not).  :func:`compare_runs` compares the decoded logs of two
runs artifact by artifact and warns when their environment fingerprints differ
(results may then legitimately differ in the last bits).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from pipeline.errors import LogError, ManifestError, PoilcError, RunDirError
from pipeline.store.log import OPTIONAL_TOPICS, TOPICS, DesignLog, read_log
from pipeline.store.manifest import ENDED, MANIFEST, DesignEntry, Manifest, Status, read_manifest
from pipeline.store.reading import SOURCES_ENTITY, SOURCES_KEY, refuse_foreign_log, sources_digest
from pipeline.store.rundir import (
    FIGURE_FILES,
    FIGURES_DIR,
    RRD_FILE,
    TABLES,
    foreign_entries,
    symlinked_entries,
    table_path,
)

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
PNG_END = b"IEND\xaeB`\x82"


@dataclass(frozen=True)
class Finding:
    level: str  # "ok", "warning" or "problem"
    message: str

    def __str__(self) -> str:
        return f"{self.level}: {self.message}"


def check(run_dir: Path) -> list[Finding]:
    """Every finding about the run directory ``run_dir`` (see the module docstring)."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise RunDirError(f"{run_dir}: run directory not found")
    found: list[Finding] = []
    ok = lambda m: found.append(Finding("ok", m))  # noqa: E731
    warn = lambda m: found.append(Finding("warning", m))  # noqa: E731
    problem = lambda m: found.append(Finding("problem", m))  # noqa: E731
    try:
        manifest = read_manifest(run_dir)
    except ManifestError as exc:
        problem(str(exc))
        return found
    ok(f"{run_dir / MANIFEST}: format version {manifest.format_version}, status {manifest.status.value!r}")
    designs = list(manifest.config(str(run_dir / MANIFEST)).designs)  # valid: read_manifest checked them
    for name in manifest.designs:
        if name not in designs:
            problem(f"{run_dir / MANIFEST}: design {name!r} is not in the run's parameters")
    logs_mtime = 0
    statuses = []
    for name in designs:
        entry = manifest.designs.get(name)
        if entry is None:
            problem(f"{run_dir / MANIFEST}: no entry for design {name!r}")
            continue
        statuses.append(entry.status)
        path = run_dir / entry.log
        if not path.is_file():
            (warn if entry.status == Status.PENDING else problem)(
                f"{path}: log of design {name!r} not found (status {entry.status.value!r})"
            )
            continue
        logs_mtime = max(logs_mtime, path.stat().st_mtime_ns)
        try:
            log = read_log(path, name)
        except LogError as exc:
            problem(str(exc))
            continue
        found.extend(_log_findings(log, entry, manifest, name))
    if statuses and all(s in ENDED for s in statuses) and manifest.status in (Status.RUNNING, Status.PENDING):
        problem(f"{run_dir / MANIFEST}: status {manifest.status.value!r} but every design has ended")
    found.extend(_derived_findings(run_dir, logs_mtime))
    if not any(f.level == "problem" for f in found):  # the logs and the manifest read: recompute
        found.extend(_numbers_findings(run_dir, logs_mtime))
    found.extend(_sources_findings(run_dir, manifest))
    found.extend(_entries_findings(run_dir, manifest))
    found.extend(_temporaries_findings(run_dir))
    return found


def _temporaries_findings(run_dir: Path) -> list[Finding]:
    """A warning for each temporary file of ours a killed writer left (the next run, record or
    derived file's writer removes them); none while a writer holds the lock (its own are in use)."""
    from pipeline.store.rundir import lock_held, stale_temporaries

    if lock_held(run_dir):
        return []
    return [
        Finding("warning", f"{path}: a temporary file left by a writer that was killed; the next writer removes it")
        for path in stale_temporaries(run_dir)
    ]


def _entries_findings(run_dir: Path, manifest: Manifest) -> list[Finding]:
    """Links and wrong kinds where a file of ours belongs are problems (nothing writes through them);
    files a run does not write are warnings (``run --force`` would refuse the directory)."""
    derived = {*(f"{t}.parquet" for t in TABLES), RRD_FILE, FIGURES_DIR}
    # a derived file of the wrong kind (not a link) is reported by _derived_findings already
    wrong = [
        w for w in symlinked_entries(run_dir) if "(a symlink)" in w or w.split(" ")[0].split("/")[0] not in derived
    ]
    out = [
        Finding(
            "problem",
            f"{run_dir / w.split(' ')[0]}: {w.partition(' ')[2].strip('()')} where this package "
            "writes a file of its own",
        )
        for w in wrong
    ]
    foreign = [f for f in foreign_entries(run_dir, manifest) if "(" not in f]
    if foreign:
        out.append(
            Finding(
                "warning",
                f"{run_dir}: holds what a run does not write ({', '.join(foreign[:5])}"
                f"{' ...' if len(foreign) > 5 else ''}): `run --force` refuses to replace it",
            )
        )
    return out


def _sources_findings(run_dir: Path, manifest: Manifest) -> list[Finding]:
    """Each derived file (tables, figures, timeline) against the logs it claims to come from: its
    recorded :func:`pipeline.store.reading.sources_digest` must be the one of the logs in the directory."""
    current = sources_digest(run_dir, manifest)
    campaign = manifest.campaign
    out = []
    paths = [table_path(run_dir, name) for name in TABLES]
    paths += [run_dir / FIGURES_DIR / name for name in FIGURE_FILES]
    paths.append(run_dir / RRD_FILE)
    for path in paths:
        if not path.is_file() or path.is_symlink():
            continue  # missing or of the wrong kind: reported elsewhere
        try:
            recorded = _recorded_sources(path)
        except Exception:  # noqa: BLE001 - unreadable: _derived_findings reports it
            continue
        if recorded is None:  # every derived file of a format-4 run records it: a stripped or foreign one
            out.append(
                Finding(
                    "problem",
                    f"{path}: does not record which logs it was made from; rebuild it with "
                    "`python -m pipeline analyse`, `figures` or `view`",
                )
            )
        elif recorded != current and campaign:  # a record with --log-only leaves the earlier outputs behind
            out.append(
                Finding(
                    "warning",
                    f"{path}: made from other logs than those in {run_dir} (of fewer trials "
                    f"of this campaign, or another run's); {_rebuild(path, run_dir)}",
                )
            )
        elif recorded != current:
            out.append(
                Finding(
                    "problem",
                    f"{path}: made from other logs than those in {run_dir} (recorded "
                    f"{recorded[:12]}..., the logs' {current[:12]}...); {_rebuild(path, run_dir)}",
                )
            )
    if paths and not any(f.level != "ok" for f in out):
        out.append(Finding("ok", f"{run_dir}: every derived file present was made from these logs"))
    return out


def _recorded_sources(path: Path) -> str | None:
    """The sources stamp a derived file carries (None when it has none)."""
    if path.suffix == ".parquet":
        from pipeline.analysis.tables import table_sources

        return table_sources(path)
    if path.suffix == ".png":
        return _png_text(path.read_bytes()).get(SOURCES_KEY)
    from rerun.chunk import RrdReader

    for chunk in RrdReader(path).stream().to_chunks():
        if chunk.entity_path.lstrip("/") == SOURCES_ENTITY:
            texts = chunk.to_record_batch().column("TextDocument:text").to_pylist()
            return texts[-1][0] if texts and texts[-1] else None
    return None


def _png_text(data: bytes) -> dict[str, str]:
    """The ``tEXt`` chunks of a PNG file."""
    import struct

    out, pos = {}, len(PNG_SIGNATURE)
    while pos + 8 <= len(data):
        length, kind = struct.unpack(">I4s", data[pos : pos + 8])
        if kind == b"tEXt":
            key, _, value = data[pos + 8 : pos + 8 + length].partition(b"\0")
            out[key.decode("latin-1")] = value.decode("latin-1")
        if kind == b"IEND":
            break
        pos += 12 + length
    return out


def _log_findings(log: DesignLog, entry: DesignEntry, manifest: Manifest, name: str) -> list[Finding]:
    out = []
    n = len(log.trials)
    last = log.trials[-1].trial.trial if n else None
    where = f"{log.path}: design {name!r}"
    status = entry.status
    if log.incomplete:
        out.append(
            Finding(
                "problem",
                f"{where}: {log.incomplete} after {n} complete trials "
                f"(last complete trial {last}); `python -m pipeline run --resume` continues it",
            )
        )
    if entry.ended and n != entry.trials_completed:
        hint = (
            "; a record was interrupted after its trial was logged: record the same file again to complete it"
            if entry.status == Status.WAITING and n == entry.trials_completed + 1
            else ""
        )
        out.append(
            Finding(
                "problem", f"{where}: {n} complete trials in the log, the manifest says {entry.trials_completed}{hint}"
            )
        )
    if status == Status.COMPLETE and n != entry.trials_requested:
        out.append(Finding("problem", f"{where}: complete with {n} of {entry.trials_requested} trials"))
    if status == Status.FAILED and not entry.error:
        out.append(Finding("problem", f"{where}: failed, but the manifest records no error"))
    try:  # the log's metadata (its trial count against the manifest's is reported above)
        refuse_foreign_log(log, name, manifest.model_copy(update={"designs": {}}))
    except LogError as exc:
        out.append(Finding("problem", str(exc)))
    out += _campaign_findings(log, entry, manifest, name)
    out += _uncertainty_findings(log, manifest, name)
    if not any(f.level == "problem" for f in out):
        state = f", ended: {entry.error}" if status == Status.FAILED else ""
        out.append(Finding("ok", f"{where}: {n} complete trials, checksums valid, status {status.value!r}{state}"))
    return out


def _rebuild(path: Path, run_dir: Path) -> str:
    """The command that rebuilds the derived file at ``path``."""
    command = "view" if path.name == RRD_FILE else "figures" if path.parent.name == FIGURES_DIR else "analyse"
    return f"`python -m pipeline {command} {run_dir}` rebuilds it"


def _campaign_findings(log: DesignLog, entry: DesignEntry, manifest: Manifest, name: str) -> list[Finding]:
    """A campaign's log (``plant.name: external``): every trial measured, with its provenance, no file
    recorded twice; and the input file of the next trial there and equal to the logged input (a
    warning otherwise: the next record writes it again).  A simulated run's log has no measured trial."""
    from pipeline.store.inputs import campaign_input, campaign_input_digests, campaign_input_matches
    from stages.measure import is_measured

    campaign = manifest.campaign
    where = f"{log.path}: design {name!r}"
    out = []
    for rec in log.trials:
        k = rec.trial.trial
        if campaign and (rec.measurement is None or not is_measured(rec.trial)):
            out.append(
                Finding("problem", f"{where}: trial {k} of a campaign is not a measured trial with its provenance")
            )
        elif not campaign and (rec.measurement is not None or is_measured(rec.trial)):
            out.append(Finding("problem", f"{where}: trial {k} is a measured trial in a simulated run"))
    if not campaign:
        return out
    seen: dict[str, int] = {}
    for rec in log.trials:
        if rec.measurement is not None:
            first = seen.setdefault(rec.measurement.sha256, rec.trial.trial)
            if first != rec.trial.trial:
                out.append(
                    Finding(
                        "problem",
                        f"{where}: trials {first} and {rec.trial.trial} were recorded from the "
                        f"same file (SHA-256 {rec.measurement.sha256[:12]}...)",
                    )
                )
    k = len(log.trials)
    if entry.status != Status.WAITING or k >= entry.trials_requested:
        return out
    run_dir = log.path.parent
    path = campaign_input(run_dir, name, k)
    handed = entry.next_input
    if handed is None or handed.trial != k:
        out.append(
            Finding(
                "warning",
                f"{run_dir / 'manifest.json'}: design {name!r}: the next input recorded is "
                f"{'none' if handed is None else 'of trial ' + str(handed.trial)}, its log holds "
                f"{k} trials (a record was interrupted); the next record repairs it",
            )
        )
    elif campaign_input_digests(run_dir, name, k) != (handed.csv_sha256, handed.npy_sha256):
        out.append(
            Finding(
                "warning",
                f"{path}: the next input (or its .npy) is missing or not the file handed to "
                "the machine (its SHA-256 differs from the manifest's); the next record writes "
                "it again",
            )
        )
    elif k and not campaign_input_matches(run_dir, name, k, log.trials[-1].input.u):
        out.append(Finding("problem", f"{path}: the manifest's next input is not the logged input of trial {k}"))
    return out


def _uncertainty_findings(log: DesignLog, manifest: Manifest, name: str) -> list[Finding]:
    """A simulated run's uncertainty (``uncertainty.*``): with a model on, every trial has its realisation,
    drawn again from the run's seed bit for bit (initial state, state and output noise, disturbance, drift
    factor), and its measured output is the logged true output plus that noise; with every model off, no
    trial has one."""
    import numpy as np

    from pipeline.seeds import Streams
    from stages.simulate.uncertainty import from_params

    if manifest.campaign or not log.trials:
        return []
    config = manifest.config()
    first = log.trials[0].trial
    N, n, m = first.u.shape[0], first.x.shape[1], first.y.shape[1]
    where = f"{log.path}: design {name!r}"
    try:
        unc = from_params(config.uncertainty, N, n, m, streams := Streams(config.seed, config.spawn_key), streams.child)
    except Exception as exc:  # a list of the wrong length for the logged dimensions
        return [Finding("problem", f"{where}: the run's uncertainty.* does not fit its logged trials ({exc})")]
    x0 = np.zeros(n) if config.plant.x0 is None else np.asarray(config.plant.x0, dtype=float)
    for rec in log.trials:
        k, real, t = rec.trial.trial, rec.uncertainty, rec.trial
        if unc is None:
            if real is not None:
                return [
                    Finding(
                        "problem",
                        f"{where}: trial {k} has an uncertainty realisation, but every uncertainty.* "
                        "model of the run is off",
                    )
                ]
            continue
        if real is None:
            return [
                Finding(
                    "problem",
                    f"{where}: trial {k} has no uncertainty realisation (/uncertainty), but the run's "
                    "uncertainty.* has a model on",
                )
            ]
        x0k, w, v = unc.draw(k, x0)
        drawn = {"x0": x0k, "w": w, "v": v, "d": unc.d_out}
        wrong = [
            f
            for f, a in drawn.items()
            if getattr(real, f).shape != a.shape or getattr(real, f).tobytes() != a.tobytes()
        ]
        if real.scale != unc.plant_scale(k):
            wrong.append("scale")
        if wrong:
            return [
                Finding(
                    "problem",
                    f"{where}: trial {k}: the logged uncertainty ({', '.join(wrong)}) is not what the "
                    "run's seed draws (the log was altered, or is another run's)",
                )
            ]
        consistent = (
            np.array_equal(t.x[0], x0k)
            and np.array_equal(t.y, real.y_true + v[1:])
            and np.array_equal(t.y0, real.y0_true + v[0])
            and np.array_equal(t.e, t.r - t.y)
        )
        if not consistent:
            return [Finding("problem", f"{where}: trial {k}: the trial is not its true output plus the logged noise")]
    return [] if unc is None else [Finding("ok", f"{where}: every trial's uncertainty is what the run's seed draws")]


def _numbers_findings(run_dir: Path, logs_mtime: int) -> list[Finding]:
    """The derived numbers recomputed: each table that is not older than the logs, and each design's
    analysis cache, must hold what a fresh analysis of the logs gives (a forged or damaged cache
    would otherwise be trusted by every later ``analyse``)."""
    from pipeline.analysis.tables import derived_problems

    current = [
        name
        for name in TABLES
        if table_path(run_dir, name).is_file() and table_path(run_dir, name).stat().st_mtime_ns >= logs_mtime
    ]
    try:
        problems = derived_problems(run_dir, current)
    except PoilcError:  # a log that cannot be analysed: reported by the checks above
        return []
    if problems:
        return [Finding("problem", line) for line in problems]
    return [Finding("ok", f"{run_dir}: the tables and analysis caches hold what a fresh analysis of the logs gives")]


def _derived_findings(run_dir: Path, logs_mtime: int) -> list[Finding]:
    """The derived files: each table a regular file, readable parquet and of its schema (and its
    designs and trials those of the manifest), the figures directory a directory of whole PNG
    files, ``run.rrd`` a regular file rerun reads.  Nothing that is not a regular file is opened."""
    from pipeline.analysis.tables import read_table, table_problem
    from pipeline.errors import TableError
    from pipeline.store.regular_files import regular_kind

    out = []
    try:
        manifest = read_manifest(run_dir)
    except ManifestError:
        manifest = None  # reported by check()
    for name in TABLES:
        path = table_path(run_dir, name)
        kind = regular_kind(path)
        if kind == "missing":
            out.append(Finding("warning", f"{path}: missing; `python -m pipeline analyse {run_dir}` writes it"))
            continue
        if kind is not None:
            out.append(
                Finding(
                    "problem",
                    f"{path}: {kind}, not a regular file (remove it; "
                    f"`python -m pipeline analyse {run_dir}` writes the table)",
                )
            )
            continue
        try:
            problem = table_problem(name, read_table(path), manifest)
        except TableError as exc:
            out.append(Finding("problem", f"{exc}; `python -m pipeline analyse {run_dir}` rebuilds it"))
            continue
        stale = path.stat().st_mtime_ns < logs_mtime
        if problem and stale and manifest is not None and manifest.campaign and "trials" in problem:
            # a campaign recorded more trials since (record --log-only): the table is of fewer trials
            out.append(
                Finding(
                    "warning",
                    f"{path}: {problem}, older than the logs; `python -m pipeline analyse {run_dir}` rebuilds it",
                )
            )
        elif problem:
            out.append(Finding("problem", f"{path}: {problem}; `python -m pipeline analyse {run_dir}` rebuilds it"))
        elif stale:
            out.append(
                Finding("warning", f"{path}: older than the logs; `python -m pipeline analyse {run_dir}` rebuilds it")
            )
        else:
            out.append(Finding("ok", f"{path}: readable"))
    out += _figures_findings(run_dir / "figures")
    rrd = run_dir / "run.rrd"
    kind = regular_kind(rrd)
    if kind not in (None, "missing"):
        out.append(
            Finding(
                "problem",
                f"{rrd}: {kind}, not a regular file (remove it; "
                f"`python -m pipeline view {run_dir}` writes the timeline)",
            )
        )
    elif kind is None:
        try:
            from rerun.chunk import RrdReader

            RrdReader(rrd).recordings()
            out.append(Finding("ok", f"{rrd}: readable"))
        except Exception as exc:  # the rerun bindings raise plain exceptions
            out.append(Finding("problem", f"{rrd}: unreadable by rerun ({exc})"))
    return out


def _figures_findings(directory: Path) -> list[Finding]:
    """The PNG files in ``directory`` (a run's or a sweep's ``figures``): each a regular file, a whole PNG."""
    from pipeline.store.regular_files import regular_kind

    kind = regular_kind(directory)
    if kind == "missing":
        return []
    if kind != "a directory":
        return [
            Finding("problem", f"{directory}: {'a regular file' if kind is None else kind}, not the figures directory")
        ]
    figures = sorted(p for p in directory.iterdir() if p.name.endswith(".png"))
    out = []
    for p in figures:
        why = _png_problem(p)
        if why:
            out.append(Finding("problem", f"{p}: {why}"))
    if figures and not out:
        out.append(Finding("ok", f"{directory}: {len(figures)} PNG files"))
    return out


def _png_problem(path: Path) -> str | None:
    """Why ``path`` is not a whole PNG file (nothing but a regular file is opened), or None."""
    from pipeline.errors import NotRegularFile
    from pipeline.store.regular_files import read_regular_ends

    try:
        head, tail = read_regular_ends(path, len(PNG_SIGNATURE), len(PNG_END))
    except NotRegularFile as exc:
        return f"{exc.kind}, not a regular file"
    except OSError as exc:
        return f"unreadable ({exc.strerror or exc})"
    return None if head == PNG_SIGNATURE and tail == PNG_END else "not a whole PNG file"


def _whole_png(path: Path) -> bool:
    return _png_problem(path) is None


def compare_runs(a: Path, b: Path) -> list[Finding]:
    """Compare the decoded logs of two runs, design by design and artifact by artifact (bitwise)."""
    from pipeline.store.reading import read_run

    found: list[Finding] = []
    ma, la = read_run(a)
    mb, lb = read_run(b)
    fa, fb = ma.fingerprint.digest, mb.fingerprint.digest
    if fa != fb:
        found.append(
            Finding(
                "warning",
                f"{a} and {b} were made in different environments (fingerprints "
                f"{str(fa)[:12]} and {str(fb)[:12]}: package versions, BLAS or platform); "
                "their results may differ in the last bits",
            )
        )
    for name in sorted(set(la) | set(lb)):
        if name not in la or name not in lb:
            found.append(Finding("problem", f"design {name!r} is only in {a if name in la else b}"))
            continue
        ta, tb = la[name].trials, lb[name].trials
        diff = next(
            (
                (k, attr)
                for k, (ra, rb) in enumerate(zip(ta, tb, strict=False))
                for attr in (*TOPICS.values(), *OPTIONAL_TOPICS.values())
                if getattr(ra, attr) != getattr(rb, attr)
            ),
            None,
        )
        if diff is not None:
            k, attr = diff
            found.append(Finding("problem", f"design {name!r}: trial {k} differs first in its {attr}"))
        elif len(ta) != len(tb):
            found.append(Finding("problem", f"design {name!r}: {len(ta)} trials in {a}, {len(tb)} in {b}"))
        else:
            found.append(Finding("ok", f"design {name!r}: {len(ta)} trials identical bit for bit"))
    return found


def check_sweep(sweep_dir: Path) -> list[Finding]:
    """:func:`check` of every run of a sweep directory (findings prefixed with the run), and the
    sweep record's own status of each run: a run it calls failed or missing is a problem."""
    from pipeline.store.sweeps import read_sweep

    record = read_sweep(sweep_dir)  # every run name plain, every entry an object (RunDirError otherwise)
    found: list[Finding] = []
    for name, entry in record["runs"].items():
        run_dir = Path(sweep_dir) / name
        status = entry.get("status")
        link = next((p for p in (Path(sweep_dir) / part for part in _prefixes(name)) if p.is_symlink()), None)
        if link is not None:  # it would lead out of the sweep directory
            found.append(Finding("problem", f"{name}: {link} is a symbolic link, not a directory of the sweep"))
            continue
        if status != "complete":
            error = f": {entry['error']}" if entry.get("error") else ""
            found.append(Finding("problem", f"{name}: the sweep records it as {status}{error}"))
            if not run_dir.is_dir():
                continue
        if not run_dir.is_dir():
            found.append(Finding("problem", f"{name}: run directory missing"))
            continue
        found += [Finding(f.level, f"{name}: {f.message}") for f in check(run_dir)]
    found.append(Finding("ok", f"{len(record['runs'])} runs in the sweep record"))
    found += _sweep_derived_findings(Path(sweep_dir))
    return found


def _prefixes(name: str) -> list[str]:
    """``a/b`` -> ``["a", "a/b"]``."""
    parts = name.split("/")
    return ["/".join(parts[:i]) for i in range(1, len(parts) + 1)]


def _sweep_derived_findings(sweep_dir: Path) -> list[Finding]:
    """The sweep's statistics tables (present: regular files, readable parquet of their schema) and figures."""
    from pipeline.analysis.sweep_stats import SWEEP_TABLES, sweep_schemas, sweep_table_path, sweep_table_problem
    from pipeline.analysis.tables import read_table
    from pipeline.errors import TableError
    from pipeline.store.regular_files import regular_kind

    out = []
    schemas = sweep_schemas()
    for name in SWEEP_TABLES:
        path = sweep_table_path(sweep_dir, name)
        kind = regular_kind(path)
        if kind == "missing":
            continue  # written by `analyse SWEEP_DIR`
        if kind is not None:
            out.append(
                Finding(
                    "problem",
                    f"{path}: {kind}, not a regular file (remove it; "
                    f"`python -m pipeline analyse {sweep_dir}` writes the table)",
                )
            )
            continue
        try:
            problem = sweep_table_problem(name, read_table(path), schemas)
        except TableError as exc:
            problem = str(exc).removeprefix(f"{path}: ")
        if problem:
            out.append(Finding("problem", f"{path}: {problem}; `python -m pipeline analyse {sweep_dir}` rebuilds it"))
        else:
            out.append(Finding("ok", f"{path}: readable"))
    return out + _figures_findings(sweep_dir / "figures")
