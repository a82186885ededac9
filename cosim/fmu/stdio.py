"""Keep FMU output off stdout: a native FMU (printf) or a Python FMU (print) writes to file descriptor 1,
which would corrupt a machine-readable stdout (``cosim run --json``). ``StdoutToStderr`` points fd 1 at
stderr while FMUs run in this process and restores it afterwards (``sys.stdout`` is flushed both ways)."""

from __future__ import annotations

import os
import sys


class StdoutToStderr:
    """Context manager: fd 1 -> fd 2 inside the block (no-op if either is not a real descriptor)."""

    def __init__(self) -> None:
        self._saved: int | None = None

    def __enter__(self) -> StdoutToStderr:
        try:
            sys.stdout.flush()
            self._saved = os.dup(1)
            os.dup2(2, 1)
        except (OSError, ValueError, AttributeError):  # no real fd 1/2 (embedded or closed): nothing to guard
            self._saved = None
        return self

    def __exit__(self, *exc) -> None:
        if self._saved is None:
            return
        try:
            sys.stdout.flush()
        except (OSError, ValueError):
            pass  # the FMU's output went to stderr; restoring fd 1 below is what matters
        os.dup2(self._saved, 1)
        os.close(self._saved)
        self._saved = None
