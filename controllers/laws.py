"""The containment laws of the paper as per-agent objects (the AgentLaw API of docs/ARCHITECTURE.md).

One object per agent; it holds only that agent's state and uses only what the paper lets that agent
know: its own measurement ``y_i``, the exchanged values of its in-neighbours (in ``neighbors``
order), and its own gains. Followers form the relative quantity

    e_i = sum_j a_ij (s_i - s_j),   w_i = K e_i  (in R^p)

with ``s = x`` (state feedback, ``y = x``) or ``s = v`` (observer estimates).

Laws (``u_i`` of follower i):

* :class:`DiscontinuousLaw` -- eq. (sscdis), Theorem 1: ``u = c1 w + c2 g_hat(w)``.
* :class:`StaticLaw` -- eq. (ssc), Theorem 2: ``u = c1 w + c2 g(w)``.
* :class:`AdaptiveLaw` -- eq. (acons), Theorem 3: ``u = d w + d r(w)``,
  ``d' = tau (-phi d + e^T Gamma e + ||K e||)``.
* :class:`ObserverLaw` -- eq. (sdc) + (observer), Theorem 4 (``F = K``).
* :class:`ObserverAdaptiveLaw` -- (acons) on observer estimates (PAPER_NOTES note 7; derived below).
* Leaders: :class:`LeaderLaw` ``u_j = K_j x_j + w_j(t)``; :class:`ObserverLeaderLaw`
  ``u_j = K_j v_j + w_j(t)`` with the leader's own observer (eq. (observer)).

Exact zero-order-hold advance. The lockstep holds ``u_i`` and ``y_i`` constant over the macro step
``h`` (ARCHITECTURE: step 5). Internal states are then advanced *exactly* for those held inputs:

* observer ``v' = (A + L C) v + B u - L y``: with ``E = expm([[A + LC, B, -L], [0, 0, 0]] h)``,
  ``v_{k+1} = Phi v_k + Gamma_u u_k + Gamma_y y_k`` where ``[Phi, Gamma_u, Gamma_y]`` is the top block
  row of E (cached per h);
* adaptive gain ``d' = tau (-phi d + s)`` with ``s_k = e_k^T Gamma e_k + ||K e_k||`` held (computed by the
  step's :meth:`command`): ``d_{k+1} = exp(-tau phi h) d_k + (1 - exp(-tau phi h)) / phi * s_k``.

Note: the observer sees ``y`` held over the step (that is what the co-simulation delivers), so in the
sampled loop the estimation error ``v - x`` follows ``e' = (A + L C) e`` only up to O(h) (it picks up
``(Gamma_u - B_d) u`` per step); in continuous time it is exact (tested: the discrepancy is first order in h).

Call order per step (ARCHITECTURE): ``exchanged`` -> ``command`` -> ``advance``; ``advance`` uses the
``s_k`` of the preceding ``command``.

Performance: the hot path (``exchanged``, ``command``, ``advance``) does no validation and no dict
lookups; ``w`` is ``Kd . own - KA . vec(V)`` with precomputed ``Kd = deg_i K`` and
``KA = [a_i1 K, ..., a_im K]`` (two dot products), the ``p = 1`` case works on floats, and norms are
``math.sqrt`` of a dot. ``exchanged`` returns the agent's array itself (state feedback: ``y``;
observer: ``v``, replaced -- never mutated -- by ``advance``), so callers must not write into it.
"""
from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np
import scipy.linalg as sla

from .design import FIXED_GAIN_KINDS, LAW_KINDS, OBSERVER_KINDS, Design
from .errors import DesignError
from .graph import ContainmentGraph
from .signals import LeaderSignal

__all__ = [
    "AgentLaw",
    "LeaderLaw",
    "ObserverLeaderLaw",
    "DiscontinuousLaw",
    "StaticLaw",
    "AdaptiveLaw",
    "ObserverLaw",
    "ObserverAdaptiveLaw",
    "make_laws",
    "g",
    "g_hat",
    "r",
    "observer_zoh",
    "adaptive_zoh",
]


# ---------------------------------------------------------------------------- boundary-layer functions
def g_hat(w: np.ndarray) -> np.ndarray:
    """eq. (satu2): ``w / ||w||`` for ``w != 0``, else 0 (on R^p, PAPER_NOTES correction 2)."""
    w = np.asarray(w, float)
    nw = math.sqrt(float(w @ w))
    return w / nw if nw > 0.0 else np.zeros_like(w)


def g(w: np.ndarray, kappa: float) -> np.ndarray:
    """eq. (satu): ``w / ||w||`` if ``||w|| > kappa`` else ``w / kappa`` (continuous at the layer edge)."""
    w = np.asarray(w, float)
    nw = math.sqrt(float(w @ w))
    return w / (nw if nw > kappa else kappa)


def r(w: np.ndarray, d: float, kappa: float) -> np.ndarray:
    """eq. (satua) with follower gain d: ``w / ||w||`` if ``d ||w|| > kappa`` else ``d w / kappa``.

    PAPER_NOTES correction 3: the law's term is ``d r(w)``, i.e. ``d^2 w / kappa`` inside the layer,
    continuous at ``d ||w|| = kappa`` (both sides give ``d w / ||w||``).
    """
    w = np.asarray(w, float)
    nw = math.sqrt(float(w @ w))
    return w / nw if d * nw > kappa else w * (d / kappa)


# ---------------------------------------------------------------------------- exact ZOH maps
def observer_zoh(A: np.ndarray, B: np.ndarray, C: np.ndarray, L: np.ndarray, h: float) -> np.ndarray:
    """``[Phi, Gamma_u, Gamma_y]`` (n x (n+p+q)) of ``v' = (A + LC) v + B u - L y`` with u, y held over h."""
    n, p, q = A.shape[0], B.shape[1], C.shape[0]
    Z = np.zeros((n + p + q, n + p + q))
    Z[:n, :n] = A + L @ C
    Z[:n, n : n + p] = B
    Z[:n, n + p :] = -L
    return np.ascontiguousarray(sla.expm(Z * h)[:n, :])


def adaptive_zoh(phi: float, tau: float, h: float) -> tuple[float, float]:
    """``(a, b)`` with ``d_{k+1} = a d_k + b s_k`` exact for ``d' = tau (-phi d + s)``, s held over h."""
    a = math.exp(-tau * phi * h)
    b = -math.expm1(-tau * phi * h) / phi  # (1 - a) / phi without cancellation for small h
    return a, b


# ---------------------------------------------------------------------------- base class
class AgentLaw:
    """AgentLaw API (docs/ARCHITECTURE.md): one object per agent, holding only that agent's state."""

    __slots__ = ("agent", "role", "neighbors", "weights", "exchange_dim", "n", "p")

    agent: str
    role: str
    neighbors: tuple[str, ...]
    weights: np.ndarray
    exchange_dim: int

    def exchanged(self, y: np.ndarray) -> np.ndarray:
        """Value sent to out-neighbours at ``t_k`` (state feedback: the measurement itself)."""
        return y

    def command(self, t: float, y: np.ndarray, neighbor_values: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def advance(self, h: float, y: np.ndarray, u: np.ndarray) -> None:
        """Advance internal states over ``[t_k, t_k + h]`` with ``y``, ``u`` held (ZOH). Default: none."""

    def internals(self) -> dict[str, np.ndarray | float]:
        return {}

    def get_state(self) -> np.ndarray:
        return np.zeros(0)

    def set_state(self, s: np.ndarray) -> None:
        s = np.asarray(s, float).ravel()
        if s.size != 0:
            raise DesignError(f"{type(self).__name__} {self.agent}: state has size 0, got {s.size}")

    def reset(self) -> None:
        """Back to the initial internal state."""

    def __repr__(self) -> str:
        return f"{type(self).__name__}(agent={self.agent!r}, neighbors={self.neighbors})"


class _ObserverMixin:
    """Observer ``v' = A v + B u + L (C v - y)`` (eq. (sdc) / (observer)), advanced exactly (ZOH)."""

    __slots__ = ()

    def _init_observer(self, A: np.ndarray, B: np.ndarray, C: np.ndarray, L: np.ndarray, v0: np.ndarray | None) -> None:
        n = A.shape[0]
        self._A, self._B, self._C, self._L = A, B, C, L
        self._v0 = np.zeros(n) if v0 is None else np.array(v0, float).reshape(n)
        self._v = self._v0.copy()
        self._h = -1.0
        self._Mzoh = np.zeros((n, n + B.shape[1] + C.shape[0]))
        self._zoh_cache: dict[float, np.ndarray] = {}

    def _set_h(self, h: float) -> None:
        M = self._zoh_cache.get(h)
        if M is None:
            M = observer_zoh(self._A, self._B, self._C, self._L, h)
            self._zoh_cache[h] = M
        self._Mzoh = M
        self._h = h

    def _advance_v(self, h: float, y: np.ndarray, u: np.ndarray) -> None:
        if h != self._h:
            self._set_h(h)
        # a new array each step: values handed out by exchanged() stay valid
        self._v = self._Mzoh.dot(np.concatenate((self._v, u, y)))


# ---------------------------------------------------------------------------- leaders
class LeaderLaw(AgentLaw):
    """Leader ``u_j = K_j x_j + w_j(t)`` (Section 6; Assumption 2), state feedback with ``y = x``."""

    __slots__ = ("K", "signal", "_k1", "_sig1", "_p1")

    def __init__(self, agent: str, K_j: np.ndarray, signal: LeaderSignal, n: int) -> None:
        self.agent = str(agent)
        self.role = "leader"
        self.neighbors = ()
        self.weights = np.zeros(0)
        self.exchange_dim = n
        self.n = n
        self.K = np.asarray(K_j, float).reshape(-1, n)
        self.p = self.K.shape[0]
        if signal.p != self.p:
            raise DesignError(f"leader {agent}: signal has p = {signal.p}, K_j has {self.p} rows")
        self.signal = signal
        self._p1 = self.p == 1
        self._k1 = np.ascontiguousarray(self.K[0])
        self._sig1 = signal.scalar

    def _u(self, t: float, s: np.ndarray) -> np.ndarray:
        if self._p1:
            return np.array((float(self._k1.dot(s)) + self._sig1(t),))
        return self.K.dot(s) + self.signal(t)

    def command(self, t: float, y: np.ndarray, neighbor_values: np.ndarray) -> np.ndarray:
        return self._u(t, y)


class ObserverLeaderLaw(_ObserverMixin, LeaderLaw):
    """Leader with its own observer (eq. (observer)): ``u_j = K_j v_j + w_j(t)``, exchanged value ``v_j``."""

    __slots__ = ("_A", "_B", "_C", "_L", "_v0", "_v", "_h", "_Mzoh", "_zoh_cache")

    def __init__(self, agent: str, K_j: np.ndarray, signal: LeaderSignal, A: np.ndarray, B: np.ndarray,
                 C: np.ndarray, L: np.ndarray, v0: np.ndarray | None = None) -> None:
        LeaderLaw.__init__(self, agent, K_j, signal, A.shape[0])
        self._init_observer(A, B, C, L, v0)

    def exchanged(self, y: np.ndarray) -> np.ndarray:
        return self._v

    def command(self, t: float, y: np.ndarray, neighbor_values: np.ndarray) -> np.ndarray:
        return self._u(t, self._v)

    def advance(self, h: float, y: np.ndarray, u: np.ndarray) -> None:
        self._advance_v(h, y, u)

    def internals(self) -> dict[str, np.ndarray | float]:
        return {"v": self._v.copy()}

    def get_state(self) -> np.ndarray:
        return self._v.copy()

    def set_state(self, s: np.ndarray) -> None:
        s = np.asarray(s, float).ravel()
        if s.size != self.n:
            raise DesignError(f"{type(self).__name__} {self.agent}: state is v (size {self.n}), got size {s.size}")
        self._v = s.copy()

    def reset(self) -> None:
        self._v = self._v0.copy()


# ---------------------------------------------------------------------------- followers
class _FollowerLaw(AgentLaw):
    """Common part: ``w_i = K sum_j a_ij (s_i - s_j) = Kd . s_i - KA . vec(V)``."""

    __slots__ = ("K", "_Kd", "_KA", "_kd1", "_ka1", "_p1", "_deg", "_wv")

    def __init__(self, agent: str, neighbors: tuple[str, ...], weights: np.ndarray, K: np.ndarray) -> None:
        self.agent = str(agent)
        self.role = "follower"
        self.neighbors = tuple(neighbors)
        self.weights = np.asarray(weights, float).copy()
        if len(self.neighbors) == 0 or self.weights.shape != (len(self.neighbors),):
            raise DesignError(f"follower {agent}: needs >= 1 in-neighbour with one weight each (Assumption 1)")
        self.K = np.asarray(K, float)
        self.p, self.n = self.K.shape
        self.exchange_dim = self.n
        self._deg = float(self.weights.sum())
        self._Kd = self._deg * self.K                                   # p x n
        self._KA = np.ascontiguousarray(np.kron(self.weights[None, :], self.K))  # p x (m n), matches vec(V)
        self._p1 = self.p == 1
        self._kd1 = np.ascontiguousarray(self._Kd[0])
        self._ka1 = np.ascontiguousarray(self._KA[0].reshape(len(self.neighbors), self.n))
        self._wv = None

    def relative_state(self, own: np.ndarray, neighbor_values: np.ndarray) -> np.ndarray:
        """``e_i = sum_j a_ij (own - V_j)`` (not on the hot path)."""
        return self._deg * np.asarray(own, float) - self.weights @ np.asarray(neighbor_values, float)


class DiscontinuousLaw(_FollowerLaw):
    """eq. (sscdis), Theorem 1: ``u_i = c1 w + c2 g_hat(w)``, ``w = K sum_j a_ij (x_i - x_j)``.

    Discontinuous at ``w = 0`` (Filippov solutions, Remark 2): a sampled loop chatters at any h.
    """

    __slots__ = ("c1", "c2")

    def __init__(self, agent: str, neighbors: tuple[str, ...], weights: np.ndarray, K: np.ndarray, c1: float, c2: float) -> None:
        super().__init__(agent, neighbors, weights, K)
        self.c1, self.c2 = float(c1), float(c2)

    def command(self, t: float, y: np.ndarray, neighbor_values: np.ndarray) -> np.ndarray:
        if self._p1:
            w = float(self._kd1.dot(y)) - float(np.vdot(self._ka1, neighbor_values))
            nw = abs(w)
            return np.array((self.c1 * w + (self.c2 * w / nw if nw > 0.0 else 0.0),))
        w = self._Kd.dot(y) - self._KA.dot(neighbor_values.reshape(-1))
        nw = math.sqrt(w.dot(w))
        return w * (self.c1 + self.c2 / nw) if nw > 0.0 else w * self.c1


class StaticLaw(_FollowerLaw):
    """eq. (ssc), Theorem 2: ``u_i = c1 w + c2 g(w)`` with the boundary layer ``g`` of eq. (satu).

    Equivalently ``u_i = (c1 + c2 / max(||w||, kappa)) w`` -- one scalar times w.
    """

    __slots__ = ("c1", "c2", "kappa")

    def __init__(self, agent: str, neighbors: tuple[str, ...], weights: np.ndarray, K: np.ndarray,
                 c1: float, c2: float, kappa: float) -> None:
        super().__init__(agent, neighbors, weights, K)
        self.c1, self.c2, self.kappa = float(c1), float(c2), float(kappa)

    def _u(self, own: np.ndarray, V: np.ndarray) -> np.ndarray:
        kappa = self.kappa
        if self._p1:
            w = float(self._kd1.dot(own)) - float(np.vdot(self._ka1, V))
            nw = abs(w)
            return np.array(((self.c1 + self.c2 / (nw if nw > kappa else kappa)) * w,))
        w = self._Kd.dot(own) - self._KA.dot(V.reshape(-1))
        nw = math.sqrt(w.dot(w))
        return w * (self.c1 + self.c2 / (nw if nw > kappa else kappa))

    def command(self, t: float, y: np.ndarray, neighbor_values: np.ndarray) -> np.ndarray:
        return self._u(y, neighbor_values)


class AdaptiveLaw(_FollowerLaw):
    """eq. (acons), Theorem 3: ``u_i = d_i w + d_i r(w)``,
    ``d_i' = tau_i (-phi_i d_i + e^T Gamma e + ||K e||)`` (sigma-modification, Remark 4).

    ``r`` is eq. (satua) implemented literally (PAPER_NOTES correction 3):
    ``d r(w) = d w / ||w||`` if ``d ||w|| > kappa`` and ``d^2 w / kappa`` inside the layer.
    ``d`` is advanced exactly over h with ``s_k = e_k^T Gamma e_k + ||w_k||`` held (module docstring).
    With the designed ``Gamma = K^T K`` (Theorem 3), ``e^T Gamma e = ||w||^2`` is used (one dot fewer).
    """

    __slots__ = ("kappa", "phi", "tau", "Gamma", "d", "d0", "_s", "_gamma_is_KK", "_hd", "_ad", "_bd")

    def __init__(self, agent: str, neighbors: tuple[str, ...], weights: np.ndarray, K: np.ndarray,
                 Gamma: np.ndarray, kappa: float, phi: float, tau: float, d0: float) -> None:
        super().__init__(agent, neighbors, weights, K)
        self.kappa, self.phi, self.tau = float(kappa), float(phi), float(tau)
        if not (self.kappa > 0 and self.phi > 0 and self.tau > 0):
            raise DesignError(f"follower {agent}: kappa, phi, tau must be > 0 (got {kappa}, {phi}, {tau})")
        self.Gamma = np.asarray(Gamma, float)
        KK = self.K.T @ self.K
        self._gamma_is_KK = bool(np.allclose(self.Gamma, KK, rtol=1e-12, atol=1e-14 * max(1.0, np.abs(KK).max())))
        self.d0 = float(d0)
        self.d = self.d0
        self._s = 0.0
        self._hd = -1.0
        self._ad = 1.0
        self._bd = 0.0

    def _u(self, own: np.ndarray, V: np.ndarray) -> np.ndarray:
        d = self.d
        kappa = self.kappa
        if self._p1 and self._gamma_is_KK:
            w = float(self._kd1.dot(own)) - float(np.vdot(self._ka1, V))
            nw = abs(w)
            self._s = nw * nw + nw
            dn = d * nw
            return np.array((d * w + (d * w / nw if dn > kappa else d * d * w / kappa),))
        if self._gamma_is_KK:
            w = self._Kd.dot(own) - self._KA.dot(V.reshape(-1))
            nw2 = float(w.dot(w))
            nw = math.sqrt(nw2)
            self._s = nw2 + nw
        else:  # hand-given Gamma != K^T K: the quadratic form needs e itself
            e = self._deg * own - self.weights.dot(V)
            w = self.K.dot(e)
            nw = math.sqrt(float(w.dot(w)))
            self._s = float(e.dot(self.Gamma.dot(e))) + nw
        dn = d * nw
        return w * (d + (d / nw if dn > kappa else d * d / kappa))

    def command(self, t: float, y: np.ndarray, neighbor_values: np.ndarray) -> np.ndarray:
        return self._u(y, neighbor_values)

    def _advance_d(self, h: float) -> None:
        if h != self._hd:
            self._ad, self._bd = adaptive_zoh(self.phi, self.tau, h)
            self._hd = h
        self.d = self._ad * self.d + self._bd * self._s

    def advance(self, h: float, y: np.ndarray, u: np.ndarray) -> None:
        self._advance_d(h)

    def internals(self) -> dict[str, np.ndarray | float]:
        return {"d": self.d}

    def get_state(self) -> np.ndarray:
        return np.array([self.d])

    def set_state(self, s: np.ndarray) -> None:
        s = np.asarray(s, float).ravel()
        if s.size != 1:
            raise DesignError(f"AdaptiveLaw {self.agent}: state is [d] (size 1), got size {s.size}")
        self.d = float(s[0])

    def reset(self) -> None:
        self.d = self.d0
        self._s = 0.0


class ObserverLaw(_ObserverMixin, StaticLaw):
    """eq. (sdc) with the leaders' observers eq. (observer), Theorem 4 (``F = K``, PAPER_NOTES 6).

    ``v_i' = A v_i + B u_i + L (C v_i - y_i)``; ``u_i = c1 F e_i + c2 g(F e_i)`` with
    ``e_i = sum_j a_ij (v_i - v_j)``; the exchanged value is ``v_i`` (it does not depend on ``y_i(t_k)``).
    """

    __slots__ = ("_A", "_B", "_C", "_L", "_v0", "_v", "_h", "_Mzoh", "_zoh_cache")

    def __init__(self, agent: str, neighbors: tuple[str, ...], weights: np.ndarray, K: np.ndarray, c1: float,
                 c2: float, kappa: float, A: np.ndarray, B: np.ndarray, C: np.ndarray, L: np.ndarray,
                 v0: np.ndarray | None = None) -> None:
        StaticLaw.__init__(self, agent, neighbors, weights, K, c1, c2, kappa)
        self._init_observer(A, B, C, L, v0)

    def exchanged(self, y: np.ndarray) -> np.ndarray:
        return self._v

    def command(self, t: float, y: np.ndarray, neighbor_values: np.ndarray) -> np.ndarray:
        return self._u(self._v, neighbor_values)

    def advance(self, h: float, y: np.ndarray, u: np.ndarray) -> None:
        self._advance_v(h, y, u)

    internals = ObserverLeaderLaw.internals
    get_state = ObserverLeaderLaw.get_state
    set_state = ObserverLeaderLaw.set_state
    reset = ObserverLeaderLaw.reset


class ObserverAdaptiveLaw(_ObserverMixin, AdaptiveLaw):
    """Adaptive observer-based law (PAPER_NOTES note 7; omitted in the paper, derived here).

    Law: eq. (acons) with the states replaced by the estimates of eq. (sdc)/(observer)::

        v_i' = A v_i + B u_i + L (C v_i - y_i),          e_i = sum_j a_ij (v_i - v_j),
        u_i  = d_i K e_i + d_i r(K e_i),                 d_i' = tau_i (-phi_i d_i + e_i^T Gamma e_i + ||K e_i||).

    Derivation. With ``eps_i = v_i - x_i``: ``eps_i' = A v_i + B u_i + L C eps_i - A x_i - B u_i = (A + L C) eps_i``
    for every agent (followers and leaders, whatever the inputs), so ``eps(t) = e^{(A+LC)t} eps(0) -> 0``
    exponentially when A + L C is Hurwitz. The estimates obey ``v_i' = A v_i + B u_i + L C eps_i``: the
    network of estimates is exactly the Theorem 3 network (acons) in the variables v, driven by the
    additional input ``delta_i = L C eps_i`` that decays exponentially. Hence, with the estimate
    containment error ``xi_v = v_f + (L1^{-1} L2 (x) I) v_l`` and ``V2`` of Theorem 3,
    ``V2' <= -rho' V2 + c + k sqrt(V2) ||delta(t)||`` (``rho' = min(alpha, min phi_i tau_i)``), which gives:

    * what is proven here: xi_v and d_i are uniformly ultimately bounded, and
      ``limsup ||xi_v|| <= `` the rigorous D2 bound of :func:`controllers.design.theorem3_bound`
      (with gamma_j for the leaders' inputs ``u_j = K_j v_j + w_j``); since ``x = v - eps`` and
      ``eps -> 0``, the true containment error ``xi`` has the same limsup bound;
    * what is not proven: the paper's transient rate for this law, and anything when A + L C is
      not Hurwitz. The gains d_i grow during the observer transient (the estimates start at v(0)).

    ``internals()`` gives both ``{"v": ..., "d": ...}``; the state vector is ``[v, d]``.
    """

    __slots__ = ("_A", "_B", "_C", "_L", "_v0", "_v", "_h", "_Mzoh", "_zoh_cache")

    def __init__(self, agent: str, neighbors: tuple[str, ...], weights: np.ndarray, K: np.ndarray,
                 Gamma: np.ndarray, kappa: float, phi: float, tau: float, d0: float, A: np.ndarray,
                 B: np.ndarray, C: np.ndarray, L: np.ndarray, v0: np.ndarray | None = None) -> None:
        AdaptiveLaw.__init__(self, agent, neighbors, weights, K, Gamma, kappa, phi, tau, d0)
        self._init_observer(A, B, C, L, v0)

    def exchanged(self, y: np.ndarray) -> np.ndarray:
        return self._v

    def command(self, t: float, y: np.ndarray, neighbor_values: np.ndarray) -> np.ndarray:
        return self._u(self._v, neighbor_values)

    def advance(self, h: float, y: np.ndarray, u: np.ndarray) -> None:
        self._advance_d(h)
        self._advance_v(h, y, u)

    def internals(self) -> dict[str, np.ndarray | float]:
        return {"v": self._v.copy(), "d": self.d}

    def get_state(self) -> np.ndarray:
        return np.concatenate((self._v, [self.d]))

    def set_state(self, s: np.ndarray) -> None:
        s = np.asarray(s, float).ravel()
        if s.size != self.n + 1:
            raise DesignError(f"ObserverAdaptiveLaw {self.agent}: state is [v, d] (size {self.n + 1}), got {s.size}")
        self._v = s[: self.n].copy()
        self.d = float(s[self.n])

    def reset(self) -> None:
        self._v = self._v0.copy()
        AdaptiveLaw.reset(self)


# ---------------------------------------------------------------------------- factory
def _per(value: float | Mapping[str, float] | None, name: str, agent: str, default: float | None) -> float:
    if value is None:
        if default is None:
            raise DesignError(f"{name} for follower {agent} is not given")
        return float(default)
    if isinstance(value, Mapping):
        if agent not in value:
            raise DesignError(f"{name} per follower has no entry for follower {agent}; give every follower")
        return float(value[agent])
    return float(value)


def make_laws(
    kind: str,
    design: Design,
    graph: ContainmentGraph,
    *,
    kappa: float | None = None,
    phi: float | Mapping[str, float] | None = None,
    tau: float | Mapping[str, float] | None = None,
    d0: float | Mapping[str, float] = 1.0,
    v0: Mapping[str, np.ndarray] | None = None,
    leaders: Mapping[str, tuple] | None = None,
) -> dict[str, AgentLaw]:
    """One :class:`AgentLaw` per agent of ``graph`` (followers then leaders) for law ``kind``.

    ``kappa``/``phi``/``tau`` default to the design's values; ``phi``, ``tau``, ``d0`` may be a scalar or a
    dict per follower. ``v0`` gives observer initial states (default 0). ``leaders`` maps each leader to
    ``(K_j, signal, ...)`` (extra entries such as x0 are ignored).
    """
    if kind not in LAW_KINDS:
        raise DesignError(f"law kind {kind!r} is unknown; use one of {LAW_KINDS}")
    if list(graph.followers) != list(design.followers) or list(graph.leaders) != list(design.leaders):
        raise DesignError(
            f"design was made for followers {design.followers} / leaders {design.leaders}, the graph has "
            f"{list(graph.followers)} / {list(graph.leaders)}; redesign for this graph"
        )
    A, B, C, L, K = design.A, design.B, design.C, design.L, design.K
    n, p = A.shape[0], B.shape[1]
    observer = kind in OBSERVER_KINDS
    if observer and (C is None or L is None):
        raise DesignError(f"law {kind!r} needs C and L in the design (design kind {design.law_kind!r}); redesign with it")
    if kind in FIXED_GAIN_KINDS and (design.c1 is None or design.c2 is None):
        raise DesignError(f"law {kind!r} needs c1, c2 in the design (design kind {design.law_kind!r}); redesign with it")
    kappa = design.kappa if kappa is None else float(kappa)
    v0 = dict(v0 or {})
    leaders = dict(leaders or {})
    missing = [j for j in graph.leaders if j not in leaders]
    if missing:
        raise DesignError(f"leaders {missing} have no (K_j, signal); pass `leaders`")
    laws: dict[str, AgentLaw] = {}
    for i in graph.followers:
        nb = graph.in_neighbors(i)
        names = tuple(j for j, _ in nb)
        w = np.array([a for _, a in nb])
        vi = v0.get(i)
        if kind == "discontinuous":
            laws[i] = DiscontinuousLaw(i, names, w, K, design.c1, design.c2)
        elif kind == "static":
            laws[i] = StaticLaw(i, names, w, K, design.c1, design.c2, kappa)
        elif kind == "observer":
            laws[i] = ObserverLaw(i, names, w, K, design.c1, design.c2, kappa, A, B, C, L, vi)
        else:
            ph = _per(phi, "phi", i, design.phi.get(i))
            ta = _per(tau, "tau", i, design.tau.get(i))
            di = _per(d0, "d0", i, None)
            if kind == "adaptive":
                laws[i] = AdaptiveLaw(i, names, w, K, design.Gamma, kappa, ph, ta, di)
            else:
                laws[i] = ObserverAdaptiveLaw(i, names, w, K, design.Gamma, kappa, ph, ta, di, A, B, C, L, vi)
    for j in graph.leaders:
        spec = tuple(leaders[j])
        Kj = np.asarray(spec[0], float).reshape(p, n)
        sig = spec[1] if isinstance(spec[1], LeaderSignal) else LeaderSignal.from_spec(spec[1], p=p)
        if observer:
            laws[j] = ObserverLeaderLaw(j, Kj, sig, A, B, C, L, v0.get(j))
        else:
            laws[j] = LeaderLaw(j, Kj, sig, n)
    return laws
