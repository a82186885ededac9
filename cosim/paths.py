"""Output paths checked before any work starts.

Every command that writes (``cosim run --out``, ``analyze --plots/--html``, ``export --csv/--parquet``,
``layout -o``, a study folder) calls one of these first, so that a read-only directory or a file in
the way ends the command with one line (``cosim: error: cannot write LOG: <reason>``) before a
design is computed or a node process is started, instead of a traceback after the run.

A check *probes* the directory: it creates and removes a temporary file there, which is the only
test that also holds for root (who passes every permission bit but not a read-only mount) and for
network file systems. Missing parent directories are created only where the command documents it
(``create_parents=True``: the run log, figure and export folders).
"""

from __future__ import annotations

import errno
import os
import tempfile
from pathlib import Path

from cosim.errors import CosimError

__all__ = ["OutputPathError", "check_output_dir", "check_output_file"]


class OutputPathError(CosimError, ValueError):
    """An output path that cannot be written; the message is ``cannot write WHAT: reason``."""

    def __init__(self, what: str, path: Path, reason: str) -> None:
        self.what, self.path, self.reason = what, path, reason
        super().__init__(f"cannot write {what}: {reason}")


def _reason(exc: OSError, where: Path) -> str:
    if exc.errno in (errno.EROFS,):
        return f"{where} is on a read-only file system"
    if exc.errno in (errno.EACCES, errno.EPERM):
        return f"{where} is not writable (permission denied)"
    if exc.errno == errno.ENOSPC:
        return f"no space left on the device of {where}"
    return f"{where}: {exc.strerror or exc}"


def _first_existing(path: Path) -> Path:
    p = path
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def _blocking_file(path: Path) -> Path | None:
    """The nearest ancestor of ``path`` that exists and is not a directory (a file in the way)."""
    p = _first_existing(path)
    return p if p.exists() and not p.is_dir() else None


def _probe_dir(directory: Path, what: str) -> None:
    try:
        with tempfile.NamedTemporaryFile(dir=directory, prefix=".cosim-write-check-"):
            pass
    except OSError as exc:
        raise OutputPathError(what, directory, _reason(exc, directory)) from None


def _make_dirs(directory: Path, what: str, create: bool) -> None:
    blocker = _blocking_file(directory)
    if blocker is not None:
        raise OutputPathError(what, directory, f"{blocker} is a file, not a directory")
    if directory.is_dir():
        return
    if not create:
        raise OutputPathError(what, directory, f"directory {directory} does not exist")
    base = _first_existing(directory)
    _probe_dir(base, what)
    try:
        directory.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputPathError(what, directory, _reason(exc, directory)) from None


def check_output_file(path: str | Path, what: str | None = None, *, create_parents: bool = True) -> Path:
    """Check that the file ``path`` can be created (or replaced); returns it as a ``Path``.

    ``what`` names it in the message (default: the path). Raises :class:`OutputPathError` when a
    parent is a file, the directory is read-only or missing (``create_parents=False``), or ``path``
    is a directory. Creates the missing parents when ``create_parents`` (the file itself is not
    created).
    """
    p = Path(path)
    what = what or str(p)
    if p.is_dir():
        raise OutputPathError(what, p, f"{p} is a directory")
    _make_dirs(p.parent if str(p.parent) else Path("."), what, create_parents)
    if p.exists() and not os.access(p, os.W_OK):
        raise OutputPathError(what, p, f"{p} exists and is not writable")
    _probe_dir(p.parent, what)
    return p


def check_output_dir(path: str | Path, what: str | None = None, *, create: bool = True) -> Path:
    """Check that files can be written into the directory ``path`` (created with its parents when
    ``create``); returns it as a ``Path``. Raises :class:`OutputPathError` otherwise."""
    p = Path(path)
    what = what or str(p)
    if p.exists() and not p.is_dir():
        raise OutputPathError(what, p, f"{p} is a file, not a directory")
    _make_dirs(p, what, create)
    _probe_dir(p, what)
    return p
