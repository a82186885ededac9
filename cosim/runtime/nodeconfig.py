"""The ``node`` section of the CONFIG reply: what a node written in any language needs, and no more.

A node need not parse the scenario (``spec``, ``source_text``) or the design to join a run: the ``node``
section holds the run's figures (steps, macro step, decimation, window, ACK cadence, heartbeat period)
and, per agent, the plant model, x0, signal sizes, graph neighbours, record layouts, the law with every
gain and initial state, and the discrete-time maps of the plant and the observer
(:func:`cosim.build.zoh_maps`, computed once with scipy: a node needs no matrix exponential), also over the
periods of an agent's ``rate`` windows (``rate_maps``). The law's
numbers are read off the law objects every runner builds, so they are the numbers cosim steps with. Its
layout is specified in ``docs/PROTOCOL.md`` (section CONFIG) and is versioned by ``"format"``; keys are
only ever added.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from cosim.lockstep.rules import HEARTBEAT_S, controller_record_layout, plant_record_layout

NODE_SECTION_FORMAT = 2

#: the keys of every agent's ``law`` entry (null where the law has no such quantity; docs/PROTOCOL.md)
LAW_KEYS = ("kind", "K", "c1", "c2", "kappa", "Gamma", "phi", "tau", "d0", "d_zoh", "L", "v0", "observer_zoh",
            "feedback", "signal")


def _rows(M) -> list[list[float]] | None:
    return None if M is None else np.atleast_2d(np.asarray(M, dtype=float)).tolist()


def _law_entry(s, law, h: float) -> dict[str, Any]:
    """The ``law`` entry of one agent, from the law object the runners step (controllers.laws)."""
    from controllers.laws import (
        AdaptiveLaw,
        DiscontinuousLaw,
        ObserverLeaderLaw,
        StateObserverLeaderLaw,
        StaticLaw,
        adaptive_zoh,
    )
    from cosim.plants.leader import TabulatedSignal

    e: dict[str, Any] = dict.fromkeys(LAW_KEYS)
    n = law.exchange_dim
    e["kind"] = s.spec.law.kind if law.role == "follower" else "leader"
    e["K"] = _rows(law.K)
    if isinstance(law, (StaticLaw, DiscontinuousLaw)):
        e["c1"], e["c2"] = law.c1, law.c2
    if isinstance(law, (StaticLaw, AdaptiveLaw)):
        e["kappa"] = law.kappa
    if isinstance(law, AdaptiveLaw):
        e.update(Gamma=_rows(law.Gamma), phi=law.phi, tau=law.tau, d0=law.d0,
                 d_zoh=list(adaptive_zoh(law.phi, law.tau, h)))
    observer = hasattr(law, "observer_map")
    e["v0"] = [float(v) for v in law.v0] if observer else [0.0] * n
    if observer:
        e["L"] = _rows(law.L)
        e["observer_zoh"] = _rows(law.observer_map(h))
    if isinstance(law, ObserverLeaderLaw):
        e["feedback"] = "state" if isinstance(law, StateObserverLeaderLaw) else "estimate"
    if law.role == "leader":
        # an FMU-driven w_j (a tabulated signal) cannot be written as terms: null, cosim's nodes compute it
        e["signal"] = None if isinstance(law.signal, TabulatedSignal) else law.signal.to_spec()
    return e


def _rate_maps(s, law, name: str) -> list[dict[str, Any]]:
    """``rate_maps`` of agent ``name`` (present only when its ``rate`` windows set periods other than its own,
    :func:`cosim.multirate.window_periods`): per such period q, the maps over ``(q * h_ns) * 1e-9`` s that its
    law steps with in those windows, read off the law as ``_law_entry``'s (``observer_zoh`` from the scheduler's
    :func:`cosim.build.zoh_maps`, ``d_zoh`` from ``adaptive_zoh``; null where the law has none)."""
    from controllers.laws import AdaptiveLaw, adaptive_zoh
    from cosim.multirate import window_periods

    out: list[dict[str, Any]] = []
    for q in window_periods(s, name):
        hq = (q * s.h_ns) * 1e-9  # the step HeldController hands the law in such a window
        out.append({"period": int(q),
                    "observer_zoh": _rows(law.observer_map(hq)) if hasattr(law, "observer_map") else None,
                    "d_zoh": list(adaptive_zoh(law.phi, law.tau, hq)) if isinstance(law, AdaptiveLaw) else None})
    return out


def _plant_entry(s, name: str, step_map) -> dict[str, Any]:
    from cosim.build import measures_state
    from cosim.plants.factory import effective_model
    from cosim.plants.registry import backend_of

    a = s.agent(name)
    spec = a.plant
    m = effective_model(spec, s.model_matrices())
    if measures_state(s, name):  # a leader measuring its own state (law.leader_feedback = "state"): y = x
        n, p = np.asarray(m["B"]).shape
        m = {**m, "C": np.eye(n), "D": np.zeros((n, p))}
    entry: dict[str, Any] = {"type": spec.type, **backend_of(spec).describe(spec, m)}
    entry["x0"] = [float(v) for v in a.x0]
    entry["zoh"] = _rows(step_map)  # [Phi, Gamma] of the run's step (None: an FMU steps its own model)
    return entry


def node_section(s, graph, *, design, steps: int, h_ns: int, every: int, window: int, ack_every: int,
                 early_exchange: bool, maps=None) -> dict[str, Any]:
    """The ``node`` section for scenario ``s``, its containment ``graph`` and ``design`` (``maps``: the run's
    :func:`cosim.build.zoh_maps`, computed here when not given)."""
    from cosim.build import build_laws, zoh_maps
    from cosim.multirate import agent_h

    maps = zoh_maps(s, design) if maps is None else maps
    laws = build_laws(s, design, graph, maps)

    m = s.model_matrices()
    n, p = np.asarray(m["B"]).shape
    agents: dict[str, Any] = {}
    out_nbrs: dict[str, list[str]] = {i: [] for i in s.agent_names}
    for i in s.agent_names:
        for j, _w in graph.in_neighbors(i):
            out_nbrs[str(j)].append(i)
    from cosim.build import measures_state

    for i in s.agent_names:
        plant = _plant_entry(s, i, maps[i]["plant"])
        state_out = measures_state(s, i)
        q = n if state_out else len(plant["C"]) if "C" in plant else int(np.asarray(m["C"]).shape[0])
        role = "follower" if i in s.followers else "leader"
        ctl_rec = [[sig, dim] for sig, dim in controller_record_layout(s.spec.law.kind, role, p, n)]
        agents[i] = {
            "role": role,
            "plant": plant,
            "n_states": int(n), "n_inputs": int(p), "n_outputs": int(q), "exchange_dim": int(n),
            "in_neighbors": [[str(j), float(w)] for j, w in graph.in_neighbors(i)],
            "out_neighbors": out_nbrs[i],
            "records": {"plant": [[sig, dim] for sig, dim in plant_record_layout(q, n)], "controller": ctl_rec},
            # "state": the plant node publishes its state x_i as y_i (a leader with law.leader_feedback = "state")
            "measurement": "state" if state_out else "output",
            "law": _law_entry(s, laws[i], agent_h(s, i)),  # its maps over its own period (cosim.multirate)
            "period": s.period_of(i), "phase": s.phase_of(i),
        }
        rate_maps = _rate_maps(s, laws[i], i)
        if rate_maps:  # only with a rate window of another period: every other CONFIG stays as it was
            agents[i]["rate_maps"] = rate_maps
    return {"format": NODE_SECTION_FORMAT, "steps": int(steps), "h_ns": int(h_ns), "every": int(every),
            "window": int(window), "ack_every": int(ack_every), "early_exchange": bool(early_exchange),
            "heartbeat_s": HEARTBEAT_S, "agents": agents}


__all__ = ["HEARTBEAT_S", "LAW_KEYS", "NODE_SECTION_FORMAT", "node_section"]
