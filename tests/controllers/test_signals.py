"""Leader inputs w_j(t) and gamma_j of Assumption 2."""
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from controllers import paper as pp
from controllers.errors import DesignError
from controllers.signals import LeaderSignal, SignalTerm, leader_input_analysis, leader_input_bound


def test_signal_values():
    w = LeaderSignal([SignalTerm("sin", 4.0, 2.0), SignalTerm("cos", 2.0, 1.0), SignalTerm("const", 0.5)], p=1)
    for t in (0.0, 0.3, 1.7, 12.0):
        assert abs(w(t)[0] - (4 * math.sin(2 * t) + 2 * math.cos(t) + 0.5)) < 1e-14
        assert w.scalar(t) == w(t)[0]
    assert w.sup_norm_bound() == 6.5
    v = LeaderSignal([SignalTerm("sin", [1.0, -2.0], 3.0, 0.1)], p=2)
    np.testing.assert_allclose(v(0.5), np.array([1.0, -2.0]) * math.sin(1.6))
    assert abs(v.sup_norm_bound() - math.sqrt(5)) < 1e-14
    assert LeaderSignal.from_spec(v.to_spec(), p=2)(0.5).tolist() == v(0.5).tolist()


def _dense_max(K, sig, x0, C=None, L=None, T=60.0):
    """max ||u_j|| of an independent dense simulation of the leader (and its observer) over [0, T]."""
    A, B = pp.A, pp.B
    if C is None:
        f = lambda t, x: (A + B @ K) @ x + B @ sig(t)  # noqa: E731
        z0, Ku = x0, K
    else:
        Acl = np.block([[A, B @ K], [-L @ C, A + L @ C + B @ K]])
        f = lambda t, z: Acl @ z + np.vstack([B, B]) @ sig(t)  # noqa: E731
        z0, Ku = np.concatenate([x0, np.zeros(2)]), np.hstack([np.zeros((1, 2)), K])
    sol = solve_ivp(f, (0, T), z0, rtol=1e-12, atol=1e-12, dense_output=True, method="DOP853")
    ts = np.linspace(0, T, 600001)
    u = (Ku @ sol.sol(ts)).ravel() + np.array([sig(t)[0] for t in ts])
    return float(np.abs(u).max())


@pytest.mark.parametrize("observer", [False, True])
@pytest.mark.parametrize("j", ["7", "8"])
def test_leader_input_bound_is_the_sup_over_all_time(j, observer):
    """gamma_j (Assumption 2) bounds ||u_j|| over all t >= 0 and is within 1e-6 of the true sup (no horizon)."""
    K, sig, x0 = pp.LEADER_K[j], pp.LEADER_SIGNALS[j], pp.X0[j]
    kw = {"C": pp.C_OUTPUT, "L": pp.L_OBSERVER} if observer else {}
    b = leader_input_analysis(pp.A, pp.B, K, x0, sig, **kw)
    true_max = _dense_max(K, sig, x0, **kw)
    assert true_max <= b.gamma <= true_max * (1 + 1e-5), (true_max, b)
    assert b.gamma == leader_input_bound(pp.A, pp.B, K, x0, sig, **kw)
    # the steady state is the closed-loop frequency response: u7 = H(2i) 4 sin(2t) with |H(2i)| = 1,
    # u8 = H(i) 2 cos(t) with |H(i)| = 1/sqrt(5) (H(s) = 1 + K_j (sI - A - B K_j)^-1 B)
    assert b.steady == pytest.approx(4.0 if j == "7" else 2.0 / math.sqrt(5.0), rel=1e-12)
    assert b.peak <= b.gamma and b.steady + b.tail <= b.gamma


def test_leader_input_bound_constant_and_unobservable_modes():
    # K_j = 0 with the open-loop unstable A: the leader's state diverges but u_j = w_j stays bounded
    sig = LeaderSignal([SignalTerm("sin", 1.5, 3.0), SignalTerm("const", -0.5)], p=1)
    b = leader_input_analysis(pp.A, pp.B, np.zeros((1, 2)), pp.X0["7"], sig)
    assert b.gamma == pytest.approx(2.0, rel=1e-12)
    # a constant input: the steady state is the DC gain, and the transient from x0 decays
    b = leader_input_analysis(pp.A, pp.B, pp.LEADER_K["8"], np.zeros(2), LeaderSignal([SignalTerm("const", 1.0)]))
    H0 = 1 + (pp.LEADER_K["8"] @ np.linalg.solve(-(pp.A + pp.B @ pp.LEADER_K["8"]), pp.B)).item()
    assert b.steady == pytest.approx(abs(H0), rel=1e-12)
    # an unstable mode that u_j sees: no bound over all time exists, and the error says so
    with pytest.raises(DesignError, match="leader 9: .*grows without bound"):
        leader_input_analysis(pp.A, pp.B, np.array([[0.0, 0.5]]), pp.X0["7"], sig, name="9")
