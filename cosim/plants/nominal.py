"""An FMU's linearisation against the nominal model its agent's control is designed for, compared as models,
not as coordinates.

The FMU's states are whatever its exporter chose: a negated, permuted or scaled basis of the nominal
state x (z = T x) gives A' = T A T^-1, B' = T B, C' = C T^-1, the same plant. So the check compares what
does not depend on the basis, each as a relative difference (``criteria``):

* **Markov parameters** D, C B, C A B, ..., C A^(2n-1) B (they determine the transfer function
  G(s) = C (sI - A)^-1 B + D, and so its zeros), time-scaled by tau = 1 / max|eig(A_nominal)| so that
  slow and fast models weigh alike: max_k ||M_k - M_k,nominal|| / max_k ||M_k,nominal||.
* **poles**: eig(A) matched to eig(A_nominal) (same n only), max distance / max|eig(A_nominal)|.
* **DC gain** G(0) = D - C A^-1 B (when A_nominal is invertible), ||G - G_nominal|| / ||G_nominal||.
* **operating point** -- the affine term, at x0 and u = 0: the output against C_nominal x0 (relative to
  max(||C_nominal x0||, ||C_nominal||)) and the state derivative x'(x0) seen through the outputs,
  C A^k x'(x0) tau^(k+1) for k < n, against C_n A_n^k A_n x0 tau^(k+1) (basis-free like the Markov
  parameters; relative to the larger of those and of the unit-input ones C_n A_n^k B_n tau^(k+1): a
  constant input bias b shows as about ||b||).

``worst`` of the criteria is compared with ``plant.nominal_tolerance``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class Comparison:
    criteria: dict[str, float] = field(default_factory=dict)

    @property
    def worst(self) -> tuple[str, float]:
        if not self.criteria:
            return "nothing", 0.0
        k = max(self.criteria, key=lambda c: self.criteria[c])
        return k, self.criteria[k]

    def describe(self) -> str:
        return ", ".join(f"{k} {v:.3g}" for k, v in self.criteria.items())


def _rel(a: np.ndarray, b: np.ndarray, scale: float) -> float:
    d = float(np.linalg.norm(np.asarray(a) - np.asarray(b)))
    return d / scale if scale > 1e-300 else (0.0 if d == 0.0 else np.inf)


def markov(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, k: int, tau: float) -> list[np.ndarray]:
    """[D, C B tau, C A B tau^2, ..., C A^(k-1) B tau^k]."""
    out = [np.asarray(D, dtype=float)]
    M = B * tau
    for _ in range(k):
        out.append(C @ M)
        M = (A * tau) @ M
    return out


def _match_poles(pf: np.ndarray, pn: np.ndarray) -> float:
    from scipy.optimize import linear_sum_assignment

    cost = np.abs(pf[:, None] - pn[None, :])
    r, c = linear_sum_assignment(cost)
    return float(cost[r, c].max(initial=0.0))


def compare(fmu: tuple, nominal: tuple, x0: np.ndarray, dx0: np.ndarray | None = None,
            y0: np.ndarray | None = None) -> Comparison:
    """The criteria of the module docstring for ``fmu = (A, B, C, D)`` (the FMU linearised, with its
    affine term ``dx0``, ``y0`` at x0, u = 0) against ``nominal = (A, B, C, D)``."""
    A, B, C, D = (np.atleast_2d(np.asarray(m, dtype=float)) for m in fmu)
    An, Bn, Cn, Dn = (np.atleast_2d(np.asarray(m, dtype=float)) for m in nominal)
    x0 = np.asarray(x0, dtype=float).ravel()
    out = Comparison()
    if (B.shape[1], C.shape[0]) != (Bn.shape[1], Cn.shape[0]):
        out.criteria["input/output sizes"] = np.inf
        return out
    n = An.shape[0]
    pn = np.linalg.eigvals(An) if n else np.zeros(0)
    rho = float(np.abs(pn).max(initial=0.0))
    tau = 1.0 / rho if rho > 1e-12 else 1.0
    kk = 2 * max(n, A.shape[0])
    Mf, Mn = markov(A, B, C, D, kk, tau), markov(An, Bn, Cn, Dn, kk, tau)
    scale = max(float(np.linalg.norm(m)) for m in Mn)
    out.criteria["Markov parameters"] = max(_rel(a, b, scale) for a, b in zip(Mf, Mn, strict=True))
    if A.shape == An.shape and n:
        out.criteria["poles"] = _match_poles(np.linalg.eigvals(A), pn) / (rho if rho > 1e-12 else 1.0)
    if n and np.linalg.cond(An) < 1e12 and np.linalg.cond(A) < 1e12:
        Gn = Dn - Cn @ np.linalg.solve(An, Bn)
        G = D - C @ np.linalg.solve(A, B)
        if np.linalg.norm(Gn) > 1e-12:
            out.criteria["DC gain"] = _rel(G, Gn, float(np.linalg.norm(Gn)))
    if y0 is not None:
        yn = Cn @ x0
        out.criteria["output at x0"] = _rel(y0, yn, max(float(np.linalg.norm(yn)), float(np.linalg.norm(Cn))))
    if dx0 is not None and n:
        fn = An @ x0
        df = markov(A, np.asarray(dx0, dtype=float).reshape(-1, 1), C, np.zeros((C.shape[0], 1)), n, tau)[1:]
        dn = markov(An, fn.reshape(-1, 1), Cn, np.zeros((Cn.shape[0], 1)), n, tau)[1:]
        unit = markov(An, Bn, Cn, Dn, n, tau)[1:]
        scale = max(max(float(np.linalg.norm(m)) for m in dn), max(float(np.linalg.norm(m)) for m in unit))
        out.criteria["derivative at x0"] = max(_rel(a, b, scale) for a, b in zip(df, dn, strict=True))
    return out
