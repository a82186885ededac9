"""Suite-wide hooks.

Native libraries that this suite loads into the pytest process (FMU binaries, pythonfmu's embedded
interpreter bridge, the Zenoh runtime) may crash in their own teardown at interpreter exit, after every
test has passed and every file has been closed ("corrupted double-linked list" was seen once in 3 full
runs). The verdict is pytest's, so the process ends with pytest's exit status right after the report,
without running native library teardown.
"""

from __future__ import annotations

import os
import sys

_exit_status: int | None = None


def pytest_sessionfinish(session, exitstatus) -> None:
    global _exit_status
    _exit_status = int(exitstatus)


def pytest_unconfigure(config) -> None:
    if _exit_status is None:
        return
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(_exit_status)
