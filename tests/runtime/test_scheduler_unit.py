"""The scheduler's message handling without Zenoh: real plant and controller nodes on the loopback host
(cosim.lockstep.loopback) send their READY and ACK bytes to a real Scheduler through the loopback
transport. A node's FAIL ends the run with the named error its kind says; a truncated
ACK is a ProtocolError naming its sender (docs/PROTOCOL.md, sections 3 and 6a)."""

from __future__ import annotations

import pytest

from cosim.build import build_graph
from cosim.lockstep.loopback import LoopbackHost, LoopbackTransport, loopback_config
from cosim.lockstep.participants import DivergenceError
from cosim.runtime import protocol as P
from cosim.runtime.host import make_nodes
from cosim.runtime.recorder import Recorder
from cosim.runtime.scheduler import AsapPacing, RunFailure, RunTerminated, Scheduler
from cosim.scenario import parse_scenario

PAIR = """
[run]
name = "pair"
step = 1e-3
t_end = 0.02
[model]
A = [[0.0, 1.0], [-1.0, 1.0]]
B = [[0.0], [1.0]]
C = [[1.0, 0.0], [0.0, 1.0]]
[law]
kind = "static"
kappa = 0.1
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


class _Run:
    """A scheduler and the scenario's nodes on one loopback host; the nodes' messages reach the scheduler."""

    def __init__(self, window: int = 8, ack_every: int = 4, forward: bool = True) -> None:
        s = parse_scenario(PAIR)
        self.s = s
        self.cfg = loopback_config(s, window=window, ack_every=ack_every)
        self.host = LoopbackHost(self.cfg)
        self.net = LoopbackTransport(self.host)
        self.keys = self.host.keys
        nodes = [(role, a) for a in s.agent_names for role in ("plant", "controller")]
        self.sched = Scheduler(self.net, self.keys, nodes, steps=s.steps, window=window, ack_every=ack_every,
                               config_payload=b"", recorder=Recorder(None, list(s.agent_names), s.steps, s.h_ns,
                                                                     s.log_every()),
                               pacing=AsapPacing())
        self.acks: list[tuple[str, bytes]] = []
        self.forward = forward
        self.host.on_node_message = self._from_node  # seen by the test first, then (if forward) the scheduler
        names = list(s.agent_names)
        self.host.nodes = make_nodes(self.host, s, build_graph(s), names, names)
        self.net.announce()  # the start-up handshake: liveliness token and READY from every node

    def _from_node(self, key: str, payload: bytes) -> None:
        self.acks.append((key, payload))
        if self.forward:
            self.net.from_node(key, payload)

    def grant(self, k: int) -> None:
        self.sched.granted = k  # what the scheduler's grant thread would have published
        self.host.grant(k)

    def close(self) -> None:
        for node in self.host.nodes:
            node.close()


@pytest.fixture
def run():
    r = _Run()
    yield r
    r.close()


def test_real_nodes_acks_reach_the_scheduler(run):
    """The mock nodes are real: their ACKs advance the scheduler's acknowledged steps to the last one."""
    assert set(run.sched.ready) == {(role, a) for a in ("1", "2") for role in ("plant", "controller")}
    k = -1
    while run.sched.min_acked < run.s.steps and k < run.s.steps:
        k = min(run.sched.min_acked + run.cfg.window, run.s.steps)
        run.grant(k)
    assert run.sched.failure is None
    assert run.sched.min_acked == run.s.steps and set(run.sched.acked.values()) == {run.s.steps}


@pytest.mark.parametrize("exc, role, error", [
    (DivergenceError("u is not finite"), "controller", "DivergenceError: u is not finite"),
    (RuntimeError("fmi2DoStep returned Error"), "plant", "RuntimeError: fmi2DoStep returned Error"),
])
def test_a_nodes_fail_ends_the_run_with_its_kind_and_words(run, exc, role, error):
    run.grant(5)
    fail = P.failure_of(exc, f"{role} 1", role, 6)  # what the node's host sends (host.Host._fail)
    run.net.from_node(run.keys.node(role, "1"), P.encode_fail(fail))
    f = run.sched.failure
    assert type(f) is RunFailure and (f.node, f.step) == (f"{role} 1", 6)
    assert str(f) == f"{role} 1 failed at step 6: {error}"
    assert f.kind is (P.FailKind.DIVERGENCE if isinstance(exc, DivergenceError) else P.FailKind.PLANT_ERROR)


def test_a_plants_termination_ends_the_run_cleanly_at_its_time(run):
    run.grant(5)
    fail = P.FailReport(P.FailKind.TERMINATED, 4, "plant 2", "the FMU requested termination", 0.004)
    run.net.from_node(run.keys.node("plant", "2"), P.encode_fail(fail))
    f = run.sched.failure
    assert isinstance(f, RunTerminated) and (f.node, f.step, f.t) == ("plant 2", 4, 0.004)
    assert str(f) == "the FMU requested termination"


def test_a_text_fail_of_an_earlier_node_ends_the_run_with_its_text(run):
    run.net.from_node(run.keys.node("controller", "2"),
                    P.encode_control(P.Kind.FAIL, 3, "controller 2 failed at step 3: the scheduler is gone"))
    f = run.sched.failure
    assert type(f) is RunFailure and f.kind is P.FailKind.ERROR and f.node == "controller 2"
    assert str(f) == "controller 2 failed at step 3: the scheduler is gone"


@pytest.mark.parametrize("cut", [17, 20, 31])
def test_a_truncated_ack_is_a_protocol_error_naming_the_sender(cut):
    r = _Run(forward=False)
    try:
        r.grant(3)
        key, ack = next((k, m) for k, m in r.acks if k == r.keys.node("plant", "1"))
        assert P.decode_header(ack)[0] == P.Kind.ACK
        r.net.from_node(key, ack[:cut])
        f = r.sched.failure
        assert type(f) is RunFailure and f.node == "plant 1", f
        assert str(f) == (f"refused a message from plant 1 on {key}: ProtocolError: ACK message of {cut} bytes, "
                          f"expected at least 32 (header and sub-header)")
    finally:
        r.close()
