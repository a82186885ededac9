"""Macro-step advisor calibrated against PAPER_NOTES (kappa = 0.1), plus a throwaway closed-loop check."""
import numpy as np
import pytest
import scipy.linalg as sla

from controllers import paper as pp
from controllers.advisor import advise_step, check_step
from controllers.laws import make_laws


@pytest.mark.parametrize("kind,ok,bad", [
    ("static", 1e-3, 1e-2), ("observer", 1e-3, 1e-2), ("adaptive", 1e-4, 1e-3), ("observer_adaptive", 1e-4, 1e-3),
])
def test_calibration(kind, ok, bad, designs, graph):
    a = advise_step(designs[kind], graph)
    assert 0 < a.h_faithful <= a.h_unstable
    assert check_step(ok, a)[0] == "ok"
    assert check_step(bad, a)[0] == "refuse"
    assert check_step(1e-2, a)[0] == "refuse"
    assert set(a.per_follower) == set(graph.followers)
    assert a.loop_gain == max(a.per_follower.values())
    if kind.endswith("adaptive"):
        assert a.h_runaway is not None and a.d_max > 1


def test_discontinuous_always_warns(designs, graph):
    a = advise_step(designs["discontinuous"], graph)
    for h in (1e-6, 1e-3):
        level, msg = check_step(h, a)
        assert level == "warn" and "chatter" in msg


def test_kappa_scales_the_step(designs, graph):
    a1 = advise_step(designs["static"], graph, kappa=0.1)
    a2 = advise_step(designs["static"], graph, kappa=1.0)
    assert a2.h_faithful > 5 * a1.h_faithful


def _run(law_kind, design, graph, h, T):
    """Throwaway pure-numpy lockstep (test only; the runner lives in cosim)."""
    laws = make_laws(law_kind, design, graph, leaders=pp.leaders(False))
    Ad = sla.expm(pp.A * h); Bd = np.linalg.solve(pp.A, Ad - np.eye(2)) @ pp.B
    names = list(graph.names); X = {a: pp.X0[a].copy() for a in names}
    idx = {a: [names.index(b) for b in laws[a].neighbors] for a in names}
    u1 = []
    for k in range(int(round(T / h))):
        Ex = np.array([laws[a].exchanged(X[a]) for a in names])
        U = {a: laws[a].command(k * h, X[a], Ex[idx[a]]) for a in names}
        for a in names:
            laws[a].advance(h, X[a], U[a]); X[a] = Ad @ X[a] + Bd @ U[a]
        u1.append(U["1"][0])
    xi = np.array([X[f] for f in graph.followers]) - graph.hull_weights @ np.array([X[l] for l in graph.leaders])
    return np.linalg.norm(xi), np.array(u1)


def test_static_sampled_behaviour_matches_advice(designs, graph):
    d = designs["static"]
    xi_ok, u_ok = _run("static", d, graph, 1e-3, 8.0)
    xi_bad, u_bad = _run("static", d, graph, 1e-2, 8.0)
    assert xi_ok < d.bounds["theorem2_D1"]["xi_norm"]
    # chatter: sign alternation of the increments of u in the last 2 s
    def alternations(u, n):
        du = np.diff(u[-n:])
        return np.mean(du[1:] * du[:-1] < 0)
    assert alternations(u_bad, 200) > 0.5 > alternations(u_ok, 2000)
