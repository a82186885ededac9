"""Leaders' exogenous inputs ``w_j(t)`` and the bound ``gamma_j`` of Assumption 2.

A leader applies ``u_j = K_j x_j + w_j(t)`` (paper, Section 6: ``u7 = -[0 2] x7 + 4 sin(2t)``,
``u8 = -[1 3] x8 + 2 cos(t)``). ``w_j`` is a finite sum of sinusoids and constants, each term
written internally as ``a_k sin(omega_k t + phi_k)`` (cos: phase + pi/2; const: omega 0, phase
pi/2), so evaluation is one loop over precomputed tuples.
"""
from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.integrate import solve_ivp

from .errors import DesignError

__all__ = ["SignalTerm", "LeaderSignal", "leader_input_bound"]

_KINDS = ("sin", "cos", "const")


@dataclass(frozen=True)
class SignalTerm:
    """One term of ``w_j(t)``: ``amplitude * sin|cos(omega t + phase)`` or a constant ``amplitude``."""

    kind: str
    amplitude: float | Sequence[float] | np.ndarray
    omega: float = 0.0
    phase: float = 0.0

    def __post_init__(self) -> None:
        if self.kind not in _KINDS:
            raise DesignError(f"signal term kind {self.kind!r} is unknown; use one of {_KINDS}")
        if not (math.isfinite(self.omega) and math.isfinite(self.phase)):
            raise DesignError(f"signal term {self!r}: omega and phase must be finite")

    def amplitude_vector(self, p: int) -> np.ndarray:
        a = np.atleast_1d(np.asarray(self.amplitude, dtype=float)).ravel()
        if a.size == 1:
            a = np.full(p, a[0])  # a scalar amplitude acts on every input channel
        if a.size != p:
            raise DesignError(f"signal term amplitude {a.tolist()} has length {a.size}; the input has p = {p}")
        return a

    def to_dict(self) -> dict[str, Any]:
        a = self.amplitude
        a = np.asarray(a, dtype=float).tolist() if not isinstance(a, (int, float)) else float(a)
        return {"kind": self.kind, "amplitude": a, "omega": float(self.omega), "phase": float(self.phase)}


@dataclass
class LeaderSignal:
    """``w_j(t) = sum_k a_k sin(omega_k t + phi_k)`` in R^p (leader input of Section 6).

    Examples
    --------
    >>> w = LeaderSignal([SignalTerm("sin", 4.0, 2.0)], p=1)
    >>> float(w(math.pi / 4)[0])
    4.0
    """

    terms: Sequence[SignalTerm]
    p: int = 1
    _amps: np.ndarray = field(init=False, repr=False)
    _om: tuple[float, ...] = field(init=False, repr=False)
    _ph: tuple[float, ...] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self.terms = tuple(t if isinstance(t, SignalTerm) else SignalTerm(**t) for t in self.terms)
        amps, om, ph = [], [], []
        for t in self.terms:
            amps.append(t.amplitude_vector(self.p))
            if t.kind == "sin":
                om.append(float(t.omega)); ph.append(float(t.phase))
            elif t.kind == "cos":
                om.append(float(t.omega)); ph.append(float(t.phase) + 0.5 * math.pi)
            else:  # const: a * sin(pi/2)
                om.append(0.0); ph.append(0.5 * math.pi)
        self._amps = np.array(amps, dtype=float).reshape(len(amps), self.p)
        self._om = tuple(om)
        self._ph = tuple(ph)
        # hot-path data: one (omega, phase, amplitude-row) tuple per term; p == 1 uses floats
        self._scalar_terms = tuple((o, f, float(a[0])) for o, f, a in zip(om, ph, self._amps))
        self._rows = tuple((o, f, tuple(a.tolist())) for o, f, a in zip(om, ph, self._amps))

    @classmethod
    def from_spec(cls, spec: Iterable[Mapping[str, Any] | SignalTerm], p: int = 1) -> "LeaderSignal":
        """From ``[{kind, amplitude, omega, phase}, ...]`` (the scenario's ``input`` list)."""
        return cls([s if isinstance(s, SignalTerm) else SignalTerm(**dict(s)) for s in spec], p=p)

    def to_spec(self) -> list[dict[str, Any]]:
        return [t.to_dict() for t in self.terms]

    def scalar(self, t: float) -> float:
        """``w(t)`` for ``p == 1`` as a float (hot path of the leader laws)."""
        s = 0.0
        for om, ph, a in self._scalar_terms:
            s += a * math.sin(om * t + ph)
        return s

    def values(self, t: float) -> tuple[float, ...]:
        """``w(t)`` as a tuple of p floats (the laws' float arithmetic)."""
        if self.p == 1:
            return (self.scalar(t),)
        out = [0.0] * self.p
        for om, ph, a in self._rows:
            s = math.sin(om * t + ph)
            out = [o + ai * s for o, ai in zip(out, a)]
        return tuple(out)

    def __call__(self, t: float) -> np.ndarray:
        """``w(t)`` as a new array of length p."""
        return np.array(self.values(t))

    def sup_norm_bound(self) -> float:
        """``sum_k ||a_k||`` >= ``sup_t ||w(t)||`` (triangle inequality)."""
        return float(sum(math.sqrt(float(a @ a)) for a in self._amps))

    def max_omega(self) -> float:
        return max(self._om, default=0.0)


def leader_input_bound(
    A: np.ndarray,
    B: np.ndarray,
    K_j: np.ndarray,
    x0: np.ndarray,
    signal: LeaderSignal,
    t_end: float,
    *,
    C: np.ndarray | None = None,
    L: np.ndarray | None = None,
    v0: np.ndarray | None = None,
    safety: float = 1.05,
    points_per_period: int = 400,
) -> float:
    """An upper bound ``gamma_j`` of ``||u_j(t)||`` over ``[0, t_end]`` (Assumption 2).

    Method: the leader's own closed loop ``x' = (A + B K_j) x + B w(t)`` (or, with ``C`` and ``L``,
    the leader and its observer (eq. (observer)) with ``u = K_j v + w``) is integrated with
    ``solve_ivp`` (DOP853, rtol 1e-10) and ``||u_j||`` is sampled on a grid of at least
    ``points_per_period`` points per period of the fastest of the signal and closed-loop modes
    (and at least 20 points per second). For a smooth ``u`` the sampled maximum under-estimates
    the true one by at most about ``(2 pi / points_per_period)^2 / 8`` relative (3e-5 at 400), so
    the result is multiplied by ``safety`` (default 1.05: a 5 % margin that covers the grid
    error many times over, keeping ``c2`` close to the true ``max ||u_j||``).
    """
    A = np.atleast_2d(np.asarray(A, float)); B = np.asarray(B, float).reshape(A.shape[0], -1)
    K_j = np.asarray(K_j, float).reshape(B.shape[1], A.shape[0])
    x0 = np.asarray(x0, float).ravel()
    n, p = B.shape
    if t_end <= 0:
        raise DesignError(f"leader_input_bound: t_end = {t_end} must be > 0")
    observer = C is not None and L is not None
    if observer:
        C = np.atleast_2d(np.asarray(C, float)); L = np.asarray(L, float).reshape(n, C.shape[0])
        v0 = np.zeros(n) if v0 is None else np.asarray(v0, float).ravel()
        # z = [x; v]:  x' = A x + B (K v + w),  v' = (A + L C + B K) v - L C x + B w
        Acl = np.block([[A, B @ K_j], [-L @ C, A + L @ C + B @ K_j]])
        Bw = np.vstack([B, B])
        z0 = np.concatenate([x0, v0])
        Ku = np.hstack([np.zeros((p, n)), K_j])
    else:
        Acl = A + B @ K_j
        Bw = B
        z0 = x0
        Ku = K_j
    fast = max(signal.max_omega(), float(np.max(np.abs(np.linalg.eigvals(Acl)))), 1.0)
    dt = min(2.0 * math.pi / (fast * points_per_period), 0.05)
    ts = np.linspace(0.0, t_end, int(math.ceil(t_end / dt)) + 1)

    def rhs(t: float, z: np.ndarray) -> np.ndarray:
        return Acl @ z + Bw @ signal(t)

    sol = solve_ivp(rhs, (0.0, t_end), z0, method="DOP853", t_eval=ts, rtol=1e-10, atol=1e-12)
    if not sol.success:
        raise DesignError(f"leader_input_bound: integration of the leader failed: {sol.message}")
    W = np.array([signal(t) for t in ts]).reshape(len(ts), p)
    U = sol.y.T @ Ku.T + W
    return float(safety * np.sqrt((U * U).sum(axis=1)).max())
