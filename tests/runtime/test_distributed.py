"""End-to-end runs of the distributed runtime: real processes over Zenoh on 127.0.0.1.

Every run is short (``t_end`` well below the examples' 50 s) and every wait is bounded; each test
checks that no process of its run is left behind.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from runtime_helpers import EXAMPLES, ROOT, assert_no_leftovers, cmdline, procs_with

pytestmark = pytest.mark.distributed


def _inprocess_log(s, path):
    from cosim.inprocess import run_inprocess

    run_inprocess(s, out=path, progress=False)
    return path


def _assert_same(a, b):
    from cosim.analysis.compare import compare_logs

    c = compare_logs(a, b, atol=1e-9, rtol=1e-9)
    assert c.passed, (c.missing_in_a, c.missing_in_b, [(f.agent, f.signal, f.max_abs, f.note) for f in c.failures])
    return c


def test_cli_run_matches_inprocess_one_process_per_node(tmp_path, paper_observer):
    """`cosim run examples/paper_observer.toml`: 1 + 8 plant + 8 controller processes, exit 0, the
    log equals the in-process log to 1e-9."""
    out = tmp_path / "dist.mcap"
    seen: dict[str, list[str]] = {}
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen(
        [sys.executable, "-m", "cosim", "run", str(EXAMPLES / "paper_observer.toml"), "--t-end", "0.6",
         "--out", str(out), "--no-progress"],
        cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    t_end = time.monotonic() + 180
    while proc.poll() is None and time.monotonic() < t_end:  # the node processes' command lines
        for pid in procs_with(f"--parent-pid {proc.pid}"):
            argv = cmdline(pid).split()
            if "node" in argv:  # an exiting (zombie) process reads as an empty command line
                seen[str(pid)] = argv
        time.sleep(0.1)
    so, se = proc.communicate(timeout=60)
    assert proc.returncode == 0, se[-3000:]
    ref = _inprocess_log(paper_observer.with_overrides(t_end=0.6), tmp_path / "ref.mcap")
    _assert_same(out, ref)
    roles = sorted(" ".join(c[c.index("node") + 1:c.index("node") + 4]) for c in seen.values())
    expected = sorted([f"plant --agent {i}" for i in range(1, 9)] + [f"controller --agent {i}" for i in range(1, 9)])
    assert roles == expected, roles
    from cosim.log import read_log

    log = read_log(out)
    assert log.complete and log.meta["mode"] == "distributed" and log.summary["status"] == "completed"
    # /run/timing at the recorded steps ([log] decimation), as in process
    assert np.array_equal(log.timing["t_ns"], log.signals("1", "x")[0])
    for rid in {c[c.index("--run-id") + 1] for c in seen.values()}:
        assert_no_leftovers(rid)


def test_information_discipline_and_grouped_mode(tmp_path, paper_observer):
    """Each controller declares subscriptions to its own y_i and its in-neighbours' v_j only; each plant
    to its u_i only (plus the scheduler's control keys). Same in grouped mode, whose log matches too."""
    from cosim.build import build_graph
    from cosim.runtime import run_distributed

    s = paper_observer.with_overrides(t_end=0.3)
    graph = build_graph(s)
    info = {}
    res = run_distributed(s, out=tmp_path / "g.mcap", group_size=4, progress=False,
                          on_started=lambda i: info.update(i))
    keys = info["keys"]
    assert info["processes"] == ["worker 0", "worker 1", "worker 2", "worker 3"]
    ready = info["ready"]
    for a in s.agent_names:
        nbrs = [j for j, _ in graph.in_neighbors(a)]
        c = ready[("controller", a)]
        assert set(c["subscriptions"]) == {keys.y(a)} | {keys.v(j) for j in nbrs}, (a, c["subscriptions"])
        assert set(c["publications"]) == {keys.u(a), keys.v(a)}
        p = ready[("plant", a)]
        assert p["subscriptions"] == [keys.u(a)] and p["publications"] == [keys.y(a), keys.x(a)][:1]
        # nothing of another agent's output or any plant state reaches a controller
        assert not any(k.endswith("/y") and k != keys.y(a) for k in c["subscriptions"])
        assert not any("/analysis/" in k or k.endswith("/u") for k in c["subscriptions"])
    _assert_same(tmp_path / "g.mcap", _inprocess_log(s, tmp_path / "ref.mcap"))
    assert_no_leftovers(res.run_id)


def _run_with_fault(tmp_path, s, victim: str, sig: int, at_step: int = 300):
    """Run ``s`` and send ``sig`` to the process of ``victim`` (e.g. "controller 3") at ``at_step``."""
    from cosim.runtime import RunFailure, run_distributed

    info: dict = {}
    fired: dict = {}

    def on_tick(m):
        if m >= at_step and not fired:
            role, agent = victim.split()
            for pid in info["pids"]:
                cmd = cmdline(pid)
                if f"node {role} --agent {agent} " in cmd:
                    fired["t"] = time.monotonic()
                    fired["step"] = m
                    os.kill(pid, sig)
                    return
            raise AssertionError(f"no process for {victim}")

    out = tmp_path / "fault.mcap"
    with pytest.raises(RunFailure) as ei:
        run_distributed(s, out=out, progress=False, on_started=lambda i: info.update(i), on_tick=on_tick)
    t_end = time.monotonic()
    assert fired, "the fault was never injected"
    return ei.value, t_end - fired["t"], fired["step"], out, info["run_id"]


@pytest.mark.parametrize("victim,sig", [("controller 3", signal.SIGKILL), ("plant 5", signal.SIGKILL),
                                        ("plant 2", signal.SIGSTOP), ("controller 4", signal.SIGSTOP)])
def test_node_failure_is_detected_and_everything_shut_down(tmp_path, paper_observer, victim, sig):
    """SIGKILL is named dead (the OS says so), SIGSTOP stopped (/proc state T); the detection
    latency is bench/bench_distributed.py's figure, here only a hang guard bounds it."""
    from cosim.log import read_log

    s = paper_observer.with_overrides(t_end=50.0)
    err, took, step, out, rid = _run_with_fault(tmp_path, s, victim, sig)
    # hang guard only: the slowest legitimate end is stall_timeout (30 s) on a machine running 10x slower
    assert took < 300.0, f"hang guard: the run took {took:.2f} s to end after the fault"
    assert victim in str(err) and "step" in str(err), str(err)
    assert ("died" if sig == signal.SIGKILL else "stopped") in str(err), str(err)
    assert err.step is not None and err.step >= step - 64 - 16
    assert_no_leftovers(rid)
    log = read_log(out)
    assert log.complete
    assert log.summary["status"] == "failed" and victim in log.summary["error"]
    t_ns, y = log.signals("1", "y")
    last = int(log.summary["last_complete_step"])
    every = s.log_every()
    assert last >= 0 and len(t_ns) == last // every + 1  # every recorded step up to the failure
    assert np.array_equal(t_ns, np.arange(0, last + 1, every) * s.h_ns)
    assert any(e["kind"] == "fault" and victim in e["message"] for e in log.events)
    assert [e["node"] for e in log.events if e["kind"] == "fault"] == [victim]  # the node is named
    # the prefix equals the in-process run
    from cosim.analysis.compare import compare_logs

    from cosim.inprocess import run_inprocess

    class _Enough(Exception):
        pass

    def on_step(k):  # the same horizon (the design depends on it), stopped after the failure step
        if k > last + every:
            raise _Enough

    ref = tmp_path / "ref.mcap"
    with pytest.raises(_Enough):
        run_inprocess(s, out=ref, progress=False, on_step=on_step)
    c = compare_logs(out, ref, common_times=True)
    assert c.passed, [(f.agent, f.signal, f.max_abs) for f in c.failures]


def test_two_runs_at_once_do_not_interfere(tmp_path, paper_observer):
    """Two `cosim run` at the same time on one machine (one of them the FMU variant)."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    files = [EXAMPLES / "paper_observer.toml", EXAMPLES / "paper_observer_fmu.toml"]
    procs = []
    for i, f in enumerate(files):
        procs.append(subprocess.Popen(
            [sys.executable, "-m", "cosim", "run", str(f), "--t-end", "0.4", "--out", str(tmp_path / f"r{i}.mcap"),
             "--no-progress", "--json"], cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
            text=True))
    outs = [p.communicate(timeout=240) for p in procs]
    for p, (so, se) in zip(procs, outs):
        assert p.returncode == 0, se[-3000:]
    from cosim.scenario import load_scenario
    import json

    ids = [json.loads(so.strip().splitlines()[-1])["run_id"] for so, _ in outs]
    assert ids[0] != ids[1]
    for i, f in enumerate(files):
        s = load_scenario(f).with_overrides(t_end=0.4)
        _assert_same(tmp_path / f"r{i}.mcap", _inprocess_log(s, tmp_path / f"ref{i}.mcap"))
        assert_no_leftovers(ids[i])


def test_ctrl_c_stops_cleanly(tmp_path):
    out = tmp_path / "int.mcap"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    err_path = tmp_path / "stderr.txt"
    err = open(err_path, "w")
    p = subprocess.Popen([sys.executable, "-m", "cosim", "run", str(EXAMPLES / "paper_observer.toml"),
                          "--out", str(out)], cwd=tmp_path, env=env,
                         stdout=subprocess.PIPE, stderr=err, text=True)
    err.close()
    deadline = time.monotonic() + 90
    rid = None
    while time.monotonic() < deadline and rid is None:
        for pid in procs_with("--run-id paper_observer-"):
            cmd = cmdline(pid).split()
            if str(p.pid) in cmd:  # --parent-pid of our run
                rid = cmd[cmd.index("--run-id") + 1]
        time.sleep(0.1)
    assert rid, "the node processes never appeared"
    from cosim.log import read_log

    # let it step a little: the progress line says stepping has begun (the log's size does not: what it
    # holds before the first step grows with the scenario, the design and the start-up events)
    while time.monotonic() < deadline and "cosim: stepping:" not in err_path.read_text():
        time.sleep(0.3)
    time.sleep(0.5)
    p.send_signal(signal.SIGINT)
    p.communicate(timeout=30)
    se = err_path.read_text()
    assert p.returncode == 130, se[-2000:]
    assert "interrupted" in se
    # no terminal: a line at start-up, one when stepping starts, one at the end
    assert "cosim: starting 16 nodes" in se and "cosim: stepping: 50000 steps" in se, se[-2000:]
    assert "cosim: stepping: interrupted after step" in se, se[-2000:]
    assert_no_leftovers(rid)
    log = read_log(out)
    assert log.complete and log.summary["status"] == "interrupted"
    assert not [e for e in log.events if e["kind"] == "fault"], log.events
    assert [e["reason"] for e in log.events if e["kind"] == "stop"] == ["interrupted"]


def test_realtime_pacing_reports_lateness(tmp_path, paper_observer):
    """`realtime` pacing: the run takes at least t_end / rtf of wall clock; lateness is logged."""
    from cosim.log import read_log
    from cosim.runtime import run_distributed

    s = paper_observer.with_overrides(t_end=0.6)
    t0 = time.perf_counter()
    res = run_distributed(s, out=tmp_path / "rt.mcap", progress=False, pacing="realtime", rt_factor=2.0,
                          group_size=16)
    run_wall = (s.steps + 1) / res.stats.steps_per_s
    assert run_wall >= 0.6 / 2.0 * 0.95, run_wall
    assert time.perf_counter() - t0 < 600  # hang guard
    log = read_log(tmp_path / "rt.mcap")
    assert log.meta["pacing"] == "realtime" and log.summary["status"] == "completed"
    late = log.timing["lateness"]
    assert np.array_equal(log.timing["t_ns"], log.signals("1", "x")[0]) and np.isfinite(late).all()
    assert "max_lateness_s" in log.summary and "overruns" in log.summary
    _assert_same(tmp_path / "rt.mcap", _inprocess_log(s, tmp_path / "ref.mcap"))
    assert_no_leftovers(res.run_id)


@pytest.mark.parametrize("fault,expect", [("hang:controller 3:400", "controller 3 hung at step 400"),
                                          ("raise:plant 2:300", "plant 2 failed at step 300")])
def test_hung_or_failing_node_is_reported(tmp_path, paper_observer, fault, expect):
    """A node stuck computing one step (alive, heartbeating) and a node whose plant raises: a ``fault``
    manipulator in the scenario (docs/MANIPULATORS.md) acting in the real node process."""
    from cosim.log import read_log
    from cosim.runtime import RunFailure, run_distributed
    from runtime_helpers import with_manipulators

    action, who, step = fault.split(":")
    role, agent = who.split()
    paper_observer = with_manipulators(paper_observer, f"""
[[manipulators]]
kind = "fault"
action = "{action}"
role = "{role}"
agents = ["{agent}"]
step = {step}
""")
    s = paper_observer.with_overrides(t_end=50.0)
    info: dict = {}
    t_seen: dict = {}

    fault_step = int(fault.split(":")[-1])

    def on_tick(m):  # the last moment the run was seen progressing before the fault
        if m >= fault_step - 64 and "t" not in t_seen:
            t_seen["t"] = time.monotonic()

    with pytest.raises(RunFailure, match=expect) as ei:
        run_distributed(s, out=tmp_path / "f.mcap", progress=False, step_timeout=1.0,
                        on_started=lambda i: info.update(i), on_tick=on_tick)
    if "t" in t_seen:  # hang guard only (the detection latency is a benchmark figure)
        assert time.monotonic() - t_seen["t"] < 120.0, "detection hung"
    assert_no_leftovers(info["run_id"])
    log = read_log(tmp_path / "f.mcap")
    assert log.complete and log.summary["status"] == "failed" and expect.split(" at")[0] in log.summary["error"]
    assert int(log.summary["last_complete_step"]) < fault_step and ei.value.step == fault_step


def test_divergence_raises_the_same_exception_type_as_in_process(tmp_path):
    """A diverging loop (the adaptive law at a step the advisor refuses) raises cosim.lockstep.DivergenceError
    distributed too (a RunFailure naming the node and step), as in process."""
    from cosim.inprocess import run_inprocess
    from cosim.runtime import RunFailure, run_distributed
    from cosim.scenario import load_scenario, parse_scenario
    from cosim.lockstep import DivergenceError

    text = load_scenario(EXAMPLES / "paper_adaptive.toml").source_text
    s = parse_scenario(text.replace("d0 = 1.0", 'd0 = 1.0\nstep_check = "warn"'), EXAMPLES / "x.toml")
    s = s.with_overrides(t_end=20.0, step=1e-2)
    with pytest.raises(DivergenceError, match="not finite at step") as ref:
        run_inprocess(s, out=None, progress=False)
    info: dict = {}
    with pytest.raises(DivergenceError, match="not finite at step") as ei:
        run_distributed(s, out=tmp_path / "d.mcap", progress=False, group_size=16,
                        on_started=lambda i: info.update(i))
    assert isinstance(ei.value, RunFailure) and ei.value.node and ei.value.step is not None
    assert f"at step {ei.value.step} " in str(ref.value)  # the same step: the same values
    assert_no_leftovers(info["run_id"])


def test_early_exchange_of_a_law_whose_value_depends_on_y_is_refused(tmp_path):
    """early_exchange sends v_i(t_{k+1}) before y_i(t_{k+1}) is known: right for the observer laws only. Forced
    on the static law (it exchanges y itself), the controller names the cause instead of logging wrong values."""
    from cosim.runtime import RunFailure, run_distributed
    from cosim.scenario import load_scenario

    s = load_scenario(EXAMPLES / "paper_static.toml").with_overrides(t_end=0.05)
    info: dict = {}
    with pytest.raises(RunFailure, match=r"controller \S+.*exchanged value depends on y\(t_k\); run without early "
                                         r"exchange") as ei:
        run_distributed(s, out=tmp_path / "e.mcap", progress=False, group_size=16, early_exchange=True,
                        on_started=lambda i: info.update(i))
    assert ei.value.node and ei.value.node.startswith("controller ")
    from cosim.log import read_log

    assert read_log(tmp_path / "e.mcap").summary["status"] == "failed"  # the log written so far stays readable
    assert_no_leftovers(info["run_id"])
