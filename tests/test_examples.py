"""Every scenario in examples/ runs (short horizon) in process and writes a complete, readable log."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from cosim.inprocess import run_inprocess
from cosim.log import read_log
from cosim.scenario import load_scenario

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


@pytest.mark.parametrize("path", sorted(EXAMPLES.glob("*.toml")), ids=lambda p: p.name)
def test_example_runs(tmp_path: Path, path: Path) -> None:
    s = load_scenario(path)
    s = s.with_overrides(t_end=min(s.spec.run.t_end, 200 * s.spec.run.step))
    out = tmp_path / "ex.mcap"
    result = run_inprocess(s, out=out, progress=False)
    assert result.steps == s.steps
    log = read_log(out)
    assert log.complete and not log.warnings
    assert set(log.agents) == set(s.agent_names)
    t, y = log.signals(s.followers[0], "y")
    assert t[0] == 0 and t[-1] == s.steps * s.h_ns
    assert np.all(np.isfinite(y))
