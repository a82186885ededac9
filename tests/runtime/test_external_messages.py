"""`cosim node scheduler --external` says what it waits for, hints with its real endpoint and ends with the
per-follower summary `cosim run` prints."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import time

import pytest

from runtime_helpers import EXAMPLES, ROOT, assert_no_leftovers

pytestmark = pytest.mark.distributed


@pytest.mark.timeout(600)
def test_external_scheduler_waits_hints_and_summarises(tmp_path):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    secret = tmp_path / "run.secret"
    sched = subprocess.Popen([sys.executable, "-m", "cosim", "node", "scheduler", str(EXAMPLES / "paper_observer.toml"),
                              "--external", "--t-end", "0.05", "--listen", "tcp/127.0.0.1:0", "--secret-file",
                              str(secret), "-o", str(tmp_path / "ext.mcap")],
                             cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    worker = None
    try:
        lines = []
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline:  # hang guard only
            line = sched.stderr.readline()
            assert line, "".join(lines)
            lines.append(line)
            if line.startswith("cosim: waiting for 16 nodes: 0 ready"):
                break
        text = "".join(lines)
        rid = re.search(r"run id: (\S+)", text).group(1)
        hint = re.search(r"start nodes with: cosim node plant\|controller --agent NAME --run-id \S+ --connect (\S+) ",
                         text)
        assert hint and re.fullmatch(r"tcp/127\.0\.0\.1:\d+", hint.group(1)) and not hint.group(1).endswith(":0"), text
        assert "starting 16 nodes" not in text
        agents = ",".join(str(i) for i in range(1, 9))
        worker = subprocess.Popen([sys.executable, "-m", "cosim", "node", "worker", "--name", "0", "--plants", agents,
                                   "--controllers", agents, "--run-id", rid, "--connect", hint.group(1),
                                   "--secret-file", str(secret)], cwd=tmp_path, env=env, stdout=subprocess.DEVNULL,
                                  stderr=subprocess.PIPE, text=True)
        so, se = sched.communicate(timeout=300)
        assert sched.returncode == 0, se[-3000:]
        assert "cosim: waiting for 16 nodes: 16 ready" in se, se
        assert re.search(r"^50 steps in \S+ s \(", so, flags=re.M), so
        for i in range(1, 7):  # the followers of the example
            assert f"  follower {i}: distance to the leaders' hull at t_end = " in so, so
        assert worker.wait(60) == 0
    finally:
        for p in (sched, worker):
            if p is not None and p.poll() is None:
                p.kill()
                p.wait(10)
    assert_no_leftovers(rid)
