"""The example nodes (examples/nodes/plant.py and controller.py, written from docs/PROTOCOL.md without
cosim) replace plant 3 and controller 3 in a run with hand-started nodes; the log equals the in-process log."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
import uuid

import pytest
from protocol_helpers import EXAMPLES, ROOT

pytestmark = pytest.mark.distributed


def _wait_accepting(port: int, proc, timeout_s: float = 120.0) -> None:
    """Until 127.0.0.1:port accepts a connection (a hang guard bounds it; the scheduler must live)."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=1.0):
                return
        except OSError:
            assert proc.poll() is None, proc.stderr.read()[-2000:]
            assert time.monotonic() < deadline, "the scheduler never listened"
            time.sleep(0.05)


@pytest.mark.parametrize("examples", [("plant",), ("plant", "controller")])
def test_example_nodes_replace_agent_3(tmp_path, short_observer, examples):
    from cosim.analysis.compare import compare_logs
    from cosim.inprocess import run_inprocess
    from cosim.runtime.integrity import new_secret, write_secret_file
    from cosim.runtime.transport import free_tcp_port

    run_id = f"example-{uuid.uuid4().hex[:8]}"
    hub = f"tcp/127.0.0.1:{free_tcp_port()}"
    out = tmp_path / "dist.mcap"
    secret = str(tmp_path / "run.secret")  # the run secret (integrity tags), handed to every node
    write_secret_file(secret, new_secret())
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    others = [a for a in short_observer.agent_names if a != "3"]
    cmds = {
        "scheduler": [sys.executable, "-m", "cosim", "node", "scheduler", str(EXAMPLES / "paper_observer.toml"),
                      "--external", "--listen", hub, "--run-id", run_id, "--t-end", "0.03", "--out", str(out),
                      "--startup-timeout", "120", "--no-progress", "--secret-file", secret],
        # every other node in one worker process (same keys and messages as one process per node)
        "worker": [sys.executable, "-m", "cosim", "node", "worker", "--name", "rest", "--plants", ",".join(others),
                   "--controllers", ",".join(others if "controller" in examples else short_observer.agent_names),
                   "--run-id", run_id, "--connect", hub, "--secret-file", secret],
    }
    for role in examples:
        cmds[f"example {role} 3"] = [sys.executable, str(EXAMPLES / "nodes" / f"{role}.py"), "--agent", "3",
                                     "--run-id", run_id, "--connect", hub, "--secret-file", secret, "--timeout", "300"]
    procs = {}
    try:
        for name, cmd in cmds.items():
            procs[name] = subprocess.Popen(cmd, cwd=tmp_path, env=env, stdin=subprocess.DEVNULL,
                                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                           start_new_session=True)
            if name == "scheduler":  # nodes are started once the hub accepts (docs/PROTOCOL.md, Connecting)
                _wait_accepting(int(hub.rsplit(":", 1)[1]), procs[name])
        procs["scheduler"].wait(300)  # a hang guard only
        for name in procs:
            procs[name].wait(60)
    finally:
        for p in procs.values():
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait(10)
    said = {name: p.communicate()[1][-1500:] for name, p in procs.items()}
    assert all(p.returncode == 0 for p in procs.values()), {n: (procs[n].returncode, said[n]) for n in procs}
    run_inprocess(short_observer, out=tmp_path / "ref.mcap", progress=False)
    # equal to round-off: the examples step with numpy's matrix products (BLAS kernels may fuse
    # multiply-adds), the project's nodes with plain float arithmetic, so the last bits may differ
    c = compare_logs(out, tmp_path / "ref.mcap", atol=1e-12, rtol=0.0)
    assert c.passed, (c.missing_in_a, c.missing_in_b, [(f.agent, f.signal, f.max_abs) for f in c.failures])
