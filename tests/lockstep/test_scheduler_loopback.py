"""The real scheduler driving real nodes through the loopback transport (one process, no Zenoh): the
scheduler's grant rule and its refusal of an ACK beyond the granted window, unit-tested on mock nodes."""

from __future__ import annotations

import numpy as np
import pytest

from cosim.lockstep.loopback import LoopbackHost, LoopbackTransport, lockstep_records, loopback_config
from cosim.runtime import protocol as P
from cosim.runtime.recorder import Recorder
from cosim.runtime.scheduler import RunFailure, Scheduler, make_pacing
from cosim.scenario import parse_scenario

PAIR = """
[run]
name = "pair"
step = 1e-3
t_end = 0.2
[log]
every = 3
[model]
A = [[0.0, 1.0], [-1.0, 1.0]]
B = [[0.0], [1.0]]
C = [[1.0, 0.0], [0.0, 1.0]]
[law]
kind = "adaptive"
kappa = 0.1
d0 = 1.0
step_check = "off"
[design]
K = "auto"
[graph]
edges = [[2, 1]]
[[agents]]
name = "1"
x0 = [-1.2, 0.4]
[[agents]]
name = "2"
role = "leader"
x0 = [0.5, 0.1]
K = [[0.0, -2.0]]
input = [{ kind = "sin", amplitude = 1.0, omega = 2.0 }]
"""

WINDOW, ACK_EVERY = 6, 2
SLOW = 3600.0  # hang guards only: the loopback nodes send no heartbeats


def _setup():
    from cosim.build import build_graph
    from cosim.runtime.host import make_nodes

    s = parse_scenario(PAIR)
    cfg = loopback_config(s, window=WINDOW, ack_every=ACK_EVERY)
    host = LoopbackHost(cfg)
    names = list(s.agent_names)
    host.nodes = make_nodes(host, s, build_graph(s), names, names)
    transport = LoopbackTransport(host)
    recorder = Recorder(None, names, s.steps, s.h_ns, s.log_every())
    nodes = [(role, a) for a in names for role in ("plant", "controller")]
    sched = Scheduler(transport, host.keys, nodes, steps=s.steps, window=WINDOW, ack_every=ACK_EVERY,
                      config_payload=b"", recorder=recorder, pacing=make_pacing("asap", s.h_ns * 1e-9),
                      step_timeout=SLOW, heartbeat_timeout=SLOW, stall_timeout=SLOW)
    return s, host, transport, recorder, sched


def test_scheduler_grants_windows_and_records_what_run_steps_gives():
    s, host, transport, recorder, sched = _setup()
    try:
        transport.announce()
        sched.wait_ready(SLOW, progress=False)
        recorder.register()
        sched.run(progress=False)
    finally:
        for n in host.nodes:
            n.close()
    assert sched.min_acked == s.steps and sched.failure is None
    g = transport.grants
    assert g[0] == WINDOW - 1 and g[-1] == s.steps  # first the window: steps 0..WINDOW-1
    # the grant rule: monotone, and each new grant at least ack_every beyond the last (or the last step)
    assert all(b > a and (b - a >= ACK_EVERY or b == s.steps) for a, b in zip(g, g[1:], strict=False))
    # the recorder got every node's record; its last values are run_steps' at the last step
    want = lockstep_records(s)
    for a in s.agent_names:
        plant, ctrl = want[("plant", a)][s.steps], want[("controller", a)][s.steps]
        assert np.array_equal(recorder.last[("y", a)], plant[:2]) and np.array_equal(recorder.last[("x", a)], plant[2:])
        assert np.array_equal(recorder.last[("u", a)], ctrl[:1]) and np.array_equal(recorder.last[("v", a)], ctrl[1:3])
    assert np.array_equal(recorder.last[("d", "1")], want[("controller", "1")][s.steps][3:])  # the follower's d


def test_scheduler_refuses_an_ack_beyond_the_granted_window_naming_the_node():
    s, host, transport, _recorder, sched = _setup()
    try:
        transport.announce()
        sched.wait_ready(SLOW, progress=False)
        assert sched.granted == -1  # nothing granted before run()
        forged = P.encode_ack(3, np.zeros((4, 2)), np.array([0, 3], dtype=np.int64), np.zeros((2, 4)))
        transport.from_node(host.keys.node("plant", "1"), forged)
        assert sched.failure is not None and sched.failure.step == 3  # refused where it arrives
        assert sched.acked[("plant", "1")] == -1  # and not taken
        with pytest.raises(RunFailure, match="plant 1") as info:
            sched.run(progress=False)
        assert "beyond the granted window" in str(info.value)
    finally:
        for n in host.nodes:
            n.close()
