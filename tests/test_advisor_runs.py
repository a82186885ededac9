"""The macro-step advisor (PAPER_NOTES, sampled-data behaviour) checked against real runs: a step just
below its largest faithful step stays bounded and contained; a step well above it is refused, and when
forced anyway the sampled loop really does misbehave."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from controllers.advisor import advise_step, check_step
from cosim.build import StepSizeError, build_design, build_graph
from cosim.inprocess import DivergenceError, run_inprocess
from cosim.scenario import load_scenario, parse_scenario

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def advice_for(s):
    graph = build_graph(s)
    design = build_design(s, graph)
    law = s.spec.law
    return advise_step(design, graph, law.kind, kappa=law.kappa, d0=law.d0)


def round_down(h: float) -> float:
    """A step of at most h with two significant digits."""
    e = 10 ** math.floor(math.log10(h))
    return math.floor(h / e * 10) / 10 * e


def whole(t_end: float, h: float) -> float:
    """The horizon nearest t_end that is a whole number of steps h (a scenario must end on a step)."""
    h_ns = round(h * 1e9)
    return round(t_end * 1e9 / h_ns) * h_ns / 1e9


@pytest.mark.parametrize("example", ["paper_static.toml", "paper_adaptive.toml", "paper_observer.toml"])
def test_just_below_the_advice_stays_bounded(example: str) -> None:
    s = load_scenario(EXAMPLES / example)
    advice = advice_for(s)
    h = round_down(0.9 * advice.h_faithful)
    assert check_step(h, advice)[0] == "ok"
    result = run_inprocess(s.with_overrides(t_end=whole(15.0, h), step=h), out=None, progress=False)
    assert max(result.hull_distance_final.values()) < 0.5
    for name in s.followers:
        assert np.all(np.abs(result.final[name]["x"]) < 50)
        if result.final[name]["d"] is not None:
            assert result.final[name]["d"] < 100


@pytest.mark.parametrize("example", ["paper_static.toml", "paper_adaptive.toml"])
def test_well_above_the_advice_is_refused(example: str) -> None:
    s = load_scenario(EXAMPLES / example)
    advice = advice_for(s)
    h = round_down(10 * advice.h_unstable)
    level, message = check_step(h, advice)
    assert level == "refuse", message
    with pytest.raises(StepSizeError, match="run.step"):
        run_inprocess(s.with_overrides(t_end=whole(1.0, h), step=h), out=None, progress=False)


PAPER_GAINS = ('K = [[-1.6203, -4.7567]]', "Gamma = [[2.6255, 7.7075], [7.7075, 22.6266]]")


@pytest.mark.parametrize("paper_gains,h", [(True, 1e-3), (False, 1e-2)], ids=["paper-K-1ms", "designed-K-10ms"])
def test_forcing_a_refused_step_really_breaks_the_adaptive_loop(paper_gains: bool, h: float) -> None:
    """Not a false alarm: the refused steps make the adaptive loop diverge (PAPER_NOTES: with the paper's
    K the adaptive law blows up at 1 ms; the designed K, half as large, at 10 ms)."""
    text = load_scenario(EXAMPLES / "paper_adaptive.toml").source_text
    if paper_gains:
        text = text.replace('K = "auto"', PAPER_GAINS[0]).replace('Gamma = "auto"', PAPER_GAINS[1])
    s = parse_scenario(text, EXAMPLES / "x.toml")
    assert check_step(h, advice_for(s))[0] == "refuse"
    forced = parse_scenario(text.replace("d0 = 1.0", 'd0 = 1.0\nstep_check = "warn"'), EXAMPLES / "x.toml")
    with pytest.raises(DivergenceError, match="agent .*not finite at step"):
        run_inprocess(forced.with_overrides(t_end=whole(20.0, h), step=h), out=None, progress=False)
