"""The maps over a ``rate`` window's period are the scheduler's too (docs/PROTOCOL.md, section 3 ``rate_maps``
and section 3b, Multi-rate controllers): CONFIG's node section carries, for an agent whose rate windows set
another period, the observer map and the adaptive gain update over that period, equal to scipy's; a law
handed maps computes none itself and names the agent and the period when one is missing; a CONFIG without
rate windows carries no ``rate_maps``."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg as sla

from cosim.scenario import parse_scenario

ROOT = Path(__file__).resolve().parents[2]
EXAMPLES = ROOT / "examples"

# follower 3 (period 10) at 20 steps, leader 7 (period 5) at every step, follower 1 (period 1) at 4 steps
# twice (one period shipped once), follower 2 at its own period (nothing to ship)
RATES = """
[[manipulators]]
kind = "rate"
agents = ["3"]
period = 20
window = [0.2, 0.6]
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
kind = "rate"
agents = ["1"]
period = 4
window = [0.8, 1.0]
[[manipulators]]
kind = "rate"
agents = ["2"]
period = 1
window = [0.4, 0.8]
"""
WANT = {"3": [20], "7": [1], "1": [4]}


def _scenario(base: str = "multirate.toml", rates: str = RATES):
    text = (EXAMPLES / base).read_text()
    text = re.sub(r"^t_end = .*$", "t_end = 1.2", text, count=1, flags=re.M)
    return parse_scenario(text + rates, EXAMPLES / base)


def _node(s) -> dict:
    """CONFIG's node section as a node receives it (through JSON)."""
    from cosim.build import build_design, build_graph
    from cosim.runtime.nodeconfig import node_section

    sec = node_section(s, build_graph(s), design=build_design(s), steps=s.steps, h_ns=s.h_ns, every=1,
                       window=8, ack_every=2, early_exchange=True)
    return json.loads(json.dumps(sec))


def _scipy_observer_map(design, h: float, state: bool) -> np.ndarray:
    """expm([[A + L C, B, -L], [0, 0, 0]] h), top n rows, written out here (columns Gamma_y C for y = x)."""
    A, B, C, L = design.A, design.B, design.C, design.L
    n, p, q = A.shape[0], B.shape[1], C.shape[0]
    Z = np.zeros((n + p + q, n + p + q))
    Z[:n, :n], Z[:n, n:n + p], Z[:n, n + p:] = A + L @ C, B, -L
    M = sla.expm(Z * h)[:n, :]
    return np.hstack([M[:, :n + p], M[:, n + p:] @ C]) if state else M


def test_config_carries_each_window_periods_observer_map_equal_to_scipys():
    from cosim.build import build_design

    s = _scenario()
    design = build_design(s)
    agents = _node(s)["agents"]
    assert {a for a, e in agents.items() if "rate_maps" in e} == set(WANT)
    for a, periods in WANT.items():
        entries = agents[a]["rate_maps"]
        assert [e["period"] for e in entries] == periods, a
        for e in entries:
            h = (e["period"] * s.h_ns) * 1e-9
            want = _scipy_observer_map(design, h, agents[a]["measurement"] == "state")
            assert np.array_equal(np.array(e["observer_zoh"]), want), (a, e["period"])
            assert e["d_zoh"] is None  # a fixed-gain law
            assert not np.array_equal(want, np.array(agents[a]["law"]["observer_zoh"]))  # another period's map


def test_config_carries_the_adaptive_gain_update_of_a_window_period():
    s = _scenario("paper_observer_adaptive.toml", '\n[[manipulators]]\nkind = "rate"\nagents = ["3"]\n'
                  'period = 4\nwindow = [0.4, 0.8]\n')
    e = _node(s)["agents"]["3"]
    (entry,) = e["rate_maps"]
    law = e["law"]
    x = -law["tau"] * law["phi"] * (4 * s.h_ns) * 1e-9
    assert entry["period"] == 4 and entry["d_zoh"] == [math.exp(x), -math.expm1(x) / law["phi"]]
    assert entry["observer_zoh"] is not None


def test_a_config_without_rate_windows_has_no_rate_maps():
    agents = _node(_scenario(rates=""))["agents"]
    assert not [a for a, e in agents.items() if "rate_maps" in e]


def test_the_nodes_laws_step_with_the_shipped_maps():
    """What a cosim node builds from CONFIG (cosim.runtime.host) holds the window period's map as shipped."""
    from controllers.design import Design
    from cosim.build import build_design, build_graph, build_laws
    from cosim.runtime.host import _zoh_maps

    s = _scenario()
    design = build_design(s)
    node = _node(s)
    laws = build_laws(s, Design.from_dict(json.loads(json.dumps(design.to_dict()))), build_graph(s),
                      _zoh_maps(node))
    for a in WANT:
        for e in node["agents"][a]["rate_maps"]:
            h = (e["period"] * s.h_ns) * 1e-9
            assert np.array_equal(laws[a].observer_map(h), np.array(e["observer_zoh"])), a


def test_a_law_handed_no_map_for_a_window_period_names_agent_and_period():
    from controllers.errors import MissingMapError
    from cosim.build import build_design, build_graph, build_laws, zoh_maps

    s = _scenario()
    design = build_design(s)
    maps = zoh_maps(s, design)
    assert sorted(maps["3"]["observer_rates"]) == [20]
    del maps["3"]["observer_rates"]
    laws = build_laws(s, design, build_graph(s), maps)
    with pytest.raises(MissingMapError, match=r"ObserverLaw 3: no observer map for a controller period of 0\.02 s"):
        laws["3"].observer_map((20 * s.h_ns) * 1e-9)
    laws["3"].observer_map((10 * s.h_ns) * 1e-9)  # its own period's map is there
    # no maps handed in at all (replay, the protocol checker's reference): the law computes its maps itself
    free = build_laws(s, design, build_graph(s))
    assert np.array_equal(free["3"].observer_map((20 * s.h_ns) * 1e-9),
                          zoh_maps(s, design)["3"]["observer_rates"][20])


def test_a_run_missing_a_window_map_fails_naming_it(tmp_path, monkeypatch):
    """The in-process runner steps with zoh_maps' maps: without the window's it stops with the named error
    (no silent exponential), so the maps it uses are the ones CONFIG ships."""
    import cosim.inprocess as inprocess
    from controllers.errors import MissingMapError

    real = inprocess.zoh_maps

    def without_rates(s, design):
        return {a: {k: v for k, v in m.items() if k != "observer_rates"} for a, m in real(s, design).items()}

    monkeypatch.setattr(inprocess, "zoh_maps", without_rates)
    with pytest.raises(MissingMapError, match=r"ObserverLaw 3: .* 0\.02 s"):
        inprocess.run_inprocess(_scenario(), out=tmp_path / "x.mcap", progress=False)
