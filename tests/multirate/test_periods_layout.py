"""Agent periods in the log metadata (cosim/log/periods.py) and the Foxglove panels per period group."""

from __future__ import annotations

import json

import pytest

from cosim.live.layout import foxglove_layout, layout_topics
from cosim.live.rates import add_rate_panels, rate_panel_ids
from cosim.log import LogError
from cosim.log.periods import parse_agent_periods, update_steps

FOLLOWERS = ["1", "2", "3", "4", "5", "6"]
LEADERS = ["7", "8"]
PERIODS = {**{f: (1, 0) for f in FOLLOWERS}, "6": (10, 0), "7": (5, 0), "8": (5, 2)}


def test_absent_key_means_period_1_for_every_agent():
    assert parse_agent_periods(None, ["1", "2"]) == {"1": (1, 0), "2": (1, 0)}


def test_the_key_is_read_with_defaults_for_agents_it_does_not_name():
    got = parse_agent_periods(json.dumps({"6": [10, 0], "8": [5, 2]}), FOLLOWERS + LEADERS)
    assert got["6"] == (10, 0) and got["8"] == (5, 2) and got["1"] == (1, 0) and got["7"] == (1, 0)


@pytest.mark.parametrize("raw", ["[1, 2]", "{\"6\": [0, 0]}", "{\"6\": [2, -1]}", "not json", "{\"6\": []}"])
def test_a_malformed_key_is_a_log_error_naming_it(raw):
    with pytest.raises(LogError, match="agent_periods"):
        parse_agent_periods(raw, ["6"], "run.mcap")


def test_update_steps_are_the_agents_own_steps():
    assert update_steps(5, 2, 20).tolist() == [2, 7, 12, 17]
    assert update_steps(3, 5, 4).tolist() == []


def _layout():
    topics = [f"/agent/{a}/{s}" for a in FOLLOWERS + LEADERS for s in ("x", "u")] + ["/run/log"]
    return foxglove_layout(followers=FOLLOWERS, leaders=LEADERS, topics=topics, state_dim=2), topics


def test_layout_has_one_panel_per_period_group_naming_its_agents():
    lay, topics = _layout()
    add_rate_panels(lay, PERIODS, topics, 1e-3, leaders=LEADERS)
    ids = rate_panel_ids(lay)
    assert ids == ["Plot!cosim_rate_p1", "Plot!cosim_rate_p5", "Plot!cosim_rate_p10"]
    cfg = lay["configById"]
    assert "10 ms" in cfg["Plot!cosim_rate_p10"]["foxglovePanelTitle"]
    labels = {pid: [s["label"] for s in cfg[pid]["paths"]] for pid in ids}
    assert labels["Plot!cosim_rate_p10"] == ["u 6 (follower, period 10)"]
    assert labels["Plot!cosim_rate_p5"] == ["u 7 (leader, period 5)", "u 8 (leader, period 5)"]
    assert len(labels["Plot!cosim_rate_p1"]) == 5
    assert {"/agent/6/u", "/agent/7/u"} <= layout_topics(lay)
    json.dumps(lay)  # JSON-ready
    # every panel id is a leaf of the layout tree
    leaves: list[str] = []

    def walk(node):
        if isinstance(node, str):
            leaves.append(node)
        else:
            walk(node["first"])
            walk(node["second"])

    walk(lay["layout"])
    assert sorted(leaves) == sorted(cfg)


def test_a_single_rate_layout_is_unchanged():
    lay, topics = _layout()
    before = json.dumps(lay, sort_keys=True)
    add_rate_panels(lay, {a: (1, 0) for a in FOLLOWERS + LEADERS}, topics, 1e-3, leaders=LEADERS)
    assert json.dumps(lay, sort_keys=True) == before
