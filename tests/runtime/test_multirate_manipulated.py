"""A manipulated multi-rate run distributed (real node processes over Zenoh) gives the in-process log bit for
bit (docs/MANIPULATORS.md, Multi-rate agents): examples/multirate.toml, follower 3 at period 10 with phase 3,
with every wire kind of tests/runtime/test_manipulators_distributed.py at once, with switching graphs, and with
``rate`` windows."""

from __future__ import annotations

import numpy as np
import pytest
from runtime_helpers import EXAMPLES, assert_no_leftovers, with_manipulators
from test_manipulators_distributed import SWITCHING, WIRES

pytestmark = pytest.mark.distributed  # real node processes over Zenoh

# rate windows (cosim/manipulators/rate.py): follower 3 (period 10, phase 3) at 20 ms, leader 7 (period 5) at
# every step, follower 1 (period 1: wrapped only for its window) at 4 ms; a loss on every v besides
RATE = """
[[manipulators]]
kind = "rate"
agents = ["3"]
period = 20
phase = 3
window = [0.203, 0.603]
[[manipulators]]
kind = "rate"
agents = ["7"]
period = 1
window = [0.5, 1.0]
[[manipulators]]
kind = "rate"
agents = ["1"]
period = 4
window = [0.4, 0.8]
[[manipulators]]
kind = "loss"
signal = "v"
p = 0.3
"""


def _signals_equal(a, b, s) -> None:
    for agent in s.agent_names:
        for sig in ("x", "y", "u", "v") + (("d",) if b.has(agent, "d") else ()):
            ta, va = a.signals(agent, sig)
            tb, vb = b.signals(agent, sig)
            assert np.array_equal(ta, tb) and np.array_equal(va, vb), (agent, sig, np.abs(va - vb).max())


def _events(log) -> list[tuple[int, str]]:
    return [(e["t_ns"], e["message"]) for e in log.events if e["kind"] in ("manipulator", "warning")]


@pytest.mark.parametrize("tables,group_size", [(WIRES, 3), (SWITCHING, 0), (RATE, 4)],
                         ids=["wires", "switching", "rate"])
def test_manipulated_multirate_run_equals_inprocess_bit_for_bit(tmp_path, tables, group_size):
    from cosim.inprocess import run_inprocess
    from cosim.log import read_log
    from cosim.runtime import run_distributed
    from cosim.scenario import load_scenario, parse_scenario

    base = load_scenario(EXAMPLES / "multirate.toml")
    text = base.source_text.replace('period = 10 ', 'period = 10\nphase = 3 ', 1)
    s = with_manipulators(parse_scenario(text, base.path), tables).with_overrides(t_end=1.2)
    assert s.multirate and s.phase_of("3") == 3
    opts = {"group_size": group_size} if group_size else {}
    res = run_distributed(s, out=tmp_path / "dist.mcap", progress=False, **opts)
    assert_no_leftovers(res.run_id)
    run_inprocess(s, out=tmp_path / "ref.mcap", progress=False)
    a, b = read_log(tmp_path / "dist.mcap"), read_log(tmp_path / "ref.mcap")
    assert a.summary["status"] == "completed" and a.meta["agent_periods"] == b.meta["agent_periods"]
    _signals_equal(a, b, s)
    assert _events(a) == _events(b) and any(e[1].endswith(": active") for e in _events(a))
