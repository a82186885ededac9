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


def _u_at_own_steps(text: str, slow: str, q: int, tmp: Path) -> tuple[float, float]:
    """(share of sign alternations of successive u changes at the slow follower's own steps after 10 s,
    peak |u|) of a run of ``text``."""
    import numpy as np

    from cosim.scenario import parse_scenario

    s = parse_scenario(text, EXAMPLE)
    run_inprocess(s, out=tmp, progress=False, run_id=tmp.stem)
    t, U = read_log(tmp).signals(slow, "u")
    own = ((t // s.h_ns) % q == 0) & (t >= 10 * 10**9)
    du = np.diff(U[own, 0])
    return float(np.mean(du[1:] * du[:-1] < 0)), float(np.abs(U[own, 0]).max())


def test_the_advisors_stable_period_separates_smooth_runs_from_chatter(tmp_path):
    """Below the lifted network's stability limit the slow follower's u is smooth; above it u alternates in
    sign at every one of its steps and saturates (about twice the amplitude): the advisor's prediction."""
    import math
    import re

    import numpy as np

    from controllers.advisor import advise_step
    from controllers.advisor_rates import largest_stable_period
    from cosim.build import build_design, build_graph

    s = load_scenario(EXAMPLE)
    slow = _slow(s)
    d, g = build_design(s), build_graph(s)
    G = np.asarray(advise_step(d, g, s.spec.law.kind, kappa=s.spec.law.kappa).details["layer_gain"])
    periods = {a: (s.period_of(a), s.phase_of(a)) for a in s.agent_names}
    q = largest_stable_period(d, g, G, s.spec.run.step, periods, slow, s.spec.law.kind)
    assert q is not None and q >= 2
    lo, hi = q - 1, q + 2
    lcm = math.lcm(lo, hi, *(p for p, _ in periods.values()))
    steps = math.ceil(18_000 / lcm) * lcm
    base = EXAMPLE.read_text()
    base = re.sub(r"^t_end = .*$", f"t_end = {steps * s.spec.run.step!r}", base, count=1, flags=re.M)
    base = re.sub(r"^every = .*$", "every = 1", base, count=1, flags=re.M)
    res = {}
    for per in (lo, hi):
        text = re.sub(r"^period = 10 ", f"period = {per} ", base, count=1, flags=re.M)
        assert f"period = {per}" in text
        res[per] = _u_at_own_steps(text, slow, per, tmp_path / f"p{per}.mcap")
    assert res[lo][0] < 0.5 and res[hi][0] > 0.95, res
    assert res[hi][1] > 1.5 * res[lo][1], res


def test_the_layout_of_a_multirate_scenario_matches_its_runs(mr_log):
    from cosim.live.layout import layout_for_scenario

    s = load_scenario(EXAMPLE)
    lay = layout_for_scenario(s)
    ids = rate_panel_ids(lay)
    assert ids == rate_panel_ids(layout_for_log(mr_log))
    # the rate panels name the u channels the run writes
    assert layout_topics({"configById": {i: lay["configById"][i] for i in ids}}) <= set(read_log(mr_log).topics)
