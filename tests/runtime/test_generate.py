"""`cosim scenario generate`: the paper's agents on random graphs satisfying Assumption 1."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from runtime_helpers import ROOT


@pytest.mark.parametrize("followers,leaders,seed", [(6, 2, 0), (1, 1, 3), (30, 4, 7), (250, 6, 3)])
def test_generated_scenarios_are_valid(followers, leaders, seed):
    from controllers.graph import ContainmentGraph
    from cosim.generate import generate_scenario
    from cosim.scenario import parse_scenario

    text = generate_scenario(followers, leaders, seed=seed)
    s = parse_scenario(text)
    assert len(s.followers) == followers and len(s.leaders) == leaders
    g = ContainmentGraph(s.followers, s.leaders, s.spec.graph.directed_edges())
    g.check_assumption1()
    assert np.all(np.linalg.eigvals(g.L1).real > 0)  # Lemma 1: L1 is nonsingular M-matrix
    m = s.model_matrices()
    assert np.array_equal(m["A"], [[0.0, 1.0], [-1.0, 1.0]]) and np.array_equal(m["B"], [[0.0], [1.0]])
    assert generate_scenario(followers, leaders, seed=seed) == text  # same seed, same file
    if followers > 3:
        assert generate_scenario(followers, leaders, seed=seed + 1) != text


def test_state_feedback_law_and_cli(tmp_path):
    from cosim.generate import generate_scenario
    from cosim.scenario import load_scenario, parse_scenario

    s = parse_scenario(generate_scenario(5, 2, seed=1, law="adaptive"))
    assert s.spec.law.kind == "adaptive" and s.spec.run.step == 1e-4
    out = tmp_path / "g.toml"
    r = subprocess.run([sys.executable, "-m", "cosim", "scenario", "generate", "--followers", "12", "--leaders",
                        "3", "--seed", "5", "-o", str(out)], capture_output=True, text=True, timeout=120,
                       env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"})
    assert r.returncode == 0, r.stderr
    s = load_scenario(out)
    assert s.agent_names == [str(i) for i in range(1, 16)] and s.leaders == ["13", "14", "15"]
