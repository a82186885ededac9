"""Multi-rate agents (cosim.multirate; docs/SCENARIO.md, Multi-rate agents): the scenario fields and their
errors, the held signals in process, every period 1 giving today's log bit for bit, the run metadata and
CONFIG, and the same log in process and distributed."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from cosim.scenario import ScenarioError, load_scenario, parse_scenario

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"
MULTIRATE = EXAMPLES / "multirate.toml"
SIGNALS = ("y", "u", "v", "x")


def _text(t_end: float | None = None, every: int | None = None, periods: dict[str, int] | None = None,
          phases: dict[str, int] | None = None, base: Path = MULTIRATE) -> str:
    """The scenario text of ``base`` with another horizon, decimation, periods or phases."""
    text = base.read_text()
    if t_end is not None:
        text = re.sub(r"^t_end = .*$", f"t_end = {t_end!r}", text, count=1, flags=re.M)
    if every is not None:
        text = re.sub(r"^every = .*$", f"every = {every}", text, count=1, flags=re.M)
    text = re.sub(r"^period = .*\n", "", text, flags=re.M)
    for name, per in (periods or {}).items():
        extra = f"\nperiod = {per}" + (f"\nphase = {phases[name]}" if phases and name in phases else "")
        text = text.replace(f'name = "{name}"', f'name = "{name}"{extra}', 1)
    return text


def _run(text: str, out: Path):
    from cosim.inprocess import run_inprocess
    from cosim.log import read_log

    res = run_inprocess(parse_scenario(text, MULTIRATE), out=out, progress=False)
    return res, read_log(out)


def _assert_equal_signals(a, b, agents) -> None:
    for agent in agents:
        for sig in SIGNALS:
            ta, va = a.signals(agent, sig)
            tb, vb = b.signals(agent, sig)
            assert np.array_equal(ta, tb) and np.array_equal(va, vb), (agent, sig)


# ------------------------------------------------------------------------------------- scenario fields


def test_example_periods_and_accessors():
    s = load_scenario(MULTIRATE)
    assert s.multirate
    assert {i: s.period_of(i) for i in s.agent_names} == {"1": 1, "2": 1, "3": 10, "4": 1, "5": 1, "6": 1,
                                                          "7": 5, "8": 5}
    assert all(s.phase_of(i) == 0 for i in s.agent_names)
    assert s.h_ns == 1_000_000  # the paper example's h = 1 ms: the periods are 1, 5 and 10 ms
    assert not load_scenario(EXAMPLES / "paper_observer.toml").multirate


@pytest.mark.parametrize("table,problem", [
    ("period = 0", "agents[2 (name '3')].period: Input should be greater than or equal to 1"),
    ("period = 2.5", "agents[2 (name '3')].period: Input should be a valid integer, got a number with a fractional "
                     "part"),
    ("period = true", "agents[2 (name '3')].period"),
    ("period = 4\nphase = -1", "agents[2 (name '3')].phase: Input should be greater than or equal to 0"),
    ("period = 4\nphase = 4", "agents[2 (name '3')].phase: 4 must be below the period (4)"),
    ("phase = 1", "agents[2 (name '3')].phase: 1 must be below the period (1)"),
    ("period = 7", "agents[2 (name '3')].period: run.t_end = 50 s is 50000 macro steps, not a whole number of this "
                   "agent's periods of 7 steps; use t_end = 49.994 or 50.001"),
])
def test_bad_periods_are_named(table, problem):
    text = _text().replace('name = "3"', f'name = "3"\n{table}', 1)
    with pytest.raises(ScenarioError) as ei:
        parse_scenario(text, Path("mr.toml"))
    assert any(p.startswith("mr.toml: " + problem) for p in ei.value.problems), ei.value.problems


def test_discontinuous_law_and_manipulators_refuse_multirate():
    text = (EXAMPLES / "paper_discontinuous.toml").read_text().replace('name = "3"', 'name = "3"\nperiod = 2', 1)
    with pytest.raises(ScenarioError) as ei:
        parse_scenario(text, Path("d.toml"))
    assert "d.toml: agents[2 (name '3')].period: the discontinuous law (sscdis) cannot run at a period of 2" \
        in ei.value.problems[0]
    # its leaders have no g_hat: they may be slower
    parse_scenario((EXAMPLES / "paper_discontinuous.toml").read_text().replace(
        'role = "leader"', 'role = "leader"\nperiod = 2'), Path("d.toml"))
    text = MULTIRATE.read_text() + '\n[[manipulators]]\nkind = "noise"\nsigma = 0.01\n'
    with pytest.raises(ScenarioError) as ei:
        parse_scenario(text, Path("m.toml"))
    assert any(p.startswith("m.toml: manipulators: not supported with multi-rate agents") for p in ei.value.problems)


# ------------------------------------------------------------------------------------- in process


@pytest.fixture(scope="module")
def phased_log(tmp_path_factory):
    """0.2 s of the example, every step recorded, follower 3 at period 10 with phase 3."""
    text = _text(t_end=0.2, every=1, periods={"3": 10, "7": 5, "8": 5}, phases={"3": 3})
    return _run(text, tmp_path_factory.mktemp("mr") / "phased.mcap")[1]


def _changes(values: np.ndarray) -> list[int]:
    return [int(k) for k in np.flatnonzero(np.any(np.diff(values, axis=0) != 0, axis=1)) + 1]


def test_held_values_change_only_at_the_agents_steps(phased_log):
    log = phased_log
    assert json.loads(log.meta["agent_periods"]) == {"1": [1, 0], "2": [1, 0], "3": [10, 3], "4": [1, 0],
                                                     "5": [1, 0], "6": [1, 0], "7": [5, 0], "8": [5, 0]}
    t, u3 = log.signals("3", "u")
    assert t.size == 201
    assert np.all(u3[:3] == 0.0)  # before its first step (phase 3): zero input
    assert _changes(u3) == list(range(3, 201, 10))  # its command changes at k = 3, 13, 23, ...
    v3 = log.signals("3", "v")[1]
    assert np.all(v3[:3] == 0.0)  # its observer's v0 until its first step
    assert set(_changes(v3)) <= set(range(3, 201, 10)) and len(_changes(v3)) >= 15
    for leader in ("7", "8"):
        assert set(_changes(log.signals(leader, "u")[1])) <= set(range(0, 201, 5))
        assert set(_changes(log.signals(leader, "v")[1])) <= set(range(0, 201, 5))
        assert len(_changes(log.signals(leader, "v")[1])) >= 30
    # the plants step at every base step with the held input: x changes every step
    assert len(_changes(log.signals("3", "x")[1])) == 200
    # a fast follower commands every step
    assert len(_changes(log.signals("1", "u")[1])) == 200


def test_every_period_one_gives_the_paper_observer_log_bit_for_bit(tmp_path):
    """examples/multirate.toml with every period 1 is examples/paper_observer.toml: the same signals bit for
    bit, and no agent_periods metadata."""
    res_a, a = _run(_text(t_end=2.0), tmp_path / "all1.mcap")
    from cosim.inprocess import run_inprocess
    from cosim.log import read_log

    s = load_scenario(EXAMPLES / "paper_observer.toml").with_overrides(t_end=2.0)
    res_b = run_inprocess(s, out=tmp_path / "po.mcap", progress=False)
    b = read_log(tmp_path / "po.mcap")
    _assert_equal_signals(a, b, s.agent_names)
    assert "agent_periods" not in a.meta and "agent_periods" not in b.meta
    assert res_a.hull_distance_final == res_b.hull_distance_final


def test_multirate_example_contains_in_process(tmp_path):
    """The whole 50 s of examples/multirate.toml: every follower ends near the leaders' hull (single rate:
    below 0.032; the slow follower's 10 ms hold widens its band)."""
    from cosim.inprocess import run_inprocess

    res = run_inprocess(load_scenario(MULTIRATE), progress=False)
    assert max(res.hull_distance_final.values()) < 0.1, res.hull_distance_final


def test_config_node_section_has_the_periods_and_the_maps_of_each_period():
    from controllers.laws import agent_observer_zoh
    from cosim.build import build_design, build_graph
    from cosim.runtime.nodeconfig import node_section

    s = load_scenario(MULTIRATE).with_overrides(t_end=0.01)
    design = build_design(s)
    sec = node_section(s, build_graph(s), design=design, steps=s.steps, h_ns=s.h_ns, every=1, window=8,
                       ack_every=2, early_exchange=True)
    assert {i: (a["period"], a["phase"]) for i, a in sec["agents"].items()} == {
        i: (s.period_of(i), 0) for i in s.agent_names}
    for i, per in (("3", 10), ("7", 5), ("1", 1)):
        want = agent_observer_zoh(design.A, design.B, design.C, design.L, per * 1e-3, i == "7")
        np.testing.assert_allclose(np.array(sec["agents"][i]["law"]["observer_zoh"]), want, rtol=1e-13, atol=1e-15)


# ------------------------------------------------------------------------------------- distributed


@pytest.mark.distributed
def test_multirate_distributed_equals_in_process_bit_for_bit(tmp_path):
    """examples/multirate.toml (0.3 s, every step recorded, follower 3 with phase 3): one process per node over
    Zenoh gives the in-process log's signals bit for bit."""
    from cosim.log import read_log
    from cosim.runtime import run_distributed

    text = _text(t_end=0.3, every=1, periods={"3": 10, "7": 5, "8": 5}, phases={"3": 3})
    _, ref = _run(text, tmp_path / "ref.mcap")
    s = parse_scenario(text, MULTIRATE)
    run_distributed(s, out=tmp_path / "dist.mcap", progress=False)
    dist = read_log(tmp_path / "dist.mcap")
    assert dist.meta["mode"] == "distributed" and dist.meta["agent_periods"] == ref.meta["agent_periods"]
    _assert_equal_signals(dist, ref, s.agent_names)
