"""Figures a reader of the paper can read: wide enough, the law by its name, a style and a label per
bound, overlapping gains told apart, the first instants of the gains on their own scale, no piled-up
time labels in the phase plane."""

from __future__ import annotations

import io

from matplotlib.image import imread

from cosim.analysis import analyze, load_run
from cosim.analysis.plots import (
    fig_containment,
    fig_gains,
    fig_phase,
    make_figures,
    render_png,
)


def test_pngs_are_wide(syn) -> None:
    path, _ = syn
    run = load_run(path)
    for name, png in render_png(make_figures(run, analyze(run))).items():
        assert imread(io.BytesIO(png)).shape[1] >= 1200, name


def test_gains_name_the_law_and_tell_overlapping_curves_apart(syn) -> None:
    path, _ = syn
    fig = fig_gains(load_run(path))
    titles = " ".join(ax.get_title() for ax in fig.axes)
    assert "adaptive law (acons, Theorem 3)" in titles and "law (acons))" not in titles
    main = fig.axes[-1]
    styles = {(str(line.get_linestyle()), line.get_linewidth()) for line in main.get_lines()}
    assert len(styles) == len(main.get_lines()) == 6  # a dash pattern and width per follower


def test_each_bound_has_its_style_and_label(syn) -> None:
    path, _ = syn
    run = load_run(path)
    a = analyze(run)
    fig = fig_containment(run, a)
    ax = fig.axes[0]
    bounds = [ln for ln in ax.get_lines() if "bound on" in str(ln.get_label())]
    assert {str(ln.get_label()).split(":")[1].split("=")[0].strip() for ln in bounds} == {
        "Theorem 3 (paper)", "Theorem 3 (rigorous)"}
    assert len({(ln.get_linestyle(), ln.get_color()) for ln in bounds}) == 2
    assert "gaps: inside" not in ax.get_title() and "inside the hull" in ax.get_title()


def test_phase_plane_has_its_instants_in_the_legend(syn) -> None:
    path, _ = syn
    ax = fig_phase(load_run(path)).axes[0]
    assert not ax.texts  # no labels at the hulls, where they overlap
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert sum("hull and followers at t =" in x for x in labels) >= 3
