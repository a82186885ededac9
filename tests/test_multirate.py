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


def test_overridden_horizon_must_fit_the_periods():
    with pytest.raises(ScenarioError) as ei:
        load_scenario(MULTIRATE).with_overrides(t_end=1.001)
    assert "agents[2 (name '3')].period: run.t_end = 1.001 s is 1001 macro steps, not a whole number of this " \
        "agent's periods of 10 steps; use t_end = 1 or 1.01 (with the overrides --t-end/--step)" in str(ei.value)
    assert load_scenario(MULTIRATE).with_overrides(t_end=1.01).steps == 1010


def test_discontinuous_law_refuses_multirate_and_manipulators_do_not():
    text = (EXAMPLES / "paper_discontinuous.toml").read_text().replace('name = "3"', 'name = "3"\nperiod = 2', 1)
    with pytest.raises(ScenarioError) as ei:
        parse_scenario(text, Path("d.toml"))
    assert "d.toml: agents[2 (name '3')].period: the discontinuous law (sscdis) cannot run at a period of 2" \
        in ei.value.problems[0]
    # its leaders have no g_hat: they may be slower
    parse_scenario((EXAMPLES / "paper_discontinuous.toml").read_text().replace(
        'role = "leader"', 'role = "leader"\nperiod = 2'), Path("d.toml"))
    # manipulators act on multi-rate agents (tests/multirate/test_multirate_manipulators.py)
    assert parse_scenario(MULTIRATE.read_text() + '\n[[manipulators]]\nkind = "noise"\nsigma = 0.01\n',
                          Path("m.toml")).spec.manipulators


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
    from cosim.log.periods import parse_agent_periods

    assert log.agent_periods["3"] == (10, 3) and parse_agent_periods(None, ["1"]) == {"1": (1, 0)}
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


def test_slow_observer_advances_exactly_over_its_period(phased_log):
    """Follower 3 (period 10, phase 3): at each of its steps k, its next estimate v(t_{k+10}) is the observer
    map over 10 h applied to [v(t_k); u(t_k); y(t_k)] (ZOH over its own period, eq. (observer))."""
    from controllers.laws import agent_observer_zoh
    from cosim.build import build_design

    s = parse_scenario(phased_log.scenario_text, MULTIRATE)
    d = build_design(s)
    M = agent_observer_zoh(d.A, d.B, d.C, d.L, 10e-3)
    v, u, y = (phased_log.signals("3", sig)[1] for sig in ("v", "u", "y"))
    for k in range(3, 191, 10):
        np.testing.assert_allclose(v[k + 10], M @ np.concatenate((v[k], u[k], y[k])), rtol=1e-12, atol=1e-14)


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
@pytest.mark.parametrize("opts", [{}, {"group_size": 4, "early_exchange": False}], ids=["per-node", "grouped"])
def test_multirate_distributed_equals_in_process_bit_for_bit(tmp_path, opts):
    """examples/multirate.toml (0.3 s, every step recorded, follower 3 with phase 3): one process per node over
    Zenoh (observer laws: early exchange), and grouped without early exchange, give the in-process log's
    signals bit for bit."""
    from cosim.log import read_log
    from cosim.runtime import run_distributed

    text = _text(t_end=0.3, every=1, periods={"3": 10, "7": 5, "8": 5}, phases={"3": 3})
    _, ref = _run(text, tmp_path / "ref.mcap")
    s = parse_scenario(text, MULTIRATE)
    run_distributed(s, out=tmp_path / "dist.mcap", progress=False, **opts)
    dist = read_log(tmp_path / "dist.mcap")
    assert dist.meta["mode"] == "distributed" and dist.meta["agent_periods"] == ref.meta["agent_periods"]
    _assert_equal_signals(dist, ref, s.agent_names)


@pytest.mark.distributed
def test_multirate_adaptive_observer_distributed_equals_in_process(tmp_path):
    """The adaptive observer law (observer v_i and gain d_i advanced over each agent's own period, d held
    between steps): distributed equals in process bit for bit, d included."""
    from cosim.log import read_log
    from cosim.runtime import run_distributed

    base = EXAMPLES / "paper_observer_adaptive.toml"
    text = _text(t_end=0.06, every=1, periods={"1": 3, "3": 4, "7": 2}, phases={"3": 1}, base=base)
    # the per-agent advisor refuses follower 3 at 0.4 ms (above its faithful 0.22 ms): run it anyway, the
    # question here is bit equality
    text = text.replace("[law]\n", '[law]\nstep_check = "warn"\n', 1)
    _, ref = _run(text, tmp_path / "ref.mcap")
    d3 = ref.signals("3", "d")[1][:, 0]
    assert d3[0] == d3[1] and set(_changes(d3[:, None])) <= set(range(1, 601, 4))  # held between its steps
    s = parse_scenario(text, base)
    run_distributed(s, out=tmp_path / "dist.mcap", progress=False)
    dist = read_log(tmp_path / "dist.mcap")
    _assert_equal_signals(dist, ref, s.agent_names)
    for i in s.followers:
        assert np.array_equal(dist.signals(i, "d")[1], ref.signals(i, "d")[1]), i


@pytest.mark.distributed
@pytest.mark.parametrize("agent", ["3", "7"])
def test_protocol_check_of_a_slow_controller_node_passes(agent):
    """`cosim protocol check controller` of the slow follower 3 (period 10, phase 3) and of leader 7 (period 5)
    against the checker's reference run: the project's controller node sends the held values exactly."""
    import sys

    from cosim.runtime.conformance import CheckOptions, check_node

    text = _text(t_end=0.03, periods={"3": 10, "7": 5, "8": 5}, phases={"3": 3})
    s = parse_scenario(text, MULTIRATE)
    cmd = f"{sys.executable} -m cosim node controller --agent {agent} --run-id {{run_id}} --connect {{endpoint}}"
    r = check_node(s, "controller", agent, CheckOptions(node_cmd=cmd, ends=("stop",)))
    assert r.passed, r.text()
    assert r.rules["values"].checked, r.text()


@pytest.mark.distributed
@pytest.mark.parametrize("base, t_end, rates, agent", [
    ("multirate.toml", 0.03, {"3": (10, 3), "7": (5, 0), "8": (5, 0)}, "3"),
    ("multirate.toml", 0.03, {"3": (10, 3), "7": (5, 0), "8": (5, 0)}, "7"),
    ("paper_observer_adaptive.toml", 0.002, {"3": (4, 1)}, "3"),
    ("paper_static.toml", 0.02, {"2": (2, 1), "1": (4, 0)}, "2"),
], ids=["observer-follower", "observer-leader", "observer_adaptive", "static"])
def test_example_controller_node_passes_at_its_period(base, t_end, rates, agent):
    """examples/nodes/controller.py (zenoh and numpy only, written from docs/PROTOCOL.md) reads its period
    and phase from CONFIG and holds its values: `cosim protocol check` finds its values equal the reference's."""
    import sys

    from cosim.runtime.conformance import CheckOptions, check_node

    text = _text(t_end=t_end, periods={i: r[0] for i, r in rates.items()},
                 phases={i: r[1] for i, r in rates.items()}, base=EXAMPLES / base)
    s = parse_scenario(text, EXAMPLES / base)
    cmd = f"{sys.executable} {EXAMPLES / 'nodes' / 'controller.py'} --agent {agent} --run-id {{run_id}} " \
          "--connect {endpoint}"
    r = check_node(s, "controller", agent, CheckOptions(node_cmd=cmd, ends=("stop",)))
    assert r.passed, r.text()
    assert r.rules["values"].checked, r.text()


def test_replay_of_the_slow_follower_matches(phased_log):
    """Replay (free mode: every step recorded) re-runs follower 3's held controller on its recorded inputs."""
    from cosim.analysis.replay import replay

    for agent in ("3", "7", "1"):
        r = replay(phased_log, agent)
        assert r.mode == "free" and r.passed, (agent, r.max_abs, r.notes)


def test_per_step_replay_of_a_decimated_multirate_log_compares_where_the_controller_acts(tmp_path):
    """Recorded every 10 steps: leader 7 (period 5) acts at every recorded step and is compared there; follower 3
    with phase 3 acts at none, and the replay says that nothing is checked instead of calling held values wrong."""
    from cosim.analysis.replay import replay

    text = _text(t_end=0.2, every=10, periods={"3": 10, "7": 5, "8": 5}, phases={"3": 3})
    _, log = _run(text, tmp_path / "dec.mcap")
    r7 = replay(log, "7")
    notes7 = " ".join(r7.notes)
    assert r7.mode == "per-step" and r7.passed and "compared at the 21 recorded steps where it acts" in notes7
    r3 = replay(log, "3")
    assert r3.passed and "compared at the 0 recorded steps where it acts: nothing is checked" in " ".join(r3.notes)


@pytest.mark.parametrize("base, t_end, rates", [
    ("multirate.toml", 0.1, {"3": (10, 3), "7": (5, 0), "8": (5, 2)}),
    ("paper_observer_adaptive.toml", 0.012, {"1": (3, 0), "3": (4, 1), "7": (2, 1)}),
], ids=["observer", "observer_adaptive"])
def test_nodes_on_the_loopback_host_equal_run_steps(base, t_end, rates):
    """The real plant and controller nodes on the in-process loopback host (no Zenoh) give run_steps' records
    bit for bit for multi-rate agents (a quick check of the distributed path)."""
    from cosim.lockstep.loopback import lockstep_records, run_loopback

    text = _text(t_end=t_end, every=1, periods={i: r[0] for i, r in rates.items()},
                 phases={i: r[1] for i, r in rates.items()}, base=EXAMPLES / base)
    s = parse_scenario(text, EXAMPLES / base)
    got, want = run_loopback(s, window=6, ack_every=4).records, lockstep_records(s)
    assert set(got) == set(want)
    for node, recs in want.items():
        assert sorted(got[node]) == sorted(recs), node
        assert all(got[node][k].tobytes() == r.tobytes() for k, r in recs.items()), node
