"""A run directory: its layout, locking it while a run writes there, who owns what is in it, and
clearing it for a new run.

A run directory holds ``manifest.json``, one ``<design>.mcap`` per design, the
derived tables (:data:`TABLES`), ``figures/`` and ``run.rrd``; while a run writes
there, its lock (:data:`LOCK`) and temporary files (``.<name>.<pid>.<random>.tmp``).
Reading a run is :mod:`pipeline.store.reading`'s; restoring the gains a log holds as
digests only, :mod:`pipeline.analysis.restore`'s.
"""

from __future__ import annotations

import errno
import fcntl
import os
import re
import stat
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from pipeline.errors import ManifestError, RunDirError
from pipeline.store.inputs import INPUTS_DIR, is_input_file
from pipeline.store.manifest import (
    MANIFEST,
    Manifest,
    read_manifest,
)

#: the run's lock: an exclusive ``flock`` held from the first check of the directory to the last derived file
LOCK = ".lock"
TABLES = ("metrics", "samples", "bounds")
FIGURES_DIR = "figures"
#: the figures a run draws (:mod:`pipeline.outputs.figures` draws exactly these)
FIGURE_FILES = (
    "fig2_output.png",
    "fig3_error.png",
    "fig4_cost.png",
    "fig5_modelling_error.png",
    "fig6_rmse.png",
    "fig7_bounds.png",
)
RRD_FILE = "run.rrd"
#: the analysis cache of a design, ``<design>.cache.npz`` (:mod:`pipeline.analysis.cache`): derived from its
#: log, deleted with the run by ``--force``, and never needed (deleting it changes no result)
CACHE_SUFFIX = ".cache.npz"
#: a temporary file of this package: ``.<name>.<pid>.<random>.tmp`` (:func:`pipeline.store.atomic.temporary_name`),
#: or rerun's ``.<name>.<random>.tmp``
_TEMPORARY = re.compile(r"^\.(?P<name>.+?)\.(?:\d+\.)?[0-9a-f]{8,32}\.tmp$")


def temporary_of(name: str) -> str | None:
    """The file whose temporary ``name`` is, or None when ``name`` is not one of this package's temporaries."""
    m = _TEMPORARY.match(name)
    return m.group("name") if m else None


def lock_held(run_dir: Path) -> bool:
    """Whether a writer holds the run's lock now (probed without taking it, nor creating the file)."""
    try:
        fd = os.open(Path(run_dir) / LOCK, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK | os.O_CLOEXEC)
    except OSError:
        return False  # no lock file (or not one we can open): no writer holds it
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except OSError:
        return True
    finally:
        os.close(fd)
    return False


def stale_temporaries(run_dir: Path) -> list[Path]:
    """The temporary files of ours (:func:`temporary_of`) in ``run_dir``, its ``figures/`` and its
    ``inputs/<design>/``: while no one holds the run's lock, each is left by a writer that was
    killed (SIGKILL, a power cut); the next holder of the lock removes them.  Regular files only."""
    run_dir = Path(run_dir)
    places = [run_dir, run_dir / FIGURES_DIR]
    inputs = run_dir / INPUTS_DIR
    if inputs.is_dir() and not inputs.is_symlink():
        places += [d for d in sorted(inputs.iterdir()) if d.is_dir() and not d.is_symlink()]
    found = []
    for place in places:
        if not place.is_dir() or place.is_symlink():
            continue
        for entry in sorted(place.iterdir()):
            if temporary_of(entry.name) is not None and entry_kind(entry) == "file":
                found.append(entry)
    return found


class RunLock:
    """An exclusive ``flock`` on ``RUN_DIR/.lock`` while a run writes there: a second ``run``,
    ``--force`` or ``--resume`` on the same directory is refused instead of writing beside it.

    The lock file is opened without following a symbolic link (a link there is refused) and
    holds the pid of the process that has it."""

    def __init__(self, out: Path):
        self.path = Path(out) / LOCK
        self._f = None

    def __enter__(self):
        for _ in range(100):  # the lock file may be unlinked by its holder between our open and our flock
            f = self._open()
            try:
                fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                f.seek(0)
                pid = f.read(32).strip() or "?"
                f.close()
                raise RunDirError(
                    f"{self.path.parent}: another run or sweep is writing there now (pid {pid}); wait "
                    "for it (it may also be a campaign's record, or a command writing the tables), or "
                    "choose another directory"
                ) from None
            try:
                now = os.lstat(self.path)
            except FileNotFoundError:
                now = None
            held = os.fstat(f.fileno())
            if now is not None and (now.st_ino, now.st_dev) == (held.st_ino, held.st_dev):
                break
            f.close()  # we locked a file its holder has just removed: try the one there now
        else:
            raise RunDirError(f"{self.path}: the run's lock keeps being replaced; refusing to use {self.path.parent}")
        self._f = f
        f.seek(0)
        f.truncate(0)
        f.write(str(os.getpid()))
        f.flush()
        for stale in stale_temporaries(self.path.parent):  # left by a writer that was killed: ours to remove now
            stale.unlink(missing_ok=True)
        return self

    def _open(self):
        """The lock file, opened without following a link; refused unless it is a regular file of one name."""
        try:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_NONBLOCK | os.O_CLOEXEC, 0o644)
        except OSError as exc:
            raise RunDirError(f"{self.path}: cannot open the run's lock ({_why(self.path, exc)})") from None
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode) or st.st_nlink != 1:
            os.close(fd)
            what = "not a regular file" if not stat.S_ISREG(st.st_mode) else "a hard link to another file"
            raise RunDirError(f"{self.path}: the run's lock is {what}; refusing to use {self.path.parent}")
        return os.fdopen(fd, "r+")

    def __exit__(self, *exc):
        self.path.unlink(missing_ok=True)
        fcntl.flock(self._f, fcntl.LOCK_UN)
        self._f.close()


@contextmanager
def writing_to(run_dir: Path) -> Iterator[None]:
    """For a command that writes derived files into an existing run directory (``analyse``,
    ``figures``, ``view``): the run's lock (refused while a run writes there), and none of our file
    names a symbolic link.  A directory that does not exist, or is not a run directory (no
    manifest: a ``.lock`` there is not ours to take or remove), is left to the command to report."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir() or entry_kind(run_dir / MANIFEST) == "missing":
        yield
        return
    with RunLock(run_dir):
        refuse_links(run_dir)
        yield


def refuse_output_inside_a_run(path: Path, default: Path) -> None:
    """A path the user names for an output (``figures --out DIR``, ``view --out FILE``) may be anywhere
    but inside a run or sweep directory, unless it is the output's own place there (``default``):
    otherwise it would overwrite a run's files or leave files a run does not write."""
    path, default = Path(os.path.abspath(path)), Path(os.path.abspath(default))
    if path == default:
        return
    for parent in [path, *path.parents]:
        if (parent / MANIFEST).is_file() or (parent / "sweep.json").is_file():
            raise RunDirError(
                f"{path}: inside the run or sweep directory {parent}, which holds only its own files; "
                f"write there only to {default}, or choose a path outside it"
            )


#: how the files a command writes to a path of the user's (``--out``) begin: a file there that does not
#: is not replaced
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
RRD_MAGIC = b"RRF2"


def refuse_replacing_other_files(paths, magic: bytes, what: str) -> None:
    """Before a command writes ``paths`` (outside a run directory, at ``--out``): each that exists must be
    a regular file beginning as the command's own (``magic``: a PNG, a rerun recording), so that a
    user's file that merely has the name (``thesis.tex`` given as ``view --out``, a
    ``fig2_output.png`` of one's own that is no PNG) is never replaced.  Nothing is written on refusal."""
    from pipeline.store.atomic import replaceable

    for path in map(Path, paths):
        replaceable(path)  # a device, FIFO, socket or directory is never replaced
        if entry_kind(path) != "file":  # missing, or a symbolic link: a rename replaces the link, not what it names
            continue
        try:
            with open(path, "rb") as f:
                head = f.read(len(magic))
        except OSError as exc:
            raise RunDirError(f"{path}: cannot read what is there ({_why(path, exc)}); nothing written") from None
        if head != magic:
            raise RunDirError(
                f"{path}: exists and is not {what}, so it is not replaced; nothing written (remove it, "
                "or choose another --out)"
            )


def _why(path: Path, exc: OSError) -> str:
    if exc.errno == errno.ELOOP:
        return "it is a symbolic link"
    return exc.strerror or str(exc)


def entry_kind(path: Path) -> str:
    """``file``, ``directory``, ``symlink``, ``FIFO``, ``socket``, ``device`` or ``missing``, without following links."""
    try:
        mode = path.lstat().st_mode
    except FileNotFoundError:
        return "missing"
    if stat.S_ISLNK(mode):
        return "symlink"
    if stat.S_ISREG(mode):
        return "file"
    if stat.S_ISDIR(mode):
        return "directory"
    return "FIFO" if stat.S_ISFIFO(mode) else "socket" if stat.S_ISSOCK(mode) else "device"


def cache_path(run_dir: Path, design: str) -> Path:
    """The analysis cache of ``design`` in the run directory (:data:`CACHE_SUFFIX`)."""
    return Path(run_dir) / f"{design}{CACHE_SUFFIX}"


def own_files(manifest: Manifest | None) -> set[str]:
    """The names of the regular files a run writes at the top of its directory (with ``manifest``: its
    logs and its designs' analysis caches too)."""
    names = {MANIFEST, RRD_FILE, *(f"{t}.parquet" for t in TABLES)}
    if manifest is not None:
        names |= {entry.log for entry in manifest.designs.values()}
        names |= {cache_path(Path("."), name).name for name in manifest.designs}
    return names


def foreign_entries(out: Path, manifest: Manifest | None) -> list[str]:
    """What in the run directory ``out`` a run of ``manifest`` does not write, or is not of the kind it
    writes (a symbolic link, a directory or a FIFO where a file of ours belongs): each as
    ``name (why)``.  Nothing is followed or opened."""
    files = own_files(manifest)
    found = []
    for p in sorted(Path(out).iterdir()):
        name, kind = p.name, entry_kind(p)
        if name == FIGURES_DIR:
            if kind != "directory":
                found.append(f"{name} (a {kind}, not the figures directory)")
                continue
            for q in sorted(p.iterdir()):
                inner = temporary_of(q.name) or q.name
                if inner not in FIGURE_FILES:
                    found.append(f"{name}/{q.name}")
                elif entry_kind(q) != "file":
                    found.append(f"{name}/{q.name} (a {entry_kind(q)}, not a file)")
            continue
        if name == INPUTS_DIR and manifest is not None:
            found += _foreign_inputs(p, manifest)
            continue
        target = temporary_of(name) or name
        if target not in files and name != LOCK:
            found.append(name)
        elif kind != "file":
            found.append(f"{name} (a {kind}, not a file)")
    return found


def _foreign_inputs(inputs: Path, manifest: Manifest) -> list[str]:
    """What in a campaign's ``inputs/`` is not a design's directory of input files, or not of their kind."""
    if entry_kind(inputs) != "directory":
        return [f"{INPUTS_DIR} (a {entry_kind(inputs)}, not the inputs directory)"]
    found = []
    for d in sorted(inputs.iterdir()):
        where = f"{INPUTS_DIR}/{d.name}"
        if d.name not in manifest.designs:
            found.append(where)
            continue
        if entry_kind(d) != "directory":
            found.append(f"{where} (a {entry_kind(d)}, not a directory)")
            continue
        for q in sorted(d.iterdir()):
            if not is_input_file(temporary_of(q.name) or q.name):
                found.append(f"{where}/{q.name}")
            elif entry_kind(q) != "file":
                found.append(f"{where}/{q.name} (a {entry_kind(q)}, not a file)")
    return found


def symlinked_entries(out: Path) -> list[str]:
    """Our own file names in ``out`` that are symbolic links or not regular files (the figures
    directory: not a directory); a run or a command that writes there refuses them."""
    wrong = []
    for name in sorted(
        own_files(None)
        | {LOCK}
        | {p.name for p in Path(out).glob("*.mcap")}
        | {p.name for p in Path(out).glob(f"*{CACHE_SUFFIX}")}
    ):
        kind = entry_kind(Path(out) / name)
        if kind not in ("missing", "file"):
            wrong.append(f"{name} (a {kind})")
    fig = Path(out) / FIGURES_DIR
    kind = entry_kind(fig)
    if kind not in ("missing", "directory"):
        wrong.append(f"{FIGURES_DIR} (a {kind})")
    elif kind == "directory":
        wrong += [
            f"{FIGURES_DIR}/{n} (a {entry_kind(fig / n)})"
            for n in FIGURE_FILES
            if entry_kind(fig / n) not in ("missing", "file")
        ]
    inputs = Path(out) / INPUTS_DIR
    kind = entry_kind(inputs)
    if kind not in ("missing", "directory"):
        wrong.append(f"{INPUTS_DIR} (a {kind})")
    elif kind == "directory":
        for d in sorted(inputs.iterdir()):
            kind = entry_kind(d)
            if kind == "file":  # nothing of ours is written there: foreign (check warns), not a way out
                continue
            if kind != "directory":
                wrong.append(f"{INPUTS_DIR}/{d.name} (a {kind})")
                continue
            wrong += [
                f"{INPUTS_DIR}/{d.name}/{q.name} (a {entry_kind(q)})"
                for q in sorted(d.iterdir())
                if is_input_file(q.name) and entry_kind(q) != "file"
            ]
    return wrong


def refuse_links(out: Path) -> None:
    """Raise :class:`RunDirError` when a file of ours in ``out`` is a symbolic link or of the wrong kind."""
    wrong = symlinked_entries(out)
    if wrong:
        raise RunDirError(
            f"{out}: {', '.join(wrong[:5])}{' ...' if len(wrong) > 5 else ''} where this package "
            "writes a file of its own; refusing to write through it (remove it)"
        )


def _only_temporaries(out: Path) -> bool:
    """Whether ``out`` holds nothing but the lock and temporary files of ours (a run killed before its first
    manifest leaves only those)."""
    ours = own_files(None)
    return all(
        (p.name == LOCK or temporary_of(p.name) in ours) and entry_kind(p) == "file" for p in Path(out).iterdir()
    )


#: what a refusal of an existing run directory tells a user of the command line to do
COMMAND_LINE_REMEDY = "use --force to replace it or choose another with --out"


def prepare_run_dir(out: Path, force: bool, remedy: str = COMMAND_LINE_REMEDY) -> None:
    """Check that ``out`` can take a new run, or raise :class:`RunDirError`; changes nothing
    (:func:`clear_run_dir` empties it, under the run's lock).  ``remedy`` ends the refusal of an
    existing directory (the command line's options by default; a Python caller names its own).

    ``out`` is taken when it is missing, empty, or holds only the lock and temporaries
    of a run killed before its first manifest.  With ``force`` it is also taken when it
    is a run directory: a valid manifest of this package's format, and nothing in it
    that a run does not write (:func:`foreign_entries`); otherwise nothing is deleted.
    """
    if str(out) == "":
        raise RunDirError("--out '': an empty path; name a run directory")
    if entry_kind(out) not in ("missing", "directory") and not out.is_dir():
        raise RunDirError(f"{out}: exists and is not a directory")
    if out.is_dir():
        refuse_links(out)
    if out.is_dir() and not _only_temporaries(out):
        if not force:
            raise RunDirError(f"{out}: run directory exists; {remedy}")
        owned_run_dir(out)
    probe_parent = out if out.is_dir() else next((p for p in out.parents if p.exists()), Path("."))
    try:
        with tempfile.TemporaryFile(dir=probe_parent):
            pass
    except OSError as exc:
        raise RunDirError(f"{out}: cannot write there ({exc.strerror or exc})") from None
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise RunDirError(f"{out}: cannot create the run directory ({exc.strerror or exc})") from None


def owned_run_dir(out: Path) -> Manifest | None:
    """The manifest of the run directory ``out`` when everything in it is ours (None when it holds only
    temporaries); :class:`RunDirError` naming what is not, when anything is not."""
    if _only_temporaries(out):
        return None
    if entry_kind(Path(out) / MANIFEST) == "missing":
        raise RunDirError(f"{out}: not empty and not a run directory (no {MANIFEST}); refusing to delete anything")
    try:
        manifest = read_manifest(out)
    except ManifestError as exc:
        raise RunDirError(f"{out}: not a run directory of this package ({exc}); refusing to delete anything") from None
    foreign = foreign_entries(out, manifest)
    if foreign:
        shown = ", ".join(foreign[:5]) + (f" and {len(foreign) - 5} more" if len(foreign) > 5 else "")
        raise RunDirError(
            f"{out}: holds what a run does not write: {shown}; refusing to delete anything "
            "(move them away, or choose another --out)"
        )
    return manifest


def clear_run_dir(out: Path) -> None:
    """Delete the files of the run in ``out`` (the lock held by this run excepted), after checking
    again that everything there is ours (:func:`owned_run_dir`): never a file that is not, and never
    through a symbolic link."""
    manifest = owned_run_dir(out)
    files = own_files(manifest)
    for p in Path(out).iterdir():
        if p.name == LOCK:
            continue
        if p.name == FIGURES_DIR:
            remove_figures(p)
        elif p.name == INPUTS_DIR:
            remove_inputs(p)
        elif p.name in files or temporary_of(p.name) in files:
            p.unlink()


def remove_figures(figures: Path) -> None:
    """Delete a figures directory already checked to hold only figure files of ours."""
    for q in figures.iterdir():
        q.unlink()
    figures.rmdir()


def remove_inputs(inputs: Path) -> None:
    """Delete a campaign's inputs directory, already checked to hold only input files of ours."""
    for d in inputs.iterdir():
        for q in d.iterdir():
            q.unlink()
        d.rmdir()
    inputs.rmdir()


def table_path(run_dir: Path, name: str) -> Path:
    return Path(run_dir) / f"{name}.parquet"
