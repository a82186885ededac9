"""The reference run the node under test is compared with: the project's own plants and laws."""

from __future__ import annotations

import numpy as np


class Reference:
    """Every agent's y, v, u, x (and d) at every step 0..N, with the project's plants and laws in
    the in-process order (``docs/ARCHITECTURE.md``, steps 1-5), through the step driver's participants
    (:mod:`cosim.stepping`)."""

    def __init__(self, s) -> None:
        from cosim.build import build_design, build_graph, build_laws, build_plants
        from cosim.scenario import ADAPTIVE_LAWS
        from cosim.lockstep.participants import make_controllers, make_plant_participant

        self.s = s
        self.graph = build_graph(s)
        self.design = build_design(s, self.graph)
        laws = build_laws(s, self.design, self.graph)
        ctrls = make_controllers(s, self.design, self.graph, laws)
        self.neighbors = {a: tuple(ctrls[a].neighbors) for a in s.agent_names}
        self.adaptive = {a: s.spec.law.kind in ADAPTIVE_LAWS and "d" in laws[a].internals() for a in s.agent_names}
        names = s.agent_names
        N, h_ns = s.steps, s.h_ns
        self.N, self.h_ns = N, h_ns
        plants = build_plants(s)
        parts = {a: make_plant_participant(s, plants[a]) for a in names}
        self.y: dict[str, list[np.ndarray]] = {a: [] for a in names}
        self.v: dict[str, list[np.ndarray]] = {a: [] for a in names}
        self.u: dict[str, list[np.ndarray]] = {a: [] for a in names}
        self.x: dict[str, list[np.ndarray | None]] = {a: [] for a in names}
        self.d: dict[str, list[float]] = {a: [] for a in names}
        try:
            for p in plants.values():
                p.reset()
            for k in range(N + 1):
                t = k * h_ns * 1e-9
                Y, V, U = {}, {}, {}
                for a in names:
                    Y[a] = parts[a].outputs()
                    V[a] = ctrls[a].exchanged(Y[a])
                    self.y[a].append(np.array(Y[a], dtype=float))
                    self.v[a].append(np.array(V[a], dtype=float))
                for a in names:
                    U[a] = ctrls[a].command(t, Y[a], [V[j] for j in self.neighbors[a]])
                    self.u[a].append(np.array(U[a], dtype=float).ravel())
                    st = plants[a].get_state() if plants[a].n_states else None
                    self.x[a].append(None if st is None else np.array(st, dtype=float))
                    self.d[a].append(float(ctrls[a].internals()["d"]) if self.adaptive[a] else 0.0)
                if k == N:
                    break
                for a in names:
                    parts[a].set_inputs(U[a])
                    parts[a].step(k * h_ns, h_ns)
                    ctrls[a].advance(h_ns * 1e-9, Y[a], U[a])
        finally:
            for p in plants.values():
                p.close()


__all__ = ["Reference"]
