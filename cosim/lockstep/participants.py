"""The per-agent participants every runner steps (docs/ARCHITECTURE.md, Jacobi lockstep).

One macro step k of agent i is, in every runner (in process, distributed nodes, replay):

1. plant participant: ``y = plant.outputs()`` (``y_i(t_k)``);
2. controller participant: ``v = ctrl.exchanged(y)`` (sent to the out-neighbours);
3. controller participant: ``u = ctrl.command(t_k, y, V)`` with ``V`` the values received from
   ``ctrl.neighbors`` (in that order);
4. record (at logging steps; :func:`check_finite` first);
5. ``plant.set_inputs(u); plant.step(t_k_ns, h_ns); ctrl.advance(h, y, u)``.

The participants take and return Python floats (the laws' ``*_values`` API, tuples): numpy calls on
2-vectors cost more than their arithmetic. Without manipulators a participant's methods *are* the law's
and the plant's bound methods (no wrapper: the in-process speed); with manipulators
(:mod:`cosim.manipulators`) they are wrappers applying them, with the same calls in every runner, so a
manipulated run gives the same log in process and distributed.
"""

from __future__ import annotations

import math
import operator
from collections.abc import Callable, Iterable, Sequence
from typing import Any

import numpy as np

from controllers.laws import AgentLaw
from cosim.errors import CosimError
from cosim.manipulators.base import kind_of

__all__ = ["ControllerParticipant", "DivergenceError", "PlantParticipant", "check_finite", "gather",
           "in_neighbors", "make_controllers", "make_plant_participant", "union_graph"]


class DivergenceError(CosimError, RuntimeError):
    """A signal became non-finite: names the agent, the signal and the step (every runner raises it)."""


def check_finite(agent: str, k: int, t: float, y: Any = None, u: Any = None, x: Any = None, d: Any = None,
                 internals: Iterable[tuple[str, Any]] = ()) -> None:
    """Raise :class:`DivergenceError` if a recorded signal is not finite (``d``: the adaptive gain;
    ``internals``: other logged internal states, ``(name, value)``)."""
    # one sum per signal: it is non-finite exactly when an entry is (or the loop overflowed)
    for sig, val in (("y", y), ("u", u), ("x", x)):
        if val is not None and not math.isfinite(sum(val)):
            raise DivergenceError(f"agent {agent}: {sig} is not finite at step {k} (t = {t:g} s): the loop "
                                  "diverged (macro step too large for the law's gain?)")
    if d is not None and not math.isfinite(d):
        raise DivergenceError(f"agent {agent}: adaptive gain d is not finite at step {k} (t = {t:g} s)")
    for name, val in internals:
        if not math.isfinite(val):
            what = "adaptive gain d" if name == "d" else f"internal state {name}"
            raise DivergenceError(f"agent {agent}: {what} is not finite at step {k} (t = {t:g} s)")


def gather(idx: list[int]) -> Callable[[Sequence], tuple]:
    """``V -> (V[j] for j in idx)`` as one C call (the neighbours' exchanged values, in law order)."""
    if not idx:  # a leader
        return lambda V: ()
    if len(idx) == 1:
        j = idx[0]
        return lambda V: (V[j],)
    return operator.itemgetter(*idx)


def output_values(plant: Any) -> Callable[[], object]:
    """The plant's outputs as Python floats: its tuple fast path if it has one, else the Plant API's array
    as a list (the laws' arithmetic then stays on floats, not numpy scalars)."""
    fast = getattr(plant, "output_values", None)
    if fast is not None:
        return fast
    get = plant.get_outputs
    return lambda: get().tolist()


def state_values(plant: Any) -> Callable[[], object]:
    if not plant.n_states:
        return lambda: None
    fast = getattr(plant, "state_values", None)
    if fast is not None:
        return fast
    get = plant.get_state

    def state() -> list[float] | None:
        x = get()
        return None if x is None else np.asarray(x, dtype=float).tolist()

    return state


class PlantParticipant:
    """One agent's plant in the lockstep: ``outputs()``, ``state()``, ``set_inputs(u)``, ``step(t_ns, h_ns)``.

    With manipulators on ``u_i`` (delay, loss, drop-out) the input as it arrives is shaped at ``step``;
    a ``fault`` manipulator on the plant fires at the start of its step."""

    def __init__(self, plant: Any, manip: Any = None) -> None:
        self.plant = plant
        self.name = plant.name
        self.outputs = output_values(plant)
        self.state = state_values(plant)
        self._wire = manip.u_in if manip is not None else None
        self._fault = manip.plant_fault if manip is not None else None
        self._u = None
        self.set_inputs: Callable[[Any], None]
        self.step: Callable[[int, int], None]
        if self._wire is None and self._fault is None:
            self.set_inputs = plant.set_inputs
            self.step = plant.step
        else:
            self.set_inputs = self._set_inputs
            self.step = self._step

    def _set_inputs(self, u) -> None:
        self._u = u

    def _step(self, t_ns: int, h_ns: int) -> None:
        k = t_ns // h_ns
        if self._fault is not None and self._fault.step == k:
            self._fault.fire()
        u = self._u
        if self._wire is not None:
            u = self._wire(k, u)
        self.plant.set_inputs(u)
        self.plant.step(t_ns, h_ns)


class ControllerParticipant:
    """One agent's controller in the lockstep: ``exchanged(y)``, ``command(t, y, V)``, ``advance(h, y, u)``.

    ``neighbors`` lists every agent whose value it receives (with switching graphs: the union over the
    graphs); ``V`` is in that order. ``law`` is the active law (the scenario's graph, or the switching
    graph of the step, its internal state carried over at a switch). Without manipulators the three
    methods are the law's own (no wrapper)."""

    def __init__(self, laws: Sequence[AgentLaw], h: float, manip: Any = None,
                 schedule: Sequence[tuple[int, int | None, int]] = (),
                 neighbors: Sequence[str] | None = None) -> None:
        base = laws[0]
        self.laws = list(laws)
        self.law = base
        self.agent, self.role = base.agent, base.role
        self.exchange_dim = base.exchange_dim
        self.neighbors: tuple[str, ...] = tuple(neighbors) if neighbors is not None else tuple(base.neighbors)
        self.k = 0  # the step in progress (wrappers only)
        self._g = 0
        self._schedule = [s for s in schedule if len(self.laws) > 1]
        # per graph: the law's neighbours picked out of self.neighbors (None: the same order)
        self._pick: list[Callable | None] = []
        for law in self.laws:
            idx = [self.neighbors.index(j) for j in law.neighbors]
            self._pick.append(None if idx == list(range(len(self.neighbors))) else gather(idx))
        self._ywire = manip.y if manip is not None else None
        self._uwire = manip.u_out if manip is not None else None
        vw = manip.v if manip is not None else {}
        self._vwires = [vw.get(j) for j in self.neighbors] if any(vw.get(j) for j in self.neighbors) else None
        self._fault = manip.controller_fault if manip is not None else None
        self._v_uses_y = type(base).exchanged_values is AgentLaw.exchanged_values  # state feedback: v = y
        self._seen_k, self._seen = -1, None
        plain = (self._ywire is None and self._uwire is None and self._vwires is None and self._fault is None
                 and not self._schedule and self._pick[0] is None)
        self.exchanged: Callable[[Any], Any]
        self.command: Callable[[float, Any, Any], Any]
        self.advance: Callable[[float, Any, Any], None]
        self.idle: Callable[[Any, Any], None] | None = None  # a step the controller skips (multi-rate)
        if plain:
            self.exchanged = base.exchanged_values
            self.command = base.command_values
            self.advance = base.advance_values
        else:
            self.exchanged = self._exchanged
            self.command = self._command
            self.advance = self._advance
            self.idle = self._idle

    def internals(self) -> dict[str, Any]:
        return self.law.internals()

    def _switch(self, k: int) -> None:
        g = 0
        for k0, k1, gi in self._schedule:
            if k >= k0 and (k1 is None or k < k1):
                g = gi
                break
        if g != self._g:
            new = self.laws[g]
            new.set_state(self.law.get_state())  # the controller's own state carries over (v_i, d_i)
            self.law, self._g = new, g

    def _see(self, y):
        """``y_i`` as it reaches the controller (once per step: wires hold state)."""
        if self._ywire is None or y is None:
            return y
        k = self.k
        if self._seen_k != k:
            self._seen_k, self._seen = k, self._ywire(k, y)
        return self._seen

    def _exchanged(self, y):
        self._switch(self.k)
        return self.law.exchanged_values(self._see(y) if self._v_uses_y else y)

    def _command(self, t: float, y, V) -> tuple[float, ...]:
        k = self.k
        if self._fault is not None and self._fault.step == k:
            self._fault.fire()
        self._switch(k)
        vw = self._vwires
        if vw is not None:
            V = [v if w is None else w(k, v) for w, v in zip(vw, V, strict=True)]
        pick = self._pick[self._g]
        if pick is not None:
            V = pick(V)
        u = self.law.command_values(t, self._see(y), V)
        if self._uwire is not None:
            u = self._uwire(k, u)
        return u

    def _advance(self, h: float, y, u) -> None:
        self.law.advance_values(h, self._see(y), u)
        self.k += 1

    def _idle(self, y, V) -> None:
        """Base step ``self.k`` at which a multi-rate controller does not act (:class:`cosim.multirate.HeldController`
        calls it instead of ``command``): the manipulators see the step as at every base step -- the fault fires,
        the graph switches, the wires of ``V`` and ``y`` take the values as sent (they hold state: a delay's
        history, a loss's last value) -- and the law does nothing (docs/MANIPULATORS.md, Multi-rate agents)."""
        k = self.k
        if self._fault is not None and self._fault.step == k:
            self._fault.fire()
        self._switch(k)
        vw = self._vwires
        if vw is not None:
            for w, v in zip(vw, V, strict=True):
                if w is not None:
                    w(k, v)
        self._see(y)


def in_neighbors(s: Any, graph: Any) -> dict[str, tuple[str, ...]]:
    """Every agent's senders of v: the scenario graph's in-neighbours, then those only a switching graph
    adds (a distributed controller subscribes to all of them)."""
    out = {i: tuple(j for j, _w in graph.in_neighbors(i)) for i in s.agent_names}
    for m in s.spec.manipulators:
        if not kind_of(m).switches_graph or m.graph is None:
            continue
        for a, b in m.graph.directed_edges():
            if a not in out[b]:
                out[b] = out[b] + (a,)
    return out


def union_graph(s: Any, graph: Any) -> Any:
    """The scenario graph with every switching graph's edges added (who may ever send to whom)."""
    if not any(kind_of(m).switches_graph for m in s.spec.manipulators):
        return graph
    from controllers.graph import ContainmentGraph

    edges = [(j, i) for i, nb in in_neighbors(s, graph).items() for j in nb]
    return ContainmentGraph(s.followers, s.leaders, edges, check=False)


def make_controllers(s: Any, design: Any, graph: Any, laws: dict[str, AgentLaw],
                     agents: Sequence[str] | None = None, maps: Any = None) -> dict[str, ControllerParticipant]:
    """The controller participants of ``agents`` (default all): the laws of the scenario's graph, plus
    one law per switching graph for each follower (built with the ZOH ``maps``, ``cosim.build.zoh_maps``),
    and their manipulators."""
    from controllers.graph import ContainmentGraph
    from cosim.build import build_laws
    from cosim.manipulators import Manipulation
    from cosim.multirate import wrap_controllers  # cosim.multirate loads cosim.lockstep (its rules) first

    agents = list(agents) if agents is not None else list(s.agent_names)
    h = s.h_ns * 1e-9
    if not s.spec.manipulators:
        plain = {i: ControllerParticipant([laws[i]], h) for i in agents}
        return wrap_controllers(s, plain) if s.multirate else plain
    nbrs = in_neighbors(s, graph)
    manip = Manipulation(s, {i: nb for i, nb in nbrs.items()})
    schedule = manip.graph_schedule()
    per_graph = [laws]
    for _idx, m in manip.switching:
        assert m.graph is not None  # a switching manipulator names its graph (scenario validation)
        g = ContainmentGraph(s.followers, s.leaders, m.graph.directed_edges(), check=False)
        per_graph.append(build_laws(s, design, g, maps))
    out = {}
    for i in agents:
        # a leader receives from no one: one law whatever the graph
        chain = [graph_laws[i] for graph_laws in per_graph] if laws[i].role == "follower" else [laws[i]]
        out[i] = ControllerParticipant(chain, h, manip.for_agent(i), schedule, nbrs[i])
    # multi-rate agents and rate manipulators: the held wrapper outside, so the manipulators see every base step
    # (ControllerParticipant.idle); nothing wrapped when every agent acts at every step
    return wrap_controllers(s, out)


def make_plant_participant(s: Any, plant: Any, graph: Any = None) -> PlantParticipant:
    """The plant participant of ``plant`` with the scenario's manipulators on its input."""
    if not s.spec.manipulators:
        return PlantParticipant(plant)
    from cosim.manipulators import Manipulation

    return PlantParticipant(plant, Manipulation(s, {}).for_agent(plant.name))
