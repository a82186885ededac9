"""Linear state-space plant x' = A x + B u, y = C x + D u, stepped exactly under zero-order hold."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from controllers.floatops import affine
from cosim.errors import PlantError


def zoh_discretize(A: np.ndarray, B: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact ZOH discretisation: Phi = e^{A h}, Gamma = int_0^h e^{A s} ds B (Van Loan's block exponential).

    With ``scipy.linalg.expm`` (imported here: a node process is handed the map, docs/PROTOCOL.md CONFIG).
    """
    from scipy.linalg import expm

    n, p = B.shape
    M = np.zeros((n + p, n + p))
    M[:n, :n] = A
    M[:n, n:] = B
    E = expm(M * h)
    return E[:n, :n].copy(), E[:n, n:].copy()


class StateSpacePlant:
    """The reference backend: exact for inputs held over the step, so any step size is exact.

    The state is kept as a tuple of Python floats and stepped with precomputed rows of ``[Phi, Gamma]``
    (:mod:`controllers.floatops`: numpy calls on 2 x 2 arrays cost more than the arithmetic).
    ``output_values`` / ``state_values`` give tuples (the in-process runner's fast path); ``get_outputs`` /
    ``get_state`` the same numbers as arrays (the Plant API).
    """

    def __init__(self, name: str, A, B, C, D=None, x0=None, zoh: Mapping[int, np.ndarray] | None = None) -> None:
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
        # y = x needs no arithmetic: the common state-feedback case stays cheap in the hot loop
        self._y_is_x = not self._has_d and self.C.shape == (n, n) and np.array_equal(self.C, np.eye(n))
        # y = [C, D] [x; u] and x_{k+1} = [Phi, Gamma] [x_k; u_k], compiled to float arithmetic
        self._yf: Callable[..., Any] = affine(np.hstack([self.C, self.D]), (("x", n), ("u", p))) if self._has_d else \
            affine(self.C, (("x", n),))
        self._cache: dict[int, Callable[..., Any]] = {}
        # step maps [Phi, Gamma] handed in per h_ns (a scheduler's scipy maps, from CONFIG): used as given
        self._maps: dict[int, np.ndarray] = {int(k): np.asarray(M, dtype=float) for k, M in (zoh or {}).items()}
        self._h_ns = -1
        self._stepf: Any = None  # the affine map of the current step size (set by the first step)
        self.reset()

    def reset(self) -> None:
        self._x = tuple(self.x0.tolist())
        self._u = (0.0,) * self.n_inputs

    @property
    def x(self) -> np.ndarray:
        return np.array(self._x)

    @property
    def u(self) -> np.ndarray:
        return np.array(self._u)

    def set_inputs(self, u) -> None:
        if type(u) is not tuple:  # the laws hand tuples; anything else goes through numpy once
            u = tuple(np.asarray(u, dtype=float).ravel().tolist())
        if len(u) != self.n_inputs:
            raise PlantError(f"agent {self.name!r}: set_inputs got {len(u)} values for {self.n_inputs} input(s)",
                             agent=self.name)
        self._u = u

    def output_values(self) -> tuple[float, ...]:
        """``y = C x + D u`` as a tuple (``x`` itself when ``y = x``: tuples are never mutated)."""
        if self._y_is_x:
            return self._x
        if self._has_d:
            return self._yf(self._x, self._u)
        return self._yf(self._x)

    def state_values(self) -> tuple[float, ...]:
        return self._x

    def get_outputs(self) -> np.ndarray:
        return np.array(self.output_values())

    def get_state(self) -> np.ndarray:
        return np.array(self._x)

    def step(self, t_ns: int, h_ns: int) -> None:
        if h_ns != self._h_ns:
            f = self._cache.get(h_ns)
            if f is None:
                f = self._cache[h_ns] = affine(self.step_map(h_ns), (("x", self.n_states), ("u", self.n_inputs)))
            self._stepf = f
            self._h_ns = h_ns
        self._x = self._stepf(self._x, self._u)

    def step_map(self, h_ns: int) -> np.ndarray:
        """``[Phi, Gamma]`` (n x (n + p)) of a step of ``h_ns``: ``x_{k+1} = Phi x_k + Gamma u_k`` (handed in,
        or :func:`zoh_discretize`)."""
        M = self._maps.get(h_ns)
        if M is None:
            M = self._maps[h_ns] = np.hstack(zoh_discretize(self.A, self.B, h_ns * 1e-9))
        return M

    def close(self) -> None:
        pass

