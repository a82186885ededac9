"""examples/paper_gains_adaptive.toml reproduces the paper's Fig. 3 (the coupling gains d_i of law
(acons)) with the paper's printed K and Gamma: d_1 peaks at about 14 early in the run (read off the
published figure), where the LMI-designed K of paper_adaptive.toml gives about 0.7 of that."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cosim.inprocess import run_inprocess
from cosim.log import read_log
from cosim.scenario import load_scenario

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def _peak_d(tmp_path: Path, name: str, t_end: float) -> dict[str, float]:
    s = load_scenario(EXAMPLES / name).with_overrides(t_end=t_end)
    out = tmp_path / f"{name}.mcap"
    run_inprocess(s, out=out, progress=False)
    log = read_log(out)
    return {f: float(np.max(log.signals(f, "d")[1])) for f in s.followers}


def test_paper_gains_give_the_paper_fig3_peak(tmp_path: Path) -> None:
    # the peak comes within the first 0.05 s (d_1 at t = 0.03 s in the full 50 s run)
    paper = _peak_d(tmp_path, "paper_gains_adaptive.toml", 0.1)
    lmi = _peak_d(tmp_path, "paper_adaptive.toml", 0.1)
    assert 13.0 <= paper["1"] <= 16.0, paper  # Fig. 3: d_1 peaks near 14
    assert max(paper.values()) == paper["1"]
    assert lmi["1"] < 0.8 * paper["1"], (lmi, paper)
