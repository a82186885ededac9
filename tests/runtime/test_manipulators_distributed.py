"""Manipulated runs distributed (real node processes over Zenoh) give the in-process log bit for bit.

Every wire kind at once in one run (delay per edge and per signal, loss, drop-out, saturation,
quantization, noise), switching graphs in another; the effects of each kind are tests/test_manipulators.py's.
The ``fault`` kind's raise and hang: tests/runtime/test_distributed.py (test_hung_or_failing_node_is_reported).
"""

from __future__ import annotations

import numpy as np
import pytest

from runtime_helpers import EXAMPLES, assert_no_leftovers, with_manipulators

pytestmark = pytest.mark.distributed  # real node processes over Zenoh

WIRES = """
[[manipulators]]
kind = "delay"
edges = [[7, 1]]
n = 20
window = [0.3]
[[manipulators]]
kind = "delay"
signal = "y"
agents = ["5"]
n = 3
[[manipulators]]
kind = "delay"
signal = "u"
agents = ["6"]
n = 2
window = [0.2, 0.9]
[[manipulators]]
kind = "loss"
signal = "v"
p = 0.3
[[manipulators]]
kind = "loss"
signal = "u"
agents = ["4"]
p = 0.2
[[manipulators]]
kind = "dropout"
agents = ["3"]
window = [0.5, 0.8]
[[manipulators]]
kind = "saturation"
limit = 0.6
[[manipulators]]
kind = "quantization"
agents = ["2"]
quantum = 0.05
[[manipulators]]
kind = "noise"
agents = ["1", "8"]
sigma = 0.01
"""

SWITCHING = """
[[manipulators]]
kind = "switching"
window = [0.3, 0.6]
graph = { undirected = [[1, 2], [2, 3], [3, 4], [4, 5], [5, 6]], edges = [[8, 6], [7, 3]] }
[[manipulators]]
kind = "switching"
window = [0.6, 0.9]
graph = { undirected = [[1, 2], [2, 3], [3, 4], [4, 5], [5, 6], [6, 1]] }
[[manipulators]]
kind = "loss"
edges = [[2, 3]]
p = 0.5
"""


@pytest.mark.parametrize("example,tables,group_size", [("paper_observer", WIRES, 3), ("paper_adaptive", WIRES, 4),
                                                       ("paper_observer", SWITCHING, 4)],
                         ids=["observer-wires", "adaptive-wires", "observer-switching"])
def test_manipulated_run_equals_inprocess_bit_for_bit(tmp_path, example, tables, group_size):
    """Observer law (early exchange: v_i does not depend on y_i) and a state-feedback adaptive law
    (v_i = y_i as the controller sees it: noisy, delayed)."""
    from cosim.inprocess import run_inprocess
    from cosim.log import read_log
    from cosim.runtime import run_distributed
    from cosim.scenario import load_scenario

    base = load_scenario(EXAMPLES / f"{example}.toml")
    s = with_manipulators(base, tables).with_overrides(t_end=1.2)
    res = run_distributed(s, out=tmp_path / "dist.mcap", progress=False, group_size=group_size)
    assert_no_leftovers(res.run_id)
    run_inprocess(s, out=tmp_path / "ref.mcap", progress=False)
    plain = tmp_path / "plain.mcap"
    run_inprocess(base.with_overrides(t_end=1.2), out=plain, progress=False)
    a, b, p = read_log(tmp_path / "dist.mcap"), read_log(tmp_path / "ref.mcap"), read_log(plain)
    assert a.summary["status"] == "completed"
    changed = 0
    for agent in s.agent_names:
        for sig in ("x", "y", "u", "v") + (("d",) if b.has(agent, "d") else ()):
            ta, va = a.signals(agent, sig)
            tb, vb = b.signals(agent, sig)
            assert np.array_equal(ta, tb) and np.array_equal(va, vb), (agent, sig, np.abs(va - vb).max())
            changed += not np.array_equal(va, p.signals(agent, sig)[1])
    assert changed >= 10  # the manipulators acted
    # the windows are in both logs, identically
    ev = lambda log: [(e["t_ns"], e["message"]) for e in log.events if e["kind"] in ("manipulator", "warning")]
    assert ev(a) == ev(b) and any(e[1].endswith(": active") for e in ev(a))


def test_fault_kill_ends_the_node_process(tmp_path, paper_observer):
    """``action = "kill"``: the plant's process kills itself (SIGKILL) at the step; the run names it dead."""
    from cosim.log import read_log
    from cosim.runtime import RunFailure, run_distributed

    s = with_manipulators(paper_observer, '[[manipulators]]\nkind = "fault"\naction = "kill"\nrole = "plant"\n'
                                          'agents = ["5"]\nstep = 300').with_overrides(t_end=20.0)
    info: dict = {}
    with pytest.raises(RunFailure, match="plant 5.*died|died.*plant 5") as ei:
        run_distributed(s, out=tmp_path / "k.mcap", progress=False, on_started=lambda i: info.update(i))
    assert ei.value.step is not None and ei.value.step <= 300
    assert_no_leftovers(info["run_id"])
    log = read_log(tmp_path / "k.mcap")
    assert log.complete and log.summary["status"] == "failed" and "plant 5" in log.summary["error"]
    assert int(log.summary["last_complete_step"]) < 300
