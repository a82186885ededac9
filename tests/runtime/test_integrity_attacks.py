"""Attacks on a stepping distributed run by a local stranger (issue 9), with real node processes.

The stranger has what ``ps`` shows (run id, every node's ``--listen`` port, the scheduler's endpoint)
and an ordinary Zenoh session, but not the run secret. Whatever it publishes must be dropped: the run
ends ``completed`` with a log equal to the in-process log, the drops are counted as ``rejected``
events (which proves the forged messages did arrive), and nothing prints a traceback.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from runtime_helpers import EXAMPLES, ROOT, assert_no_leftovers, cmdline

pytestmark = pytest.mark.distributed

T_END = 0.3


def _inprocess_log(s, path):
    from cosim.inprocess import run_inprocess

    run_inprocess(s, out=path, progress=False)
    return path


def _assert_same(a, b):
    from cosim.analysis.compare import compare_logs

    c = compare_logs(a, b, atol=1e-9, rtol=1e-9)
    assert c.passed, (c.missing_in_a, c.missing_in_b, [(f.agent, f.signal, f.max_abs, f.note) for f in c.failures])


def _stranger(endpoint: str, peer: bool):
    """An ordinary Zenoh session (no run secret) connected to ``endpoint``."""
    from cosim.runtime.transport import NetworkOptions, Transport

    return Transport("stranger", NetworkOptions(mode="peer" if peer else "client", connect=(endpoint,)))


def _listen_port_of(pids: list[int], role_agent: str) -> str:
    for pid in pids:
        cmd = cmdline(pid)
        if f"node {role_agent} " in cmd or cmd.endswith(f"node {role_agent}"):
            m = re.search(r"--listen (tcp/127\.0\.0\.1:\d+)", cmd)
            assert m, cmd
            return m.group(1)
    raise AssertionError(f"no process {role_agent} among {[cmdline(p) for p in pids]}")


def _rejected(log_path) -> list[dict]:
    from cosim.log import read_log

    return [e for e in read_log(log_path).events if e.get("kind") == "rejected"]


def _no_tracebacks(capfd, node_logs: Path) -> None:
    err = capfd.readouterr().err
    assert "Traceback" not in err, err[-3000:]
    for f in node_logs.glob("*.log"):
        text = f.read_text(errors="replace")
        assert "Traceback" not in text, (f.name, text[-2000:])


def _run_attacked(tmp_path, scenario, attack):
    """Run ``scenario`` distributed; ``attack(info)`` runs once every node is ready, before the
    first grant (so a forged y for step 0 would beat the real one), and again from a thread while
    the run steps."""
    import threading

    from cosim.runtime import run_distributed

    out = tmp_path / "attacked.mcap"
    info: dict = {}
    threads = []

    def on_started(i):
        info.update(i)
        attack(i, 0)
        th = threading.Thread(target=attack, args=(i, 1), daemon=True)
        th.start()
        threads.append(th)

    result = run_distributed(scenario, out=out, progress=False, on_started=on_started,
                             node_log_dir=tmp_path / "nodes")
    for th in threads:
        th.join(30)
    assert_no_leftovers(info["run_id"])
    return result, out, info


def test_injected_measurements_and_forged_control_through_a_node_port_are_dropped(tmp_path, paper_observer, capfd):
    """The issue's first attack: y_1 = 1000 for the next 1000 steps on cosim/R/agent/1/y through
    controller 1's own port, plus a forged STOP, a one-message GRANT, a NaN y and garbage."""
    from cosim.runtime import protocol as P

    s = paper_observer.with_overrides(t_end=T_END)
    sessions = []

    def attack(info, round_):
        keys = info["keys"]
        port = _listen_port_of(info["pids"], "controller --agent 1")
        z = _stranger(port, peer=True)
        sessions.append(z)
        time.sleep(0.3)  # the link is up (a peer connects in the background)
        for k in range(0, 1000, 1 if round_ == 0 else 10):
            z.put(keys.y("1"), P.encode_data(k, np.array([1000.0])))
        z.put(keys.y("1"), P.encode_data(1, np.array([np.nan])))
        z.put(keys.stop, P.encode_control(P.Kind.STOP, 0, "controller 1 died"))
        z.put(keys.grant, b"\x01\x02\x03\x04")
        z.put(keys.grant, P.encode_control(P.Kind.GRANT, 10**9))
        z.put(keys.u("1"), P.encode_data(5, np.array([1.0])))
        time.sleep(0.3)  # delivered before the run goes on

    try:
        result, out, _ = _run_attacked(tmp_path, s, attack)
    finally:
        for z in sessions:
            z.close()
    _assert_same(out, _inprocess_log(s, tmp_path / "ref.mcap"))
    from cosim.log import read_log

    log = read_log(out)
    assert log.complete and log.summary["status"] == "completed"
    rej = _rejected(out)
    at_c1 = [e for e in rej if e["at"] == "controller-1" and e["key"].endswith("/agent/1/y")]
    assert at_c1 and sum(e["count"] for e in at_c1) >= 1000, rej
    assert all(e["sender"] == "plant 1" and "bad MAC" in e["reason"] for e in at_c1), at_c1
    assert any(e["key"].endswith("/ctl/stop") for e in rej) and any(e["key"].endswith("/ctl/grant") for e in rej), rej
    assert int(log.summary["rejected_messages"]) == sum(e["count"] for e in rej)
    assert any("integrity check" in w for w in result.warnings)
    _no_tracebacks(capfd, tmp_path / "nodes")


def test_forged_completion_fail_and_malformed_messages_at_the_scheduler_are_dropped(tmp_path, paper_observer, capfd):
    """The issue's second attack: a client of the scheduler's port reads the CONFIG and sends one ACK
    per node claiming the last step with every record 42.0; plus a forged FAIL naming controller 3
    and malformed messages. The run must not end early with invented values."""
    from cosim.runtime import protocol as P

    s = paper_observer.with_overrides(t_end=T_END)
    sessions = []

    def attack(info, round_):
        keys = info["keys"]
        z = _stranger(info["connect"][0], peer=False)
        sessions.append(z)
        # protocol 2: a request without a challenge gets an error naming the versions; with one, the
        # stranger can read CONFIG (it cannot forge it)
        assert z.get(keys.config, timeout_s=5.0) is None and "protocol 2" in (z.last_error or ""), z.last_error
        replies = [r for r in z.session.get(keys.config, payload=bytes(16), timeout=5.0) if r.ok is not None]
        assert replies and b'"session"' in replies[0].ok.payload.to_bytes()
        steps = s.steps
        for (role, agent), ready in info["ready"].items():
            rec_len = sum(d for _, d in ready["records"])
            z.put(keys.node(role, agent), P.encode_ack(steps, np.zeros((1, 2)), np.array([steps]),
                                                       np.full((1, rec_len), 42.0)))
        z.put(keys.node("controller", "3"), P.encode_control(P.Kind.FAIL, 4242, "controller 3 exploded"))
        z.put(keys.node("process", "plant-1"), b"\x00\x01\x02")
        z.put(keys.node("plant", "2"), P.encode_control(P.Kind.READY, -1, "{not json"))
        z.put(keys.node("plant", "2"), P.encode_heartbeat(3, 1e9, 1))
        z.put(keys.root + "/node/x", b"cz")
        time.sleep(0.3)

    try:
        result, out, _ = _run_attacked(tmp_path, s, attack)
    finally:
        for z in sessions:
            z.close()
    assert result.steps == s.steps
    _assert_same(out, _inprocess_log(s, tmp_path / "ref.mcap"))
    rej = _rejected(out)
    at_sched = {e["key"].split("/node/")[-1]: e for e in rej if e["at"] == "scheduler"}
    assert "controller/3" in at_sched and "plant/1" in at_sched and "process/plant-1" in at_sched, rej
    assert at_sched["controller/3"]["sender"] == "controller 3"
    _no_tracebacks(capfd, tmp_path / "nodes")


def test_hand_started_worker_with_the_secret_file_or_variable(tmp_path):
    """docs/DISTRIBUTED.md: the scheduler writes the run secret (0600) and prints how to start nodes;
    a node given the secret (file or environment variable) joins; one without it is refused (exit 2)."""
    from cosim.runtime.transport import free_tcp_port

    port = free_tcp_port()
    secret = tmp_path / "run.secret"
    out = tmp_path / "hand.mcap"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    env.pop("COSIM_RUN_SECRET", None)
    sched = subprocess.Popen([sys.executable, "-m", "cosim", "node", "scheduler", str(EXAMPLES / "paper_observer.toml"),
                              "--external", "--t-end", str(T_END), "--listen", f"tcp/127.0.0.1:{port}",
                              "--secret-file", str(secret), "-o", str(out), "--no-progress"],
                             cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    procs = [sched]
    try:
        lines = []
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:  # hang guard only
            line = sched.stderr.readline()
            if not line:
                break
            lines.append(line)
            if line.startswith("start nodes with:"):
                break
        text = "".join(lines)
        rid = re.search(r"run id: (\S+)", text).group(1)
        assert f"--secret-file {secret}" in text, text
        assert (secret.stat().st_mode & 0o777) == 0o600
        args = ["--run-id", rid, "--connect", f"tcp/127.0.0.1:{port}"]
        bare = subprocess.run([sys.executable, "-m", "cosim", "node", "plant", "--agent", "1", *args],
                              cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
        assert bare.returncode == 2 and "no run secret" in bare.stderr, bare.stderr
        agents = ",".join(str(i) for i in range(1, 9))
        wenv = dict(env, MY_RUN_SECRET=secret.read_text().strip())
        half = ",".join(str(i) for i in range(1, 5)), ",".join(str(i) for i in range(5, 9))
        w0 = subprocess.Popen([sys.executable, "-m", "cosim", "node", "worker", "--name", "0", "--plants", half[0],
                               "--controllers", half[0], *args, "--secret-file", str(secret)],
                              cwd=tmp_path, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        w1 = subprocess.Popen([sys.executable, "-m", "cosim", "node", "worker", "--name", "1", "--plants", half[1],
                               "--controllers", half[1], *args, "--secret-env", "MY_RUN_SECRET"],
                              cwd=tmp_path, env=wenv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        procs += [w0, w1]
        assert agents
        so, se = sched.communicate(timeout=300)
        assert sched.returncode == 0, se[-3000:]
        for w in (w0, w1):
            w.wait(60)
            assert w.returncode == 0, w.stderr.read()[-2000:]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait(10)
    from cosim.log import read_log

    log = read_log(out)
    assert log.complete and log.summary["status"] == "completed"
    assert not secret.exists()  # the scheduler removes the secret it wrote
    assert_no_leftovers(rid)
