"""The temporary folder of a distributed run (``cosim-run-*``: node stderr files, Unix sockets, the
authentication dictionary), and the cleaning of those a killed run left behind.

A run removes its folder on every exit path it sees; a SIGKILLed ``cosim run`` sees none. So each
folder holds an ``owner`` file (the pid and start time of the process that made it), and every run
first removes the folders whose owner is gone (issue 21). A folder without that file (being made
right now, or by an older version) and another user's folders are left alone.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

PREFIX = "cosim-run-"
OWNER_FILE = "owner"


def _start_ticks(pid: int) -> str | None:
    """The start time of ``pid`` (``/proc/PID/stat`` field 22; with the pid it names one process)."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            return f.read().decode(errors="replace").rsplit(")", 1)[1].split()[19]
    except (OSError, IndexError):
        return None


def _owner_alive(text: str) -> bool:
    try:
        pid_s, ticks = text.split()
        pid = int(pid_s)
    except ValueError:
        return True  # not ours to judge
    now = _start_ticks(pid)
    if now is None or ticks == "None":  # no /proc here (or it was not readable): does the pid exist?
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return False
        except OSError:
            return True
        return True
    return now == ticks


def clean_stale(base: str | Path | None = None) -> list[Path]:
    """Remove the run folders in ``base`` (the temporary directory) whose owner process is gone; the
    removed paths. Bounded: one pass over the directory, no retries."""
    base = Path(base or tempfile.gettempdir())
    removed: list[Path] = []
    try:
        entries = list(base.glob(PREFIX + "*"))
    except OSError:
        return removed
    uid = os.getuid()
    for d in entries:
        try:
            if d.is_symlink() or not d.is_dir() or d.stat().st_uid != uid:
                continue
            text = (d / OWNER_FILE).read_text()
        except OSError:  # no owner file (being made, or an older version's), or gone meanwhile
            continue
        if _owner_alive(text):
            continue
        shutil.rmtree(d, ignore_errors=True)  # another run may be removing it at the same time
        if not d.exists():
            removed.append(d)
    return removed


def make_run_dir() -> tempfile.TemporaryDirectory:
    """A fresh run folder, with its ``owner`` file; stale folders of killed runs are removed first."""
    clean_stale()
    tmp = tempfile.TemporaryDirectory(prefix=PREFIX)
    pid = os.getpid()
    (Path(tmp.name) / OWNER_FILE).write_text(f"{pid} {_start_ticks(pid)}\n")
    return tmp


__all__ = ["OWNER_FILE", "PREFIX", "clean_stale", "make_run_dir"]
