"""Linear state-space plant x' = A x + B u, y = C x + D u, stepped exactly under zero-order hold."""

from __future__ import annotations

import numpy as np
from scipy.linalg import expm


def zoh_discretize(A: np.ndarray, B: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact ZOH discretisation: Phi = e^{A h}, Gamma = int_0^h e^{A s} ds B (Van Loan's block exponential)."""
    n, p = B.shape
    M = np.zeros((n + p, n + p))
    M[:n, :n] = A
    M[:n, n:] = B
    E = expm(M * h)
    return E[:n, :n].copy(), E[:n, n:].copy()


class StateSpacePlant:
    """The reference backend: exact for inputs held over the step, so any step size is exact."""

    def __init__(self, name: str, A, B, C, D=None, x0=None) -> None:
        self.name = name
        self.A = np.atleast_2d(np.asarray(A, dtype=float))
        self.B = np.atleast_2d(np.asarray(B, dtype=float))
        self.C = np.atleast_2d(np.asarray(C, dtype=float))
        n, p = self.B.shape
        q = self.C.shape[0]
        self.D = np.zeros((q, p)) if D is None else np.atleast_2d(np.asarray(D, dtype=float))
        self.x0 = np.zeros(n) if x0 is None else np.asarray(x0, dtype=float).reshape(n)
        self.n_states, self.n_inputs, self.n_outputs = n, p, q
        self._has_d = bool(np.any(self.D))
        # y = x needs no multiply: the common state-feedback case stays cheap in the hot loop
        self._y_is_x = not self._has_d and self.C.shape == (n, n) and np.array_equal(self.C, np.eye(n))
        self._cache: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._h_ns = -1
        self.reset()

    def reset(self) -> None:
        self.x = self.x0.copy()
        self.u = np.zeros(self.n_inputs)

    def set_inputs(self, u: np.ndarray) -> None:
        self.u = u if type(u) is np.ndarray and u.shape == (self.n_inputs,) else \
            np.asarray(u, dtype=float).reshape(self.n_inputs)

    def get_outputs(self) -> np.ndarray:
        if self._y_is_x:
            return self.x  # step() rebinds self.x, so the caller's reference stays y(t_k)
        y = self.C @ self.x
        return y + self.D @ self.u if self._has_d else y

    def get_state(self) -> np.ndarray:
        return self.x.copy()

    def step(self, t_ns: int, h_ns: int) -> None:
        if h_ns != self._h_ns:
            disc = self._cache.get(h_ns)
            if disc is None:
                disc = self._cache[h_ns] = zoh_discretize(self.A, self.B, h_ns * 1e-9)
            self._phi, self._gam = disc
            self._h_ns = h_ns
        self.x = self._phi @ self.x + self._gam @ self.u

    def close(self) -> None:
        pass
