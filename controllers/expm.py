"""The matrix exponential in numpy alone, for the exact zero-order-hold maps of plants and observers.

Why not ``scipy.linalg.expm``: a node process needs only this one function of scipy, and importing
``scipy.linalg`` costs about 0.2 s of CPU per process (its array-API layer and every LAPACK wrapper).
A distributed run starts 16 node processes on 2 cores, so that import alone was about 1.5 s of the
start-up. The design and analysis (scheduler side) keep using scipy.

Algorithm: scaling and squaring with diagonal Pade approximants of degree 3, 5, 7, 9 or 13, chosen by
the 1-norm of ``A`` (N. J. Higham, "The scaling and squaring method for the matrix exponential
revisited", SIAM J. Matrix Anal. Appl. 26(4), 2005, Algorithm 2.3, with its thresholds theta_m).
It meets scipy's result to a few units of round-off on the maps used here (``tests/controllers``).
"""

from __future__ import annotations

import math

import numpy as np

# theta_m: the largest 1-norm for which the degree-m approximant is accurate to double precision
_THETA = {3: 1.495585217958292e-2, 5: 2.539398330063230e-1, 7: 9.504178996162932e-1,
          9: 2.097847961257068e0, 13: 5.371920351148152e0}

# the coefficients b_0..b_m of the degree-m diagonal Pade approximant of e^x
_B = {
    3: (120.0, 60.0, 12.0, 1.0),
    5: (30240.0, 15120.0, 3360.0, 420.0, 30.0, 1.0),
    7: (17297280.0, 8648640.0, 1995840.0, 277200.0, 25200.0, 1512.0, 56.0, 1.0),
    9: (17643225600.0, 8821612800.0, 2075673600.0, 302702400.0, 30270240.0, 2162160.0, 110880.0, 3960.0,
        90.0, 1.0),
    13: (64764752532480000.0, 32382376266240000.0, 7771770303897600.0, 1187353796428800.0,
         129060195264000.0, 10559470521600.0, 670442572800.0, 33522128640.0, 1323241920.0, 40840800.0,
         960960.0, 16380.0, 182.0, 1.0),
}


def _pade(A: np.ndarray, m: int) -> tuple[np.ndarray, np.ndarray]:
    """``(U, V)`` with ``r_m(A) = (V - U)^-1 (V + U)`` (U odd, V even in A)."""
    b = _B[m]
    ident = np.eye(A.shape[0])
    A2 = A @ A
    if m == 13:
        A4 = A2 @ A2
        A6 = A4 @ A2
        U = A @ (A6 @ (b[13] * A6 + b[11] * A4 + b[9] * A2) + b[7] * A6 + b[5] * A4 + b[3] * A2 + b[1] * ident)
        V = A6 @ (b[12] * A6 + b[10] * A4 + b[8] * A2) + b[6] * A6 + b[4] * A4 + b[2] * A2 + b[0] * ident
        return U, V
    powers = [ident, A2]  # A^0, A^2, A^4, ... up to A^(m-1)
    for _ in range((m - 1) // 2 - 1):
        powers.append(powers[-1] @ A2)
    U = A @ sum(b[2 * k + 1] * P for k, P in enumerate(powers))
    V = sum(b[2 * k] * P for k, P in enumerate(powers))
    return U, V


def expm(A: np.ndarray) -> np.ndarray:
    """``e^A`` of a real square matrix (Higham 2005, Algorithm 2.3)."""
    A = np.asarray(A, dtype=float)
    if A.ndim != 2 or A.shape[0] != A.shape[1]:
        raise ValueError(f"expm needs a square matrix, got shape {A.shape}")
    if A.size == 0:
        return A.copy()
    if not np.all(np.isfinite(A)):
        raise ValueError("expm: the matrix has a non-finite entry")
    norm1 = float(np.abs(A).sum(axis=0).max())
    for m in (3, 5, 7, 9):
        if norm1 <= _THETA[m]:
            U, V = _pade(A, m)
            return np.linalg.solve(V - U, V + U)
    s = max(0, math.ceil(math.log2(norm1 / _THETA[13])))
    U, V = _pade(A / 2.0**s, 13)
    E = np.linalg.solve(V - U, V + U)
    for _ in range(s):
        E = E @ E
    return E


__all__ = ["expm"]
