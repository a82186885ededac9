"""law.leader_feedback over the distributed runtime: a leader's plant node publishes its state as its
measurement (``"state"``) or its output (``"estimate"``); either way the log equals the in-process log."""

from __future__ import annotations

import pytest

from runtime_helpers import EXAMPLES, assert_no_leftovers

pytestmark = pytest.mark.distributed


def _scenario(feedback: str):
    from cosim.scenario import parse_scenario

    path = EXAMPLES / "paper_observer.toml"
    text = path.read_text().replace('kind = "observer"\n', f'kind = "observer"\nleader_feedback = "{feedback}"\n', 1)
    return parse_scenario(text, path).with_overrides(t_end=0.3)


@pytest.mark.parametrize("feedback,group_size", [("state", 4), ("estimate", 1)])
def test_distributed_log_equals_inprocess(tmp_path, feedback, group_size):
    from cosim.analysis.compare import compare_logs
    from cosim.inprocess import run_inprocess
    from cosim.log import read_log
    from cosim.runtime import run_distributed

    s = _scenario(feedback)
    info: dict = {}
    res = run_distributed(s, out=tmp_path / "d.mcap", group_size=group_size, progress=False,
                          on_started=lambda i: info.update(i))
    run_inprocess(s, out=tmp_path / "ref.mcap", progress=False)
    c = compare_logs(tmp_path / "d.mcap", tmp_path / "ref.mcap", atol=1e-9, rtol=1e-9)
    assert c.passed, (c.missing_in_a, c.missing_in_b, [(f.agent, f.signal, f.max_abs) for f in c.failures])
    # the leader's measurement: its state (2 values) or its output y = C x (1 value)
    assert read_log(tmp_path / "d.mcap").signals("7", "y")[1].shape[1] == (2 if feedback == "state" else 1)
    assert_no_leftovers(res.run_id)


def test_node_section_says_what_a_leader_measures():
    from cosim.build import build_design, build_graph
    from cosim.runtime.nodeconfig import node_section

    for feedback, q, meas in (("state", 2, "state"), ("estimate", 1, "output")):
        s = _scenario(feedback)
        sec = node_section(s, build_graph(s), design=build_design(s), steps=s.steps, h_ns=s.h_ns, every=1, window=8, ack_every=2,
                           early_exchange=True)
        leader, follower = sec["agents"]["7"], sec["agents"]["1"]
        assert (leader["measurement"], leader["n_outputs"], leader["records"]["plant"][0]) == (meas, q, ["y", q])
        assert (follower["measurement"], follower["n_outputs"]) == ("output", 1)
        if feedback == "state":
            assert leader["plant"]["C"] == [[1.0, 0.0], [0.0, 1.0]]
