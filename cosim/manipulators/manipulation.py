"""The scenario's manipulators resolved per agent and wire: :class:`Manipulation` builds, for each agent, the
chains of ops its participants apply (:class:`AgentManipulation`), and the schedule of switching graphs."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from cosim.manipulators.base import Op, Wiring, kind_of, window_ns
from cosim.manipulators.fault import Fault
from cosim.manipulators.spec import ManipulatorSpec
from cosim.specbase import ScenarioError

__all__ = ["AgentManipulation", "Manipulation"]


def _chain(ops: list[Op]) -> Callable | None:
    if not ops:
        return None
    if len(ops) == 1:
        return ops[0]

    def chained(k: int, value: Any) -> Any:
        for op in ops:
            value = op(k, value)
        return value

    return chained


@dataclass
class AgentManipulation:
    """What the manipulators do to one agent's participants (each receiver's wires, built fresh: wires
    hold state)."""

    y: Callable | None = None            # at controller i: y_i as it arrives
    u_in: Callable | None = None         # at plant i: u_i as it arrives
    u_out: Callable | None = None        # at controller i: u_i as it is emitted (saturation, quantization)
    v: dict[str, Callable] = field(default_factory=dict)  # at controller i: v_j as it arrives, per sender j
    plant_fault: Fault | None = None
    controller_fault: Fault | None = None

    @property
    def controller_touched(self) -> bool:
        return bool(self.y or self.u_out or self.v or self.controller_fault)


class Manipulation:
    """The scenario's manipulators, resolved per agent and wire (see the package docstring)."""

    def __init__(self, s: Any, in_neighbors: dict[str, Sequence[str]]) -> None:
        """``in_neighbors[i]``: every sender j of a v to controller i (the union over switching graphs)."""
        self.s = s
        self.specs: list[ManipulatorSpec] = list(s.spec.manipulators)
        self.in_neighbors = in_neighbors
        self.seed = int(s.spec.run.seed)
        self.h_ns = s.h_ns
        self.switching = [(i, m) for i, m in enumerate(self.specs) if kind_of(m).switches_graph]

    def _k(self, m: ManipulatorSpec) -> tuple[int, int | None]:
        t0, t1 = window_ns(m)
        h = self.h_ns
        return -(-t0 // h), (None if t1 is None else -(-t1 // h))  # first step with t_k >= t

    def for_agent(self, i: str) -> AgentManipulation:
        w = Wiring(i, v={j: [] for j in self.in_neighbors.get(i, ())})
        for idx, m in enumerate(self.specs):
            k0, k1 = self._k(m)
            kind_of(m).place(w, m, idx, k0, k1, self.seed)
        am = AgentManipulation(y=_chain(w.y), u_in=_chain(w.u_in), u_out=_chain(w.u_out),
                               plant_fault=w.faults.get("plant"), controller_fault=w.faults.get("controller"))
        am.v = {j: c for j, ops in w.v.items() if (c := _chain(ops)) is not None}
        return am

    def graph_schedule(self) -> list[tuple[int, int | None, int]]:
        """``(k0, k1, g)``: steps k0 <= k < k1 use switching graph g (1-based; 0 is the scenario's graph)."""
        return [(*self._k(m), g + 1) for g, (_i, m) in enumerate(self.switching)]

    def refuse_inprocess(self) -> None:
        """Faults that would stop the test process itself (hang, kill) are for node processes only."""
        for idx, m in enumerate(self.specs):
            why = kind_of(m).inprocess_problem(m)
            if why is not None:
                where = str(self.s.path) if self.s.path is not None else "<scenario>"
                raise ScenarioError([f"{where}: manipulators[{idx}].action: {why}"])
