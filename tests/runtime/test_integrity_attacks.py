"""Attacks on a stepping distributed run by a local stranger (issues 9 and 21), with real node processes.

The stranger has what ``ps`` shows (run id, every node's ``--listen`` port, the scheduler's endpoint)
and an ordinary Zenoh session, but not the run secret. By default (Zenoh user/password derived from the
run secret) it cannot even open a session to the run. With Zenoh authentication off (``zenoh_auth =
"none"``) whatever it publishes must be dropped: the run ends ``completed`` with a log equal to the
in-process log, the drops are counted as ``rejected`` events (which proves the forged messages did
arrive), and nothing prints a traceback. Also here: what the scheduler says about nodes whose
messages are rejected (a wrong tag key, protocol 1), replays across runs and of heartbeats.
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


def _port_of(info: dict, role_agent: str) -> str:
    """The node's listening port, found in the first round (before the first grant, every node alive) and
    kept: the second round's thread may start after a short run and its processes ended."""
    ports = info.setdefault("ports", {})
    if role_agent not in ports:
        ports[role_agent] = _listen_port_of(info["pids"], role_agent)
    return ports[role_agent]


def _rejected(log_path) -> list[dict]:
    from cosim.log import read_log

    return [e for e in read_log(log_path).events if e.get("kind") == "rejected"]


def _no_tracebacks(capfd, node_logs: Path) -> None:
    err = capfd.readouterr().err
    assert "Traceback" not in err, err[-3000:]
    for f in node_logs.glob("*.log"):
        text = f.read_text(errors="replace")
        assert "Traceback" not in text, (f.name, text[-2000:])


def _run_attacked(tmp_path, scenario, attack, **kw):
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
                             node_log_dir=tmp_path / "nodes", **kw)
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
        port = _port_of(info, "controller --agent 1")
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
        result, out, _ = _run_attacked(tmp_path, s, attack, zenoh_auth="none")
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
        result, out, _ = _run_attacked(tmp_path, s, attack, zenoh_auth="none")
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


# ------------------------------------------------------------------------------------ issue 21

N_FLOOD = 20_000


def _slow_subscriber(z, keys, agents, n_keys: int = 1000):
    """Subscriptions on every key of the run (and more under its root: ``n_keys`` in all), each with a
    callback that sleeps: a reader that cannot keep up."""
    slow = lambda _k, _b: time.sleep(0.01)  # noqa: E731
    own = [keys.all] + [f(a) for a in agents for f in (keys.y, keys.u, keys.v, keys.x)]
    own += [keys.node(r, a) for a in agents for r in ("plant", "controller")] + [keys.grant, keys.stop]
    for k in own + [f"{keys.root}/other/{i}" for i in range(n_keys - len(own))]:
        z.subscribe(k, slow)


def _flood(z, root: str, prefix: str, n: int = N_FLOOD):
    """``n`` messages on ``n`` distinct keys under ``root/prefix`` (until the run's end closes the session)."""
    from cosim.runtime.transport import TransportError

    for i in range(n):
        try:
            z.put(f"{root}/{prefix}{i}", b"cz\x02\x01junk-junk-junk-junk")
        except TransportError as exc:  # the test closed the stranger's session: the run is over
            if "session closed" not in str(exc):
                raise
            return


def test_without_the_secret_a_stranger_cannot_open_a_session_slow_reader_and_flood_included(
        tmp_path, paper_observer, capfd):
    """Default launched run (Zenoh user/password derived from the run secret): a stranger's client session
    to the hub is refused, its peer session to a node's port gets no link; its slow subscriptions on
    1,000 keys and a 20,000-key flood reach nobody; the run's log equals the clean one."""
    from cosim.runtime.transport import TransportError

    s = paper_observer.with_overrides(t_end=T_END)
    sessions, seen = [], {}

    def attack(info, round_):
        keys = info["keys"]
        with pytest.raises(TransportError, match="open failed"):
            from cosim.runtime.transport import NetworkOptions, Transport

            Transport("stranger", NetworkOptions(mode="client", connect=tuple(info["connect"]),
                                                 connect_timeout_ms=1500))
        port = _port_of(info, "controller --agent 1")
        z = _stranger(port, peer=True)
        sessions.append(z)
        _slow_subscriber(z, keys, s.agent_names)
        time.sleep(1.0)  # a link would be up by now
        seen[round_] = z.peers()
        # the flood from a session of its own: the slow reader's own subscription on the run's root would
        # otherwise take every one of its puts locally (0.01 s each), making it a slow trickle
        zf = _stranger(port, peer=True)  # the port found above: the run may have ended by now
        sessions.append(zf)
        _flood(zf, keys.root, "ctl/junk" if round_ else "node/plant/junk")

    try:
        result, out, _ = _run_attacked(tmp_path, s, attack)
    finally:
        for z in sessions:
            z.close()
    assert seen == {0: [], 1: []}, seen  # no Zenoh session reached the run
    from cosim.log import read_log

    log = read_log(out)
    assert log.summary["status"] == "completed" and log.meta["zenoh_auth"] == "usrpwd from the run secret"
    assert log.summary["rejected_messages"] == "0"  # nothing even arrived
    _assert_same(out, _inprocess_log(s, tmp_path / "ref.mcap"))
    _no_tracebacks(capfd, tmp_path / "nodes")


def test_a_flood_of_distinct_keys_is_dropped_cheaply_without_zenoh_auth(tmp_path, paper_observer, capfd):
    """Zenoh authentication off: 20,000 distinct junk keys through a node's port and 20,000 through the hub
    arrive and are dropped; counting is bounded, so the log holds a bounded number of 'rejected' events, the
    nodes' stderr a bounded number of lines, and the run completes with the clean log."""
    s = paper_observer.with_overrides(t_end=T_END)
    sessions = []

    def attack(info, round_):
        keys = info["keys"]
        via_node = _stranger(_port_of(info, "controller --agent 1"), peer=True)
        via_hub = _stranger(info["connect"][0], peer=False)
        sessions.extend([via_node, via_hub])
        time.sleep(0.3)
        _flood(via_node, keys.root, f"ctl/junk{round_}-")
        _flood(via_hub, keys.root, f"node/plant/junk{round_}-")
        time.sleep(0.3)

    try:
        _result, out, _ = _run_attacked(tmp_path, s, attack, zenoh_auth="none")
    finally:
        for z in sessions:
            z.close()
    _assert_same(out, _inprocess_log(s, tmp_path / "ref.mcap"))
    rej = _rejected(out)
    at_c1 = sum(e["count"] for e in rej if e["at"] == "controller-1")
    at_sched = sum(e["count"] for e in rej if e["at"] == "scheduler")
    # they did arrive: at least the flood sent before the first grant (the one sent while the run steps
    # is cut off when the run ends)
    assert at_c1 >= N_FLOOD and at_sched >= N_FLOOD, (at_c1, at_sched)
    assert len(rej) < 400, len(rej)  # bounded: 64 keys per receiver, then one entry per reason
    clean = (tmp_path / "ref.mcap").stat().st_size
    assert out.stat().st_size < 3 * clean + 200_000, (out.stat().st_size, clean)
    for f in (tmp_path / "nodes").glob("*.log"):
        assert len(f.read_text(errors="replace").splitlines()) < 200, f.name
    err = capfd.readouterr().err
    assert len(err.splitlines()) < 50 and err.count("cosim: warning: ") <= 3, err[-3000:]
    assert "Traceback" not in err


def _external_run(tmp_path, plant3_cmd, extra_env=None, t_end=T_END, sched_args=(), node_args=()):
    """A run with hand-started nodes: the scheduler, one worker with every node but plant 3, and
    ``plant3_cmd`` (a list, ``{hub}``, ``{rid}``, ``{secret}`` filled in) as plant 3. Returns the
    scheduler's ``(returncode, stderr)`` and plant 3's stderr."""
    import uuid

    from cosim.runtime.transport import free_tcp_port

    rid = f"ext-{uuid.uuid4().hex[:8]}"
    hub = f"tcp/127.0.0.1:{free_tcp_port()}"
    secret = tmp_path / "run.secret"
    env = dict(os.environ, PYTHONPATH=str(ROOT), **(extra_env or {}))
    env.pop("COSIM_RUN_SECRET", None)
    agents = [str(i) for i in range(1, 9)]
    sched = subprocess.Popen([sys.executable, "-m", "cosim", "node", "scheduler", str(EXAMPLES / "paper_observer.toml"),
                              "--external", "--t-end", str(t_end), "--listen", hub, "--run-id", rid,
                              "--secret-file", str(secret), "-o", str(tmp_path / "ext.mcap"), "--no-progress",
                              "--startup-timeout", "600", *sched_args],
                             cwd=tmp_path, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    procs = [sched]
    try:
        deadline = time.monotonic() + 120
        while not secret.exists() and time.monotonic() < deadline:  # hang guard only
            assert sched.poll() is None, sched.stderr.read()
            time.sleep(0.05)
        time.sleep(0.2)
        common = ["--run-id", rid, "--connect", hub, "--secret-file", str(secret), *node_args]
        rest = ",".join(a for a in agents if a != "3")
        procs.append(subprocess.Popen([sys.executable, "-m", "cosim", "node", "worker", "--name", "rest", "--plants",
                                       rest, "--controllers", ",".join(agents), *common],
                                      cwd=tmp_path, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True))
        fill = {"{hub}": hub, "{rid}": rid, "{secret}": str(secret)}
        plant3 = subprocess.Popen([fill.get(a, a) for a in plant3_cmd], cwd=tmp_path, env=env,
                                  stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        procs.append(plant3)
        _, err = sched.communicate(timeout=600)  # hang guard only
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait(10)
    if sched.returncode == 0:
        assert plant3.wait(60) == 0, plant3.stderr.read()[-2000:]
    return sched.returncode, err, plant3.stderr.read()


@pytest.mark.parametrize("node, cause", [
    ("wrong-key", "plant 3's messages fail the integrity check (bad MAC: not from "),
    ("protocol-1", "plant 3 speaks protocol 1, this run protocol 2"),
])
def test_a_node_with_a_wrong_tag_key_or_protocol_1_is_named_in_one_line(tmp_path, node, cause):
    """A third party's plant 3 with a bug in its tag key, or written against protocol 1: the scheduler
    warns once at the first rejected message and ends the start-up with one line naming the node and
    the cause (not a start-up time-out naming nobody)."""
    protocol = Path(__file__).resolve().parents[1] / "protocol"
    if node == "wrong-key":
        cmd = [sys.executable, str(protocol / "broken_plant.py"), "wrong-key"]
    else:
        cmd = [sys.executable, str(Path(__file__).with_name("protocol1_plant.py"))]
    cmd += ["--agent", "3", "--run-id", "{rid}", "--connect", "{hub}", "--secret-file", "{secret}", "--timeout", "300"]
    rc, err, plant_err = _external_run(tmp_path, cmd)
    assert rc == 1, err[-3000:]
    errors = [line for line in err.splitlines() if line.startswith("cosim: error: ")]
    assert len(errors) == 1 and f"start-up failed: {cause}" in errors[0], err[-3000:]
    said = "claiming to be from" if node == "wrong-key" else "CONFIG request on"
    assert err.count("cosim: warning: ") == 1 and said in err, err[-3000:]  # one warning, at the first
    assert "Traceback" not in err


def test_hand_started_nodes_with_zenoh_auth_from_the_secret(tmp_path):
    """docs/DISTRIBUTED.md, Access control: ``--zenoh-auth secret`` on the scheduler, ``--auth-from-secret``
    on the nodes: the run completes (that a session without them is refused: the default-mode test above)."""
    from cosim.log import read_log

    cmd = [sys.executable, "-m", "cosim", "node", "plant", "--agent", "3", "--run-id", "{rid}", "--connect", "{hub}",
           "--secret-file", "{secret}", "--auth-from-secret"]
    rc, err, _ = _external_run(tmp_path, cmd, sched_args=("--zenoh-auth", "secret"), node_args=("--auth-from-secret",))
    assert rc == 0, err[-3000:]
    assert "--auth-from-secret" in err  # the scheduler's start line says how to start nodes
    log = read_log(tmp_path / "ext.mcap")
    assert log.summary["status"] == "completed" and log.meta["zenoh_auth"] == "usrpwd from the run secret"


def test_a_stall_while_a_nodes_messages_are_rejected_names_that_node(tmp_path):
    """plant 3 tags its measurements with a wrong key (READY, ACK, heartbeats right): controller 3 drops
    every y_3, nothing progresses, and the stall is blamed on plant 3 and its rejected messages, not on
    the slowest node."""
    protocol = Path(__file__).resolve().parents[1] / "protocol"
    cmd = [sys.executable, str(protocol / "broken_plant.py"), "wrong-y-key", "--agent", "3", "--run-id", "{rid}",
           "--connect", "{hub}", "--secret-file", "{secret}", "--timeout", "300"]
    rc, err, _ = _external_run(tmp_path, cmd, sched_args=("--stall-timeout", "5"))
    assert rc == 1, err[-3000:]
    errors = [line for line in err.splitlines() if line.startswith("cosim: error: ")]
    assert len(errors) == 1, err[-3000:]
    assert "run stalled at step" in errors[0] and "plant 3's messages fail the integrity check (bad MAC: not from " \
        "plant 3" in errors[0] and "/agent/3/y" in errors[0] and "slowest" not in errors[0], errors[0]
    assert err.count("cosim: warning: ") == 1 and "claiming to be from plant 3" in err, err[-3000:]


def test_a_previous_runs_acks_and_stop_replayed_into_a_run_with_the_same_id_and_secret_are_rejected(
        tmp_path, paper_observer):
    """Run A and then run B (another scenario) with the same run id and the same secret file, Zenoh
    authentication off: an intruder that recorded A's ACKs and STOP replays them into B. The session
    nonce makes every one fail the check: B completes with its own data, the replays counted."""
    import threading
    import uuid

    from cosim.log import read_log
    from cosim.runtime import run_distributed
    from cosim.runtime.integrity import new_secret, write_secret_file

    rid = f"replay-{uuid.uuid4().hex[:8]}"
    secret = write_secret_file(tmp_path / "fixed.secret", new_secret())
    recorded: list[tuple[str, bytes]] = []
    lock = threading.Lock()
    sessions = []

    def record(info):
        z = _stranger(info["connect"][0], peer=False)
        sessions.append(z)
        for key in (info["keys"].node_all, info["keys"].stop):
            z.subscribe(key, lambda k, b: (lock.acquire(), recorded.append((k, b)), lock.release()))

    a = paper_observer.with_overrides(t_end=T_END)
    run_distributed(a, out=tmp_path / "a.mcap", progress=False, run_id=rid, secret_file=secret,
                    zenoh_auth="none", on_started=record)
    time.sleep(0.5)
    for z in sessions:
        z.close()
    acks = [(k, b) for k, b in recorded if "/node/" in k and b[3] == 5]
    stops = [(k, b) for k, b in recorded if k.endswith("/ctl/stop")]
    assert len(acks) >= 16 and stops, (len(acks), len(stops))
    assert secret.exists()  # the user's file: kept

    b_s = paper_observer.with_overrides(t_end=T_END, step=0.002)  # another scenario: other data

    def replay(info, round_):
        via_hub = _stranger(info["connect"][0], peer=False)
        via_node = _stranger(_port_of(info, "plant --agent 2"), peer=True)
        sessions.extend([via_hub, via_node])
        time.sleep(0.3)
        for k, msg in acks:
            via_hub.put(k, msg)
        for k, msg in stops:
            via_hub.put(k, msg)
            via_node.put(k, msg)
        time.sleep(0.3)

    try:
        result, out, _ = _run_attacked(tmp_path, b_s, replay, run_id=rid, secret_file=secret, zenoh_auth="none")
    finally:
        for z in sessions:
            z.close()
    log = read_log(out)
    assert result.steps == b_s.steps and log.summary["status"] == "completed"
    _assert_same(out, _inprocess_log(b_s, tmp_path / "ref_b.mcap"))
    rej = _rejected(out)
    acks_rej = sum(e["count"] for e in rej if e["at"] == "scheduler" and "/node/" in e["key"])
    stop_rej = sum(e["count"] for e in rej if e["key"].endswith("/ctl/stop"))
    assert acks_rej >= 2 * len(acks) and stop_rej >= 2, rej  # two rounds, each dropped
    assert all("bad MAC" in e["reason"] for e in rej if e["key"].endswith("/ctl/stop")), rej
    assert int(log.summary["rejected_messages"]) >= 2 * len(acks) + 2


def test_a_heartbeat_replay_does_not_hide_a_hanging_controller(tmp_path, paper_observer):
    """A stranger (Zenoh authentication off) records controller 3's heartbeats and replays them while
    controller 3 hangs (the fault manipulator): the replays carry old sequence numbers and are dropped,
    so the hang is named (step_timeout 1 s; the time is a hang guard only)."""
    import threading

    from cosim.log import read_log
    from cosim.runtime import RunFailure, run_distributed
    from runtime_helpers import with_manipulators

    s = with_manipulators(paper_observer, """
[[manipulators]]
kind = "fault"
action = "hang"
role = "controller"
agents = ["3"]
step = 400
""").with_overrides(t_end=50.0)
    recorded: list[tuple[str, bytes]] = []
    stop = threading.Event()
    sessions, t_seen, info = [], {}, {}

    def replay_loop(z):
        while not stop.is_set() and len(recorded) < 5:
            time.sleep(0.05)
        while not stop.wait(0.01):  # bounded by the run's end
            for k, b in list(recorded[:50]):
                z.put(k, b)

    def on_started(i):
        info.update(i)
        z = _stranger(i["connect"][0], peer=False)
        sessions.append(z)
        z.subscribe(i["keys"].node("process", "controller-3"), lambda k, b: recorded.append((k, b)))
        threading.Thread(target=replay_loop, args=(z,), daemon=True).start()

    def on_tick(m):
        if m >= 400 - 64 and "t" not in t_seen:
            t_seen["t"] = time.monotonic()

    try:
        with pytest.raises(RunFailure, match="controller 3 hung at step 400") as ei:
            run_distributed(s, out=tmp_path / "h.mcap", progress=False, step_timeout=1.0, zenoh_auth="none",
                            on_started=on_started, on_tick=on_tick)
        t_named = time.monotonic()
    finally:
        stop.set()
        for z in sessions:
            z.close()
    assert ei.value.node == "controller 3"
    print(f"named after the hang began: {ei.value}")  # 'computing one step for X s': the detection time
    assert t_named - t_seen.get("t", t_named) < 60.0  # hang guard only
    assert_no_leftovers(info["run_id"])
    rej = _rejected(tmp_path / "h.mcap")
    replays = [e for e in rej if e["reason"] == "replayed heartbeat"]
    assert replays and sum(e["count"] for e in replays) > 0, rej
    assert read_log(tmp_path / "h.mcap").summary["status"] == "failed"
