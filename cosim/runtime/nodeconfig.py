"""The ``node`` section of the CONFIG reply: what a node written in any language needs, and no more.

A node need not parse the scenario (``spec``, ``source_text``) to join a run: the ``node`` section
holds the run's figures (steps, macro step, decimation, window, ACK cadence, heartbeat period) and,
per agent, the plant model, x0, signal sizes, graph neighbours and record layouts. Its layout is
specified in ``docs/PROTOCOL.md`` (section CONFIG) and is versioned by ``"format"``; keys are only
ever added.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from cosim.runtime.host import HEARTBEAT_S  # the heartbeat period of every host process

NODE_SECTION_FORMAT = 1


def _plant_entry(s, name: str) -> dict[str, Any]:
    from cosim.build import measures_state
    from cosim.plants.factory import effective_model

    a = s.agent(name)
    spec = a.plant
    m = effective_model(spec, s.model_matrices())
    if measures_state(s, name):  # a leader measuring its own state (law.leader_feedback = "state"): y = x
        n, p = np.asarray(m["B"]).shape
        m = {**m, "C": np.eye(n), "D": np.zeros((n, p))}
    entry: dict[str, Any] = {"type": spec.type}
    if spec.type == "statespace":
        entry.update({k: np.asarray(m[k], dtype=float).tolist() for k in ("A", "B", "C", "D")})
    else:  # an FMU: its own file (a third-party plant node is told what the project's node would run)
        entry.update({"builtin": spec.builtin, "path": spec.path, "source": spec.source, "fmi": spec.fmi})
    entry["x0"] = [float(v) for v in a.x0]
    return entry


def node_section(s, graph, *, steps: int, h_ns: int, every: int, window: int, ack_every: int,
                 early_exchange: bool) -> dict[str, Any]:
    """The ``node`` section for scenario ``s`` and its containment ``graph``."""
    from cosim.scenario import ADAPTIVE_LAWS

    adaptive = s.spec.law.kind in ADAPTIVE_LAWS  # followers' controllers then record the gain d
    m = s.model_matrices()
    n, p = np.asarray(m["B"]).shape
    agents: dict[str, Any] = {}
    out_nbrs: dict[str, list[str]] = {i: [] for i in s.agent_names}
    for i in s.agent_names:
        for j, _w in graph.in_neighbors(i):
            out_nbrs[str(j)].append(i)
    from cosim.build import measures_state

    for i in s.agent_names:
        plant = _plant_entry(s, i)
        state_out = measures_state(s, i)
        q = n if state_out else len(plant["C"]) if "C" in plant else int(np.asarray(m["C"]).shape[0])
        ctl_rec = [["u", int(p)], ["v", int(n)]] + ([["d", 1]] if adaptive and i in s.followers else [])
        agents[i] = {
            "role": "follower" if i in s.followers else "leader",
            "plant": plant,
            "n_states": int(n), "n_inputs": int(p), "n_outputs": int(q), "exchange_dim": int(n),
            "in_neighbors": [[str(j), float(w)] for j, w in graph.in_neighbors(i)],
            "out_neighbors": out_nbrs[i],
            "records": {"plant": [["y", int(q)], ["x", int(n)]], "controller": ctl_rec},
            # "state": the plant node publishes its state x_i as y_i (a leader with law.leader_feedback = "state")
            "measurement": "state" if state_out else "output",
        }
    return {"format": NODE_SECTION_FORMAT, "steps": int(steps), "h_ns": int(h_ns), "every": int(every),
            "window": int(window), "ack_every": int(ack_every), "early_exchange": bool(early_exchange),
            "heartbeat_s": HEARTBEAT_S, "agents": agents}


__all__ = ["HEARTBEAT_S", "NODE_SECTION_FORMAT", "node_section"]
