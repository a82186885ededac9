"""LMI (7), gains, observer, hand-given matrices, bounds, serialisation."""
import json
import math
import warnings

import numpy as np
import pytest

from controllers import paper as pp
from controllers.design import (
    Design, P_from_K, alpha_of, design_containment, design_observer, gains_from_P, lmi_margin, solve_lmi,
)
from controllers.errors import DesignError, DesignWarning, InfeasibleLMIError, UndetectableError, UnstabilizableError


@pytest.mark.parametrize("margin", [1e-6, 1e-2])
def test_lmi_with_margin_and_gains(margin):
    P = solve_lmi(pp.A, pp.B, margin=margin)
    M = pp.A @ P + P @ pp.A.T - 2 * pp.B @ pp.B.T
    assert np.linalg.eigvalsh(M).max() <= -margin
    assert np.linalg.eigvalsh(P).min() > 0
    K, Gamma = gains_from_P(pp.B, P)
    Pi = np.linalg.inv(P)
    np.testing.assert_allclose(K, -pp.B.T @ Pi, rtol=1e-12)
    np.testing.assert_allclose(Gamma, Pi @ pp.B @ pp.B.T @ Pi, rtol=1e-12)
    np.testing.assert_allclose(Gamma, K.T @ K, rtol=1e-12)
    assert abs(alpha_of(pp.A, pp.B, P) - (-np.linalg.eigvalsh(M).max() / np.linalg.eigvalsh(P).max())) < 1e-12
    # Theorem 1: with c1 lambda_min(L1) >= 1 the linear network is Hurwitz
    g = pp.graph()
    F = np.kron(np.eye(6), pp.A) + (1 / g.lambda_min_L1) * np.kron(g.L1, pp.B @ K)
    assert np.linalg.eigvals(F).real.max() < 0


def test_lmi_reproducible_point():
    P1 = solve_lmi(pp.A, pp.B)
    P2 = solve_lmi(pp.A, pp.B)
    np.testing.assert_allclose(P1, P2, rtol=1e-9)
    K, _ = gains_from_P(pp.B, P1)
    np.testing.assert_allclose(K, [[-0.8123, -2.1913]], atol=2e-3)  # documented in the report


def test_lmi_other_systems():
    P = solve_lmi(np.array([[100.0]]), np.array([[1.0]]))  # very fast unstable mode: tiny P
    assert lmi_margin(np.array([[100.0]]), np.array([[1.0]]), P) > 0
    rng = np.random.default_rng(1)
    A, B = rng.normal(size=(4, 4)), rng.normal(size=(4, 2))
    assert lmi_margin(A, B, solve_lmi(A, B)) > 0


def test_paper_K_gamma_by_hand(graph):
    with warnings.catch_warnings():
        warnings.simplefilter("error", DesignWarning)  # the paper's Gamma = K^T K up to rounding only
        d = design_containment(pp.A, pp.B, None, graph, "adaptive", leaders=pp.leaders(),
                               K=pp.K_PAPER, Gamma=pp.GAMMA_PAPER)
    np.testing.assert_allclose(d.K, pp.K_PAPER)
    Pi = np.linalg.inv(d.P)
    np.testing.assert_allclose(Pi[1], [1.6203, 4.7567], atol=1e-6)
    assert 1.9391 < Pi[0, 0] < 35.1629  # PAPER_NOTES: the family of P^-1 giving the printed K
    assert lmi_margin(pp.A, pp.B, d.P) > 0
    np.testing.assert_allclose(d.Gamma, pp.GAMMA_PAPER)
    # the same K through the static law
    ds = design_containment(pp.A, pp.B, None, graph, "static", leaders=pp.leaders(), K=pp.K_PAPER)
    assert ds.c1 == pytest.approx(1 / graph.lambda_min_L1)


def test_bad_hand_given(graph):
    with pytest.raises(InfeasibleLMIError, match="not -B\\^T P\\^-1"):
        P_from_K(pp.A, pp.B, np.array([[1.0, 1.0]]))  # positive feedback: no P
    with pytest.raises(InfeasibleLMIError, match="violates LMI"):
        design_containment(pp.A, pp.B, None, graph, "static", leaders=pp.leaders(), P=np.eye(2) * 10)
    with pytest.raises(DesignError, match="shape"):
        design_containment(pp.A, pp.B, None, graph, "static", leaders=pp.leaders(), K=np.ones((2, 2)))
    with pytest.warns(DesignWarning, match="Gamma differs"):
        design_containment(pp.A, pp.B, None, graph, "adaptive", leaders=pp.leaders(), Gamma=np.eye(2))
    with pytest.raises(DesignError, match="Hurwitz"):
        design_containment(pp.A, pp.B, pp.C_OUTPUT, graph, "observer", leaders=pp.leaders(),
                           L=np.array([[6.0], [11.0]]))
    with pytest.raises(DesignError, match="C = I_2"):
        design_containment(pp.A, pp.B, pp.C_OUTPUT, graph, "static", leaders=pp.leaders())
    with pytest.warns(DesignWarning, match="c2"):
        design_containment(pp.A, pp.B, None, graph, "static", leaders=pp.leaders(), c2=0.1)


def test_unstabilizable_names_mode():
    A = np.diag([2.0, -1.0])
    B = np.array([[0.0], [1.0]])  # B cannot reach the unstable mode at 2
    with pytest.raises(UnstabilizableError, match="eigenvalue 2 of A"):
        solve_lmi(A, B)
    solve_lmi(np.diag([-2.0, 1.0]), B)  # uncontrollable but stable mode: fine (Remark 1)


def test_undetectable_names_mode():
    A = np.diag([1.5, -1.0])
    with pytest.raises(UndetectableError, match="eigenvalue 1.5 of A"):
        design_observer(A, np.array([[0.0, 1.0]]))


def test_observer_gain():
    L = design_observer(pp.A, pp.C_OUTPUT)
    np.testing.assert_allclose(L, pp.L_OBSERVER, atol=1e-9)  # default poles {-2, -3}
    assert np.linalg.eigvals(pp.A + L @ pp.C_OUTPUT).real.max() < 0
    L2 = design_observer(pp.A, pp.C_OUTPUT, poles=[-5, -6])
    np.testing.assert_allclose(np.sort(np.linalg.eigvals(pp.A + L2 @ pp.C_OUTPUT).real), [-6, -5], atol=1e-8)


def test_design_contents_and_roundtrip(designs, graph):
    d = designs["static"]
    assert d.c1 == pytest.approx(1 / graph.lambda_min_L1)
    assert d.c2 == pytest.approx(d.gamma_margin * max(d.gammas.values()), rel=1e-12)  # c2 = 'auto'
    assert set(d.gammas) == {"7", "8"}
    b2 = d.bounds["theorem2_D1"]
    assert b2["xi_norm"] == pytest.approx(np.sqrt(b2["radius_sq"]))
    lmax = np.linalg.eigvalsh(d.P).max()
    assert b2["radius_sq"] == pytest.approx(2 * lmax * 6 * 0.1 * max(d.gammas.values()) / (d.alpha * graph.lambda_min_L1))
    b3 = d.bounds["theorem3_D2"]
    assert b3["rho"] == pytest.approx(0.005 * 5)
    assert b3["rigorous"]["radius_sq"] > b3["paper"]["radius_sq"] > 0
    for kind, dd in designs.items():
        js = json.dumps(dd.to_dict())
        for key in ("P", "K", "Gamma", "alpha", "lambda_min_L1", "hull_weights", "bounds"):
            assert key in dd.to_dict()
        back = Design.from_dict(json.loads(js))
        np.testing.assert_allclose(back.P, dd.P)
        np.testing.assert_allclose(back.K, dd.K)
        assert back.alpha == dd.alpha and back.law_kind == kind
        if kind.startswith("observer"):
            np.testing.assert_allclose(back.L, pp.L_OBSERVER)
            assert "L" in dd.to_dict() and dd.to_dict()["L"] is not None


def _paper_c2() -> float:
    """Theorem 1's c2 for the paper's leaders: max_j sup_t |u_j(t)| from a dense independent simulation,
    rounded up in the 4th decimal (as a user would write it by hand)."""
    from scipy.integrate import solve_ivp

    best = 0.0
    for j in pp.LEADERS:
        K, sig = pp.LEADER_K[j], pp.LEADER_SIGNALS[j]
        sol = solve_ivp(lambda t, x: (pp.A + pp.B @ K) @ x + pp.B @ sig(t), (0, 40), pp.X0[j], rtol=1e-12,
                        atol=1e-12, dense_output=True, method="DOP853")
        ts = np.linspace(0, 40, 400001)
        best = max(best, float(np.abs((K @ sol.sol(ts)).ravel() + 4.0 * np.sin(2 * ts) * (j == "7")
                                      + 2.0 * np.cos(ts) * (j == "8")).max()))
    return math.ceil(best * 1e4) / 1e4


def test_theorem1_c2_by_hand_and_gamma_margin(graph):
    c2 = _paper_c2()  # 4.7054
    with warnings.catch_warnings():
        warnings.simplefilter("error", DesignWarning)  # Theorem 1's condition holds: no warning
        d = design_containment(pp.A, pp.B, None, graph, "static", leaders=pp.leaders(), c2=c2)
    assert d.c2 == c2
    assert max(d.gammas.values()) <= c2 < 1.0001 * max(d.gammas.values())  # the unpadded, certified bound
    with pytest.warns(DesignWarning, match="Theorem 1's condition fails"):
        design_containment(pp.A, pp.B, None, graph, "static", leaders=pp.leaders(), c2=0.999 * c2)
    # c2 = "auto" carries the stated margin; 1.0 gives the bound itself; < 1 is refused
    auto = design_containment(pp.A, pp.B, None, graph, "static", leaders=pp.leaders())
    assert auto.gamma_margin == 1.05 and auto.c2 == pytest.approx(1.05 * max(auto.gammas.values()), rel=1e-12)
    exact = design_containment(pp.A, pp.B, None, graph, "static", leaders=pp.leaders(), gamma_margin=1.0)
    assert exact.c2 == max(exact.gammas.values()) == max(auto.gammas.values())
    assert "gamma_margin" in auto.to_dict() and Design.from_dict(auto.to_dict()).gamma_margin == 1.05
    with pytest.raises(DesignError, match="gamma_margin"):
        design_containment(pp.A, pp.B, None, graph, "static", leaders=pp.leaders(), gamma_margin=0.9)


def test_hand_K_gets_the_P_minimising_the_bound(graph):
    """The paper's K: the analytic centre of its P family has alpha = 0.068; the bound-minimising P has
    alpha ~ 0.455 and D1 (static) / D2 (adaptive, eq. (d2k)) bounds 2.3 / 2.8 times smaller."""
    kw = dict(leaders=pp.leaders(), K=pp.K_PAPER)
    for kind, key, ratio in (("static", "theorem2_D1", 2.3), ("adaptive", "theorem3_D2", 2.8)):
        best = design_containment(pp.A, pp.B, None, graph, kind, **kw)
        centre = design_containment(pp.A, pp.B, None, graph, kind, P_for_K="centre", **kw)
        assert centre.alpha == pytest.approx(0.068, abs=2e-3)
        assert best.alpha == pytest.approx(0.455, abs=5e-3)
        np.testing.assert_allclose(-pp.B.T @ np.linalg.inv(best.P), pp.K_PAPER, rtol=1e-9)  # same K
        assert lmi_margin(pp.A, pp.B, best.P) > 0
        b, c = best.bounds[key], centre.bounds[key]
        b, c = (b["xi_norm"], c["xi_norm"]) if kind == "static" else (b["paper"]["xi_norm"], c["paper"]["xi_norm"])
        assert c / b == pytest.approx(ratio, abs=0.06), (kind, c, b)
        assert any("minimising the" in note for note in best.notes)
    with pytest.raises(DesignError, match="P_for_K"):
        design_containment(pp.A, pp.B, None, graph, "static", P_for_K="best", **kw)


def test_infeasible_lmi_error_has_the_solver_status():
    with pytest.raises(InfeasibleLMIError, match="not -B\\^T P\\^-1") as info:
        P_from_K(pp.A, pp.B, np.array([[1.0, 1.0]]))
    assert info.value.status and info.value.status.split(":")[0] in ("CLARABEL", "SCS")
    assert f"solver status {info.value.status}" in str(info.value)
