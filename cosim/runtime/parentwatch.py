"""The child side of a launched node process: it cannot outlive the process that launched it.

``PR_SET_PDEATHSIG`` (SIGKILL when its parent dies: the launching process, or the fork server, which has it to
the launching process), an immediate exit if the launching process is already gone, and a watchdog on stdin
(a pipe from the launching process: EOF means it is gone). Used by ``cosim node`` (given ``--parent-pid``) and by
the fork server (:mod:`cosim.runtime.forkserver`); the parent side is :mod:`cosim.runtime.launch`. A module of its
own so that the node entry point and the fork server need not import the launcher (which imports them).
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys
import threading

__all__ = ["PR_SET_PDEATHSIG", "die_with_parent", "die_with_parent_signal"]

PR_SET_PDEATHSIG = 1


def _parent_of(pid: int) -> int | None:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return int(f.read().rsplit(")", 1)[1].split()[1])
    except (OSError, ValueError, IndexError):
        return None


def die_with_parent_signal(parent_pid: int) -> None:
    """In a child: get SIGKILL when its parent dies; exit now if the launching process ``parent_pid`` is
    already gone. That process is the parent (exec launch) or the parent's parent (a node forked by the
    run's fork server, which itself dies with the launching process)."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    except (OSError, AttributeError):  # pragma: no cover - not Linux
        pass
    ppid = os.getppid()
    if ppid != parent_pid and _parent_of(ppid) != parent_pid:
        sys.exit(3)


def die_with_parent(parent_pid: int | None) -> None:
    """In a child: get SIGKILL when the parent dies; exit now if it is already gone; and exit when
    stdin (a pipe from the launching process) reaches EOF."""
    if parent_pid is None:
        return
    die_with_parent_signal(parent_pid)

    def watch_stdin() -> None:
        try:
            while True:
                data = os.read(0, 1024)
                if not data:
                    break
        except OSError:
            pass
        # the parent is gone: nobody is left to report to, and the main thread may be blocked in a native
        # call (an FMU step, a Zenoh wait) that no Python exception reaches; this ends the process as the
        # PR_SET_PDEATHSIG SIGKILL above would
        os._exit(3)

    if not os.isatty(0):
        threading.Thread(target=watch_stdin, name="cosim-stdin-watchdog", daemon=True).start()


