"""Hull distance against a brute-force QP (cvxpy / scipy) on random points."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import minimize

from cosim.analysis.containment import hull_distance, segment_distance


def qp_distance(x: np.ndarray, V: np.ndarray) -> float:
    """min ||x - V^T lam||, lam in the simplex (SLSQP from several starts; cvxpy if present)."""
    m = V.shape[0]
    try:
        import cvxpy as cp

        lam = cp.Variable(m)
        prob = cp.Problem(cp.Minimize(cp.sum_squares(V.T @ lam - x)), [lam >= 0, cp.sum(lam) == 1])
        prob.solve()
        if prob.status == "optimal":
            return float(np.linalg.norm(V.T @ np.clip(lam.value, 0, None) / np.clip(lam.value, 0, None).sum() - x))
    except Exception:  # noqa: BLE001
        pass
    best = np.inf
    for start in [np.full(m, 1 / m)] + list(np.eye(m)):
        res = minimize(lambda l: np.sum((V.T @ l - x) ** 2), start, method="SLSQP",
                       bounds=[(0, 1)] * m, constraints=[{"type": "eq", "fun": lambda l: l.sum() - 1}],
                       options={"ftol": 1e-14, "maxiter": 500})
        best = min(best, float(np.linalg.norm(V.T @ res.x - x)))
    return best


@pytest.mark.parametrize("m,n", [(1, 2), (2, 2), (2, 3), (3, 2), (4, 2), (4, 3), (5, 3)])
def test_hull_distance_matches_qp(m, n):
    rng = np.random.default_rng(10 * m + n)
    T = 40
    V = rng.normal(size=(T, m, n))
    x = rng.normal(size=(T, n)) * 2.0
    x[:5] = np.einsum("tm,tmn->tn", rng.dirichlet(np.ones(m), size=5), V[:5])  # inside: distance 0
    d = hull_distance(x, V)
    assert d.shape == (T,)
    ref = np.array([qp_distance(x[k], V[k]) for k in range(T)])
    np.testing.assert_allclose(d, ref, atol=2e-6, rtol=1e-5)
    assert np.all(d[:5] < 1e-9)


def test_segment_closed_form_edge_cases():
    a, b = np.array([0.0, 0.0]), np.array([2.0, 0.0])
    pts = np.array([[1.0, 1.0], [-1.0, 0.0], [3.0, 4.0], [0.5, 0.0]])
    np.testing.assert_allclose(segment_distance(pts, a, b), [1.0, 1.0, np.hypot(1, 4), 0.0])
    # degenerate segment (coincident leaders) is the point
    np.testing.assert_allclose(segment_distance(pts, a, a), np.linalg.norm(pts, axis=1))


def test_broadcast_several_followers_one_hull_per_sample():
    rng = np.random.default_rng(3)
    T, M, m, n = 50, 6, 2, 2
    V = rng.normal(size=(T, m, n))
    X = rng.normal(size=(T, M, n))
    d = hull_distance(X, V[:, None])
    assert d.shape == (T, M)
    np.testing.assert_allclose(d[:, 4], hull_distance(X[:, 4], V))


def test_many_samples_vectorized():
    """50,000 samples in one call (its speed is bench/bench_analysis.py's figure, not a test's)."""
    rng = np.random.default_rng(0)
    V = rng.normal(size=(50_000, 1, 2, 2))
    X = rng.normal(size=(50_000, 6, 2))
    d = hull_distance(X, V)
    assert d.shape == (50_000, 6) and np.isfinite(d).all() and (d >= 0).all()
    np.testing.assert_allclose(d[:7], hull_distance(X[:7], V[:7]))
