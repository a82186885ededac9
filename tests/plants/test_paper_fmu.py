"""The paper's example through the in-process runner with FMU plants vs state-space plants (logs to 1e-9),
and the vendor swap: one follower a nonlinear pythonfmu FMU, by editing only the scenario."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from cosim.inprocess import run_inprocess
from cosim.log import read_log
from cosim.plants import PlantError
from cosim.plants.fmu import FMUPlant
from cosim.scenario import load_scenario, parse_scenario

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"
PYFMUS = Path(__file__).resolve().parents[1] / "fmu" / "pyfmus"


def _compare_logs(a: Path, b: Path, agents: list[str], rtol: float = 1e-9) -> None:
    la, lb = read_log(a), read_log(b)
    assert la.complete and lb.complete
    for agent in agents:
        for sig in la.agent_signals(agent):
            ta, va = la.signals(agent, sig)
            tb, vb = lb.signals(agent, sig)
            np.testing.assert_array_equal(ta, tb)
            scale = max(np.abs(vb).max(), 1e-300)
            err = np.abs(va - vb).max() / scale
            assert err <= rtol, f"agent {agent} signal {sig}: relative difference {err:.3g}"


def _run_pair(tmp_path, ss_name, fmu_name, t_end):
    s_ss = load_scenario(EXAMPLES / ss_name).with_overrides(t_end=t_end)
    s_fmu = load_scenario(EXAMPLES / fmu_name).with_overrides(t_end=t_end)
    assert all(s_fmu.agent(a).plant.type == "fmu" for a in s_fmu.agent_names)
    r_ss = run_inprocess(s_ss, out=tmp_path / "ss.mcap", progress=False)
    r_fmu = run_inprocess(s_fmu, out=tmp_path / "fmu.mcap", progress=False)
    _compare_logs(tmp_path / "fmu.mcap", tmp_path / "ss.mcap", s_ss.agent_names)
    return s_fmu, r_ss, r_fmu


def test_observer_example_fmu_log_matches_statespace(tmp_path):
    """paper_observer_fmu (FMI 3 plants) vs paper_observer (state space): every logged signal to 1e-9."""
    s, r_ss, r_fmu = _run_pair(tmp_path, "paper_observer.toml", "paper_observer_fmu.toml", 5.0)
    assert s.agent("1").plant.fmi == 3
    log = read_log(tmp_path / "fmu.mcap")
    assert log.has("1", "x")  # the FMU's true state is logged


def test_adaptive_example_fmu_log_matches_statespace(tmp_path):
    """paper_adaptive_fmu (FMI 2 plants, h = 1e-4) vs paper_adaptive."""
    s, r_ss, r_fmu = _run_pair(tmp_path, "paper_adaptive.toml", "paper_adaptive_fmu.toml", 0.5)
    assert s.agent("1").plant.fmi == 2
    for name in s.followers:
        assert r_fmu.final[name]["d"] == pytest.approx(r_ss.final[name]["d"], rel=1e-9)


@pytest.mark.slow
def test_full_observer_example_with_fmu_plants_reaches_containment(tmp_path):
    """50 s at h = 1 ms, 8 FMU agents (400,000 FMU steps): containment like the state-space run. (Its
    speed is a benchmark figure, bench/bench_plants.py, not a test: a busy machine runs 10-20x slower.)"""
    s_fmu = load_scenario(EXAMPLES / "paper_observer_fmu.toml")
    s_ss = load_scenario(EXAMPLES / "paper_observer.toml")
    r_fmu = run_inprocess(s_fmu, out=tmp_path / "fmu.mcap", progress=False)
    r_ss = run_inprocess(s_ss, out=tmp_path / "ss.mcap", progress=False)
    _compare_logs(tmp_path / "fmu.mcap", tmp_path / "ss.mcap", s_ss.agent_names)
    for name in s_ss.followers:
        assert r_fmu.hull_distance_final[name] == pytest.approx(r_ss.hull_distance_final[name], rel=1e-6, abs=1e-9)
        assert r_fmu.hull_distance_final[name] < 0.05


def test_vendor_swap_runs(tmp_path):
    pytest.importorskip("pythonfmu")
    s = load_scenario(EXAMPLES / "vendor_swap.toml").with_overrides(t_end=20.0)
    base = load_scenario(EXAMPLES / "paper_static.toml").with_overrides(t_end=20.0)
    # only agent 3's plant table differs from the state-space example
    assert [a.name for a in s.spec.agents if a.plant.type == "fmu"] == ["3"]
    assert all(s.spec.agents[i].x0 == base.spec.agents[i].x0 for i in range(len(s.spec.agents)))
    r = run_inprocess(s, out=tmp_path / "vendor.mcap", progress=False)
    r_base = run_inprocess(base, progress=False)
    log = read_log(tmp_path / "vendor.mcap")
    assert log.complete and not log.warnings
    t, x3 = log.signals("3", "x")
    assert np.all(np.isfinite(x3))
    # the nonlinear vendor plant behaves differently from the linear one, and is still contained
    assert not np.allclose(r.final["3"]["x"], r_base.final["3"]["x"], rtol=1e-6)
    for name in s.followers:
        assert r.hull_distance_final[name] < 0.2


def _nan_scenario(tmp_path: Path, t_nan: float) -> str:
    text = (EXAMPLES / "paper_observer.toml").read_text()
    # x0 = 0: this FMU starts at y = 0 (x0 is checked through y(0) = C x0 when no state is mapped)
    block = ('[[agents]]\nname = "3"\nx0 = [0.0, 0.0]\n[agents.plant]\ntype = "fmu"\n'
             f'source = "{(PYFMUS / "nan_after.py").as_posix()}"\ninputs = ["u"]\noutputs = ["y"]\n'
             f'parameters = {{ t_nan = {t_nan} }}\n')
    old = '[[agents]]\nname = "3"\nx0 = [1.345416, 1.374016]\n'
    assert old in text
    return text.replace(old, block)


def test_non_finite_fmu_output_mid_run_keeps_the_log_readable(tmp_path):
    pytest.importorskip("pythonfmu")
    s = parse_scenario(_nan_scenario(tmp_path, 0.05), EXAMPLES / "x.toml").with_overrides(t_end=1.0)
    out = tmp_path / "nan.mcap"
    with pytest.raises(PlantError, match=r"agent '3': non-finite output at t = 0.05 s: y = nan"):
        run_inprocess(s, out=out, progress=False)
    log = read_log(out)
    t, y = log.signals("1", "y")
    assert t[-1] >= 40_000_000  # everything up to the failure is there
    assert log.summary is not None and log.summary.get("status") == "failed"


def test_scenario_load_reports_fmu_mapping_problems(tmp_path):
    pytest.importorskip("pythonfmu")
    from cosim.scenario import ScenarioError

    text = _nan_scenario(tmp_path, 1.0).replace('outputs = ["y"]', 'outputs = ["why"]').replace(
        'inputs = ["u"]', 'inputs = ["y"]')
    with pytest.raises(ScenarioError) as e:
        parse_scenario(text, EXAMPLES / "x.toml")
    msg = str(e.value)
    assert "input 'y' has causality 'output'" in msg
    assert "output 'why' is not a variable of the FMU; close names: 'y'" in msg
    assert "agents[2 (name '3')].plant" in msg


def test_fmu_plants_are_fmuplants():
    s = load_scenario(EXAMPLES / "paper_observer_fmu.toml")
    from cosim.build import build_plants

    from cosim.plants.measured import StateOutputPlant

    plants = build_plants(s)
    try:
        # the leaders measure their own state (law.leader_feedback = "state", the default): wrapped FMU plants
        assert {n for n, p in plants.items() if isinstance(p, StateOutputPlant)} == set(s.leaders)
        inner = {n: p.plant if isinstance(p, StateOutputPlant) else p for n, p in plants.items()}
        assert all(isinstance(p, FMUPlant) for p in inner.values())
        handles = {p._inst._lib.dll._handle for p in inner.values()}
        assert len(handles) == len(plants)  # one library copy per agent
    finally:
        for p in plants.values():
            p.close()
