"""The reference run the node under test is compared with: the project's own plants and laws."""

from __future__ import annotations

from typing import Any

import numpy as np

from cosim.lockstep.rules import logged_internals


class Reference:
    """Every agent's y, v, u, x (and d) at every step 0..N, with the project's plants and laws in
    the in-process order (``docs/ARCHITECTURE.md``, steps 1-5): the lockstep's one loop
    (:func:`cosim.lockstep.run_steps`, recording every step) over the participants of every runner.

    ``logged[a]``: the internal states agent a's controller records (:func:`cosim.lockstep.rules.logged_internals`);
    ``adaptive[a]``: it records the adaptive gain ``d`` (``d[a]``; 0.0 for the others)."""

    def __init__(self, s: Any) -> None:
        from cosim.build import build_design, build_graph, build_laws, build_plants
        from cosim.lockstep import LoopState, lane, run_steps
        from cosim.lockstep.participants import make_controllers, make_plant_participant

        self.s = s
        self.graph = build_graph(s)
        self.design = build_design(s, self.graph)
        laws = build_laws(s, self.design, self.graph)
        ctrls = make_controllers(s, self.design, self.graph, laws)
        names = s.agent_names
        self.kind: str = s.spec.law.kind
        self.roles = {a: laws[a].role for a in names}
        self.neighbors = {a: tuple(ctrls[a].neighbors) for a in names}
        self.logged = {a: logged_internals(self.kind, self.roles[a]) for a in names}
        self.adaptive = {a: "d" in self.logged[a] for a in names}
        N, h_ns = s.steps, s.h_ns
        self.N, self.h_ns = N, h_ns
        plants = build_plants(s)
        self.y: dict[str, list[np.ndarray]] = {a: [] for a in names}
        self.v: dict[str, list[np.ndarray]] = {a: [] for a in names}
        self.u: dict[str, list[np.ndarray]] = {a: [] for a in names}
        self.x: dict[str, list[np.ndarray | None]] = {a: [] for a in names}
        self.d: dict[str, list[float]] = {a: [] for a in names}
        self._plants, self._ctrls = plants, ctrls
        parts = {a: make_plant_participant(s, plants[a]) for a in names}
        try:
            for p in plants.values():
                p.reset()
            index = {a: i for i, a in enumerate(names)}
            lanes = [lane(index[a], parts[a], ctrls[a], [index[j] for j in self.neighbors[a]]) for a in names]
            n = s.model_matrices()["A"].shape[0]
            run_steps(lanes, LoopState(len(names), n), steps=N, h_ns=h_ns, every=1, observer=self)
        finally:
            for p in plants.values():
                p.close()

    def recorded(self, k: int, t_ns: int, t: float, Y: list[Any], V: list[Any], U: list[Any]) -> None:
        """The loop's observer: keep every agent's signals of step ``k``."""
        for i, a in enumerate(self.s.agent_names):
            self.y[a].append(np.array(Y[i], dtype=float))
            self.v[a].append(np.array(V[i], dtype=float))
            self.u[a].append(np.array(U[i], dtype=float).ravel())
            plant = self._plants[a]
            st = plant.get_state() if plant.n_states else None
            self.x[a].append(None if st is None else np.array(st, dtype=float))
            self.d[a].append(float(self._ctrls[a].internals()["d"]) if self.adaptive[a] else 0.0)


__all__ = ["Reference"]
