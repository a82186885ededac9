"""The failure detector on a busy machine (docs/PROTOCOL.md, Failure semantics): CPU hogs beside a
run change nothing but its duration; a short lease set through the knob still gives the quiet log;
SIGSTOP is named stopped and SIGKILL dead; hand-started nodes retry connecting, the hub says
"listening" only once it accepts, and hand-started nodes leave when the scheduler is gone.

Real processes over Zenoh on 127.0.0.1. Time bounds here are hang guards only; detection latencies
are figures of bench/bench_distributed.py.
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import time

import pytest

from runtime_helpers import EXAMPLES, ROOT, assert_no_leftovers, cmdline

pytestmark = pytest.mark.distributed


@contextlib.contextmanager
def cpu_hogs(n: int = 4):
    """``n`` processes ``python -c 'while 1: pass'`` for the duration of the block (killed after)."""
    procs = [subprocess.Popen([sys.executable, "-c", "while 1: pass"]) for _ in range(n)]
    try:
        yield procs
    finally:
        for p in procs:
            p.kill()
        for p in procs:
            p.wait(10)


def _same(a, b) -> None:
    from cosim.analysis.compare import compare_logs

    c = compare_logs(a, b, atol=1e-9, rtol=1e-9)
    assert c.passed, (c.missing_in_a, c.missing_in_b, [(f.agent, f.signal, f.max_abs) for f in c.failures])


# ------------------------------------------------------------------------------- rules, no processes


def test_relative_silence_and_knob_validation():
    from cosim.runtime import liveness as L

    # every process late by the same amount: nobody is late relative to the rest
    assert L.silence_excess(12.0, [11.5, 12.2, 11.9], 0.0) < 1.0
    # one silent process among responsive ones
    assert L.silence_excess(12.0, [0.05, 0.1, 0.08], 0.0) > 11.8
    # the scheduler's own scheduling delay excuses missing heartbeats
    assert L.silence_excess(3.0, [], 2.9) < 0.2
    with pytest.raises(ValueError, match="heartbeat_timeout"):
        L.Timeouts(heartbeat=0.0)
    assert "--stall-timeout" in L.knob_hint("stall", 30.0)


def test_proc_state_names_stopped_and_dead_children():
    from cosim.runtime.liveness import proc_state

    p = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        assert proc_state(p.pid, p.poll()).kind == "running"
        os.kill(p.pid, signal.SIGSTOP)
        deadline = time.monotonic() + 30
        while proc_state(p.pid, p.poll()).kind != "stopped" and time.monotonic() < deadline:
            time.sleep(0.01)
        assert proc_state(p.pid, p.poll()).kind == "stopped"
        p.kill()
        p.wait(30)
        st = proc_state(p.pid, p.poll())
        assert st.kind == "exited" and "SIGKILL" in st.detail
    finally:
        if p.poll() is None:
            p.kill()
            p.wait(30)


def test_knobs_in_the_scenario_and_on_the_command_line(tmp_path):
    from cosim.scenario import ScenarioError, parse_scenario

    text = (EXAMPLES / "paper_observer.toml").read_text()
    s = parse_scenario(text + "\n[network]\nheartbeat_timeout = 20.0\nlease = 0.5\nstartup_timeout = 300\n"
                       "stall_timeout = 45\n")
    net = s.spec.network
    assert (net.heartbeat_timeout, net.lease, net.startup_timeout, net.stall_timeout) == (20.0, 0.5, 300, 45)
    with pytest.raises(ScenarioError, match="lease"):
        parse_scenario(text + "\n[network]\nlease = -1\n")
    env = dict(os.environ, PYTHONPATH=str(ROOT), COLUMNS="200")
    for cmd in (["run", "--help"], ["node", "scheduler", "--help"]):
        out = subprocess.run([sys.executable, "-m", "cosim", *cmd], capture_output=True, text=True, env=env,
                             timeout=120).stdout
        for opt in ("--heartbeat-timeout", "--lease", "--step-timeout", "--stall-timeout", "--startup-timeout"):
            assert opt in out, (cmd, opt)
    out = subprocess.run([sys.executable, "-m", "cosim", "node", "plant", "--help"], capture_output=True, text=True,
                         env=env, timeout=120).stdout
    assert "--startup-timeout" in out and "--lease-ms" in out


# ------------------------------------------------------------------------------- runs under load


@pytest.mark.slow
def test_cpu_hogs_beside_the_observer_example_change_nothing_but_time(tmp_path, paper_observer):
    """4 CPU-bound processes beside the 8-agent observer example (10 s, 17 processes): exit 0 and
    the log equals the quiet (in-process) run's, 3 of 3 trials."""
    from cosim.inprocess import run_inprocess

    s = paper_observer.with_overrides(t_end=10.0)
    ref = tmp_path / "quiet.mcap"
    run_inprocess(s, out=ref, progress=False)
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    for trial in range(3):
        out = tmp_path / f"busy{trial}.mcap"
        with cpu_hogs(4):
            p = subprocess.run([sys.executable, "-m", "cosim", "run", str(EXAMPLES / "paper_observer.toml"),
                                "--t-end", "10", "--out", str(out), "--no-progress"], cwd=tmp_path, env=env,
                               capture_output=True, text=True, timeout=1800)
        assert p.returncode == 0, (trial, p.stderr[-3000:])
        _same(out, ref)


def test_short_lease_with_cpu_hogs_gives_the_quiet_log(tmp_path, paper_observer):
    """A very short Zenoh lease (0.5 s, set through the knob) with 4 CPU hogs beside the run: leases
    may lapse while the processes live; the run still ends normally with the quiet run's log."""
    from cosim.inprocess import run_inprocess
    from cosim.log import read_log
    from cosim.runtime import run_distributed

    s = paper_observer.with_overrides(t_end=1.5)
    info: dict = {}
    with cpu_hogs(4):
        res = run_distributed(s, out=tmp_path / "lease.mcap", progress=False, lease=0.5,
                              on_started=lambda i: info.update(i, cmds=[cmdline(p) for p in i["pids"]]))
    assert len(info["cmds"]) == 16 and all("--lease-ms 500 " in c for c in info["cmds"]), info["cmds"]
    run_inprocess(s, out=tmp_path / "ref.mcap", progress=False)
    _same(tmp_path / "lease.mcap", tmp_path / "ref.mcap")
    assert read_log(tmp_path / "lease.mcap").summary["status"] == "completed"
    assert_no_leftovers(res.run_id)


@pytest.mark.parametrize("sig,word", [(signal.SIGSTOP, "stopped"), (signal.SIGKILL, "died")])
def test_short_lease_still_names_stopped_and_dead(tmp_path, paper_observer, sig, word):
    """With the short lease a stopped controller's token vanishes like a dead one's: the OS tells
    them apart (/proc state T: stopped; waitpid: died)."""
    from cosim.runtime import RunFailure, run_distributed

    s = paper_observer.with_overrides(t_end=50.0)
    info: dict = {}
    fired: dict = {}

    def on_tick(m):
        if m >= 300 and not fired:
            for pid in info["pids"]:
                if "node controller --agent 2 " in cmdline(pid):
                    fired["t"] = time.monotonic()
                    os.kill(pid, sig)

    with pytest.raises(RunFailure) as ei:
        run_distributed(s, out=tmp_path / "f.mcap", progress=False, lease=0.5,
                        on_started=lambda i: info.update(i), on_tick=on_tick)
    assert fired and time.monotonic() - fired["t"] < 120.0  # hang guard
    assert "controller 2" in str(ei.value) and word in str(ei.value), str(ei.value)
    assert ei.value.node == "controller 2"
    assert_no_leftovers(info["run_id"])


# ------------------------------------------------------------------------------- hand-started nodes


def test_hand_started_node_waits_for_the_hub_and_leaves_when_the_scheduler_is_gone(tmp_path):
    """A node started before its scheduler retries (saying what it waits for); the scheduler says
    "listening on" only when the port accepts; when the scheduler is killed, the node leaves."""
    from cosim.runtime.transport import free_tcp_port

    port = free_tcp_port()
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    rid = f"handstart-{os.getpid()}"
    from cosim.runtime.integrity import new_secret, write_secret_file  # issue 9: hand-started nodes need it

    secret = str(write_secret_file(tmp_path / "run.secret", new_secret()))
    node = subprocess.Popen([sys.executable, "-m", "cosim", "node", "plant", "--agent", "1", "--run-id", rid,
                             "--connect", f"tcp/127.0.0.1:{port}", "--startup-timeout", "300",
                             "--secret-file", secret], cwd=tmp_path, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    sched = None
    try:
        time.sleep(1.0)  # the node is up before anything listens
        assert node.poll() is None, node.stderr.read()
        sched = subprocess.Popen([sys.executable, "-m", "cosim", "node", "scheduler", str(EXAMPLES / "paper_observer.toml"),
                                  "--external", "--listen", f"tcp/127.0.0.1:{port}", "--run-id", rid,
                                  "--out", str(tmp_path / "h.mcap"), "--no-progress", "--startup-timeout", "300",
                                  "--secret-file", secret],
                                 cwd=tmp_path, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        deadline = time.monotonic() + 300
        line = ""
        while "listening on" not in line and time.monotonic() < deadline and sched.poll() is None:
            line = sched.stderr.readline()
        assert "listening on" in line, line
        with socket.create_connection(("127.0.0.1", port), timeout=5):  # accepted at once
            pass
        time.sleep(3.0)  # let the node connect and configure
        sched.kill()
        sched.wait(60)
        node.wait(120)  # hang guard: the node leaves once the scheduler's token is gone
        err = node.stderr.read()
        assert "connecting to the scheduler" in err and "retrying" in err, err
        assert node.returncode != 0 and ("scheduler" in err), err
    finally:
        for p in (node, sched):
            if p is not None and p.poll() is None:
                p.kill()
                p.wait(30)
    assert_no_leftovers(rid)


# ------------------------------------------------------------------------------- issue 21: slow is not dead


def test_os_view_tells_a_spinning_process_from_a_sleeping_one():
    """/proc/PID/task: a busy process shows a runnable thread or CPU time gained (slow, never dead);
    a sleeping one neither (blocked)."""
    from cosim.runtime.liveness import progressing, task_activity

    spin = subprocess.Popen([sys.executable, "-c", "while 1: pass"])
    nap = subprocess.Popen([sys.executable, "-c", "import time; print('in', flush=True); time.sleep(120)"],
                           stdout=subprocess.PIPE, text=True)
    try:
        assert nap.stdout.readline().strip() == "in"  # it sleeps from now on
        time.sleep(0.3)
        a0, n0 = task_activity(spin.pid), task_activity(nap.pid)
        deadline = time.monotonic() + 60  # hang guard: a starved spinner still gains a tick at last
        a1 = task_activity(spin.pid)
        while not progressing(a1, a0) and time.monotonic() < deadline:
            time.sleep(0.05)
            a1 = task_activity(spin.pid)
        assert progressing(a1, a0), (a0, a1)
        time.sleep(0.3)
        n1 = task_activity(nap.pid)
        assert n1.runnable == 0 and not progressing(n1, n0), (n0, n1)
        assert task_activity(2 ** 22 + 12345) is None  # no such process
    finally:
        for p in (spin, nap):
            p.kill()
            p.wait(30)


def test_stale_run_folders_of_dead_owners_are_removed(tmp_path):
    from cosim.runtime.rundir import OWNER_FILE, clean_stale

    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait(60)
    gone = tmp_path / "cosim-run-gone"
    gone.mkdir()
    (gone / OWNER_FILE).write_text(f"{dead.pid} 1\n")
    (gone / "nodes").mkdir()
    mine = tmp_path / "cosim-run-mine"
    mine.mkdir()
    from cosim.runtime.rundir import _start_ticks

    (mine / OWNER_FILE).write_text(f"{os.getpid()} {_start_ticks(os.getpid())}\n")
    young = tmp_path / "cosim-run-young"  # being made: no owner file yet
    young.mkdir()
    assert clean_stale(tmp_path) == [gone]
    assert not gone.exists() and mine.exists() and young.exists()


def test_a_hung_node_is_named_with_its_stack_dump_in_the_error_and_the_log(tmp_path, paper_observer):
    """The first suspicion asks the node for a stack dump of all its threads (SIGUSR1, faulthandler):
    the error and the log show where the hung step is (the fault manipulator's busy loop)."""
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
    info: dict = {}
    with pytest.raises(RunFailure, match="controller 3 hung at step 400") as ei:
        run_distributed(s, out=tmp_path / "h.mcap", progress=False, step_timeout=1.0, on_started=info.update)
    assert "stack dump of controller 3" in str(ei.value) and " in fire" in str(ei.value), str(ei.value)
    dumps = [e for e in read_log(tmp_path / "h.mcap").events if e["kind"] == "stackdump"]
    assert any(e.get("node") == "controller 3" and " in fire" in e["message"] for e in dumps), dumps
    assert_no_leftovers(info["run_id"])


def test_killing_the_fork_server_is_named_as_such(tmp_path, paper_observer):
    """The nodes die with their fork server: the error names the server, not one of them."""
    from runtime_helpers import procs_with

    from cosim.runtime import RunFailure, run_distributed

    s = paper_observer.with_overrides(t_end=50.0)
    info: dict = {}
    fired: dict = {}

    def on_tick(m):
        if m >= 300 and not fired:
            servers = [p for p in procs_with("cosim.runtime.forkserver") if info["run_id"] in cmdline(p)]
            assert len(servers) == 1, servers
            fired["pid"] = servers[0]
            os.kill(servers[0], signal.SIGKILL)

    with pytest.raises(RunFailure) as ei:
        run_distributed(s, out=tmp_path / "f.mcap", progress=False, on_started=info.update, on_tick=on_tick)
    msg = str(ei.value)
    assert fired and f"fork server of this run (pid {fired['pid']}) died" in msg and "SIGKILL" in msg, msg
    assert ei.value.node is None
    assert_no_leftovers(info["run_id"])


def test_sigkilled_cosim_run_leaves_a_folder_that_the_next_run_removes(tmp_path):
    """A SIGKILLed `cosim run` cannot remove its temporary folder (its nodes die with it); the next run does."""
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    env = dict(os.environ, PYTHONPATH=str(ROOT), TMPDIR=str(tmp))
    cmd = [sys.executable, "-m", "cosim", "run", str(EXAMPLES / "paper_observer.toml")]
    p = subprocess.Popen(cmd + ["--t-end", "50", "--out", str(tmp_path / "a.mcap")], cwd=tmp_path, env=env,
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 600
        line = ""
        while not line.startswith("cosim: stepping:") and time.monotonic() < deadline and p.poll() is None:
            line = p.stderr.readline()
        assert line.startswith("cosim: stepping:"), line
        left = list(tmp.glob("cosim-run-*"))
        assert len(left) == 1, left
        p.kill()
        p.wait(60)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait(60)
    assert left[0].exists()  # nobody removed it
    q = subprocess.run(cmd + ["--t-end", "0.05", "--out", str(tmp_path / "b.mcap"), "--no-progress"], cwd=tmp_path,
                       env=env, capture_output=True, text=True, timeout=900)
    assert q.returncode == 0, q.stderr[-2000:]
    assert not left[0].exists() and not list(tmp.glob("cosim-run-*"))


@pytest.mark.slow
def test_concurrent_runs_beside_cpu_hogs_each_give_the_in_process_log(tmp_path, paper_observer):
    """Three `cosim run`s started at once beside 4 CPU hogs (~55 processes on the machine's cores):
    every one exits 0 and its log equals the in-process log."""
    from cosim.inprocess import run_inprocess

    ref = tmp_path / "ref.mcap"
    run_inprocess(paper_observer.with_overrides(t_end=2.0), out=ref, progress=False)
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    with cpu_hogs(4):
        runs = [subprocess.Popen([sys.executable, "-m", "cosim", "run", str(EXAMPLES / "paper_observer.toml"),
                                  "--t-end", "2", "--out", str(tmp_path / f"c{i}.mcap"), "--no-progress"],
                                 cwd=tmp_path, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
                for i in range(3)]
        errs = [p.communicate(timeout=1800)[1] for p in runs]  # hang guard
    for i, p in enumerate(runs):
        assert p.returncode == 0, (i, errs[i][-3000:])
        _same(tmp_path / f"c{i}.mcap", ref)
