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
* Leaders: :class:`LeaderLaw` ``u_j = K_j x_j + w_j(t)``; under the observer laws
  :class:`StateObserverLeaderLaw` ``u_j = K_j x_j + w_j(t)`` (``leader_feedback = "state"``, the paper's
  example: its measurement is its full state) or :class:`ObserverLeaderLaw` ``u_j = K_j v_j + w_j(t)``
  (``"estimate"``), both running the leader's own observer (eq. (observer)) and exchanging ``v_j``.

Exact zero-order-hold advance. The lockstep holds ``u_i`` and ``y_i`` constant over the macro step
``h`` (ARCHITECTURE: step 5). Internal states are then advanced *exactly* for those held inputs:

* observer ``v' = (A + L C) v + B u - L y``: with ``E = expm([[A + LC, B, -L], [0, 0, 0]] h)``,
  ``v_{k+1} = Phi v_k + Gamma_u u_k + Gamma_y y_k`` where ``[Phi, Gamma_u, Gamma_y]`` is the top block
  row of E (``scipy.linalg.expm``, computed once per h, or handed in through ``zoh``: the maps a
  scheduler computed, which a node process uses without loading scipy; docs/PROTOCOL.md, CONFIG);
* adaptive gain ``d' = tau (-phi d + s)`` with ``s_k = e_k^T Gamma e_k + ||K e_k||`` held (computed by the
  step's :meth:`command`): ``d_{k+1} = exp(-tau phi h) d_k + (1 - exp(-tau phi h)) / phi * s_k``.

Note: the observer sees ``y`` held over the step (that is what the co-simulation delivers), so in the
sampled loop the estimation error ``v - x`` follows ``e' = (A + L C) e`` only up to O(h) (it picks up
``(Gamma_u - B_d) u`` per step); in continuous time it is exact (tested: the discrepancy is first order in h).

Call order per step (ARCHITECTURE): ``exchanged`` -> ``command`` -> ``advance``; ``advance`` uses the
``s_k`` of the preceding ``command``.

Performance: the per-step arithmetic is done on Python floats (the ``*_values`` methods; vectors are
tuples, matrices tuples of row tuples precomputed at construction and per h), because numpy/BLAS calls on
2 x 2 and 2 x 1 arrays cost a microsecond or more each, far more than the few multiply-adds they do. ``w``
is ``Kd . own - KA . vec(V)`` with ``Kd = deg_i K`` and ``KA = [a_i1 K, ..., a_im K]``, the observer
advance is one dot per row of ``[Phi, Gamma_u, Gamma_y]``, and the ``p = 1`` case works on scalars. The
cost grows as n^2 in Python, which suits the small models of containment examples. The array API
(``exchanged``, ``command``, ``advance``) converts exactly to and from floats and calls the same
methods, so every runner computes the same bits. ``exchanged_values`` returns the agent's value itself
(state feedback: ``y``; observer: the tuple ``v``, replaced -- never mutated -- by ``advance``).
"""
from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from operator import mul
from typing import TYPE_CHECKING, Any

import numpy as np

from .design import Design
from .errors import DesignError, MissingMapError
from .floatops import affine
from .graph import ContainmentGraph
from .registry import LAW_KINDS, LawKind, law_kind
from .signals import LeaderSignal

__all__ = [
    "AgentLaw",
    "FollowerLaw",
    "FollowerSetup",
    "LeaderLaw",
    "ObserverLeaderLaw",
    "StateObserverLeaderLaw",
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
    "agent_observer_zoh",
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
    """``[Phi, Gamma_u, Gamma_y]`` (n x (n+p+q)) of ``v' = (A + LC) v + B u - L y`` with u, y held over h.

    With ``scipy.linalg.expm`` (imported here: a node process is handed the map and never calls this).
    """
    from scipy.linalg import expm

    n, p, q = A.shape[0], B.shape[1], C.shape[0]
    Z = np.zeros((n + p + q, n + p + q))
    Z[:n, :n] = A + L @ C
    Z[:n, n : n + p] = B
    Z[:n, n + p :] = -L
    return np.ascontiguousarray(expm(Z * h)[:n, :])


def agent_observer_zoh(A: np.ndarray, B: np.ndarray, C: np.ndarray, L: np.ndarray, h: float,
                       measures_state: bool = False) -> np.ndarray:
    """The observer map one agent applies to ``[v_k; u_k; y_k]``: :func:`observer_zoh`, and for a leader whose
    measurement is its state (``y = x``, :class:`StateObserverLeaderLaw`) ``[Phi, Gamma_u, Gamma_y C]``."""
    M = observer_zoh(A, B, C, L, h)
    if not measures_state:
        return M
    n, p = A.shape[0], B.shape[1]
    return np.hstack([M[:, : n + p], M[:, n + p :] @ C])


def adaptive_zoh(phi: float, tau: float, h: float) -> tuple[float, float]:
    """``(a, b)`` with ``d_{k+1} = a d_k + b s_k`` exact for ``d' = tau (-phi d + s)``, s held over h."""
    a = math.exp(-tau * phi * h)
    b = -math.expm1(-tau * phi * h) / phi  # (1 - a) / phi without cancellation for small h
    return a, b


# ---------------------------------------------------------------------------- float kernels
def _rows(M: np.ndarray) -> tuple[tuple[float, ...], ...]:
    """Matrix rows as tuples of Python floats."""
    return tuple(tuple(r) for r in np.atleast_2d(np.asarray(M, float)).tolist())


def _floats(x):
    """An array argument as Python floats (nested lists for 2-D); other sequences pass as they are."""
    return x.tolist() if type(x) is np.ndarray else x


# ---------------------------------------------------------------------------- base class
class AgentLaw:
    """AgentLaw API (docs/ARCHITECTURE.md): one object per agent, holding only that agent's state.

    Each step has two spellings computing the same numbers with the same code: the ``*_values``
    methods take and return Python float sequences (tuples; what the in-process runner calls, no numpy
    per step), and ``exchanged`` / ``command`` / ``advance`` take and return numpy arrays (the nodes and
    replay); the array methods only convert (exactly) and call the ``*_values`` methods.
    """

    __slots__ = ("agent", "role", "neighbors", "weights", "exchange_dim", "n", "p")

    agent: str
    role: str
    neighbors: tuple[str, ...]
    weights: np.ndarray
    exchange_dim: int

    # -- the implementation: Python floats
    def exchanged_values(self, y):
        """Value sent to out-neighbours at ``t_k`` (state feedback: the measurement itself)."""
        return y

    def command_values(self, t: float, y, neighbor_values) -> tuple[float, ...]:
        """``u_i(t_k)`` from ``y_i`` and the in-neighbours' exchanged values (a sequence per neighbour)."""
        raise NotImplementedError

    def advance_values(self, h: float, y, u) -> None:
        """Advance internal states over ``[t_k, t_k + h]`` with ``y``, ``u`` held (ZOH). Default: none."""

    # -- the array API (docs/ARCHITECTURE.md): conversions around the above
    def exchanged(self, y: np.ndarray | None) -> np.ndarray | None:
        v = self.exchanged_values(y)
        return v if v is None or type(v) is np.ndarray else np.array(v, dtype=float)

    def command(self, t: float, y: np.ndarray, neighbor_values: np.ndarray) -> np.ndarray:
        return np.array(self.command_values(t, _floats(y), _floats(neighbor_values)), dtype=float)

    def advance(self, h: float, y: np.ndarray, u: np.ndarray) -> None:
        self.advance_values(h, _floats(y), _floats(u))

    def internals(self) -> dict[str, np.ndarray | float]:
        """The internal states by name (observer ``v``, adaptive gain ``d``, a plug-in law's own); the recorders
        log ``internals()[name]`` for each name of the law kind's ``logged_internals`` (a scalar each)."""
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

    @classmethod
    def for_follower(cls, f: FollowerSetup) -> AgentLaw:
        """One follower's law from its :class:`FollowerSetup`: what a law kind's class defines (the registry's
        :meth:`~controllers.registry.LawKind.build` calls it)."""
        raise NotImplementedError(f"{cls.__name__} defines no for_follower: it is no follower law kind's class")


class _ObserverMixin:
    """Observer ``v' = A v + B u + L (C v - y)`` (eq. (sdc) / (observer)), advanced exactly (ZOH)."""

    if not TYPE_CHECKING:  # the slots are the concrete classes' (two bases with slots cannot be combined)
        __slots__ = ()
    _v: tuple[float, ...]
    _zoh: Callable[..., Any] | None

    _measures_state = False  # StateObserverLeaderLaw: y = x, the map's output columns are Gamma_y C

    def _init_observer(self, A: np.ndarray, B: np.ndarray, C: np.ndarray, L: np.ndarray, v0: np.ndarray | None,
                       zoh: Mapping[float, np.ndarray] | None = None) -> None:
        n = A.shape[0]
        self._A, self._B, self._C, self._L = A, B, C, L
        self._v0 = (0.0,) * n if v0 is None else tuple(np.array(v0, float).reshape(n).tolist())
        self._v = self._v0  # a tuple: replaced, never mutated, so values handed out stay valid
        self._h = -1.0
        self._zoh = None
        self._zoh_cache: dict[float, Callable[..., Any]] = {}
        # maps handed in (a scheduler's scipy maps, from CONFIG): used as given, never recomputed
        self._maps: dict[float, np.ndarray] = {float(k): np.asarray(M, float) for k, M in (zoh or {}).items()}
        self._maps_given = zoh is not None  # then a period without a map is an error, not an exponential here

    @property
    def L(self) -> np.ndarray:
        """The observer gain (n x q)."""
        return self._L

    @property
    def v0(self) -> tuple[float, ...]:
        """The observer's initial state v_i(0) (zeros when none was given)."""
        return self._v0

    def observer_map(self, h: float) -> np.ndarray:
        """The matrix this agent's observer applies to ``[v_k; u_k; y_k]`` over a step h (handed in, or
        :func:`agent_observer_zoh` when no maps were handed in). A law handed maps has one for every period it
        steps over (its own and its ``rate`` windows', :func:`cosim.build.zoh_maps`); any other period raises
        :class:`MissingMapError` rather than compute an exponential on a node."""
        M = self._maps.get(h)
        if M is None and self._maps_given:
            have = ", ".join(f"{k:.9g} s" for k in sorted(self._maps)) or "none"
            raise MissingMapError(
                f"{type(self).__name__} {getattr(self, 'agent', '?')}: no observer map for a controller period "
                f"of {h:.9g} s was handed in (maps for: {have}); the scheduler ships one per period the agent "
                "steps over (CONFIG node.agents[i].law.observer_zoh for its own period, node.agents[i].rate_maps "
                "for a rate window's), and a node computes no matrix exponential")
        if M is None:
            M = self._maps[h] = agent_observer_zoh(self._A, self._B, self._C, self._L, h, self._measures_state)
        return M

    def _set_h(self, h: float) -> None:
        f = self._zoh_cache.get(h)
        if f is None:  # v_{k+1} = [Phi, Gamma_u, Gamma_y] [v_k; u_k; y_k], compiled for this h
            n, p = self._A.shape[0], self._B.shape[1]
            q = n if self._measures_state else self._C.shape[0]
            f = self._zoh_cache[h] = affine(self.observer_map(h), (("v", n), ("u", p), ("y", q)))
        self._zoh = f
        self._h = h

    def _advance_v(self, h: float, y, u) -> None:
        if h != self._h:
            self._set_h(h)
        assert self._zoh is not None  # _set_h compiled it
        self._v = self._zoh(self._v, u, y)

    def _v_internals(self) -> dict[str, np.ndarray | float]:
        return {"v": np.array(self._v)}

    def _set_v(self, s: np.ndarray) -> None:
        self._v = tuple(np.asarray(s, float).ravel().tolist())


# ---------------------------------------------------------------------------- leaders
class LeaderLaw(AgentLaw):
    """Leader ``u_j = K_j x_j + w_j(t)`` (Section 6; Assumption 2), state feedback with ``y = x``."""

    __slots__ = ("K", "signal", "_kf", "_sig1", "_p1")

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
        self._kf = affine(self.K, (("s", n),), scalar=self._p1)  # s -> K_j s
        self._sig1 = signal.scalar

    def _u(self, t: float, s) -> tuple[float, ...]:
        if self._p1:
            return (self._kf(s) + self._sig1(t),)
        return tuple([a + w for a, w in zip(self._kf(s), self.signal.values(t), strict=True)])

    def command_values(self, t: float, y, neighbor_values) -> tuple[float, ...]:
        return self._u(t, y)


class ObserverLeaderLaw(_ObserverMixin, LeaderLaw):
    """Leader with its own observer (eq. (observer)): ``u_j = K_j v_j + w_j(t)``, exchanged value ``v_j``."""

    __slots__ = ("_A", "_B", "_C", "_L", "_v0", "_v", "_h", "_zoh", "_zoh_cache", "_maps", "_maps_given")

    def __init__(self, agent: str, K_j: np.ndarray, signal: LeaderSignal, A: np.ndarray, B: np.ndarray,
                 C: np.ndarray, L: np.ndarray, v0: np.ndarray | None = None,
                 zoh: Mapping[float, np.ndarray] | None = None) -> None:
        LeaderLaw.__init__(self, agent, K_j, signal, A.shape[0])
        self._init_observer(A, B, C, L, v0, zoh)

    def exchanged_values(self, y):
        return self._v

    def command_values(self, t: float, y, neighbor_values) -> tuple[float, ...]:
        return self._u(t, self._v)

    advance_values = _ObserverMixin._advance_v  # (h, y, u): the observer is the only internal state

    def internals(self) -> dict[str, np.ndarray | float]:
        return self._v_internals()

    def get_state(self) -> np.ndarray:
        return np.array(self._v)

    def set_state(self, s: np.ndarray) -> None:
        s = np.asarray(s, float).ravel()
        if s.size != self.n:
            raise DesignError(f"{type(self).__name__} {self.agent}: state is v (size {self.n}), got size {s.size}")
        self._set_v(s)

    def reset(self) -> None:
        self._v = self._v0


class StateObserverLeaderLaw(ObserverLeaderLaw):
    """Leader under an observer law feeding back its own state (``leader_feedback = "state"``; the paper's
    Section 6 example): ``u_j = K_j x_j + w_j(t)``.

    A leader is not part of the containment protocol and knows its state: its measurement is the full
    state ``x_j`` (``n`` values). It still runs its observer (eq. (observer)) on ``y_j = C x_j`` and
    exchanges the estimate ``v_j``, like every agent of the observer laws (eq. (sdc) uses ``v_j``).
    """

    __slots__ = ()
    # v_{k+1} = Phi v_k + Gamma_u u_k + (Gamma_y C) x_k: the output term of the state (agent_observer_zoh)
    _measures_state = True

    def command_values(self, t: float, y, neighbor_values) -> tuple[float, ...]:
        return self._u(t, y)


# ---------------------------------------------------------------------------- followers
@dataclass(frozen=True)
class FollowerSetup:
    """One follower's view, from which its law kind's class builds its law (``for_follower``, the registry).

    ``neighbors``/``weights``: its in-neighbours ``j`` and ``a_ij`` (graph order); ``kappa`` the boundary
    layer; ``phi``/``tau``/``d0`` its adaptive parameters (adaptive kinds; else None); ``v0`` its observer's
    initial state and ``zoh`` its observer maps ``{h: matrix}`` (None: zeros / computed with scipy).
    """

    agent: str
    neighbors: tuple[str, ...]
    weights: np.ndarray
    design: Design
    kappa: float
    phi: float | None = None
    tau: float | None = None
    d0: float | None = None
    v0: np.ndarray | None = None
    zoh: Mapping[float, np.ndarray] | None = None

    @property
    def c1(self) -> float:
        """The designed c1 (fixed-gain kinds)."""
        return _designed(self.design.c1, "c1", self.design)

    @property
    def c2(self) -> float:
        """The designed c2 (fixed-gain kinds)."""
        return _designed(self.design.c2, "c2", self.design)

    def adaptive(self) -> tuple[float, float, float]:
        """``(phi_i, tau_i, d0_i)`` (adaptive kinds)."""
        if self.phi is None or self.tau is None or self.d0 is None:
            raise DesignError(f"follower {self.agent}: phi, tau and d0 are not given (adaptive kinds only)")
        return self.phi, self.tau, self.d0

    def observer(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(A, B, C, L)`` of the design (observer kinds)."""
        d = self.design
        if d.C is None or d.L is None:
            raise DesignError(f"follower {self.agent}: the design (kind {d.law_kind!r}) has no C and L")
        return d.A, d.B, d.C, d.L


def _designed(value: float | None, name: str, design: Design) -> float:
    if value is None:
        raise DesignError(f"the design (kind {design.law_kind!r}) has no {name}; redesign for a fixed-gain law")
    return value


class _FollowerLaw(AgentLaw):
    """Common part: ``w_i = K sum_j a_ij (s_i - s_j) = Kd . s_i - KA . vec(V)``."""

    __slots__ = ("K", "_Kd", "_KA", "_wf", "_krows", "_wts", "_p1", "_deg")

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
        self._KA = np.kron(self.weights[None, :], self.K)              # p x (m n), matches vec(V)
        self._p1 = self.p == 1
        # (own, V) -> w = [Kd, -KA] [own; V_1; ...; V_m], compiled (a float for p = 1)
        parts = (("own", self.n),) + tuple((f"V[{j}]", self.n) for j in range(len(self.neighbors)))
        self._wf = affine(np.hstack([self._Kd, -self._KA]), parts, scalar=self._p1, args="own, V")
        self._krows = _rows(self.K)
        self._wts = tuple(self.weights.tolist())

    def _e(self, own, V) -> list[float]:
        """``e_i = sum_j a_ij (own - V_j)``, as ``deg own - sum_j a_ij V_j``."""
        return [self._deg * o - sum(map(mul, self._wts, col)) for o, col in zip(own, zip(*V, strict=True), strict=True)]

    def relative_state(self, own: np.ndarray, neighbor_values: np.ndarray) -> np.ndarray:
        """``e_i = sum_j a_ij (own - V_j)`` (not on the hot path)."""
        return np.array(self._e(_floats(np.asarray(own, float)), _floats(np.asarray(neighbor_values, float))))


#: the public base of follower laws (a plug-in law subclasses it: ``w_i = K e_i`` and ``e_i`` are here)
FollowerLaw = _FollowerLaw


class DiscontinuousLaw(_FollowerLaw):
    """eq. (sscdis), Theorem 1: ``u_i = c1 w + c2 g_hat(w)``, ``w = K sum_j a_ij (x_i - x_j)``.

    Discontinuous at ``w = 0`` (Filippov solutions, Remark 2): a sampled loop chatters at any h.
    """

    __slots__ = ("c1", "c2")

    def __init__(self, agent: str, neighbors: tuple[str, ...], weights: np.ndarray, K: np.ndarray, c1: float,
                 c2: float) -> None:
        super().__init__(agent, neighbors, weights, K)
        self.c1, self.c2 = float(c1), float(c2)

    @classmethod
    def for_follower(cls, f: FollowerSetup) -> AgentLaw:
        return cls(f.agent, f.neighbors, f.weights, f.design.K, f.c1, f.c2)

    def command_values(self, t: float, y, neighbor_values) -> tuple[float, ...]:
        if self._p1:
            w = self._wf(y, neighbor_values)
            nw = abs(w)
            return (self.c1 * w + (self.c2 * w / nw if nw > 0.0 else 0.0),)
        w = self._wf(y, neighbor_values)
        nw = math.sqrt(sum(map(mul, w, w)))
        f = self.c1 + self.c2 / nw if nw > 0.0 else self.c1
        return tuple([x * f for x in w])


class StaticLaw(_FollowerLaw):
    """eq. (ssc), Theorem 2: ``u_i = c1 w + c2 g(w)`` with the boundary layer ``g`` of eq. (satu).

    Equivalently ``u_i = (c1 + c2 / max(||w||, kappa)) w`` -- one scalar times w.
    """

    __slots__ = ("c1", "c2", "kappa")

    def __init__(self, agent: str, neighbors: tuple[str, ...], weights: np.ndarray, K: np.ndarray,
                 c1: float, c2: float, kappa: float) -> None:
        super().__init__(agent, neighbors, weights, K)
        self.c1, self.c2, self.kappa = float(c1), float(c2), float(kappa)

    @classmethod
    def for_follower(cls, f: FollowerSetup) -> AgentLaw:
        return cls(f.agent, f.neighbors, f.weights, f.design.K, f.c1, f.c2, f.kappa)

    def _u(self, own, V) -> tuple[float, ...]:
        kappa = self.kappa
        if self._p1:
            w = self._wf(own, V)
            nw = abs(w)
            return ((self.c1 + self.c2 / (nw if nw > kappa else kappa)) * w,)
        w = self._wf(own, V)
        nw = math.sqrt(sum(map(mul, w, w)))
        f = self.c1 + self.c2 / (nw if nw > kappa else kappa)
        return tuple([x * f for x in w])

    def command_values(self, t: float, y, neighbor_values) -> tuple[float, ...]:
        return self._u(y, neighbor_values)


class AdaptiveLaw(_FollowerLaw):
    """eq. (acons), Theorem 3: ``u_i = d_i w + d_i r(w)``,
    ``d_i' = tau_i (-phi_i d_i + e^T Gamma e + ||K e||)`` (sigma-modification, Remark 4).

    ``r`` is eq. (satua) implemented literally (PAPER_NOTES correction 3):
    ``d r(w) = d w / ||w||`` if ``d ||w|| > kappa`` and ``d^2 w / kappa`` inside the layer.
    ``d`` is advanced exactly over h with ``s_k = e_k^T Gamma e_k + ||w_k||`` held (module docstring).
    With the designed ``Gamma = K^T K`` (Theorem 3), ``e^T Gamma e = ||w||^2`` is used (one dot fewer).
    """

    __slots__ = ("kappa", "phi", "tau", "Gamma", "d", "d0", "_s", "_gamma_is_KK", "_grows", "_hd", "_ad", "_bd")

    def __init__(self, agent: str, neighbors: tuple[str, ...], weights: np.ndarray, K: np.ndarray,
                 Gamma: np.ndarray, kappa: float, phi: float, tau: float, d0: float) -> None:
        super().__init__(agent, neighbors, weights, K)
        self.kappa, self.phi, self.tau = float(kappa), float(phi), float(tau)
        if not (self.kappa > 0 and self.phi > 0 and self.tau > 0):
            raise DesignError(f"follower {agent}: kappa, phi, tau must be > 0 (got {kappa}, {phi}, {tau})")
        self.Gamma = np.asarray(Gamma, float)
        self._grows = _rows(self.Gamma)
        KK = self.K.T @ self.K
        self._gamma_is_KK = bool(np.allclose(self.Gamma, KK, rtol=1e-12, atol=1e-14 * max(1.0, np.abs(KK).max())))
        self.d0 = float(d0)
        self.d = self.d0
        self._s = 0.0
        self._hd = -1.0
        self._ad = 1.0
        self._bd = 0.0

    @classmethod
    def for_follower(cls, f: FollowerSetup) -> AgentLaw:
        return cls(f.agent, f.neighbors, f.weights, f.design.K, f.design.Gamma, f.kappa, *f.adaptive())

    def _u(self, own, V) -> tuple[float, ...]:
        d = self.d
        kappa = self.kappa
        if self._p1 and self._gamma_is_KK:
            w = self._wf(own, V)
            nw = abs(w)
            self._s = nw * nw + nw
            dn = d * nw
            return (d * w + (d * w / nw if dn > kappa else d * d * w / kappa),)
        if self._gamma_is_KK:
            w = self._wf(own, V)
            nw2 = sum(map(mul, w, w))
            nw = math.sqrt(nw2)
            self._s = nw2 + nw
        else:  # hand-given Gamma != K^T K: the quadratic form needs e itself
            e = self._e(own, V)
            w = [sum(map(mul, k, e)) for k in self._krows]
            nw = math.sqrt(sum(map(mul, w, w)))
            self._s = sum(map(mul, e, [sum(map(mul, g, e)) for g in self._grows])) + nw
        dn = d * nw
        f = d + (d / nw if dn > kappa else d * d / kappa)
        return tuple([x * f for x in w])

    def command_values(self, t: float, y, neighbor_values) -> tuple[float, ...]:
        return self._u(y, neighbor_values)

    def _advance_d(self, h: float) -> None:
        if h != self._hd:
            self._ad, self._bd = adaptive_zoh(self.phi, self.tau, h)
            self._hd = h
        self.d = self._ad * self.d + self._bd * self._s

    def advance_values(self, h: float, y, u) -> None:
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

    __slots__ = ("_A", "_B", "_C", "_L", "_v0", "_v", "_h", "_zoh", "_zoh_cache", "_maps", "_maps_given")

    def __init__(self, agent: str, neighbors: tuple[str, ...], weights: np.ndarray, K: np.ndarray, c1: float,
                 c2: float, kappa: float, A: np.ndarray, B: np.ndarray, C: np.ndarray, L: np.ndarray,
                 v0: np.ndarray | None = None, zoh: Mapping[float, np.ndarray] | None = None) -> None:
        StaticLaw.__init__(self, agent, neighbors, weights, K, c1, c2, kappa)
        self._init_observer(A, B, C, L, v0, zoh)

    @classmethod
    def for_follower(cls, f: FollowerSetup) -> AgentLaw:
        return cls(f.agent, f.neighbors, f.weights, f.design.K, f.c1, f.c2, f.kappa, *f.observer(), f.v0, f.zoh)

    def exchanged_values(self, y):
        return self._v

    def command_values(self, t: float, y, neighbor_values) -> tuple[float, ...]:
        return self._u(self._v, neighbor_values)

    advance_values = _ObserverMixin._advance_v  # (h, y, u): the observer is the only internal state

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

    __slots__ = ("_A", "_B", "_C", "_L", "_v0", "_v", "_h", "_zoh", "_zoh_cache", "_maps", "_maps_given")

    def __init__(self, agent: str, neighbors: tuple[str, ...], weights: np.ndarray, K: np.ndarray,
                 Gamma: np.ndarray, kappa: float, phi: float, tau: float, d0: float, A: np.ndarray,
                 B: np.ndarray, C: np.ndarray, L: np.ndarray, v0: np.ndarray | None = None,
                 zoh: Mapping[float, np.ndarray] | None = None) -> None:
        AdaptiveLaw.__init__(self, agent, neighbors, weights, K, Gamma, kappa, phi, tau, d0)
        self._init_observer(A, B, C, L, v0, zoh)

    @classmethod
    def for_follower(cls, f: FollowerSetup) -> AgentLaw:
        return cls(f.agent, f.neighbors, f.weights, f.design.K, f.design.Gamma, f.kappa, *f.adaptive(),
                   *f.observer(), f.v0, f.zoh)

    def exchanged_values(self, y):
        return self._v

    def command_values(self, t: float, y, neighbor_values) -> tuple[float, ...]:
        return self._u(self._v, neighbor_values)

    def advance_values(self, h: float, y, u) -> None:
        self._advance_d(h)
        self._advance_v(h, y, u)

    def internals(self) -> dict[str, np.ndarray | float]:
        return {"v": np.array(self._v), "d": self.d}

    def get_state(self) -> np.ndarray:
        return np.array((*self._v, self.d))

    def set_state(self, s: np.ndarray) -> None:
        s = np.asarray(s, float).ravel()
        if s.size != self.n + 1:
            raise DesignError(f"ObserverAdaptiveLaw {self.agent}: state is [v, d] (size {self.n + 1}), got {s.size}")
        self._set_v(s[: self.n])
        self.d = float(s[self.n])

    def reset(self) -> None:
        self._v = self._v0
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
    leader_feedback: str | None = None,
    zoh: Mapping[str, Mapping[float, np.ndarray]] | None = None,
) -> dict[str, AgentLaw]:
    """One :class:`AgentLaw` per agent of ``graph`` (followers then leaders) for law ``kind``.

    ``kappa``/``phi``/``tau`` default to the design's values; ``phi``, ``tau``, ``d0`` may be a scalar or a
    dict per follower. ``v0`` gives observer initial states (default 0). ``leaders`` maps each leader to
    ``(K_j, signal, ...)`` (extra entries such as x0 are ignored). ``leader_feedback`` (observer kinds;
    default: the design's, for which its gamma_j were computed): ``"state"`` -> :class:`StateObserverLeaderLaw`
    (measurement = the leader's state), ``"estimate"`` -> :class:`ObserverLeaderLaw`. ``zoh`` maps an agent to
    its observer maps ``{h: matrix}`` (:meth:`_ObserverMixin.observer_map`; default: computed with scipy).
    """
    rec = _law_record(kind, design, graph)
    kappa = design.kappa if kappa is None else float(kappa)
    feedback = design.leader_feedback if leader_feedback is None else leader_feedback
    if rec.observer and feedback not in ("state", "estimate"):
        raise DesignError(f"leader_feedback = {feedback!r}; use 'state' or 'estimate'")
    v0 = dict(v0 or {})
    zoh = dict(zoh or {})
    leaders = dict(leaders or {})
    missing = [j for j in graph.leaders if j not in leaders]
    if missing:
        raise DesignError(f"leaders {missing} have no (K_j, signal); pass `leaders`")
    laws: dict[str, AgentLaw] = {}
    for i in graph.followers:
        nb = graph.in_neighbors(i)
        setup = FollowerSetup(i, tuple(j for j, _ in nb), np.array([a for _, a in nb]), design, kappa,
                              v0=v0.get(i), zoh=zoh.get(i))
        if rec.adaptive:  # phi_i, tau_i (default: the design's), d0_i
            setup = replace(setup, phi=_per(phi, "phi", i, design.phi.get(i)),
                            tau=_per(tau, "tau", i, design.tau.get(i)), d0=_per(d0, "d0", i, None))
        laws[i] = rec.build(setup)
    A, B, C, L = design.A, design.B, design.C, design.L
    n, p = A.shape[0], B.shape[1]
    for j in graph.leaders:
        spec = tuple(leaders[j])
        Kj = np.asarray(spec[0], float).reshape(p, n)
        sig = spec[1] if isinstance(spec[1], LeaderSignal) else LeaderSignal.from_spec(spec[1], p=p)
        if rec.observer:
            assert C is not None and L is not None  # _law_record checked them
            cls = StateObserverLeaderLaw if feedback == "state" else ObserverLeaderLaw
            laws[j] = cls(j, Kj, sig, A, B, C, L, v0.get(j), zoh.get(j))
        else:
            laws[j] = LeaderLaw(j, Kj, sig, n)
    return laws


def _law_record(kind: str, design: Design, graph: ContainmentGraph) -> LawKind:
    """The registry's record of ``kind``, checked against the design it is to run with and the graph."""
    if kind not in LAW_KINDS:
        raise DesignError(f"law kind {kind!r} is unknown; use one of {tuple(LAW_KINDS)} (controllers.registry)")
    rec = law_kind(kind)
    if list(graph.followers) != list(design.followers) or list(graph.leaders) != list(design.leaders):
        raise DesignError(
            f"design was made for followers {design.followers} / leaders {design.leaders}, the graph has "
            f"{list(graph.followers)} / {list(graph.leaders)}; redesign for this graph"
        )
    if rec.observer and (design.C is None or design.L is None):
        raise DesignError(f"law {kind!r} needs C and L in the design (design kind {design.law_kind!r}); "
                          "redesign with it")
    if rec.fixed_gains and (design.c1 is None or design.c2 is None):
        raise DesignError(f"law {kind!r} needs c1, c2 in the design (design kind {design.law_kind!r}); "
                          "redesign with it")
    return rec
