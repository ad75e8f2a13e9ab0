"""Opening ``run.rrd`` in rerun's viewer: when there is a display, which executable, and how."""

from __future__ import annotations

import os
import shlex
import subprocess
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import NamedTuple

from pipeline.errors import ViewError


class Launch(NamedTuple):
    """What :func:`spawn_viewer` did: ``opened`` the viewer or not, and a one-line ``message``."""

    opened: bool
    message: str


def has_display(env: Mapping[str, str] | None = None, platform: str | None = None) -> bool:
    """Whether a graphical viewer can open: macOS or Windows, or ``DISPLAY``/``WAYLAND_DISPLAY`` set."""
    env = os.environ if env is None else env
    platform = sys.platform if platform is None else platform
    if platform == "darwin" or platform.startswith(("win", "cygwin")):
        return True
    return bool(env.get("DISPLAY") or env.get("WAYLAND_DISPLAY"))


def rerun_executable() -> Path | None:
    """The ``rerun`` viewer binary of the installed ``rerun-sdk`` (resolved as ``rerun_cli`` does)."""
    import shutil

    if os.environ.get("RERUN_CLI_PATH"):
        return Path(os.environ["RERUN_CLI_PATH"])
    try:
        import rerun_cli
    except ImportError:
        rerun_cli = None
    if rerun_cli is not None:
        base = Path(rerun_cli.__file__).parent
        suffix = ".exe" if sys.platform.startswith("win") else ""
        candidates = [base / "Rerun.app" / "Contents" / "MacOS" / "Rerun"] if sys.platform == "darwin" else []
        candidates.append(base / f"rerun{suffix}")
        for candidate in candidates:
            if candidate.is_file():
                return candidate
    found = shutil.which("rerun", path=str(Path(sys.executable).parent)) or shutil.which("rerun")
    return Path(found) if found else None


def spawn_viewer(path: Path, env: Mapping[str, str] | None = None) -> Launch:
    """Open the rerun viewer on ``path`` in a detached process, when there is a display.

    Never blocks and never raises for an environment without a display or
    without the viewer: ``Launch(False, message)`` then tells the user to run
    ``rerun <path>`` on a machine with a display.  Raises :class:`ViewError` if
    ``path`` does not exist.
    """
    path = Path(path)
    if not path.is_file():
        raise ViewError(f"{path}: no such rerun file")
    how = f"open it with `rerun {shlex.quote(str(path))}` on a machine with a display"
    if not has_display(env):
        return Launch(False, f"no display (DISPLAY and WAYLAND_DISPLAY are unset): not starting the viewer; {how}")
    exe = rerun_executable()
    if exe is None:
        return Launch(False, f"the rerun viewer is not installed (pip install rerun-sdk); {how}")
    kwargs: dict = {
        "stdin": subprocess.DEVNULL,
        "stdout": subprocess.DEVNULL,
        "stderr": subprocess.DEVNULL,
        "close_fds": True,
    }
    if sys.platform.startswith("win"):
        kwargs["creationflags"] = subprocess.DETACHED_PROCESS | subprocess.CREATE_NEW_PROCESS_GROUP
    else:
        kwargs["start_new_session"] = True
    try:
        proc = subprocess.Popen([str(exe), str(path)], **kwargs)
    except OSError as exc:
        return Launch(False, f"cannot start the rerun viewer {exe} ({exc.strerror or exc}); {how}")
    return Launch(True, f"rerun viewer started on {path} (pid {proc.pid})")
