"""Containment analysis on synthetic logs whose xi is known in closed form."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from cosim.analysis import analyze, format_text, load_run
from cosim.analysis.containment import containment_error, entered_band, hull_distance
from cosim.log import RunLogWriter, read_log


def test_load_run_aligns_states_in_scenario_order(syn):
    path, run = syn
    r = load_run(path)
    assert r.followers == run.followers and r.leaders == run.leaders
    assert r.state_signal == "x" and r.W_source == "design.hull_weights"
    np.testing.assert_array_equal(r.t_ns, run.t_ns)
    np.testing.assert_array_equal(r.X, run.X)
    np.testing.assert_allclose(r.W.sum(axis=1), 1.0)
    assert set(r.d) == set(run.followers)


def test_xi_matches_closed_form(syn):
    path, run = syn
    r = load_run(path)
    xi = containment_error(r.W, r.Xf, r.Xl)
    np.testing.assert_allclose(xi, run.xi, atol=1e-12)
    a = analyze(r)
    np.testing.assert_allclose(a.series["xi_norm"], np.linalg.norm(run.xi.reshape(len(run.t_ns), -1), axis=1), atol=1e-12)
    # the hull distance never exceeds ||xi_i|| (xi_i = x_i - a point of the hull)
    assert np.all(a.series["hull_distance"] <= a.series["xi_norm_i"] + 1e-12)


def test_settling_time_and_post_transient(syn_clean):
    path, run = syn_clean
    tol = 1e-2
    a = analyze(path, tol=tol)
    t = run.t_ns * 1e-9
    for i, f in enumerate(run.followers):
        x0 = np.linalg.norm(run.xi[0, i])
        expected = math.log(x0 / tol) / 2.0  # ||xi_i|| = exp(-2 t) ||xi_i(0)||
        got = a.followers[f]["xi_entered_tol_at_s"]
        assert got == pytest.approx(expected, abs=1.5e-3)
        # post-transient (t >= 20% of 3 s = 0.6 s) max is the value at 0.6 s
        assert a.followers[f]["xi_norm_post_max"] == pytest.approx(x0 * math.exp(-2 * 0.6), rel=1e-6)
        assert a.followers[f]["xi_norm_final"] == pytest.approx(x0 * math.exp(-2 * t[-1]), rel=1e-9)
    assert a.run["transient_s"] == pytest.approx(0.6)
    a2 = analyze(path, tol=tol, transient=1.0)
    assert a2.containment["xi_norm_post_max"] == pytest.approx(
        np.linalg.norm(run.xi[1000].ravel()), rel=1e-9)


def test_entered_band():
    t = np.arange(6.0)
    assert entered_band(t, np.array([5, 4, 0.5, 2, 0.1, 0.1]), 1.0) == 4.0
    assert entered_band(t, np.array([0.1] * 6), 1.0) == 0.0
    assert entered_band(t, np.array([0.1] * 5 + [3]), 1.0) is None
    assert entered_band(t, np.array([np.nan] * 6), 1.0) is None


def test_full_analysis_contents(syn):
    path, run = syn
    a = analyze(path, tol=1e-4)
    d = a.to_dict()
    json.dumps(d)  # JSON-ready
    assert d["run"]["complete"] and d["run"]["samples"] == 4001 and d["run"]["log_every"] == 1
    assert d["run"]["law"] == "adaptive" and d["run"]["h_s"] == pytest.approx(1e-3)
    # gains: d_i = 1 + g_i (1 - exp(-t/2))
    g = d["gains"]["3"]
    assert g["d_initial"] == 1.0 and g["d_final"] == pytest.approx(run.D[-1, 2]) and g["d_max"] == g["d_final"]
    # bounds: the law's bound first, judged against the post-transient max of ||xi||
    b = d["bounds"]
    assert b[0]["applies"] and b[0]["name"].startswith("theorem3_D2")
    names = {r["name"]: r for r in b}
    assert names["theorem2_D1"]["bound_xi_norm"] == 2.0 and names["theorem2_D1"]["holds"] is True
    assert names["theorem1"]["holds"] is False  # xi does not reach 0 (tol 1e-4) with the residual
    # timing: wall = k * 2e-5 -> 50,000 steps/s; three overruns
    tm = d["timing"]
    assert tm["steps_per_s"] == pytest.approx(50_000, rel=1e-6)
    assert tm["realtime_factor"] == pytest.approx(50, rel=1e-6)
    assert tm["overruns"] == 3 and tm["lateness_s"]["max"] == pytest.approx(2e-4)
    assert d["events"]["counts"] == {"warning": 1, "stop": 1} and d["events"]["stop_reason"] == "t_end"
    text = format_text(a)
    assert "theorem3_D2" in text and "steps/s" in text


def test_three_leaders_hull(syn3):
    path, run = syn3
    a = analyze(path)
    ref = hull_distance(run.X[:, :6], run.X[:, None, 6:])
    np.testing.assert_allclose(a.series["hull_distance"], ref)
    assert a.containment["contained_at_end"]


def test_truncated_log_is_analysed_up_to_last_common_step(syn, tmp_path):
    path, run = syn
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.6)])
    a = analyze(cut)
    assert not a.run["complete"]
    assert any("truncated" in w for w in a.warnings)
    T = a.run["samples"]
    assert 0 < T < 4001
    # every recorded step up to the cut, no holes, values unchanged
    full = analyze(path)
    np.testing.assert_array_equal(a.series["xi_norm"], full.series["xi_norm"][:T])


def test_roles_without_scenario_come_from_meta_or_gains(tmp_path):
    p = tmp_path / "bare.mcap"
    with RunLogWriter(p, run_meta={"h_ns": 1000}) as w:
        for k in range(10):
            for name, x in (("a", [0.5, 0.0]), ("L1", [0.0, 0.0]), ("L2", [1.0, 0.0])):
                w.write_sample(w.channel(name, "x"), k * 1000, np.array(x))
            w.write_sample(w.channel("a", "d"), k * 1000, 1.0)
    a = analyze(p)
    assert a.run["followers"] == ["a"] and a.run["leaders"] == ["L1", "L2"]
    assert a.followers["a"]["hull_distance_final"] == pytest.approx(0.0)
    assert "xi_norm_final" not in a.followers["a"]  # no hull weights, no graph
    assert any("roles" in w for w in a.warnings) and any("hull weights" in w for w in a.warnings)


def test_measurement_used_when_no_true_state(tmp_path):
    p = tmp_path / "y.mcap"
    with RunLogWriter(p, run_meta={"followers": "f", "leaders": "l1,l2"}, design={"hull_weights": [[0.25, 0.75]]}) as w:
        for k in range(5):
            w.write_sample(w.channel("f", "y"), k, np.array([0.75, 1.0]))
            w.write_sample(w.channel("l1", "y"), k, np.array([0.0, 0.0]))
            w.write_sample(w.channel("l2", "y"), k, np.array([1.0, 0.0]))
    a = analyze(p)
    assert a.run["state_signal"] == "y"
    assert a.followers["f"]["xi_norm_final"] == pytest.approx(1.0)
    assert a.followers["f"]["hull_distance_final"] == pytest.approx(1.0)


def test_read_log_is_reused(syn):
    path, _ = syn
    log = read_log(path)
    assert analyze(log).run["samples"] == 4001
