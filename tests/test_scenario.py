"""Scenario files: every example loads; a broken file gets an error naming the file, the key and the reason."""

from __future__ import annotations

from pathlib import Path

import pytest

from cosim.scenario import ScenarioError, load_scenario, parse_scenario

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
PAPER = (EXAMPLES / "paper_adaptive.toml").read_text()


@pytest.mark.parametrize("path", sorted(EXAMPLES.glob("*.toml")), ids=lambda p: p.name)
def test_every_example_loads(path: Path) -> None:
    s = load_scenario(path)
    assert s.followers and s.leaders
    assert s.steps > 0


def test_paper_scenario_content() -> None:
    s = parse_scenario(PAPER)
    assert s.followers == ["1", "2", "3", "4", "5", "6"]
    assert s.leaders == ["7", "8"]
    assert s.h_ns == 100_000
    assert s.steps == 500_000
    assert ("7", "1") in s.spec.graph.directed_edges() and ("2", "1") in s.spec.graph.directed_edges()


def problems_of(text: str) -> list[str]:
    with pytest.raises(ScenarioError) as info:
        parse_scenario(text, Path("broken.toml"))
    return info.value.problems


def test_misspelled_key_is_named() -> None:
    [msg] = problems_of(PAPER.replace("kappa = 0.1", "kapa = 0.1"))
    assert msg.startswith("broken.toml: law.kapa:") and "unknown key" in msg


def test_wrong_shape_names_the_agent() -> None:
    msgs = problems_of(PAPER.replace("x0 = [1.550313, 0.493555]", "x0 = [1.550313]"))
    assert any("agents[1 (name '2')].x0" in m and "2 entries" in m for m in msgs), msgs


def test_bad_value_and_all_problems_at_once() -> None:
    text = PAPER.replace("step = 1e-4", "step = -1e-4").replace("tau = 5.0", "tau = 'fast'")
    msgs = problems_of(text)
    assert any("run.step" in m and "greater than 0" in m for m in msgs), msgs
    assert any(m.startswith("broken.toml: law.tau") for m in msgs), msgs


def test_not_toml() -> None:
    [msg] = problems_of("[run\nname = ")
    assert "not valid TOML" in msg


def test_graph_violating_assumption1_is_explained() -> None:
    # drop the ring edge 3-4 in one direction: follower subgraph no longer undirected
    text = PAPER.replace("[3, 4], ", "").replace("edges = [[7, 1]", "edges = [[3, 4], [7, 1]")
    msgs = problems_of(text)
    assert any("3 -> 4" in m and "reverse" in m for m in msgs), msgs


def test_unknown_agent_in_graph() -> None:
    msgs = problems_of(PAPER.replace("[8, 4]]", "[9, 4]]"))
    assert any("unknown agents ['9']" in m for m in msgs), msgs


def test_state_feedback_law_needs_identity_c() -> None:
    msgs = problems_of(PAPER.replace("C = [[1.0, 0.0], [0.0, 1.0]]", "C = [[1.0, 0.0]]"))
    assert any("model.C" in m and "identity" in m for m in msgs), msgs


def test_leader_without_input() -> None:
    text = PAPER.replace('input = [{ kind = "cos", amplitude = 2.0, omega = 1.0 }]', "")
    msgs = problems_of(text)
    assert any("name '8'" in m and "input" in m for m in msgs), msgs


def test_missing_file() -> None:
    with pytest.raises(ScenarioError, match="nope.toml: cannot read"):
        load_scenario("nope.toml")


def test_overrides() -> None:
    s = parse_scenario(PAPER).with_overrides(t_end=1.0, step=1e-3)
    assert s.steps == 1000 and s.h_ns == 1_000_000


def test_default_log_decimation_bounds_a_long_run() -> None:
    """Without a [log] table a 500,000-step run records at most max_records steps (a ~10 MB log)."""
    s = parse_scenario(PAPER.replace("[log]\nevery = 10", "[log]"))
    assert s.steps == 500_000
    assert s.log_every() == 25 and s.steps // s.log_every() <= 20_000
    assert parse_scenario(PAPER.replace("every = 10", "interval = 0.005")).log_every() == 50


def test_t_end_not_a_whole_number_of_steps_is_named() -> None:
    """t_k = k h_ns in integer nanoseconds: a horizon between two steps would silently end early."""
    [msg] = problems_of(PAPER.replace("t_end = 50.0", "t_end = 1.00005"))
    assert msg == ("broken.toml: run.t_end: 1.00005 s is not a whole number of macro steps of 0.0001 s "
                   "(1000050000 ns / 100000 ns = 10000.5); use t_end = 1 or 1.0001")


def test_step_rounding_to_zero_ns_is_named() -> None:
    [msg] = problems_of(PAPER.replace("step = 1e-4", "step = 4e-10"))
    assert msg.startswith("broken.toml: run.step: 4e-10 s rounds to 0 ns")


def test_overrides_get_the_same_named_error() -> None:
    s = parse_scenario(PAPER, Path("paper.toml"))
    with pytest.raises(ScenarioError, match=r"paper.toml: run.t_end: 0.5 s is not a whole number of macro steps "
                                            r"of 0.003 s .*\(with the overrides --t-end/--step\)"):
        s.with_overrides(t_end=0.5, step=3e-3)
    assert s.with_overrides(t_end=0.6, step=3e-3).steps == 200
