"""The analysis of a multi-rate log (cosim/analysis/rates.py) on a synthetic log with held inputs:
each agent's period and update count, the off-update check of u, the common-rate note on the bounds."""

from __future__ import annotations

import json

import pytest

from cosim.analysis import analyze
from cosim.analysis.containment import format_text
from cosim.analysis.synthetic import synthetic_run
from cosim.log import RunLogWriter, read_log

PERIODS = {"6": (10, 0), "7": (5, 0), "8": (5, 2)}


def _write(path, every: int = 1, off_update: int | None = None):
    run = synthetic_run(steps=2000)
    names = run.names
    steps = run.t_ns.size - 1
    meta = {"run_id": "mr", "name": "mr", "mode": "synthetic", "law": "adaptive", "h_ns": run.h_ns,
            "steps": steps, "t_end": repr(steps * run.h_ns * 1e-9), "log_every": every,
            "followers": ",".join(run.followers), "leaders": ",".join(run.leaders),
            "agent_periods": json.dumps({a: list(v) for a, v in PERIODS.items()})}
    held = {a: run.U[0, i] for i, a in enumerate(names)}
    with RunLogWriter(path, run_meta=meta, scenario_text=run.scenario_text(every), design=run.design()) as w:
        ch = {(a, s): w.channel(a, s) for a in names for s in ("u", "x")}
        for k in range(steps + 1):
            for i, a in enumerate(names):
                q, m = PERIODS.get(a, (1, 0))
                if k >= m and (k - m) % q == 0:  # the agent acts: a new u, held until its next step
                    held[a] = run.U[k, i]
                if k % every == 0:
                    u = held[a] + (1.0 if off_update == k and a == "6" else 0.0)
                    w.write_sample(ch[a, "u"], int(run.t_ns[k]), u)
                    w.write_sample(ch[a, "x"], int(run.t_ns[k]), run.X[k, i])
        w.set_summary({"status": "completed", "steps": str(steps)})
    return run


@pytest.mark.parametrize("every", [1, 3])
def test_analysis_shows_each_agents_period_and_the_common_rate_note(tmp_path, every):
    _write(tmp_path / "mr.mcap", every)
    log = read_log(tmp_path / "mr.mcap")
    assert log.multirate and log.agent_periods["6"] == (10, 0) and log.agent_periods["1"] == (1, 0)
    a = analyze(log)
    r = a.rates
    assert r["agents"]["6"]["period"] == 10 and r["agents"]["6"]["period_s"] == pytest.approx(0.01)
    assert r["agents"]["6"]["updates"] == 200 and r["agents"]["8"]["updates"] == 400  # phase 2: k = 2, 7, ...
    assert r["agents"]["1"]["updates"] == 2000
    assert all(v["u_changes_between_updates"] == 0 for v in r["agents"].values())
    assert r["groups"] == {"1": ["1", "2", "3", "4", "5"], "5": ["7", "8"], "10": ["6"]}
    assert "assume a common sampling rate" in r["note"] and "departs" in r["note"]
    assert a.bounds and all("common sampling rate" in b["assumes"] for b in a.bounds)
    d = a.to_dict()
    assert d["rates"]["agents"]["6"]["period"] == 10
    text = format_text(a)
    assert "agent periods (multi-rate run" in text and "assumes: a common sampling rate" in text
    row6 = next(line for line in text.splitlines() if line.strip().startswith("6 ") and "0.01" in line)
    assert row6.split()[:3] == ["6", "10", "0.01"]


def test_a_held_input_that_changes_off_its_agents_steps_is_counted(tmp_path):
    _write(tmp_path / "bad.mcap", off_update=1234)  # 1234 is not a step of agent 6 (period 10)
    r = analyze(read_log(tmp_path / "bad.mcap")).rates
    assert r["agents"]["6"]["u_changes_between_updates"] == 2  # the spike in and back out
    assert r["agents"]["1"]["u_changes_between_updates"] == 0


def test_a_single_rate_log_has_no_rates_section(tmp_path):
    from cosim.analysis.synthetic import write_synthetic_log

    write_synthetic_log(tmp_path / "one.mcap", steps=300)
    a = analyze(tmp_path / "one.mcap")
    assert a.rates == {} and "rates" not in a.to_dict() and all("assumes" not in b for b in a.bounds)
    assert "agent periods" not in format_text(a)


def test_html_report_and_frames_show_the_periods(tmp_path):
    from cosim.analysis.frames import load
    from cosim.analysis.report import render_html

    _write(tmp_path / "mr.mcap")
    page = render_html(tmp_path / "mr.mcap", figures={})
    assert "Agent periods (multi-rate run)" in page and "assume a common sampling rate" in page
    cols = {c["name"]: c for c in load(tmp_path / "mr.mcap")["u"].attrs["columns"]}
    assert cols["6.u[1]"]["period"] == 10 and "held" in cols["6.u[1]"]["sampling"]
    assert cols["1.u[1]"]["sampling"] == "fresh at every base step"
    xcols = {c["name"]: c for c in load(tmp_path / "mr.mcap")["x"].attrs["columns"]}
    assert xcols["6.x[1]"]["sampling"] == "fresh at every base step"
