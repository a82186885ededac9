"""The distributed nodes on the loopback host equal the lockstep loop bit for bit (no Zenoh).

A real :class:`~cosim.runtime.nodes.PlantNode` / :class:`~cosim.runtime.nodes.ControllerNode` pair per agent
runs on :class:`cosim.lockstep.loopback.LoopbackHost` under a granted window, as the scheduler grants; their
records (from the ACKs) must be the records :func:`cosim.lockstep.run_steps` gives, byte for byte.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from cosim.lockstep.loopback import LoopbackError, LoopbackHost, lockstep_records, loopback_config, run_loopback
from cosim.lockstep.rules import recorded_steps
from cosim.scenario import load_scenario, parse_scenario

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"

PAIR = """
[run]
name = "pair"
step = 1e-3
t_end = 0.3
[log]
every = 7
[model]
A = [[0.0, 1.0], [-1.0, 1.0]]
B = [[0.0], [1.0]]
C = [[1.0, 0.0], [0.0, 1.0]]
[law]
kind = "{kind}"
{extra}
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
input = [{{ kind = "sin", amplitude = 1.0, omega = 2.0 }}]
"""


def _equal_bitwise(got, want) -> None:
    assert set(got) == set(want)
    for node in want:
        assert sorted(got[node]) == sorted(want[node]), node
        for k, rec in want[node].items():
            assert got[node][k].dtype == rec.dtype and got[node][k].tobytes() == rec.tobytes(), (node, k)


@pytest.mark.parametrize("kind, extra", [("static", "kappa = 0.1\nc1 = \"auto\"\nc2 = \"auto\""),
                                         ("adaptive", "kappa = 0.1\nd0 = 1.0\nstep_check = \"off\"")])
def test_one_follower_one_leader_equals_run_steps(kind, extra):
    s = parse_scenario(PAIR.format(kind=kind, extra=extra))
    got = run_loopback(s, window=5, ack_every=3)
    want = lockstep_records(s)
    _equal_bitwise(got.records, want)
    assert sorted(want[("plant", "1")]) == recorded_steps(7, s.steps)  # 0, 7, ..., and the last step 300
    assert got.layouts[("controller", "1")] == [("u", 1), ("v", 2)] + ([("d", 1)] if kind == "adaptive" else [])
    assert got.layouts[("controller", "2")] == [("u", 1), ("v", 2)]  # a leader logs no internal state
    # the window bounds the lead: steps 0..4 first, then up to 5 steps beyond the last acknowledged one
    assert got.grants[0] == 4 and got.grants[-1] == s.steps
    assert all(a < b for a, b in zip(got.grants, got.grants[1:], strict=False)) and len(got.grants) > s.steps // 5


@pytest.mark.parametrize("wire", [True, False])
def test_paper_example_equals_run_steps(wire):
    s = load_scenario(EXAMPLES / "paper_observer_adaptive.toml").with_overrides(t_end=0.05)
    got = run_loopback(s, window=8, ack_every=4, wire=wire)
    _equal_bitwise(got.records, lockstep_records(s))
    # every node acknowledged at the ACK cadence: steps 3, 7, ... and the last one
    assert all(acks == sorted(set(acks)) and acks[-1] == s.steps for acks in got.acks.values())


def test_a_node_that_is_never_granted_stops_the_loopback_run():
    """The mock-scheduler side: with no step granted the nodes send nothing, and the run says why."""
    s = parse_scenario(PAIR.format(kind="static", extra="kappa = 0.1"))
    cfg = loopback_config(s)
    host = LoopbackHost(cfg)
    from cosim.build import build_graph
    from cosim.runtime.host import make_nodes

    host.nodes = make_nodes(host, s, build_graph(s), ["1"], ["1"])
    host.drain()
    assert host.node_messages == []  # no GRANT: no DATA, no ACK
    with pytest.raises(LoopbackError, match="no node progressed"):
        run_loopback(s, window=0)
    for n in host.nodes:
        n.close()


def test_records_hold_finite_values_of_the_run():
    s = parse_scenario(PAIR.format(kind="static", extra="kappa = 0.1"))
    rec = lockstep_records(s)
    assert all(np.all(np.isfinite(r)) for node in rec.values() for r in node.values())
