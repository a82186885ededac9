"""The study table's ``contained`` column is the verdict of ``cosim analyze`` (cosim/analysis/ultimate.py):
the static law with kappa = 0.5 (followers settle 0.33 from the hull) is not contained; a grid over a
matrix factor (``design.L``) reports."""

from __future__ import annotations

from pathlib import Path

import pytest

from cosim.analysis import analyze
from cosim.study import run_study
from cosim.study.report import build_report, fig_entry_times, format_text, render_html

from .conftest import write_study


@pytest.mark.slow
def test_static_kappa_half_is_not_contained_and_the_column_is_the_verdict(tmp_path: Path, client) -> None:
    p = write_study(tmp_path, """keep_logs = true
[overrides]
"run.t_end" = 30.0
"law.step_check" = "warn"
[grid]
"law.kappa" = [0.1, 0.5]
""", base="paper_static.toml")
    t = run_study(p, tmp_path / "k", client=client, progress=False)
    assert (t["status"] == "ok").all(), t["error"].tolist()
    half = t[t["law.kappa"] == 0.5].iloc[0]
    assert half["hull_distance_ultimate"] > 0.3 and half["ultimate_band"] > 0.3  # the 0.33
    assert not half["contained"]
    for _, row in t.iterrows():  # the column is what cosim analyze says of the run's log
        a = analyze(row["log_path"], tol=0.05)
        assert bool(row["contained"]) is a.contained
        assert row["entry_time_s"] == pytest.approx(a.entry_time_s)
        assert row["ultimate_band"] == pytest.approx(a.verdict["ultimate_band"])
    # with a tolerance above the band of kappa = 0.1 (~0.07), that run is contained, kappa = 0.5 still not
    t2 = run_study(p, tmp_path / "k2", client=client, progress=False, overrides={"study.tol": 0.1})
    assert dict(zip(t2["law.kappa"], t2["contained"])) == {0.1: True, 0.5: False}


@pytest.mark.slow
def test_matrix_factor_design_L_reports(tmp_path: Path, client) -> None:
    p = write_study(tmp_path, """[overrides]
"run.t_end" = 2.0
[grid]
"design.L" = [[[-6.0], [-11.0]], [[-4.0], [-4.0]]]
""", base="paper_observer.toml")
    out = tmp_path / "L"
    t = run_study(p, out, client=client, progress=False)
    assert len(t) == 2 and (t["status"] == "ok").all(), t["error"].tolist()
    r = build_report(out)  # TypeError: unhashable type: 'numpy.ndarray' before
    values = {row["value"] for row in r.summary if row["factor"] == "design.L"}
    assert values == {"[[-6.0], [-11.0]]", "[[-4.0], [-4.0]]"}
    assert "[[-6.0], [-11.0]]" in format_text(r)
    page = render_html(r)
    assert "[[-4.0], [-4.0]]" in page and "contained" in page


def test_entry_time_histogram_is_drawn_or_says_why() -> None:
    import pandas as pd

    rows = [{"x0_seed": k, "status": "ok", "contained": False, "entry_time_s": 12.0 + 0.1 * k} for k in range(8)]
    fig = fig_entry_times(pd.DataFrame(rows), 0.05)
    ax = fig.axes[0]
    assert sum(p.get_height() for p in ax.patches) == 8 and "entry time over 8" in ax.get_title()
    for r in rows:
        r["entry_time_s"] = float("nan")  # no band settled (a horizon too short)
    ax = fig_entry_times(pd.DataFrame(rows), 0.05).axes[0]
    assert not ax.patches and "8 not settled" in ax.get_title()
    assert any("no entry times" in t.get_text() and "longer horizon" in t.get_text() for t in ax.texts)
