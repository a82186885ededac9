"""The study key "agents.<name>.period" and the period-sweep summary (cosim/study/rates.py), without runs."""

from __future__ import annotations

import math

import pandas as pd
import pytest

from cosim.study.expand import set_path
from cosim.study.rates import fig_period, period_factor, period_sweep
from cosim.study.spec import StudyError, parse_study


def test_an_agent_key_sets_that_agents_entry():
    data = {"agents": [{"name": "5"}, {"name": "6"}], "run": {}}
    set_path(data, "agents.6.period", 10)
    assert data["agents"] == [{"name": "5"}, {"name": "6", "period": 10}]
    with pytest.raises(StudyError, match="no \\[\\[agents\\]\\] entry named '9'"):
        set_path(data, "agents.9.period", 2)


def test_a_study_may_vary_an_agents_period(tmp_path):
    base = tmp_path / "base.toml"
    base.write_text("")
    st = parse_study('[study]\nbase = "base.toml"\n[grid]\n"agents.6.period" = [1, 2]\n', tmp_path / "s.toml")
    assert st.spec.grid == {"agents.6.period": [1, 2]}
    with pytest.raises(StudyError, match="not a scenario key path"):
        parse_study('[study]\nbase = "base.toml"\n[grid]\n"agents" = [1]\n', tmp_path / "s.toml")


def test_period_sweep_table_and_figure_with_the_advisors_limit():
    df = pd.DataFrame({
        "agents.6.period": [1, 2, 10, 10], "status": ["ok"] * 4, "ultimate_band": [0.01, 0.02, 0.5, 0.7],
        "contained": [True, True, False, False], "step_advice": ["ok", "ok", "refuse", "refuse"],
        "h_s": [1e-3] * 4, "max_period:6": [3.0] * 4, "max_stable_period:6": [6.0, None, 6.0, 6.0],
    })
    assert period_factor(["law.kappa", "agents.6.period"]) == ("agents.6.period", "6")
    ps = period_sweep(df, ["agents.6.period"])
    assert ps is not None and ps.agent == "6" and ps.max_period == 3.0
    assert ps.rows.loc[10, "band_mean"] == pytest.approx(0.6) and ps.rows.loc[10, "band_worst"] == 0.7
    assert ps.rows.loc[1, "contained"] == 1.0 and ps.rows.loc[10, "advice"] == "refuse"
    text = ps.statement()
    assert "period 10 (10 ms): band 0.6" in text and "up to 3 base steps for agent 6" in text
    ax = fig_period(ps).axes[0]
    vlines = [ln for ln in ax.get_lines() if list(ln.get_xdata()) == [3.0, 3.0]]
    assert len(vlines) == 1  # the advisor's largest faithful period, drawn
    assert ps.max_stable_period == 6.0 and "chatter" in text and "above 6" in text
    assert len([ln for ln in ax.get_lines() if list(ln.get_xdata()) == [6.0, 6.0]]) == 1
    d = ps.to_dict()
    assert [r["period"] for r in d["rows"]] == [1, 2, 10] and not any(
        isinstance(v, float) and math.isnan(v) for r in d["rows"] for v in r.values())


def test_the_study_report_states_the_period_sweep():
    from cosim.study.report import StudyReport, format_text

    df = pd.DataFrame({
        "run_id": ["a", "b"], "agents.6.period": [1, 10], "status": ["ok", "ok"], "error": ["", ""],
        "ultimate_band": [0.01, 0.5], "contained": [True, False], "step_advice": ["ok", "refuse"],
        "h_s": [1e-3, 1e-3], "max_period:6": [3.0, 3.0],
    })
    r = StudyReport("period_sweep", df, ["agents.6.period"], [], None, 0.05, 2)
    assert "ultimate hull band against the period of agent 6" in format_text(r)
    assert [row["period"] for row in r.to_dict()["period_sweep"]["rows"]] == [1, 10]
