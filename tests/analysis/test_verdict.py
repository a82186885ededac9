"""The containment verdict does not depend on the horizon (cosim/analysis/ultimate.py, docs/STUDIES.md):
the shipped observer example at three horizons, the rule on signals known in closed form, the per-window
recovery of a manipulated run, and the verdict in ``cosim analyze --json`` and the HTML page."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

from cosim.analysis import analyze
from cosim.analysis.manipulation import per_window
from cosim.analysis.ultimate import entry_time, leader_window, verdict
from cosim.inprocess import run_inprocess
from cosim.scenario import load_scenario

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"


@pytest.fixture(scope="module")
def observer_logs(tmp_path_factory) -> dict[float, Path]:
    """The shipped observer example, in process, at t_end = 45, 50 and 60 s."""
    d = tmp_path_factory.mktemp("obs")
    out = {}
    for t_end in (45.0, 50.0, 60.0):
        s = load_scenario(EXAMPLES / "paper_observer.toml").with_overrides(t_end=t_end)
        out[t_end] = d / f"obs{t_end:g}.mcap"
        run_inprocess(s, out=out[t_end], progress=False)
    return out


@pytest.mark.slow
def test_observer_example_verdict_and_entry_time_do_not_depend_on_the_horizon(observer_logs) -> None:
    got = {t: analyze(p) for t, p in observer_logs.items()}
    # the followers settle into a band of ~0.070 around the hull (above the default tol 0.05)
    for a in got.values():
        v = a.verdict
        assert v["settled"] and 0.06 < v["ultimate_band"] < 0.08, v
        assert v["window_s"] == pytest.approx(2 * math.pi)  # the leaders' inputs: omega 2 and 1 rad/s
        assert a.contained is False and "above tol" in v["reason"]
    entries = {t: a.entry_time_s for t, a in got.items()}
    assert None not in entries.values() and len(set(entries.values())) == 1, entries
    # the old "last time within tol" moved with the horizon: the reason for the rule
    old = {t: a.containment["all_entered_tol_at_s"] for t, a in got.items()}
    assert len(set(old.values())) > 1, old
    docs = (EXAMPLES.parent / "docs" / "STUDIES.md").read_text(encoding="utf-8")
    m = re.search(r"\(([0-9.]+) s at t_end = 45, ([0-9.]+) s at 50, never at 60\)", docs)
    assert m and (f"{old[45.0]:.2f}", f"{old[50.0]:.2f}", old[60.0]) == (m.group(1), m.group(2), None), old
    # with a tolerance above the band the same runs are contained, again at one entry time
    wide = {t: analyze(p, tol=0.1) for t, p in observer_logs.items()}
    assert all(a.contained for a in wide.values())
    assert len({a.entry_time_s for a in wide.values()}) == 1


@pytest.mark.slow
def test_analyze_json_has_the_verdict_at_top_level(observer_logs, tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from cosim.cli import app

    r = CliRunner().invoke(app, ["analyze", str(observer_logs[50.0]), "--json"])
    assert r.exit_code == 0, r.output
    d = json.loads(r.stdout)
    assert d["contained"] is False and isinstance(d["entry_time_s"], float)
    assert d["entry_time_s"] == analyze(observer_logs[60.0]).entry_time_s
    text = CliRunner().invoke(app, ["analyze", str(observer_logs[50.0])]).stdout
    assert "contained: no" in text and "ultimate band" in text and "in tol since" not in text
    ok = json.loads(CliRunner().invoke(app, ["analyze", str(observer_logs[50.0]), "--json", "--tol", "0.1"]).stdout)
    assert ok["contained"] is True
    html = tmp_path / "r.html"
    assert CliRunner().invoke(app, ["analyze", str(observer_logs[50.0]), "--html", str(html)]).exit_code == 0
    page = html.read_text()
    assert "contained: <span class=\"bad\">no</span>" in page
    assert "hull_distance_post_max" not in page and "{&#x27;" not in page  # human keys, no raw dict


def test_window_is_the_leaders_common_period() -> None:
    leaders = [{"role": "leader", "input": [{"kind": "sin", "amplitude": 4.0, "omega": 2.0}]},
               {"role": "leader", "input": [{"kind": "cos", "amplitude": 2.0, "omega": 1.0}]}]
    w, why = leader_window({"agents": leaders}, 50.0)
    assert w == pytest.approx(2 * math.pi) and "common period" in why
    leaders[0]["input"][0]["omega"] = 1.5  # 1.5 and 1: common period 4 pi
    assert leader_window({"agents": leaders}, 50.0)[0] == pytest.approx(4 * math.pi)
    leaders[0]["input"][0]["omega"] = math.sqrt(2)  # no common period: the longest one
    w, why = leader_window({"agents": leaders}, 50.0)
    assert w == pytest.approx(2 * math.pi) and "longest" in why
    w, why = leader_window({"agents": [{"role": "leader", "input": [{"kind": "const", "amplitude": 1.0}]}]}, 50.0)
    assert w == pytest.approx(5.0) and "no periodic" in why
    # an undamped leader loop A + B K (a harmonic oscillator, omega 3) counts too
    osc = {"model": {"A": [[0.0, 1.0], [-9.0, 0.0]], "B": [[0.0], [1.0]]},
           "agents": [{"role": "leader", "K": [[0.0, 0.0]]}]}
    assert leader_window(osc, 50.0)[0] == pytest.approx(2 * math.pi / 3)


def _decaying_to_a_periodic_band(t: np.ndarray) -> np.ndarray:
    """A follower's distance: a decaying transient on top of a periodic band of 0.07 (period 2 pi)."""
    return 3.0 * np.exp(-0.8 * t) + 0.035 * (1 + np.sin(t) * np.cos(2 * t) ** 2)


def test_extending_a_converged_run_moves_neither_band_nor_entry_time() -> None:
    per = []
    for t_end in (40.0, 47.3, 80.0):
        t = np.arange(0.0, t_end + 1e-9, 0.01)
        d = _decaying_to_a_periodic_band(t)[:, None]
        v = verdict(t, d, None, 0.05, 2 * math.pi, "test", True)
        per.append((v["contained"], v["entry_time_s"], round(v["ultimate_band"], 3)))
        # "the last time above tol" is the last period's: it moves with t_end
        assert entry_time(t, d[:, 0], 0.05) is None or entry_time(t, d[:, 0], 0.05) > t_end - 2 * math.pi
    assert len(set(per)) == 1 and per[0][0] is False and per[0][1] is not None, per
    t = np.arange(0.0, 40.0, 0.01)
    v = verdict(t, _decaying_to_a_periodic_band(t)[:, None], None, 0.1, 2 * math.pi, "test", True)
    assert v["contained"] and v["entry_level"] == 0.1  # band 0.07 within tol: the level is tol itself
    # a run that has not settled (still decaying over the last two windows) has no entry time
    short = np.arange(0.0, 8.0, 0.01)
    v = verdict(short, _decaying_to_a_periodic_band(short)[:, None], None, 0.05, 2 * math.pi, "test", True)
    assert not v["settled"] and v["entry_time_s"] is None and not v["contained"]
    # a run that did not finish is not contained, whatever its band
    v = verdict(t, 0.0 * t[:, None], None, 0.05, 2 * math.pi, "test", False)
    assert not v["contained"] and "did not finish" in v["reason"]


def test_recovery_is_attributed_to_its_own_window() -> None:
    """Two windows (10..20 s, 20..25 s) as in examples/robust_switching.toml: the first one's disturbance
    fades before the second starts; the second's recovery is its own, not the first's."""
    t = np.arange(4000) / 100  # exact window edges
    d = np.full(t.size, 0.01)
    d[(t > 10) & (t < 14)] = 0.2  # back within tol 4 s after the first window starts, before it ends
    d[(t > 20) & (t < 31)] = 5.0  # the second window, recovered 6 s after it ends
    wins = [{"index": 0, "manipulator": "switching", "t_start_s": 10.0, "t_end_s": 20.0},
            {"index": 1, "manipulator": "switching", "t_start_s": 20.0, "t_end_s": 25.0}]
    rows = per_window(t, d[:, None], None, ["1"], wins, 0.05)
    assert rows[0]["recovered_after_s"] == 0.0 and rows[0]["recovery_until_s"] == 20.0
    assert rows[1]["recovered_after_s"] == pytest.approx(6.0, abs=0.011)
    # the first window not recovered before the second starts: "not before the next window", not 11 s
    d[(t > 10) & (t <= 20)] = 0.2
    rows = per_window(t, d[:, None], None, ["1"], wins, 0.05)
    assert rows[0]["recovered_after_s"] is None and "next window" in rows[0]["note"]
