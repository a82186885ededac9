"""``cosim design`` for people: tables on stdout (no JSON line), each phase announced on stderr without a
terminal (a line each), ``--json`` unchanged and alone on stdout."""

from __future__ import annotations

import json
import os
import pty
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _design(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "cosim", "design", str(ROOT / "examples" / "paper_observer.toml"),
                           *args], capture_output=True, text=True, timeout=600, cwd=ROOT, check=False)


def test_design_text_is_tables_and_progress_goes_to_stderr() -> None:
    r = _design()
    assert r.returncode == 0, r.stderr
    out = r.stdout
    assert "{\"" not in out and "bounds: {" not in out  # no JSON dump
    assert max(len(line) for line in out.splitlines()) <= 100
    lines = out.splitlines()
    head = next(i for i, line in enumerate(lines) if line.startswith("  bound "))
    rows = {line.split()[0]: line.split() for line in lines[head + 1:head + 7]}
    assert rows["theorem4.static"][1] == "4.531" and rows["theorem4.static"][-1] == "yes"
    assert "step check: h = 0.001 s: ok" in out
    # no terminal: one plain line per phase on stderr, nothing of it on stdout
    assert "cosim: graph analysis and LMI design ..." in r.stderr and "cosim: macro-step advisor ..." in r.stderr
    assert "cosim:" not in out
    quiet = _design("--no-progress")
    assert quiet.returncode == 0 and quiet.stderr == "" and quiet.stdout == out


def test_design_json_is_everything() -> None:
    r = _design("--json")
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    assert d["bounds"]["applies"] == "theorem4" and d["step_check"]["level"] == "ok"
    assert d["graph"]["followers"] == ["1", "2", "3", "4", "5", "6"]


def test_design_progress_on_a_terminal_is_one_rewritten_line() -> None:
    """stderr a terminal: the phase and its elapsed seconds on one line (carriage returns), cleared at the end."""
    from cosim.cli.design_cmd import Phases

    master, slave = pty.openpty()
    with open(slave, "w", closefd=True) as tty:
        ph = Phases(True, stream=tty)
        assert ph.tty
        ph.phase("macro-step advisor")
        deadline = time.monotonic() + 30.0
        got = b""
        while b"macro-step advisor ... " not in got and time.monotonic() < deadline:  # hang guard only
            got += os.read(master, 1024)
        ph.close()
    os.close(master)
    assert b"\rcosim: macro-step advisor ... " in got and b"\n" not in got
