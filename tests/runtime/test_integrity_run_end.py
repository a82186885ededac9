"""How a run ends on SIGTERM and on a full disk (issue 9), in both modes, through the real CLI.

SIGTERM is handled like Ctrl-C: exit 143, one line, the log finished with ``status = interrupted``,
no process and no temporary folder left. A full disk (a small tmpfs) ends the run with
``cosim: error: cannot write LOG: No space left on device`` and exit 1; the log stays readable to
its last complete chunk and every process ends.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from runtime_helpers import EXAMPLES, ROOT, assert_no_leftovers, cmdline, procs_with

pytestmark = pytest.mark.distributed

MODES = ["inprocess", "distributed"]


def _env(tmp_path: Path) -> dict[str, str]:
    tmp = tmp_path / "tmp"
    tmp.mkdir(exist_ok=True)
    # the run's temporary folders go here, so the test sees whether any is left behind
    return dict(os.environ, PYTHONPATH=str(ROOT), TMPDIR=str(tmp))


def _run_ids_of(parent: int) -> set[str]:
    out = set()
    for pid in procs_with(f"--parent-pid {parent}"):
        cmd = cmdline(pid).split()
        if "--run-id" in cmd:
            out.add(cmd[cmd.index("--run-id") + 1])
    return out


def _dense_scenario(tmp_path: Path) -> Path:
    """The observer example recording every step (a log that grows fast)."""
    text = (EXAMPLES / "paper_observer.toml").read_text().replace("every = 10 ", "every = 1  ")
    assert "every = 1 " in text
    p = tmp_path / "dense.toml"
    p.write_text(text)
    return p


@pytest.mark.parametrize("mode", MODES)
def test_sigterm_is_handled_like_ctrl_c(tmp_path, mode):
    from cosim.log import read_log

    out = tmp_path / "term.mcap"
    env = _env(tmp_path)
    p = subprocess.Popen([sys.executable, "-m", "cosim", "run", str(EXAMPLES / "paper_observer.toml"), "--mode", mode,
                          "--out", str(out), "--no-progress"], cwd=tmp_path, env=env,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    rids: set[str] = set()
    deadline = time.monotonic() + 180  # hang guard
    while time.monotonic() < deadline and p.poll() is None:
        rids |= _run_ids_of(p.pid)
        if out.exists() and out.stat().st_size > 30000 and (mode == "inprocess" or rids):
            break
        time.sleep(0.2)
    assert p.poll() is None, "the run ended before it could be terminated"
    p.send_signal(signal.SIGTERM)
    so, se = p.communicate(timeout=60)
    assert p.returncode == 143, se[-2000:]
    assert "Traceback" not in se, se[-3000:]
    errors = [ln for ln in se.splitlines() if ln.startswith("cosim: error:")]
    assert len(errors) == 1 and "terminated (SIGTERM)" in errors[0], se[-2000:]
    log = read_log(out)
    assert log.complete and log.summary["status"] == "interrupted", (log.summary, log.warnings)
    assert "SIGTERM" in log.summary["error"]
    for rid in rids:
        assert_no_leftovers(rid)
    assert not list((tmp_path / "tmp").iterdir()), list((tmp_path / "tmp").iterdir())


@pytest.fixture
def small_disk(tmp_path):
    d = tmp_path / "full"
    d.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=160k", "tmpfs", str(d)], capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a small tmpfs here: {r.stderr.strip() or r.returncode}")
    try:
        yield d
    finally:
        subprocess.run(["umount", "-l", str(d)], capture_output=True)


@pytest.mark.parametrize("mode", MODES)
def test_full_disk_is_a_named_error_and_ends_everything(tmp_path, small_disk, mode):
    from cosim.log import read_log

    out = small_disk / "run.mcap"
    env = _env(tmp_path)
    p = subprocess.Popen([sys.executable, "-m", "cosim", "run", str(_dense_scenario(tmp_path)), "--mode", mode,
                          "--out", str(out), "--no-progress"], cwd=tmp_path, env=env,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    rids: set[str] = set()
    deadline = time.monotonic() + 300  # hang guard: before the fix the process never exited
    while p.poll() is None and time.monotonic() < deadline:
        rids |= _run_ids_of(p.pid)
        time.sleep(0.2)
    if p.poll() is None:
        p.kill()
    so, se = p.communicate(timeout=30)
    assert p.returncode == 1, se[-3000:]
    assert "Traceback" not in se, se[-3000:]
    assert f"cosim: error: cannot write {out}: No space left on device" in se, se[-2000:]
    log = read_log(out)  # readable up to its last complete chunk
    assert log.meta["mode"] == mode and not log.complete
    for rid in rids:
        assert_no_leftovers(rid)
    assert not list((tmp_path / "tmp").iterdir())
