"""Figures and the HTML report render from a log (Agg, no display)."""

from __future__ import annotations

import re

import numpy as np

from cosim.analysis import analyze, load_run
from cosim.analysis.plots import fig_phase, fig_states, make_figures, render_png
from cosim.analysis.report import render_html
from cosim.log import RunLogWriter


def test_figures_of_a_run(syn):
    run = load_run(syn[0])
    figs = make_figures(run)
    assert set(figs) == {"states", "containment", "phase", "gains", "timing"}
    states = figs["states"]
    assert len(states.axes) == 2  # one subplot per state component
    lines = states.axes[0].get_lines()
    assert [l.get_linestyle() for l in lines] == ["-."] * 6 + ["-"] * 2  # followers dash-dot, leaders solid
    pngs = render_png(figs, dpi=50)
    assert all(b[:8] == b"\x89PNG\r\n\x1a\n" for b in pngs.values())


def test_phase_plane_polygon_for_three_leaders(syn3):
    fig = fig_phase(load_run(syn3[0]), instants=3)
    assert len(fig.axes[0].patches) == 3  # a filled triangle per instant


def test_html_is_self_contained(syn):
    html = render_html(syn[0])
    assert html.startswith("<!DOCTYPE html>") and "theorem3_D2" in html
    srcs = re.findall(r"src='([^']*)'", html)
    assert srcs and all(s.startswith("data:image/png;base64,") for s in srcs)
    assert "http://" not in html and "https://" not in html


def test_plots_without_gains_or_timing(tmp_path):
    p = tmp_path / "static.mcap"
    with RunLogWriter(p, run_meta={"followers": "f", "leaders": "a,b"}) as w:
        for k in range(20):
            for name, x in (("f", [0.3, 0.1]), ("a", [0.0, 0.0]), ("b", [1.0, 0.0])):
                w.write_sample(w.channel(name, "x"), k * 1000, np.array(x))
    run = load_run(p)
    figs = make_figures(run, analyze(run))
    assert set(figs) == {"states", "containment", "phase"}
    fig_states(run)
    assert "<img" in render_html(run)
