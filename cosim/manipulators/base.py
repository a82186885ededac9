"""What a manipulator kind is: :class:`Kind` (its parameters, its targets, how it reads in the log, what it does
to one agent's wires), the wire operation :class:`Op`, the per-agent :class:`Wiring` being built, and the
registry :data:`KINDS` keyed by ``kind`` (each kind's module registers itself)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, ClassVar

from cosim.manipulators.spec import ManipulatorSpec

NS_PER_S = 1_000_000_000

__all__ = ["KINDS", "CheckContext", "Kind", "NS_PER_S", "Op", "WireKind", "Wiring", "kind_of", "register",
           "window_ns", "window_text"]


def window_ns(m: ManipulatorSpec) -> tuple[int, int | None]:
    w = m.window
    return round(w[0] * NS_PER_S), (round(w[1] * NS_PER_S) if len(w) == 2 else None)


def window_text(m: ManipulatorSpec) -> str:
    w = m.window
    return f"[{w[0]:g}, {w[1]:g}] s" if len(w) == 2 else f"[{w[0]:g} s, end]"


class Op:
    """One manipulator on one wire: ``op(k, value) -> value`` (values are tuples of floats), active on the
    steps ``k0 <= k < k1`` (``k1`` None: to the end)."""

    def __init__(self, k0: int, k1: int | None) -> None:
        self.k0, self.k1 = k0, k1

    def active(self, k: int) -> bool:
        return k >= self.k0 and (self.k1 is None or k < self.k1)

    def __call__(self, k: int, value: Any) -> Any:
        raise NotImplementedError


@dataclass
class Wiring:
    """The wires of receiving agent ``agent`` being built, each a list of ops in the scenario's order; ``v`` per
    sender j of a v to controller ``agent``; ``faults`` by role (``plant``, ``controller``)."""

    agent: str
    y: list[Op] = field(default_factory=list)
    u_in: list[Op] = field(default_factory=list)
    u_out: list[Op] = field(default_factory=list)
    v: dict[str, list[Op]] = field(default_factory=dict)
    faults: dict[str, Any] = field(default_factory=dict)


@dataclass
class CheckContext:
    """What the load-time checks of one manipulator know of the scenario: the agents' names, the followers and
    leaders, every edge of every graph, the windows of the switching manipulators seen so far, and the index
    of the manipulator being checked."""

    names: list[str]
    followers: list[str]
    leaders: list[str]
    edges: set[tuple[str, str]]
    switch_windows: list[tuple[int, float, float]] = field(default_factory=list)
    index: int = 0


class Kind:
    """One manipulator kind. ``needs``: the parameters it requires (it takes no other but ``optional``);
    ``targets``: which of ``agents``, ``edges``, ``signal`` it takes."""

    name: ClassVar[str]
    needs: ClassVar[frozenset[str]] = frozenset()
    optional: ClassVar[frozenset[str]] = frozenset()  # the parameters it takes but does not require
    targets: ClassVar[frozenset[str]] = frozenset()
    switches_graph: ClassVar[bool] = False  # replaces the graph over its window (the laws' neighbours)
    logs_window: ClassVar[bool] = True  # the log marks its window's start and end (``manipulator`` events)

    def problems(self, at: str, m: ManipulatorSpec, ctx: CheckContext) -> list[str]:
        """``manipulators[i].key: reason`` for what only this kind checks (the common checks are done)."""
        return []

    def graph_edges(self, m: ManipulatorSpec) -> list[tuple[str, str]]:
        """The edges this manipulator brings into the run (an edge manipulator may name them)."""
        return []

    def parameter_text(self, m: ManipulatorSpec) -> str:
        return ""

    def target_text(self, m: ManipulatorSpec) -> str:
        raise NotImplementedError

    def describe(self, m: ManipulatorSpec) -> str:
        par = self.parameter_text(m)
        return f"{self.name} on {self.target_text(m)}" + (f" ({par})" if par else "")

    def event_window_ns(self, m: ManipulatorSpec, h_ns: int) -> tuple[int, int | None]:
        """The window the log's ``manipulator`` events record."""
        return window_ns(m)

    def horizon_warning(self, i: int, m: ManipulatorSpec, s: Any) -> str | None:
        """Why this manipulator cannot act within the run's horizon, if it cannot."""
        if window_ns(m)[0] >= s.steps * s.h_ns:
            return (f"manipulators[{i}] ({m.kind}): its window {window_text(m)} starts at or after the run's "
                    f"t_end = {s.spec.run.t_end:g} s: it never acts")
        return None

    def assumption1_warning(self, i: int, m: ManipulatorSpec, s: Any) -> str | None:
        return None

    def inprocess_problem(self, m: ManipulatorSpec) -> str | None:
        """Why this manipulator cannot run in process (it would stop the test process itself), if so."""
        return None

    def place(self, w: Wiring, m: ManipulatorSpec, idx: int, k0: int, k1: int | None, seed: int) -> None:
        """Add this manipulator's ops (active on steps k0 <= k < k1) to the wires of ``w.agent``."""


class WireKind(Kind):
    """A kind acting on the values on wires: ``y`` (plant i -> controller i), ``u`` (controller i -> plant i),
    ``v`` (controller j -> controller i, or named edges). ``signal``: the one signal it acts on, if fixed;
    ``shapes_command``: it shapes u as the controller emits it (the actuator), not as the plant receives it."""

    signal: ClassVar[str | None] = None
    shapes_command: ClassVar[bool] = False

    def op(self, m: ManipulatorSpec, k0: int, k1: int | None, seed: int, idx: int, wire: str) -> Op:
        raise NotImplementedError

    def target_text(self, m: ManipulatorSpec) -> str:
        if m.edges is not None:
            return "edges " + ", ".join(f"{a}->{b}" for a, b in m.edges)
        sig = m.signal or self.signal or ""
        who = "agents " + ", ".join(m.agents) if m.agents is not None else "every agent"
        return f"{sig} of {who}"

    def problems(self, at: str, m: ManipulatorSpec, ctx: CheckContext) -> list[str]:
        if self.signal is not None and m.signal not in (None, self.signal):
            return [f"{at}.signal: a {m.kind!r} manipulator acts on {self.signal}, not {m.signal!r}"]
        return []

    def place(self, w: Wiring, m: ManipulatorSpec, idx: int, k0: int, k1: int | None, seed: int) -> None:
        i, agents = w.agent, m.agents
        if m.edges is not None:
            for a, b in m.edges:
                if b == i and a in w.v:
                    w.v[a].append(self.op(m, k0, k1, seed, idx, f"v:{a}>{i}"))
            return
        sig = m.signal or self.signal
        mine = agents is None or i in agents
        if sig == "y" and mine:
            w.y.append(self.op(m, k0, k1, seed, idx, f"y:{i}"))
        elif sig == "u" and mine:
            (w.u_out if self.shapes_command else w.u_in).append(self.op(m, k0, k1, seed, idx, f"u:{i}"))
        elif sig == "v":  # the values the agents send (to every out-neighbour)
            for j, ops in w.v.items():
                if agents is None or j in agents:
                    ops.append(self.op(m, k0, k1, seed, idx, f"v:{j}>{i}"))


#: every manipulator kind, by its ``kind`` (filled by the kinds' modules, imported by the package)
KINDS: dict[str, Kind] = {}


def register(kind: Kind) -> Kind:
    KINDS[kind.name] = kind
    return kind


def kind_of(m: ManipulatorSpec) -> Kind:
    return KINDS[m.kind]
