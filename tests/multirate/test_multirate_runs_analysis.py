"""A real multi-rate run (examples/multirate.toml, short horizon, in process) through the analysis, the
layout, the macro-step check and the period study."""

from __future__ import annotations

from pathlib import Path

import pytest

from cosim.analysis import analyze
from cosim.analysis.containment import format_text
from cosim.inprocess import run_inprocess
from cosim.live.layout import layout_for_log, layout_topics
from cosim.live.rates import rate_panel_ids
from cosim.log import read_log
from cosim.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[2]
EXAMPLE = ROOT / "examples" / "multirate.toml"
STUDY = ROOT / "examples" / "studies" / "period_sweep.toml"


def _slow(s) -> str:
    return max(s.followers, key=s.period_of)


@pytest.fixture(scope="module")
def mr_log(tmp_path_factory) -> Path:
    s = load_scenario(EXAMPLE).with_overrides(t_end=0.5)
    out = tmp_path_factory.mktemp("mr") / "mr.mcap"
    run_inprocess(s, out=out, progress=False, run_id="mr")
    return out


def test_the_log_names_every_agents_period(mr_log):
    s = load_scenario(EXAMPLE)
    log = read_log(mr_log)
    assert log.multirate
    assert log.agent_periods == {a: (s.period_of(a), s.phase_of(a)) for a in s.agent_names}


def test_analysis_of_a_multirate_run_shows_periods_and_the_common_rate_note(mr_log):
    s = load_scenario(EXAMPLE)
    slow = _slow(s)
    a = analyze(mr_log)
    r = a.rates
    steps = load_scenario(EXAMPLE).with_overrides(t_end=0.5).steps
    for name in s.agent_names:
        q, m = s.period_of(name), s.phase_of(name)
        row = r["agents"][name]
        assert (row["period"], row["phase"]) == (q, m)
        assert row["updates"] == len([k for k in range(steps) if k >= m and (k - m) % q == 0])
        # the runner's held inputs change only at their agent's own steps
        assert row["u_changes_between_updates"] == 0, (name, row)
        assert row["u_changes"] > 0
    assert r["agents"][slow]["period_s"] == pytest.approx(s.period_of(slow) * s.spec.run.step)
    assert "common sampling rate" in r["note"] and slow in r["note"]
    assert all(b.get("assumes") for b in a.bounds)
    # the per-agent advisor, from the log's design and scenario, names the slow follower
    assert r["advisor"]["limiting"] == slow and r["advisor"]["level"] in ("warn", "refuse")
    assert f"follower {slow} at period {s.period_of(slow)}" in r["advisor"]["message"]
    assert a.followers[slow]["period"] == s.period_of(slow)
    text = format_text(a)
    assert "agent periods (multi-rate run" in text and "departs from that assumption" in text
    assert "macro-step advisor per agent" in text


def test_the_layout_of_a_multirate_log_has_a_panel_per_period(mr_log):
    s = load_scenario(EXAMPLE)
    lay = layout_for_log(mr_log)
    periods = sorted({s.period_of(a) for a in s.agent_names})
    assert rate_panel_ids(lay) == [f"Plot!cosim_rate_p{q}" for q in periods]
    slow = _slow(s)
    panel = lay["configById"][f"Plot!cosim_rate_p{s.period_of(slow)}"]
    assert [p["value"] for p in panel["paths"]] == [f"/agent/{slow}/u.value[0]"]
    assert layout_topics(lay) <= set(read_log(mr_log).topics)


def test_the_macro_step_check_judges_the_slow_follower_at_its_own_period():
    from cosim.build import build_design, build_graph, check_macro_step

    s = load_scenario(EXAMPLE)
    slow = _slow(s)
    level, msg = check_macro_step(s, build_design(s), build_graph(s)) if s.spec.law.step_check != "refuse" \
        else _refused(s)
    assert level in ("warn", "refuse")
    assert f"follower {slow} at period {s.period_of(slow)}" in msg and "common rate" in msg


def _refused(s):
    from cosim.build import StepSizeError, build_design, build_graph, check_macro_step

    with pytest.raises(StepSizeError) as exc:
        check_macro_step(s, build_design(s), build_graph(s))
    return "refuse", str(exc.value)


def test_period_sweep_study_runs_and_has_the_band_per_period():
    from cosim.study.rates import period_sweep
    from cosim.study.runner import run_sequential
    from cosim.study.spec import load_study

    st = load_study(STUDY)
    key = next(iter(st.spec.grid))
    t = run_sequential(st, overrides={"run.t_end": 0.5, "study.transient": 0.3}, limit=2)
    assert len(t) == 2 and (t["status"] == "ok").all(), t["error"].tolist()
    agent = key.split(".")[1]
    assert t[f"max_period:{agent}"].notna().all() and t["limiting_agent"].ne("").all()
    ps = period_sweep(t, [key])
    assert ps is not None and ps.agent == agent
    assert list(ps.rows.index) == sorted(t[key]) and ps.rows["band_mean"].notna().all()
    assert ps.max_period is not None and ps.max_stable_period is not None
    from cosim.study.report import make_figures

    assert f"ultimate hull band vs the period of agent {agent}" in make_figures(t, [key], 0.05)
