"""Leader inputs w_j(t) and gamma_j of Assumption 2."""
import math

import numpy as np
from scipy.integrate import solve_ivp

from controllers import paper as pp
from controllers.signals import LeaderSignal, SignalTerm, leader_input_bound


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


def test_leader_input_bound_covers_true_max():
    j = "7"
    K, sig, x0 = pp.LEADER_K[j], pp.LEADER_SIGNALS[j], pp.X0[j]
    gam = leader_input_bound(pp.A, pp.B, K, x0, sig, 10.0)
    sol = solve_ivp(lambda t, x: (pp.A + pp.B @ K) @ x + pp.B @ sig(t), (0, 10), x0, rtol=1e-11, atol=1e-12,
                    dense_output=True)
    ts = np.linspace(0, 10, 20001)
    u = np.array([K @ sol.sol(t) + sig(t) for t in ts]).ravel()
    true_max = np.abs(u).max()
    assert true_max <= gam <= 1.06 * true_max
