"""Macro-step advisor: how large a co-simulation step h the sampled containment loop tolerates.

PAPER_NOTES, "Sampled-data behaviour". A co-simulation holds ``u_i`` over the macro step h (ZOH).
Inside the boundary layer the continuous laws are linear and high-gain:

* static / observer (eq. (ssc), (sdc)): ``u_i = (c1 + c2 / kappa) K e_i``, per-follower loop gain
  ``g_i = (c1 + c2 / kappa) |K B| L1_ii`` (``|.|`` the spectral norm, ``L1_ii`` the in-degree);
* adaptive (eq. (acons), both variants): ``u_i = (d_i + d_i^2 / kappa) K e_i``, ``g_i`` as above with
  ``d_i + d_i^2 / kappa``, evaluated at an a-priori estimate ``d_max`` of the largest gain;
* discontinuous (eq. (sscdis)): ``g_hat`` has infinite gain at ``w = 0``: the sampled law chatters
  at every h (amplitude ~ ``c2 |K B| L1_ii h``); no step is faithful.

A first-order sampled loop ``z = 1 - g h`` is monotone for ``g h <= 1`` and unstable for ``g h > 2``.
Hence (choices documented here):

* ``h_faithful = 1 / max_i g_i`` -- ``g h <= 1``: the sampled fast mode does not alternate in sign,
  half the stability limit;
* ``h_unstable`` -- the smallest h at which the **ZOH-sampled network linearised inside the layer**
  (followers' plants, and for the observer laws their observers, with the exact discretisation and
  ``u = G (L1 (x) K) s``) has spectral radius >= 1 (sharper than ``2 / max g_i``: it sees
  ``lambda_max(L1)`` and the coupling). Beyond it the sampled loop leaves the layer every step and
  chatters; ``h_faithful`` is capped at ``h_unstable``.
* adaptive laws only: ``h_runaway = 2 min_i phi_i / (|K B| L1_ii)``. Describing-function estimate:
  a chattering loop settles where the saturated term's effective gain gives ``g h ~ 2``, i.e. at
  ``||w|| ~ d |K B| L1_ii h / 2``; that feeds ``d' ~ tau (||w|| - phi d)``, which grows without
  bound (chatter amplitude grows with d) once ``|K B| L1_ii h / 2 > phi``. Independent of d.

A-priori ``d_max`` for the adaptive laws (if not given): ``max(d0, 2 beta)`` with
``beta = max(max_j gamma_j, 1 / lambda_min(L1))``, gamma_j of the leaders' state-feedback inputs
(``Design.gammas_state``, bounds over all time, so the verdict does not depend on the horizon; for the
observer kinds these exclude the observer transient) (Theorem 3: the gains settle near the level beta
the proof needs; the transient overshoot on the paper example is about 2x: observed max d = 10.2 with
the auto design, 14.6 with the paper's K, 9.2 for the observer-adaptive law, beta = 4.71). It is an estimate, not
a bound: pass
``d_max`` measured from a previous run to sharpen the advice.

Calibration (paper example, kappa = 0.1, auto design): static faithful at 1e-3 and refused at 1e-2;
observer likewise; adaptive ok at 1e-4 and refused at 1e-3 (chatter; with the paper's K it also runs
away, as ``h_runaway`` predicts).
"""
from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.linalg as sla

from . import registry
from .design import Design
from .errors import DesignError
from .graph import ContainmentGraph
from .registry import LAW_KINDS

__all__ = ["StepAdvice", "advise_step", "check_step", "sampled_spectral_radius"]


@dataclass
class StepAdvice:
    """Result of :func:`advise_step` (times in seconds, gains in 1/s)."""

    law_kind: str
    h_faithful: float
    h_unstable: float
    loop_gain: float
    per_follower: dict[str, float]
    reason: str
    h_runaway: float | None = None
    d_max: float | None = None
    kappa: float = 0.0
    details: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        f = lambda x: None if x is None else (float(x) if math.isfinite(x) else str(x))  # noqa: E731
        return {
            "law_kind": self.law_kind, "h_faithful": f(self.h_faithful), "h_unstable": f(self.h_unstable),
            "loop_gain": f(self.loop_gain), "per_follower": {k: f(v) for k, v in self.per_follower.items()},
            "reason": self.reason, "h_runaway": f(self.h_runaway), "d_max": self.d_max, "kappa": self.kappa,
        }


def _layer_gains(kind: str, design: Design, kappa: float, d_max: Mapping[str, float] | None) -> np.ndarray:
    """Scalar in-layer coupling ``u_i = G_i K e_i`` per follower (the law kind's ``in_layer_gain``)."""
    fol = design.followers
    rec = registry.law_kind(kind)
    gain = rec.in_layer_gain
    if gain is None:
        raise DesignError(f"law {kind!r} has no finite in-layer gain (it chatters at any h)")
    if rec.adaptive:
        if d_max is None:
            raise DesignError(f"law {kind!r}: the in-layer gain needs d_max")
        return np.array([gain(design.c1, design.c2, kappa, d_max[f]) for f in fol])
    return np.full(len(fol), gain(design.c1, design.c2, kappa, None))


def sampled_spectral_radius(kind: str, design: Design, graph: ContainmentGraph, G: np.ndarray, h: float) -> float:
    """Spectral radius of the ZOH-sampled follower network linearised inside the layer, ``u = (G L1 (x) K) s``."""
    A, B, K = design.A, design.B, design.K
    n, p = B.shape
    M = graph.M
    E = sla.expm(np.block([[A, B], [np.zeros((p, n + p))]]) * h)
    Ad, Bd = E[:n, :n], E[:n, n:]
    Lg = np.diag(G) @ graph.L1
    Im = np.eye(M)
    if registry.law_kind(kind).observer:
        C, L = design.C, design.L
        if C is None or L is None:
            raise DesignError(f"law {kind!r} needs C and L in the design (design kind {design.law_kind!r})")
        q = C.shape[0]
        Z = np.zeros((n + p + q, n + p + q))
        Z[:n, :n] = A + L @ C
        Z[:n, n:n + p] = B
        Z[:n, n + p:] = -L
        Eo = sla.expm(Z * h)
        Phi, Gu, Gy = Eo[:n, :n], Eo[:n, n:n + p], Eo[:n, n + p:]
        Ku = np.kron(Lg, K)  # u_f = Ku v_f
        top = np.hstack([np.kron(Im, Ad), np.kron(Im, Bd) @ Ku])
        bot = np.hstack([np.kron(Im, Gy @ C), np.kron(Im, Phi) + np.kron(Im, Gu) @ Ku])
        T = np.vstack([top, bot])
    else:
        T = np.kron(Im, Ad) + np.kron(Im, Bd) @ np.kron(Lg, K)
    return float(np.max(np.abs(np.linalg.eigvals(T))))


def _first_unstable_h(kind: str, design: Design, graph: ContainmentGraph, G: np.ndarray) -> float:
    grid = np.logspace(-7, 0.5, 61)
    prev = None
    for h in grid:
        if sampled_spectral_radius(kind, design, graph, G, h) >= 1.0:
            lo = prev if prev is not None else 0.0
            hi = float(h)
            for _ in range(40):  # bisection on the first crossing
                mid = 0.5 * (lo + hi)
                if sampled_spectral_radius(kind, design, graph, G, mid) >= 1.0:
                    hi = mid
                else:
                    lo = mid
            return hi
        prev = float(h)
    return math.inf


def advise_step(
    design: Design,
    graph: ContainmentGraph,
    law_kind: str | None = None,
    *,
    kappa: float | None = None,
    d0: float | Mapping[str, float] = 1.0,
    d_max: float | Mapping[str, float] | None = None,
) -> StepAdvice:
    """Estimate the largest faithful macro step and the chatter/divergence limit (module docstring)."""
    kind = design.law_kind if law_kind is None else law_kind
    if kind not in LAW_KINDS:
        raise DesignError(f"law kind {kind!r} is unknown; use one of {tuple(LAW_KINDS)}")
    rec = registry.law_kind(kind)
    kappa = design.kappa if kappa is None else float(kappa)
    fol = list(graph.followers)
    L1 = graph.L1
    KB = float(np.linalg.norm(design.K @ design.B, 2))
    deg = {f: float(L1[k, k]) for k, f in enumerate(fol)}

    if rec.in_layer_gain is None:  # eq. (sscdis): infinite gain at w = 0
        per = {f: math.inf for f in fol}
        c2 = design.c2 if design.c2 is not None else float("nan")
        return StepAdvice(
            kind, 0.0, math.inf, math.inf, per,
            f"the {rec.label} has infinite gain at w = 0: any sampled run chatters, with amplitude "
            f"about c2 |KB| L1_ii h = {c2 * KB * max(deg.values()):.3g} * h in u; no macro step is faithful. "
            "Use the static law (ssc) with a boundary layer for a faithful co-simulation.",
            kappa=kappa,
        )
    if rec.adaptive:
        if d_max is None:
            # the gains follow the leaders' steady input level: use the state-feedback bounds when the
            # design has them (observer kinds: gamma_j includes the observer transient from v(0))
            gsrc = design.gammas_state or design.gammas
            gam = max(gsrc.values()) if gsrc else 0.0
            beta = max(gam, 1.0 / design.lambda_min_L1)
            d0m = d0 if isinstance(d0, Mapping) else {f: float(d0) for f in fol}
            dm = {f: max(float(d0m[f]), 2.0 * beta) for f in fol}
            d_note = f"a-priori d_max = max(d0, 2 beta) with beta = {beta:.4g}"
        elif isinstance(d_max, Mapping):
            dm = {f: float(d_max[f]) for f in fol}
            d_note = "d_max given per follower"
        else:
            dm = {f: float(d_max) for f in fol}
            d_note = "d_max given"
    else:
        dm = None
        d_note = ""
    G = _layer_gains(kind, design, kappa, dm)
    per = {f: float(G[k] * KB * deg[f]) for k, f in enumerate(fol)}
    gain = max(per.values())
    h_u = h_lin = _first_unstable_h(kind, design, graph, G)
    h_f = min(1.0 / gain, h_u)
    h_run = None
    extra = ""
    if rec.adaptive:
        h_run = min(2.0 * design.phi[f] / (KB * deg[f]) for f in fol)
        h_u = min(h_u, h_run)
        h_f = min(h_f, h_u)
        extra = (f"; {d_note}, in-layer gain d + d^2/kappa = {max(G):.4g}; chatter-driven runaway of d_i beyond "
                 f"h_runaway = 2 phi_i / (|KB| L1_ii) = {h_run:.3g} s")
    worst = max(per, key=per.__getitem__)
    reason = (
        f"{kind} law, kappa = {kappa:g}: in-layer loop gain (G_i |KB| L1_ii, |KB| = {KB:.4g}) up to {gain:.4g} 1/s "
        f"(follower {worst}); faithful (gain*h <= 1) for h <= {h_f:.3g} s; the ZOH-sampled linearised network "
        f"becomes unstable (chatter) at h = {h_lin:.3g} s{extra}."
    )
    return StepAdvice(kind, h_f, h_u, gain, per, reason, h_runaway=h_run,
                      d_max=None if dm is None else max(dm.values()), kappa=kappa,
                      details={"KB_norm": KB, "layer_gain": G.tolist(), "h_chatter_linear": h_lin})


def check_step(h: float, advice: StepAdvice) -> tuple[str, str]:
    """``("ok" | "warn" | "refuse", message)`` for macro step ``h`` against ``advice``.

    ok: ``h <= h_faithful``; warn: ``h_faithful < h < h_unstable`` (stable but the fast mode rings), and
    always for the discontinuous law (it chatters at any h); refuse: ``h >= h_unstable``.
    """
    if not h > 0:
        return "refuse", f"macro step h = {h} must be > 0"
    if math.isinf(advice.loop_gain):  # no finite in-layer gain (the discontinuous law): chatters at any h
        return "warn", f"h = {h:g} s: " + advice.reason
    if h <= advice.h_faithful:
        return "ok", f"h = {h:g} s <= h_faithful = {advice.h_faithful:.3g} s (loop gain {advice.loop_gain:.4g} 1/s)"
    if h < advice.h_unstable:
        return "warn", (
            f"h = {h:g} s exceeds h_faithful = {advice.h_faithful:.3g} s: the sampled in-layer loop (gain*h = "
            f"{advice.loop_gain * h:.3g}) rings; results deviate from the continuous law. Use h <= "
            f"{advice.h_faithful:.3g} s or a larger kappa. " + advice.reason
        )
    return "refuse", (
        f"h = {h:g} s >= h_unstable = {advice.h_unstable:.3g} s: the sampled loop is expected to chatter or "
        f"diverge (gain*h = {advice.loop_gain * h:.3g}). Use h <= {advice.h_faithful:.3g} s or increase kappa "
        "(the gain scales with 1/kappa). " + advice.reason
    )
