"""Distance of a point to the convex hull of the leaders' states (the containment objective).

The nearest point of a polytope conv{v_1..v_m} to x lies in the relative interior of some face; by
Caratheodory it is the affine projection of x onto an affinely independent subset S whose barycentric
coordinates are all nonnegative. Taking the least distance over the subsets whose projection is feasible is
therefore exact. All subsets are evaluated at once over a batch of samples, so a 50,000-sample log with a
handful of leaders takes milliseconds. For many leaders (2^m subsets) a projected-gradient QP is used.
"""

from __future__ import annotations

from itertools import combinations

import numpy as np

_EXACT_MAX_LEADERS = 10


def distance_to_hull(x: np.ndarray, vertices: np.ndarray) -> np.ndarray:
    """Euclidean distance of ``x`` (shape (..., n)) to conv(``vertices``) (shape (..., m, n)).

    Batch dimensions broadcast: one hull for many points, or one hull per sample.
    """
    x = np.asarray(x, dtype=float)
    V = np.asarray(vertices, dtype=float)
    batch = np.broadcast_shapes(x.shape[:-1], V.shape[:-2])
    x = np.broadcast_to(x, batch + x.shape[-1:]).reshape(-1, x.shape[-1])
    V = np.broadcast_to(V, batch + V.shape[-2:]).reshape(-1, *V.shape[-2:])
    m = V.shape[1]
    d = _exact(x, V) if m <= _EXACT_MAX_LEADERS else _projected_gradient(x, V)
    return d.reshape(batch)


def _exact(x: np.ndarray, V: np.ndarray) -> np.ndarray:
    T, m, n = V.shape
    best = np.min(np.linalg.norm(V - x[:, None, :], axis=2), axis=1)  # the vertices themselves
    for k in range(2, min(m, n + 1) + 1):
        for subset in combinations(range(m), k):
            S = V[:, subset, :]
            v0 = S[:, 0, :]
            D = np.swapaxes(S[:, 1:, :] - v0[:, None, :], 1, 2)  # (T, n, k-1)
            G = np.swapaxes(D, 1, 2) @ D
            rhs = np.swapaxes(D, 1, 2) @ (x - v0)[:, :, None]
            mu = (np.linalg.pinv(G) @ rhs)[:, :, 0]
            lam0 = 1.0 - mu.sum(axis=1)
            feasible = (lam0 >= -1e-12) & np.all(mu >= -1e-12, axis=1)
            point = v0 + (D @ mu[:, :, None])[:, :, 0]
            dist = np.linalg.norm(point - x, axis=1)
            best = np.where(feasible & (dist < best), dist, best)
    return best


def _project_simplex(Y: np.ndarray) -> np.ndarray:
    """Rows of Y projected onto the probability simplex (Duchi et al. 2008)."""
    m = Y.shape[1]
    U = -np.sort(-Y, axis=1)
    css = np.cumsum(U, axis=1) - 1.0
    idx = np.arange(1, m + 1)
    cond = U - css / idx > 0
    rho = m - 1 - np.argmax(cond[:, ::-1], axis=1)
    theta = css[np.arange(len(Y)), rho] / (rho + 1)
    return np.maximum(Y - theta[:, None], 0.0)


def _projected_gradient(x: np.ndarray, V: np.ndarray, iters: int = 2000) -> np.ndarray:
    T, m, n = V.shape
    lam = np.full((T, m), 1.0 / m)
    step = 1.0 / np.maximum(np.linalg.norm(V, axis=(1, 2)) ** 2, 1e-12)
    for _ in range(iters):
        resid = np.einsum("tm,tmn->tn", lam, V) - x
        grad = np.einsum("tmn,tn->tm", V, resid)
        lam = _project_simplex(lam - step[:, None] * grad)
    return np.linalg.norm(np.einsum("tm,tmn->tn", lam, V) - x, axis=1)
