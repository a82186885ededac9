"""law.leader_feedback in whole runs: what each leader applies, read back from the log."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from cosim.build import build_design, build_graph, leader_signals
from cosim.inprocess import run_inprocess
from cosim.log import read_log
from cosim.plants.statespace import zoh_discretize
from cosim.scenario import ScenarioError, load_scenario, parse_scenario

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
OBSERVER = EXAMPLES / "paper_observer.toml"


def with_feedback(feedback: str | None, t_end: float = 1.0):
    text = OBSERVER.read_text()
    if feedback is not None:
        text = text.replace('kind = "observer"\n', f'kind = "observer"\nleader_feedback = "{feedback}"\n', 1)
    return parse_scenario(text, OBSERVER).with_overrides(t_end=t_end)


def test_default_is_state_feedback():
    s = load_scenario(OBSERVER)
    assert s.spec.law.leader_feedback == "state"
    assert build_design(s.with_overrides(t_end=0.01)).leader_feedback == "state"


def test_state_feedback_leader_follows_its_own_closed_loop(tmp_path):
    """Leader 7 measures its state and applies u_7 = K_7 x_7 + w_7(t): its recorded x equals the loop
    x_{k+1} = Phi x_k + Gamma (K_7 x_k + w_7(t_k)) computed here, and its recorded y is x."""
    s = with_feedback(None)
    out = tmp_path / "state.mcap"
    run_inprocess(s, out=out, progress=False)
    log = read_log(out)
    t_ns, X = log.signals("7", "x")
    _, Y = log.signals("7", "y")
    _, U = log.signals("7", "u")
    assert Y.shape[1] == 2 and np.array_equal(Y, X)
    m = s.model_matrices()
    K = np.asarray(s.agent("7").K, dtype=float)
    w = leader_signals(s)["7"]
    Phi, Gam = zoh_discretize(m["A"], m["B"], s.h_ns * 1e-9)
    x = np.asarray(s.agent("7").x0, dtype=float)
    every = s.log_every()
    rec = {}
    for k in range(s.steps + 1):
        u = K @ x + w(k * s.h_ns * 1e-9)
        if k % every == 0 or k == s.steps:
            rec[k * s.h_ns] = (x.copy(), u)
        x = Phi @ x + Gam @ u
    ref_x = np.array([rec[int(t)][0] for t in t_ns])
    ref_u = np.array([rec[int(t)][1] for t in t_ns])
    np.testing.assert_allclose(X, ref_x, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(U, ref_u, rtol=1e-10, atol=1e-12)


def test_estimate_feedback_leader_applies_K_v_plus_w(tmp_path):
    """leader_feedback = "estimate": u_7 = K_7 v_7 + w_7(t) with its own observer estimate; y = C x."""
    s = with_feedback("estimate")
    out = tmp_path / "estimate.mcap"
    run_inprocess(s, out=out, progress=False)
    log = read_log(out)
    t_ns, U = log.signals("7", "u")
    _, V = log.signals("7", "v")
    _, Y = log.signals("7", "y")
    assert Y.shape[1] == 1
    K = np.asarray(s.agent("7").K, dtype=float)
    w = leader_signals(s)["7"]
    ref = np.array([K @ v + w(t * 1e-9) for t, v in zip(t_ns, V)])
    np.testing.assert_allclose(U, ref, rtol=1e-12, atol=1e-12)
    # v_7(0) = 0 while x_7(0) != 0: the estimate law's first command differs from the state law's
    assert abs(U[0, 0] - (K @ np.asarray(s.agent("7").x0) + w(0.0))[0]) > 0.1


def test_gamma_and_c2_follow_the_choice():
    ds = build_design(with_feedback("state", 0.01))
    de = build_design(with_feedback("estimate", 0.01))
    assert ds.gammas == ds.gammas_state and de.gammas != ds.gammas
    assert ds.c2 != de.c2


def test_estimate_with_a_state_feedback_law_is_a_named_error():
    text = (EXAMPLES / "paper_static.toml").read_text().replace('kind = "static"\n',
                                                                 'kind = "static"\nleader_feedback = "estimate"\n', 1)
    with pytest.raises(ScenarioError, match=r"static.toml: law.leader_feedback: 'estimate' needs an observer law"):
        parse_scenario(text, EXAMPLES / "static.toml")
