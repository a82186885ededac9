"""Stack dumps of a suspect node process, for the failure detector (``docs/PROTOCOL.md``, section 6).

Every node process arms :func:`arm`: on ``SIGUSR1`` Python's :mod:`faulthandler` writes the stack of
every thread to the process's stderr (the node's stderr file for a launched node). It does so from
the signal handler, without the GIL, so it shows where each thread is even when the process is stuck
in native code or one thread holds the GIL. When the scheduler first suspects a process (heartbeats
missing, a step far too long), :class:`StackDumps` sends the signal, then reads what was appended to
that file; the text goes into the log (an event) and into the run's error if the run fails.
"""

from __future__ import annotations

import os
import signal
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

DUMP_SIGNAL = signal.SIGUSR1
#: how long to wait for a dump to appear before giving up on it [s] (a starved process may take a while)
DUMP_WAIT_S = 10.0
#: a dump is complete once the file stopped growing this long [s]
DUMP_SETTLE_S = 0.2
#: the most of a dump kept for the log and the error [characters]
DUMP_MAX_CHARS = 6000


def arm() -> None:
    """In a node process: dump every thread's stack to stderr on ``SIGUSR1`` (idempotent)."""
    import faulthandler

    try:
        faulthandler.register(DUMP_SIGNAL, file=sys.stderr, all_threads=True, chain=False)
    except (AttributeError, ValueError, OSError, RuntimeError):  # pragma: no cover - no SIGUSR1, no stderr fd
        pass


def own_stacks() -> str:
    """Every thread's stack in this process (the scheduler's side of a suspicion), as faulthandler writes it."""
    import faulthandler
    import tempfile

    with tempfile.TemporaryFile() as f:
        faulthandler.dump_traceback(f, all_threads=True)
        f.seek(0)
        text = f.read().decode(errors="replace").strip()
    return text if len(text) <= DUMP_MAX_CHARS else text[:DUMP_MAX_CHARS] + "\n  ..."


@dataclass
class _Request:
    pid: int
    path: Path
    offset: int
    asked: float
    why: str
    size: int = -1
    grown: float = 0.0
    text: str = ""
    done: bool = False
    logged: bool = False


@dataclass
class StackDumps:
    """Asks processes for a dump (once each) and collects what they write, without blocking."""

    requests: dict[str, _Request] = field(default_factory=dict)

    def ask(self, name: str, pid: int, path: Path | None, why: str) -> bool:
        """Send ``SIGUSR1`` to ``pid`` (process ``name``) unless asked before; ``path`` is its stderr file."""
        if name in self.requests or path is None:
            return False
        try:
            offset = path.stat().st_size
        except OSError:
            return False
        try:
            os.kill(pid, DUMP_SIGNAL)
        except OSError:  # gone meanwhile: the exit rules name it
            return False
        self.requests[name] = _Request(pid, path, offset, time.monotonic(), why)
        return True

    def poll(self, now: float | None = None, final: bool = False) -> list[tuple[str, str, str]]:
        """``(name, why, dump)`` of the dumps completed since the last call (``final``: the run ends,
        take what has come of the others too)."""
        now = time.monotonic() if now is None else now
        out = []
        for name, r in self.requests.items():
            if r.done:
                continue
            try:
                size = r.path.stat().st_size
            except OSError:
                r.done = True
                continue
            if size != r.size:
                r.size, r.grown = size, now
            settled = size > r.offset and now - r.grown >= DUMP_SETTLE_S
            if settled or final or now - r.asked > DUMP_WAIT_S:
                r.text = _read(r.path, r.offset, size)
                r.done = True
                if r.text:
                    out.append((name, r.why, r.text))
        return out

    def text(self, name: str) -> str:
        """The dump of ``name`` collected so far (read now if it is not complete yet)."""
        r = self.requests.get(name)
        if r is None:
            return ""
        if not r.done:
            try:
                r.text = _read(r.path, r.offset, r.path.stat().st_size)
            except OSError:
                pass
        return r.text


def _read(path: Path, offset: int, size: int) -> str:
    """What the process wrote from ``offset`` to ``size`` (the stack part of it), at most DUMP_MAX_CHARS."""
    try:
        with open(path, "rb") as f:
            f.seek(offset)
            data = f.read(max(0, size - offset)).decode(errors="replace")
    except OSError:
        return ""
    start = data.find("Thread 0x")
    cur = data.find("Current thread 0x")
    if start < 0 or (0 <= cur < start):
        start = cur
    text = (data[start:] if start >= 0 else data).strip()
    return text if len(text) <= DUMP_MAX_CHARS else text[:DUMP_MAX_CHARS] + "\n  ..."


__all__ = ["DUMP_SIGNAL", "DUMP_WAIT_S", "StackDumps", "arm", "own_stacks"]
