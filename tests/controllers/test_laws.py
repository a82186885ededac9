"""The per-agent laws: boundary-layer functions, formulas, exact ZOH advance, API."""
import math

import numpy as np
import pytest
import scipy.linalg as sla
from scipy.integrate import solve_ivp

from controllers import paper as pp
from controllers.laws import (
    AdaptiveLaw, DiscontinuousLaw, LeaderLaw, ObserverAdaptiveLaw, ObserverLaw, ObserverLeaderLaw, StaticLaw,
    g, g_hat, make_laws, observer_zoh, r,
)

KAPPA = 0.1


def test_g_boundary_layer():
    u = np.array([0.6, 0.8])  # unit vector
    for s in (0.0, 0.05, KAPPA * (1 - 1e-12), KAPPA, KAPPA * (1 + 1e-12), 0.5, 3.0):
        w = s * u
        expect = w / KAPPA if s <= KAPPA else u
        np.testing.assert_allclose(g(w, KAPPA), expect, atol=1e-15)
    # continuity at ||w|| = kappa and saturation ||g|| <= 1
    np.testing.assert_allclose(g(KAPPA * (1 - 1e-9) * u, KAPPA), g(KAPPA * (1 + 1e-9) * u, KAPPA), atol=1e-8)
    assert np.linalg.norm(g(7 * u, KAPPA)) == pytest.approx(1.0)


def test_g_hat_and_r():
    np.testing.assert_allclose(g_hat(np.zeros(2)), 0.0)
    np.testing.assert_allclose(g_hat(np.array([1e-12, 0.0])), [1.0, 0.0])
    u = np.array([0.0, 1.0])
    for d in (0.5, 1.0, 7.0):
        edge = KAPPA / d
        # d * r(w) is continuous at d ||w|| = kappa, and equals d^2 w / kappa inside (PAPER_NOTES 3)
        lo, hi = d * r(edge * (1 - 1e-9) * u, d, KAPPA), d * r(edge * (1 + 1e-9) * u, d, KAPPA)
        np.testing.assert_allclose(lo, hi, atol=1e-7 * d)
        w = 0.3 * edge * u
        np.testing.assert_allclose(d * r(w, d, KAPPA), d * d * w / KAPPA)
        np.testing.assert_allclose(d * r(3 * edge * u, d, KAPPA), d * u)


def _rand_follower(n=3, p=2, m=3, seed=0):
    rng = np.random.default_rng(seed)
    K = rng.normal(size=(p, n))
    w = rng.uniform(0.5, 2.0, size=m)
    return rng, K, w, tuple(str(k) for k in range(m))


@pytest.mark.parametrize("n,p", [(2, 1), (3, 2)])
def test_static_and_discontinuous_formula(n, p):
    rng, K, w, nb = _rand_follower(n, p)
    st = StaticLaw("x", nb, w, K, c1=2.0, c2=5.0, kappa=KAPPA)
    dc = DiscontinuousLaw("x", nb, w, K, c1=2.0, c2=5.0)
    for scale in (1e-3, 1e-2, 1.0):
        y = rng.normal(size=n) * scale
        V = rng.normal(size=(len(nb), n)) * scale
        e = sum(a * (y - v) for a, v in zip(w, V))
        wv = K @ e
        np.testing.assert_allclose(st.command(0.0, y, V), 2.0 * wv + 5.0 * g(wv, KAPPA), rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(dc.command(0.0, y, V), 2.0 * wv + 5.0 * g_hat(wv), rtol=1e-12, atol=1e-15)
        assert st.exchanged(y) is y


@pytest.mark.parametrize("n,p,hand_gamma", [(2, 1, False), (3, 2, False), (2, 1, True)])
def test_adaptive_formula(n, p, hand_gamma):
    rng, K, w, nb = _rand_follower(n, p)
    Gamma = K.T @ K + (0.1 * np.eye(n) if hand_gamma else 0.0)
    law = AdaptiveLaw("x", nb, w, K, Gamma, kappa=KAPPA, phi=0.005, tau=5.0, d0=1.3)
    for scale in (1e-3, 1e-2, 1.0):
        y = rng.normal(size=n) * scale
        V = rng.normal(size=(len(nb), n)) * scale
        e = sum(a * (y - v) for a, v in zip(w, V))
        wv = K @ e
        d = law.d
        np.testing.assert_allclose(law.command(0.0, y, V), d * wv + d * r(wv, d, KAPPA), rtol=1e-12, atol=1e-15)
        assert law._s == pytest.approx(e @ Gamma @ e + np.linalg.norm(wv), rel=1e-12)


def test_adaptive_d_advance_exact():
    rng, K, w, nb = _rand_follower(2, 1)
    law = AdaptiveLaw("x", nb, w, K, K.T @ K, kappa=KAPPA, phi=0.005, tau=5.0, d0=1.0)
    y, V = rng.normal(size=2), rng.normal(size=(3, 2))
    law.command(0.0, y, V)
    s = law._s
    for h in (1e-4, 1e-2, 0.7):
        law.set_state(np.array([1.0]))
        law.advance(h, y, np.zeros(1))
        sol = solve_ivp(lambda t, d: 5.0 * (-0.005 * d + s), (0, h), [1.0], rtol=1e-13, atol=1e-14, method="DOP853")
        assert law.internals()["d"] == pytest.approx(sol.y[0, -1], abs=1e-10)


def test_observer_zoh_exact():
    A, B, C, L = pp.A, pp.B, pp.C_OUTPUT, pp.L_OBSERVER
    law = ObserverLaw("1", ("2", "6", "7"), np.ones(3), -np.array([[1.0, 2.0]]), 1.0, 1.0, KAPPA, A, B, C, L,
                      v0=np.array([0.3, -0.4]))
    u, y = np.array([0.7]), np.array([-1.2])
    v = law.exchanged(y).copy()
    for h in (1e-4, 1e-3, 0.05, 0.5):
        law.set_state(v)
        law.advance(h, y, u)
        sol = solve_ivp(lambda t, z: A @ z + B @ u + L @ (C @ z - y), (0, h), v, rtol=1e-13, atol=1e-14,
                        method="DOP853")
        np.testing.assert_allclose(law.internals()["v"], sol.y[:, -1], atol=1e-10)
        # against an independent expm of the augmented (v, u, y) system
        Z = np.zeros((4, 4)); Z[:2, :2] = A + L @ C; Z[:2, 2:3] = B; Z[:2, 3:] = -L
        ref = sla.expm(Z * h) @ np.concatenate([v, u, y])
        np.testing.assert_allclose(law.get_state(), ref[:2], atol=1e-12)
    # exchanged value is v (does not depend on y) and is not mutated by advance
    ex = law.exchanged(np.array([99.0]))
    keep = ex.copy()
    law.advance(1e-3, y, u)
    np.testing.assert_array_equal(ex, keep)


def test_observer_adaptive_state_and_error_dynamics():
    A, B, C, L = pp.A, pp.B, pp.C_OUTPUT, pp.L_OBSERVER
    K = -np.array([[1.0, 2.0]])
    law = ObserverAdaptiveLaw("1", ("2",), np.ones(1), K, K.T @ K, KAPPA, 0.005, 5.0, 1.0, A, B, C, L)
    assert set(law.internals()) == {"v", "d"}
    law.set_state(np.array([0.1, 0.2, 3.0]))
    np.testing.assert_allclose(law.get_state(), [0.1, 0.2, 3.0])
    # e = v - x obeys e' = (A + L C) e whatever u in continuous time; in the sampled loop the observer
    # sees y held over the step, so the discrepancy is O(h) (first-order ZOH effect): check the order
    def err(h, T=1.0):
        Ad = sla.expm(A * h); Bd = np.linalg.solve(A, Ad - np.eye(2)) @ B
        x = np.array([1.0, -1.0]); law.set_state(np.array([0.0, 0.0, 1.0]))
        e0 = law.get_state()[:2] - x
        rng = np.random.default_rng(3)
        for k in range(int(round(T / h))):
            y = C @ x
            u = law.command(k * h, y, rng.normal(size=(1, 2)))
            law.advance(h, y, u)
            x = Ad @ x + Bd @ u
        return np.linalg.norm(law.get_state()[:2] - x - sla.expm((A + L @ C) * T) @ e0)
    e2, e3, e4 = err(1e-2), err(1e-3), err(1e-4)
    assert e3 < 0.2 * e2 and e4 < 0.2 * e3 and e4 < 1e-3


def test_leader_laws():
    sig = pp.LEADER_SIGNALS["7"]
    ll = LeaderLaw("7", pp.LEADER_K["7"], sig, 2)
    y = np.array([0.5, -0.25])
    assert ll.role == "leader" and ll.neighbors == () and ll.exchange_dim == 2
    np.testing.assert_allclose(ll.command(0.3, y, np.zeros((0, 2))), pp.LEADER_K["7"] @ y + 4 * math.sin(0.6))
    ol = ObserverLeaderLaw("7", pp.LEADER_K["7"], sig, pp.A, pp.B, pp.C_OUTPUT, pp.L_OBSERVER, v0=np.array([1.0, 2.0]))
    np.testing.assert_allclose(ol.command(0.3, np.array([5.0]), np.zeros((0, 2))),
                               pp.LEADER_K["7"] @ [1.0, 2.0] + 4 * math.sin(0.6))
    np.testing.assert_allclose(ol.exchanged(np.array([5.0])), [1.0, 2.0])


@pytest.mark.parametrize("kind", ["discontinuous", "static", "adaptive", "observer", "observer_adaptive"])
def test_make_laws_api(kind, designs, graph):
    laws = make_laws(kind, designs[kind], graph, leaders=pp.leaders(False), d0={f: 1.0 for f in graph.followers},
                     phi={f: 0.005 for f in graph.followers})
    assert list(laws) == list(graph.names)
    for name, law in laws.items():
        assert law.agent == name
        assert law.neighbors == tuple(j for j, _ in graph.in_neighbors(name))
        np.testing.assert_allclose(law.weights, [a for _, a in graph.in_neighbors(name)])
        assert law.exchange_dim == 2
        s = law.get_state()
        law.set_state(s)
        np.testing.assert_allclose(law.get_state(), s)
    f1 = laws["1"]
    assert f1.neighbors == ("2", "6", "7")
    if kind.endswith("adaptive"):
        assert "d" in f1.internals()
    if kind.startswith("observer"):
        assert "v" in f1.internals() and isinstance(laws["7"], ObserverLeaderLaw)
    else:
        assert isinstance(laws["7"], LeaderLaw)


@pytest.mark.parametrize("kind,feedback", [("discontinuous", None), ("static", None), ("adaptive", None),
                                           ("observer", "state"), ("observer", "estimate"),
                                           ("observer_adaptive", "state"), ("observer_adaptive", "estimate")])
def test_float_and_array_api_compute_the_same_bits(kind, feedback, designs, graph):
    """The in-process runner calls the *_values methods on tuples, the nodes and replay the array methods:
    one implementation, so the numbers are identical (not merely close)."""
    a = make_laws(kind, designs[kind], graph, leaders=pp.leaders(False), leader_feedback=feedback)
    b = make_laws(kind, designs[kind], graph, leaders=pp.leaders(False), leader_feedback=feedback)
    rng = np.random.default_rng(7)
    # the measurement: y = C x (1 value) under the observer laws, except a leader feeding back its state (x)
    dim = {n: 1 if kind.startswith("observer") and not (n in graph.leaders and feedback == "state") else 2
           for n in graph.names}
    for k in range(50):
        t = 0.01 * k
        Y = {n: rng.normal(size=dim[n]) for n in graph.names}
        Va = {n: a[n].exchanged(Y[n]) for n in graph.names}
        Vb = {n: b[n].exchanged_values(tuple(Y[n].tolist())) for n in graph.names}
        for n in graph.names:
            assert Va[n].tolist() == list(Vb[n])
            ua = a[n].command(t, Y[n], np.array([Va[j] for j in a[n].neighbors]).reshape(-1, 2))
            ub = b[n].command_values(t, tuple(Y[n].tolist()), tuple(Vb[j] for j in b[n].neighbors))
            assert type(ub) is tuple and ua.tolist() == list(ub)
            a[n].advance(1e-3, Y[n], ua)
            b[n].advance_values(1e-3, tuple(Y[n].tolist()), ub)
            assert a[n].get_state().tolist() == b[n].get_state().tolist()


def test_compiled_matvec_matches_numpy():
    from controllers.floatops import affine

    rng = np.random.default_rng(0)
    for shape in ((1, 2), (2, 3), (3, 7), (4, 4)):
        M = rng.normal(size=shape)
        M[0, 0], M[-1, -1] = 0.0, -1.0  # exact zeros are skipped, +-1 not multiplied
        x = rng.normal(size=shape[1])
        f = affine(M, (("a", 1), ("b", shape[1] - 1)))
        np.testing.assert_allclose(f(x[:1].tolist(), tuple(x[1:])), M @ x, rtol=1e-14, atol=1e-15)
    g = affine(np.array([[2.0, 0.0]]), (("x", 2),), scalar=True)
    assert g((1.5, float("nan"))) == 3.0 and isinstance(g((1.0, 1.0)), float)
    with pytest.raises(ValueError, match="columns"):
        affine(np.eye(2), (("x", 3),))
