"""How a run ends when it is told to stop or cannot write its log (shared by every runner).

* **SIGTERM is Ctrl-C**: :func:`sigterm_as_interrupt` makes SIGTERM raise :class:`Terminated` (a
  ``KeyboardInterrupt``) in the main thread, so the runners' Ctrl-C path runs: every process and
  thread ended, the log finished with ``status = interrupted``, temporary folders removed; the CLI
  then exits 143 (128 + SIGTERM) with one line.
* **Between steps**: while a runner steps (the in-process loop, the scheduler's loop),
  :class:`StopBetweenSteps` holds Ctrl-C and SIGTERM until the loop checks, so the exception never
  lands inside a log write.
* **A full disk** (or another write error of the log) is a :class:`LogWriteError`
  (``cannot write LOG: No space left on device``): the runner stops, ends everything it started and
  closes what it can of the log; the file stays readable to its last complete chunk
  (:mod:`cosim.log.reader` reads truncated files).
"""

from __future__ import annotations

import errno
import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from cosim.errors import CosimError

#: errno values that mean "the log cannot be written", whatever the call that hit them
WRITE_ERRNOS = {errno.ENOSPC, errno.EDQUOT, errno.EFBIG, errno.EIO, errno.EROFS}


class Terminated(KeyboardInterrupt):
    """The process received SIGTERM (handled like Ctrl-C; exit status 143)."""

    signum = signal.SIGTERM


class LogWriteError(CosimError, OSError):
    """The run log cannot be written (disk full, quota, I/O error); names the file and the cause."""

    def __init__(self, path: str | Path | None, cause: OSError) -> None:
        self.path, self.cause = path, cause
        why = cause.strerror or str(cause)
        super().__init__(cause.errno, f"cannot write {path if path is not None else 'the log'}: {why}")

    def __str__(self) -> str:
        return self.strerror or ""


def is_write_error(exc: BaseException | None) -> bool:
    return isinstance(exc, LogWriteError) or (isinstance(exc, OSError) and exc.errno in WRITE_ERRNOS)


def as_write_error(exc: BaseException, path: str | Path | None) -> BaseException:
    """``exc`` as a :class:`LogWriteError` when it is one (else unchanged)."""
    if isinstance(exc, LogWriteError) or not is_write_error(exc):
        return exc
    return LogWriteError(path, exc)  # type: ignore[arg-type]


def interrupt_reason(exc: BaseException) -> str:
    return "interrupted (SIGTERM)" if isinstance(exc, Terminated) else "interrupted (Ctrl-C)"


def _raise_terminated(signum: int, frame: Any) -> None:
    raise Terminated()


@contextmanager
def sigterm_as_interrupt() -> Iterator[None]:
    """Within the block (main thread only), SIGTERM raises :class:`Terminated`."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGTERM, _raise_terminated)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


def handle_sigterm() -> None:
    """From now on (main thread of a command-line process), SIGTERM raises :class:`Terminated`."""
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _raise_terminated)


class StopBetweenSteps:
    """Ctrl-C and SIGTERM while a runner steps, honoured between steps.

    Within the block (main thread only), the signal only records itself; the runner calls :meth:`check`
    once per step, which raises ``KeyboardInterrupt`` (:class:`Terminated` for SIGTERM) there. An
    exception raised at an arbitrary bytecode could land inside a log write and leave a half-written
    record for the file's end to build on. A second signal raises at once (a step that never returns
    can still be interrupted). Only signals that would raise anyway are taken over: the default SIGINT
    handler, and SIGTERM after :func:`handle_sigterm`.
    """

    def __init__(self) -> None:
        self.pending: int | None = None
        self._old: dict[int, Any] = {}

    def __enter__(self) -> StopBetweenSteps:
        if threading.current_thread() is threading.main_thread():
            for sig, raising in ((signal.SIGINT, signal.default_int_handler), (signal.SIGTERM, _raise_terminated)):
                old = signal.getsignal(sig)
                if old is raising:
                    self._old[sig] = old
                    signal.signal(sig, self._on_signal)
        return self

    def __exit__(self, *exc: Any) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)
        self._old.clear()

    def _on_signal(self, signum: int, frame: Any) -> None:
        if self.pending is not None:
            raise self._exception(signum)
        self.pending = signum

    @staticmethod
    def _exception(signum: int) -> KeyboardInterrupt:
        return Terminated() if signum == signal.SIGTERM else KeyboardInterrupt()

    def check(self) -> None:
        """Raise the stop requested since the last step, if any."""
        if self.pending is not None:
            raise self._exception(self.pending)


def close_log(log: Any) -> LogWriteError | None:
    """Finish and close ``log`` (a :class:`~cosim.log.writer.RunLogWriter`); on a write error, make
    sure the file descriptor is closed anyway and return the error (the caller reports it)."""
    if log is None:
        return None
    try:
        log.close()
        return None
    except OSError as exc:
        stream = getattr(log, "_stream", None)
        try:
            if stream is not None:
                stream.close()
        except OSError:  # documented teardown: the first write error is the one reported
            pass
        return LogWriteError(getattr(log, "path", None), exc)


__all__ = ["LogWriteError", "StopBetweenSteps", "Terminated", "WRITE_ERRNOS", "as_write_error", "close_log",
           "handle_sigterm", "interrupt_reason", "is_write_error", "sigterm_as_interrupt"]
