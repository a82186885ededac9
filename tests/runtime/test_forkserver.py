"""The fork server that launched runs start their node processes from (cosim.runtime.forkserver): fork-safe
(no thread in the server), each node a process of its own as an exec'd one would be, and the exec launch
(COSIM_LAUNCH=exec) giving the same log."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest

from runtime_helpers import EXAMPLES, ROOT, assert_no_leftovers, cmdline

pytestmark = pytest.mark.distributed


def _threads(pid: int) -> int:
    return len(os.listdir(f"/proc/{pid}/task"))


def test_the_server_has_one_thread_and_reports_its_childrens_statuses(tmp_path):
    """fork() copies only the calling thread: the server must have no other after its imports. A child's
    status arrives as Popen would give it: an exit code, or minus the signal."""
    from cosim.runtime import integrity as I
    from cosim.runtime.forkserver import ForkServerClient
    from cosim.runtime.launch import child_env

    env = child_env({I.SECRET_ENV: I.encode_secret(I.new_secret())})
    client = ForkServerClient(env, tmp_path / "server.log", label="fs-test-run")
    try:
        # a launched node's command line that fails at once (no run secret): exit status 2, with its message
        env_less = ["node", "plant", "--agent", "1", "--run-id", "fs-test-run", "--connect", "tcp/127.0.0.1:9",
                    "--secret-env", "COSIM_NO_SUCH_VARIABLE", "--parent-pid", str(os.getpid())]
        bad = client.spawn(env_less, tmp_path / "bad.log")
        assert _threads(client.proc.pid) == 1
        assert bad.wait(120) == 2
        assert "no run secret" in (tmp_path / "bad.log").read_text()
        # one that waits (for a scheduler that never comes): named by its command line, then killed
        waiting = ["node", "controller", "--agent", "2", "--run-id", "fs-test-run", "--connect", "tcp/127.0.0.1:9",
                   "--startup-timeout", "300", "--parent-pid", str(os.getpid())]
        waiter = client.spawn(waiting, tmp_path / "wait.log")
        deadline = time.monotonic() + 60
        while "node controller --agent 2" not in cmdline(waiter.pid) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert "node controller --agent 2 --run-id fs-test-run" in cmdline(waiter.pid)
        assert os.getpgid(waiter.pid) == waiter.pid  # its own process group, like an exec'd node
        os.kill(waiter.pid, signal.SIGKILL)
        assert waiter.wait(60) == -signal.SIGKILL
        assert _threads(client.proc.pid) == 1
    finally:
        client.close()
    assert client.proc.returncode == 0
    assert_no_leftovers("fs-test-run")


def test_exec_launch_gives_the_same_log_as_fork(tmp_path):
    """COSIM_LAUNCH=exec (a new interpreter per node; the default where fork is not used) against the default."""
    from cosim.analysis.compare import compare_logs

    env = dict(os.environ, PYTHONPATH=str(ROOT))
    for method in ("fork", "exec"):
        r = subprocess.run([sys.executable, "-m", "cosim", "run", str(EXAMPLES / "paper_observer.toml"), "--t-end",
                            "0.3", "--out", str(tmp_path / f"{method}.mcap"), "--no-progress"],
                           env=dict(env, COSIM_LAUNCH=method), capture_output=True, text=True, timeout=600)
        assert r.returncode == 0, r.stderr[-3000:]
    c = compare_logs(tmp_path / "fork.mcap", tmp_path / "exec.mcap", atol=0.0, rtol=0.0)
    assert c.passed, [(f.agent, f.signal, f.max_abs) for f in c.failures]


def test_a_bad_launch_method_is_named(monkeypatch):
    from cosim.errors import OptionsError
    from cosim.runtime.launch import launch_method

    monkeypatch.setenv("COSIM_LAUNCH", "spawn")
    with pytest.raises(OptionsError, match="COSIM_LAUNCH='spawn': use 'fork' or 'exec'"):
        launch_method()
