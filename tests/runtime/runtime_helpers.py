"""Helpers for the distributed-runtime tests: every test that starts processes checks that none is
left behind (scan of ``/proc`` for the run id on the command line)."""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path


ROOT = Path(__file__).resolve().parents[2]
EXAMPLES = ROOT / "examples"


def procs_with(text: str) -> list[int]:
    """PIDs whose command line contains ``text`` (this process excluded)."""
    out = []
    me = os.getpid()
    for d in os.listdir("/proc"):
        if not d.isdigit() or int(d) == me:
            continue
        try:
            with open(f"/proc/{d}/cmdline", "rb") as f:
                cmd = f.read().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if text in cmd:
            out.append(int(d))
    return out


def cmdline(pid: int) -> str:
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            return f.read().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return ""


def assert_no_leftovers(run_id: str, timeout_s: float = 3.0) -> None:
    deadline = time.monotonic() + timeout_s
    left = procs_with(run_id)
    while left and time.monotonic() < deadline:
        time.sleep(0.05)
        left = procs_with(run_id)
    for pid in left:  # do not leak into other tests, but fail
        try:
            os.kill(pid, signal.SIGKILL)
        except OSError:
            pass
    assert not left, f"processes left behind for run {run_id}: {[cmdline(p) for p in left]}"




def with_manipulators(s, tables: str):
    """Scenario ``s`` with ``[[manipulators]]`` tables (TOML text) appended to its source: the manipulators
    reach the nodes and the log's scenario attachment like a file's would."""
    from cosim.scenario import parse_scenario

    return parse_scenario(s.source_text.rstrip() + "\n\n" + tables.strip() + "\n", s.path)
