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
    """A step of at most h with two significant digits (so that t_end / h stays an integer count)."""
    e = 10 ** math.floor(math.log10(h))
    return math.floor(h / e * 10) / 10 * e


@pytest.mark.parametrize("example", ["paper_static.toml", "paper_adaptive.toml", "paper_observer.toml"])
def test_just_below_the_advice_stays_bounded(example: str) -> None:
    s = load_scenario(EXAMPLES / example)
    advice = advice_for(s)
    h = round_down(0.9 * advice.h_faithful)
    assert check_step(h, advice)[0] == "ok"
    result = run_inprocess(s.with_overrides(t_end=15.0, step=h), out=None, progress=False)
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
        run_inprocess(s.with_overrides(t_end=1.0, step=h), out=None, progress=False)


def test_forcing_a_refused_step_really_breaks_the_adaptive_loop(tmp_path: Path) -> None:
    """Not a false alarm: at 1 ms the adaptive law's gains run away (PAPER_NOTES)."""
    s = load_scenario(EXAMPLES / "paper_adaptive.toml")
    assert check_step(1e-3, advice_for(s))[0] == "refuse"
    text = s.source_text.replace("d0 = 1.0", "d0 = 1.0\nstep_check = \"warn\"")
    forced = parse_scenario(text, s.path).with_overrides(t_end=20.0, step=1e-3)
    try:
        result = run_inprocess(forced, out=tmp_path / "forced.mcap", progress=False)
    except DivergenceError:
        return
    d_max = max(result.final[n]["d"] for n in s.followers)
    worst = max(result.hull_distance_final.values())
    assert d_max > 100 or worst > 1.0, (d_max, worst)
