"""Macro-step advice per agent for multi-rate runs: each agent judged at its OWN sampling step.

A multi-rate scenario gives agent i a controller period ``n_i`` (whole base steps, ``[[agents]]
period``) and a phase ``m_i``: its controller acts at base step k iff ``k >= m_i`` and
``(k - m_i) % n_i == 0`` (``cosim.lockstep.rules.controller_acts``); between its updates the plant
input ``u_i`` and its exchanged value are held (ZOH over ``n_i h``).

The single-rate advisor (:mod:`controllers.advisor`, PAPER_NOTES "Sampled-data behaviour") bounds
the in-layer loop ``z = 1 - g_i h`` of each follower (``g_i = G_i |K B| L1_ii``). The loop of follower
i is sampled at ``n_i h``, so here (choices documented here):

* follower i is **faithful** iff ``n_i h <= h_faithful_i = min(1 / g_i, h_unstable)`` -- the same
  ``g h <= 1`` criterion at its own sampling step; ``h_unstable`` is the common-rate network limit of
  :func:`controllers.advisor.advise_step` (a network run entirely at step ``n_i h`` chatters beyond it);
* the **largest faithful period** of follower i is ``floor(h_faithful_i / h)`` base steps;
* the **limiting agent** is the follower with the largest ``n_i h / h_faithful_i``;
* for the non-observer laws (static, adaptive, discontinuous excluded) the linearised in-layer
  network is also lifted over one hyperperiod ``lcm(n_i)`` with the per-agent holds
  (:func:`multirate_spectral_radius`); a radius >= 1 refuses the step whatever the per-agent ratios;
* leaders: their exchanged state is held over ``n_j h``; the followers track a staircase of the
  leaders' states, a containment error of order ``|x_j'| n_j h`` that the theorems do not bound.

The residual-set bounds of Theorems 2-4 are for the continuous-time laws, i.e. every agent at a common
(vanishing) sampling step; a multi-rate run departs from that assumption and the analysis says so
(:mod:`cosim.analysis.rates`).
"""
from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.linalg as sla

from controllers.sampling import controller_acts

from .advisor import StepAdvice, advise_step
from .design import OBSERVER_KINDS, Design
from .graph import ContainmentGraph

__all__ = ["AgentRateAdvice", "RateAdvice", "acts", "advise_per_agent", "check_per_agent", "largest_stable_period",
           "multirate_spectral_radius"]

#: relative slack of the "n h <= h_faithful" comparison (h and h_faithful are floats)
_RTOL = 1e-9
#: does an agent with this period and phase act at base step k (the runners' rule, one definition)
acts = controller_acts


@dataclass
class AgentRateAdvice:
    """One agent at its own sampling step ``period * h``."""

    agent: str
    role: str
    period: int
    phase: int
    step_s: float
    loop_gain: float | None  # g_i [1/s] (followers)
    h_faithful: float | None  # the largest faithful sampling step of this agent [s] (followers)
    max_period: int | None  # floor(h_faithful / h) (followers)
    ratio: float | None  # step_s / h_faithful (> 1: above the faithful step)
    h_runaway: float | None = None  # adaptive laws: 2 phi_i / (|KB| L1_ii), chatter-driven runaway of d_i

    def to_dict(self) -> dict[str, Any]:
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in self.__dict__.items()}


@dataclass
class RateAdvice:
    """Result of :func:`advise_per_agent`: per-agent advice, the limiting follower, the lifted radius."""

    h: float
    base: StepAdvice
    agents: dict[str, AgentRateAdvice]
    limiting: str | None
    rho_multirate: float | None  # spectral radius of the lifted multi-rate network (None: not computed)
    reason: str
    details: dict[str, Any] = field(default_factory=dict)

    @property
    def periods(self) -> dict[str, tuple[int, int]]:
        return {a: (r.period, r.phase) for a, r in self.agents.items()}

    def to_dict(self) -> dict[str, Any]:
        return {"h": self.h, "limiting": self.limiting, "rho_multirate": self.rho_multirate, "reason": self.reason,
                "agents": {a: r.to_dict() for a, r in self.agents.items()}, "base": self.base.to_dict()}


def _zoh(A: np.ndarray, B: np.ndarray, t: float) -> tuple[np.ndarray, np.ndarray]:
    n, p = B.shape
    E = sla.expm(np.block([[A, B], [np.zeros((p, n + p))]]) * t)
    return E[:n, :n], E[:n, n:]


#: the longest hyperperiod (base steps) the lifted model is built for
MAX_HYPERPERIOD = 10_000


def _observer_maps(design: Design, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``v(t) = Phi v + Gu u + Gy y`` of the observer (sdc) over ``t`` with ``u`` and ``y`` held."""
    A, B, C, L = design.A, design.B, design.C, design.L
    assert C is not None and L is not None  # observer kinds have both
    n, p, q = A.shape[0], B.shape[1], C.shape[0]
    Z = np.zeros((n + p + q, n + p + q))
    Z[:n, :n] = A + L @ C
    Z[:n, n:n + p] = B
    Z[:n, n + p:] = -L
    E = sla.expm(Z * t)
    return E[:n, :n], E[:n, n:n + p], E[:n, n + p:]


def _act_matrix(design: Design, graph: ContainmentGraph, G: np.ndarray, act: list[int],
                obs: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] | None) -> np.ndarray:
    """The updates of one base step's acting followers, in order: publish, control, observer advance."""
    n, p = design.B.shape
    M = graph.M
    K = design.K
    iu, iw, iv = M * n, M * (n + p), M * (2 * n + p)
    N = iv + (M * n if obs is not None else 0)
    Lg = np.diag(G) @ graph.L1
    Pub, Ctl, Obs = np.eye(N), np.eye(N), np.eye(N)
    for i in act:
        rw = slice(iw + i * n, iw + (i + 1) * n)
        Pub[rw, :] = 0.0  # w_i <- x_i (state exchanged) or v_i (observer estimate exchanged)
        src = iv + i * n if obs is not None else i * n
        Pub[rw, src:src + n] = np.eye(n)
        ru = slice(iu + i * p, iu + (i + 1) * p)
        Ctl[ru, :] = 0.0  # u_i <- G_i K sum_j L1_ij w_j
        Ctl[ru, iw:iv] = np.kron(Lg[i:i + 1, :], K)
        if obs is not None:  # v_i <- Phi v_i + Gu u_i + Gy C x_i over the agent's own period
            Phi, Gu, Gy = obs[i]
            rv = slice(iv + i * n, iv + (i + 1) * n)
            Obs[rv, :] = 0.0
            Obs[rv, rv] = Phi
            Obs[rv, ru] = Gu
            Obs[rv, i * n:(i + 1) * n] = Gy @ design.C
    return Obs @ Ctl @ Pub


def multirate_spectral_radius(design: Design, graph: ContainmentGraph, G: np.ndarray, h: float,
                              periods: Mapping[str, tuple[int, int]], kind: str | None = None) -> float | None:
    """Spectral radius of the lifted (one hyperperiod) ZOH-sampled follower network inside the layer.

    State ``(x_f, u_f, w_f[, v_f])``: the followers' states, held inputs, held exchanged values and,
    for the observer laws, observer estimates. At base step k every acting follower i, in order,
    publishes ``w_i`` (``x_i``, or its estimate ``v_i``), sets ``u_i = G_i K sum_j L1_ij w_j`` and (observer
    laws) advances its observer over its own period ``n_i h`` with ``u_i`` and ``y_i = C x_i`` held;
    then every plant advances over h with its held ``u``. Leaders are at the origin (linearisation).
    All periods 1 give :func:`controllers.advisor.sampled_spectral_radius`. ``None`` when the
    hyperperiod ``lcm(n_i)`` exceeds :data:`MAX_HYPERPERIOD` base steps.
    """
    kind = design.law_kind if kind is None else kind
    n, p = design.B.shape
    fol = list(graph.followers)
    M = len(fol)
    per = [periods.get(f, (1, 0)) for f in fol]
    hyper = math.lcm(*(q for q, _ in per))
    if hyper > MAX_HYPERPERIOD:
        return None
    obs = ({i: _observer_maps(design, q * h) for i, (q, _) in enumerate(per)} if kind in OBSERVER_KINDS else None)
    N = M * (2 * n + p) + (M * n if obs is not None else 0)
    Ad, Bd = _zoh(design.A, design.B, h)
    plant = np.eye(N)
    plant[:M * n, :M * n] = np.kron(np.eye(M), Ad)
    plant[:M * n, M * n:M * (n + p)] = np.kron(np.eye(M), Bd)
    start = max(m for _, m in per)  # from here on every follower acts periodically
    T = np.eye(N)
    for k in range(start, start + hyper):
        act = [i for i, (q, m) in enumerate(per) if acts(k, q, m)]
        T = plant @ _act_matrix(design, graph, G, act, obs) @ T
    return float(np.max(np.abs(np.linalg.eigvals(T))))


def largest_stable_period(design: Design, graph: ContainmentGraph, G: np.ndarray, h: float,
                          periods: Mapping[str, tuple[int, int]], agent: str, kind: str | None = None,
                          limit: int = 200) -> int | None:
    """The largest period of follower ``agent`` (the others as in ``periods``) for which the lifted
    network of :func:`multirate_spectral_radius` is stable: the first period with radius >= 1, minus one
    (0 when the network is unstable already at period 1; None when stable up to ``limit`` or the
    hyperperiod is too long). Periods are scanned upwards from 1 (the radius grows with the hold)."""
    per = dict(periods)
    phase = per.get(agent, (1, 0))[1]
    for q in range(1, limit + 1):
        per[agent] = (q, min(phase, q - 1))
        rho = multirate_spectral_radius(design, graph, G, h, per, kind)
        if rho is None:
            return None
        if rho >= 1.0:
            return q - 1
    return None


def _agent_rows(design: Design, graph: ContainmentGraph, base: StepAdvice, h: float,
                periods: Mapping[str, tuple[int, int]]) -> dict[str, AgentRateAdvice]:
    rows: dict[str, AgentRateAdvice] = {}
    KB = float(base.details.get("KB_norm", 0.0))
    for k, f in enumerate(graph.followers):
        q, m = periods.get(f, (1, 0))
        g = base.per_follower[f]
        hf = min(1.0 / g, base.h_unstable) if g > 0 else base.h_unstable
        h_run = None
        if base.h_runaway is not None and KB > 0:  # adaptive laws: this follower's runaway step
            h_run = 2.0 * design.phi[f] / (KB * float(graph.L1[k, k]))
            hf = min(hf, h_run)
        if base.law_kind == "discontinuous":
            hf = 0.0
        maxp = int(math.floor(hf / h * (1 + _RTOL))) if math.isfinite(hf) else None
        ratio = (q * h) / hf if hf > 0 else math.inf
        rows[f] = AgentRateAdvice(f, "follower", q, m, q * h, g, hf, maxp, ratio, h_run)
    for ld in graph.leaders:
        q, m = periods.get(ld, (1, 0))
        rows[ld] = AgentRateAdvice(ld, "leader", q, m, q * h, None, None, None, None)
    return rows


def advise_per_agent(design: Design, graph: ContainmentGraph, h: float, periods: Mapping[str, tuple[int, int]],
                     law_kind: str | None = None, *, kappa: float | None = None,
                     d0: float | Mapping[str, float] = 1.0,
                     d_max: float | Mapping[str, float] | None = None) -> RateAdvice:
    """Judge every agent at its own sampling step ``period * h`` (module docstring); ``periods`` maps an
    agent to ``(period, phase)`` (absent: ``(1, 0)``)."""
    base = advise_step(design, graph, law_kind, kappa=kappa, d0=d0, d_max=d_max)
    rows = _agent_rows(design, graph, base, h, periods)
    fol = [rows[f] for f in graph.followers]
    worst = max(fol, key=lambda r: r.ratio or 0.0) if fol else None
    rho = None
    if base.law_kind != "discontinuous" and fol:
        G = np.asarray(base.details["layer_gain"], dtype=float)
        rho = multirate_spectral_radius(design, graph, G, h, {r.agent: (r.period, r.phase) for r in fol},
                                        base.law_kind)
    parts = []
    if worst is not None and worst.h_faithful is not None:
        parts.append(
            f"follower {worst.agent} at period {worst.period} ({worst.step_s:.4g} s) limits the step: loop gain "
            f"{worst.loop_gain:.4g} 1/s, faithful sampling step {worst.h_faithful:.3g} s (largest faithful period "
            f"{worst.max_period} base steps of {h:g} s; n h / h_faithful = {worst.ratio:.3g})")
    slow_leaders = [r for r in rows.values() if r.role == "leader" and r.period > 1]
    if slow_leaders:
        parts.append("leaders' exchanged states held over " + ", ".join(
            f"{r.agent}: {r.step_s:.4g} s" for r in slow_leaders)
            + " (the followers track a staircase of the leaders; an error ~ |x_j'| n_j h the theorems do not bound)")
    details: dict[str, Any] = {}
    if rho is not None:
        text = (f"the lifted multi-rate in-layer network has spectral radius {rho:.6g} over one hyperperiod "
                f"({'stable' if rho < 1 else 'UNSTABLE: chatter'}")
        if rho >= 1.0 and worst is not None and worst.period > 1:  # a scan bounded by the current period
            q = largest_stable_period(design, graph, np.asarray(base.details["layer_gain"], dtype=float), h,
                                      {r.agent: (r.period, r.phase) for r in fol}, worst.agent, base.law_kind,
                                      limit=worst.period)
            details["max_stable_period"] = {worst.agent: q}
            if q is not None:
                text += f"; stable with follower {worst.agent} at periods up to {q}"
        parts.append(text + ")")
    parts.append("the theorems' residual-set bounds assume a common rate (the continuous-time laws)")
    return RateAdvice(h, base, rows, worst.agent if worst is not None else None, rho, "; ".join(parts) + ".",
                      details)


def check_per_agent(advice: RateAdvice) -> tuple[str, str]:
    """``("ok" | "warn" | "refuse", message)``: ok when every follower's ``n_i h <= h_faithful_i``; refuse
    when the lifted network's radius is >= 1 (without it: a follower's ``n_i h`` reaches the common-rate
    ``h_unstable``), or, adaptive laws, a follower's ``n_i h`` reaches its runaway step; warn otherwise
    (and always for the discontinuous law)."""
    base = advice.base
    if base.law_kind == "discontinuous":
        return "warn", base.reason
    fol = [r for r in advice.agents.values() if r.role == "follower"]
    above = [r for r in fol if r.ratio is not None and r.ratio > 1 + _RTOL]
    rho = advice.rho_multirate
    bad = [r for r in fol if (rho is None and r.step_s >= base.h_unstable)
           or (r.h_runaway is not None and r.step_s >= r.h_runaway)]
    if (rho is not None and rho >= 1.0) or bad:
        who = ", ".join(f"follower {r.agent} at period {r.period} ({r.step_s:.4g} s)" for r in bad)
        lim = advice.agents.get(advice.limiting or "")
        if not who and lim is not None:
            who = f"the multi-rate network (limiting: follower {lim.agent} at period {lim.period}, {lim.step_s:.4g} s)"
        return "refuse", (f"{who or 'the multi-rate network'}: the sampled loop is expected to chatter or diverge "
                          f"(common-rate h_unstable = {base.h_unstable:.3g} s). " + advice.reason)
    if above:
        who = "; ".join(f"follower {r.agent} at period {r.period} ({r.step_s:.4g} s) is above its faithful step "
                        f"{r.h_faithful:.3g} s (largest faithful period {r.max_period})" for r in above)
        return "warn", f"{who}: its sampled in-layer loop rings. " + advice.reason
    return "ok", "every follower's sampling step is within its faithful step. " + advice.reason
