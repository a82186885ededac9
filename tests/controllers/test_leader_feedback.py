"""law.leader_feedback: under the observer laws a leader feeds back its state (u_j = K_j x_j + w_j, the
paper's Section 6 example, default) or its own observer estimate (u_j = K_j v_j + w_j); gamma_j follows."""

from __future__ import annotations

import numpy as np
import pytest

from controllers import paper as pp
from controllers.design import design_containment
from controllers.errors import DesignError
from controllers.laws import ObserverLeaderLaw, StateObserverLeaderLaw, make_laws
from controllers.signals import leader_input_analysis


def _design(feedback: str, kind: str = "observer"):
    return design_containment(pp.A, pp.B, pp.C_OUTPUT, pp.graph(), kind, kappa=pp.KAPPA, phi=pp.PHI, tau=pp.TAU,
                              leaders=pp.leaders(), L=pp.L_OBSERVER, leader_feedback=feedback)


@pytest.fixture(scope="module")
def state_and_estimate():
    return _design("state"), _design("estimate")


def test_gamma_is_computed_for_the_feedback_chosen(state_and_estimate):
    ds, de = state_and_estimate
    for j in pp.LEADERS:
        x0 = pp.X0[j]
        sf = leader_input_analysis(pp.A, pp.B, pp.LEADER_K[j], x0, pp.LEADER_SIGNALS[j]).gamma
        est = leader_input_analysis(pp.A, pp.B, pp.LEADER_K[j], x0, pp.LEADER_SIGNALS[j], C=pp.C_OUTPUT,
                                    L=pp.L_OBSERVER, v0=np.zeros(2)).gamma
        assert ds.gammas[j] == sf and de.gammas[j] == est
        assert ds.gammas_state[j] == de.gammas_state[j] == sf
    # the observer transient (v_j(0) = 0 != x_j(0)) enters an estimate-feedback leader's input
    assert de.gammas != ds.gammas
    assert ds.c2 == pytest.approx(ds.gamma_margin * max(ds.gammas.values()), rel=1e-15)
    assert de.c2 == pytest.approx(de.gamma_margin * max(de.gammas.values()), rel=1e-15)
    assert (ds.leader_feedback, de.leader_feedback) == ("state", "estimate")
    assert "u_j = K_j x_j + w_j" in ds.bounds["theorem4"]["reason"]
    assert "u_j = K_j v_j + w_j" in de.bounds["theorem4"]["reason"]


def test_design_round_trip_and_old_designs_mean_estimate(state_and_estimate):
    from controllers.design import Design

    ds, _ = state_and_estimate
    assert Design.from_dict(ds.to_dict()).leader_feedback == "state"
    old = ds.to_dict()
    del old["leader_feedback"]  # a design stored before the choice existed
    assert Design.from_dict(old).leader_feedback == "estimate"


def test_estimate_needs_an_observer_law():
    with pytest.raises(DesignError, match="leader_feedback = 'estimate' needs an observer law"):
        design_containment(pp.A, pp.B, None, pp.graph(), "static", leaders=pp.leaders(), leader_feedback="estimate")
    with pytest.raises(DesignError, match="leader_feedback = 'guess'"):
        _design("guess")


def test_the_laws_follow_the_design(state_and_estimate):
    ds, de = state_and_estimate
    g = pp.graph()
    ls = make_laws("observer", ds, g, leaders=pp.leaders(False))
    le = make_laws("observer", de, g, leaders=pp.leaders(False))
    assert all(type(ls[j]) is StateObserverLeaderLaw for j in pp.LEADERS)
    assert all(type(le[j]) is ObserverLeaderLaw for j in pp.LEADERS)
    assert type(make_laws("observer", ds, g, leaders=pp.leaders(False), leader_feedback="estimate")["7"]) \
        is ObserverLeaderLaw


def test_state_feedback_leader_applies_K_x_plus_w_and_observes_C_x(state_and_estimate):
    """u_7 = K_7 x_7 + w_7(t) from its state; its observer equals the estimate law's observer driven by
    y = C x (the same ZOH map, only C folded into the output term)."""
    ds, de = state_and_estimate
    g = pp.graph()
    s_law = make_laws("observer", ds, g, leaders=pp.leaders(False))["7"]
    e_law = make_laws("observer", de, g, leaders=pp.leaders(False))["7"]
    rng = np.random.default_rng(3)
    h = 1e-3
    for k in range(200):
        t = k * h
        x = rng.normal(size=2)
        u = s_law.command(t, x, np.zeros((0, 2)))
        np.testing.assert_allclose(u, pp.LEADER_K["7"] @ x + pp.LEADER_SIGNALS["7"](t), rtol=1e-14, atol=1e-14)
        np.testing.assert_array_equal(s_law.exchanged(x), e_law.exchanged(pp.C_OUTPUT @ x))
        s_law.advance(h, x, u)
        e_law.advance(h, pp.C_OUTPUT @ x, u)
        np.testing.assert_allclose(s_law.get_state(), e_law.get_state(), rtol=1e-12, atol=1e-13)
    # the estimate law feeds back v, not x: a different command for the same state
    x = np.array([1.0, -1.0])
    assert not np.allclose(e_law.command(0.0, pp.C_OUTPUT @ x, np.zeros((0, 2))), s_law.command(0.0, x, np.zeros((0, 2))))
