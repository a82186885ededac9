"""Manipulators: pieces that only intervene in a run (libcosim's fourth noun), declared in the scenario.

A manipulator acts on a *wire*, the path of one signal from its sender to its receiver, at macro step k:

* ``y`` of agent i: plant i -> controller i (the measurement);
* ``u`` of agent i: controller i -> plant i (the command);
* ``v`` on edge j -> i: controller j -> controller i (the exchanged value).

Wire manipulators run at the receiver, in the order the scenario lists them: ``delay`` (the value sent
``n`` steps earlier arrives), ``loss`` (a message is lost with probability p; the receiver holds the
last value it received), ``dropout`` (controller i sends nothing: its plant holds its last input, its
out-neighbours hold its last v_i), ``noise`` (seeded Gaussian added to y). ``saturation`` and
``quantization`` shape the command u as the controller emits it (the actuator's limits: the logged u
and the u the controller's observer uses are the shaped ones). ``switching`` replaces the graph over a
window (the laws use the active graph's neighbours and weights). ``fault`` makes a node fail (raise,
hang, or kill its process) at a step: the failure-detection tests' fault injection.

Everything here is pure (no I/O, no Zenoh): the lockstep participants (:mod:`cosim.lockstep.participants`) applies it the same
way in every runner, so a manipulated run gives the same log in process and distributed. Random draws
are counter based -- a hash of (scenario seed, manipulator index, wire, step, component) -- so they do
not depend on the order in which processes compute. docs/MANIPULATORS.md describes each kind.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from cosim.errors import CosimError
from cosim.scenario import ManipulatorSpec

NS_PER_S = 1_000_000_000


# parameters each kind requires / accepts (validation names the key)
_PARAMS = {"delay": ({"n"}, {"agents", "edges", "signal"}), "loss": ({"p"}, {"agents", "edges", "signal"}),
           "dropout": (set(), {"agents"}), "noise": ({"sigma"}, {"agents", "signal"}),
           "saturation": ({"limit"}, {"agents", "signal"}), "quantization": ({"quantum"}, {"agents", "signal"}),
           "switching": ({"graph"}, set()), "fault": ({"action", "role", "step"}, {"agents"})}
_ALL_PARAMS = {"n", "p", "sigma", "limit", "quantum", "graph", "action", "role", "step"}
_SIGNAL_OF = {"noise": "y", "saturation": "u", "quantization": "u"}


def manipulator_problems(spec) -> list[str]:
    """``manipulators[i].key: reason`` for every problem of the scenario's manipulators (file prefix added
    by the caller). ``spec`` is a validated :class:`cosim.scenario.ScenarioModel`."""
    out: list[str] = []
    names = [a.name for a in spec.agents]
    followers = [a.name for a in spec.agents if a.role == "follower"]
    leaders = [a.name for a in spec.agents if a.role == "leader"]
    edges = set(spec.graph.directed_edges())
    for m in spec.manipulators:
        if m.kind == "switching" and m.graph is not None:
            edges |= set(m.graph.directed_edges())
    switch_windows: list[tuple[int, float, float]] = []
    for i, m in enumerate(spec.manipulators):
        at = f"manipulators[{i}]"
        need, targets = _PARAMS[m.kind]
        for key in sorted(need):
            if getattr(m, key) is None:
                out.append(f"{at}.{key}: a {m.kind!r} manipulator needs {key}")
        for key in sorted(_ALL_PARAMS - need):
            if getattr(m, key) is not None:
                out.append(f"{at}.{key}: not a parameter of a {m.kind!r} manipulator")
        for key in ("agents", "edges", "signal"):
            if getattr(m, key) is not None and key not in targets:
                out.append(f"{at}.{key}: a {m.kind!r} manipulator does not take {key}")
        w = m.window
        if len(w) not in (1, 2):
            out.append(f"{at}.window: give [t_start] or [t_start, t_end] in seconds, got {len(w)} numbers")
        elif w[0] < 0 or (len(w) == 2 and w[1] <= w[0]):
            out.append(f"{at}.window: needs 0 <= t_start < t_end, got {w}")
        if m.agents is not None:
            unknown = [a for a in m.agents if a not in names]
            if unknown:
                out.append(f"{at}.agents: unknown agents {unknown} (agents are {names})")
            if not m.agents:
                out.append(f"{at}.agents: empty (omit it to mean every agent)")
        if m.edges is not None:
            bad = [list(e) for e in m.edges if tuple(e) not in edges]
            if bad:
                out.append(f"{at}.edges: {bad} are not edges [from, to] of the graph")
            if m.agents is not None:
                out.append(f"{at}.edges: give agents or edges, not both")
            if m.signal not in (None, "v"):
                out.append(f"{at}.signal: an edge carries the exchanged value v, not {m.signal!r}")
        if m.kind in ("delay", "loss") and m.edges is None and m.signal is None:
            out.append(f"{at}.signal: give signal = 'y' | 'u' | 'v' or edges = [[from, to], ...]")
        if m.kind in _SIGNAL_OF and m.signal not in (None, _SIGNAL_OF[m.kind]):
            out.append(f"{at}.signal: a {m.kind!r} manipulator acts on {_SIGNAL_OF[m.kind]}, not {m.signal!r}")
        if m.kind == "fault":
            if m.agents is None or len(m.agents) != 1:
                out.append(f"{at}.agents: a fault names exactly one agent")
        if m.kind == "switching" and m.graph is not None:
            g_edges = m.graph.directed_edges()
            unknown = sorted({x for e in g_edges for x in e if x not in names})
            if unknown:
                out.append(f"{at}.graph: edges name unknown agents {unknown}")
                continue
            into = sorted({b for _a, b in g_edges if b in leaders})
            if into:
                out.append(f"{at}.graph: edges into leaders {into} (a leader receives from no one)")
            lonely = [f for f in followers if not any(b == f for _a, b in g_edges)]
            if lonely:
                out.append(f"{at}.graph: followers {lonely} have no in-neighbour; every follower's law needs one")
            end = w[1] if len(w) == 2 else math.inf
            for j, s0, s1 in switch_windows:
                if w[0] < s1 and s0 < end:
                    out.append(f"{at}.window: overlaps the window of switching manipulators[{j}]")
            switch_windows.append((i, w[0], end))
    return out


def assumption1_warnings(s) -> list[str]:
    """Switching graphs that do not satisfy Assumption 1 (flagged, not refused: the point of the study)."""
    from controllers.errors import GraphError
    from controllers.graph import ContainmentGraph

    out = []
    for i, m in enumerate(s.spec.manipulators):
        if m.kind != "switching":
            continue
        try:
            ContainmentGraph(s.followers, s.leaders, m.graph.directed_edges())
        except GraphError as exc:
            probs = list(getattr(exc, "problems", [str(exc)]))
            why = probs[0] + (f"; {len(probs) - 1} more problem(s)" if len(probs) > 1 else "")
            out.append(f"manipulators[{i}] (switching): the graph over {window_text(m)} does not satisfy "
                       f"Assumption 1 ({why}): containment is not guaranteed there")
    return out


def horizon_warnings(s) -> list[str]:
    """Manipulators that cannot act in this run: a window that starts at or after t_end, a fault whose step is
    past the last step (a scenario's horizon is often shortened with ``--t-end``, so a warning, not an error)."""
    out = []
    horizon = s.steps * s.h_ns
    for i, m in enumerate(s.spec.manipulators):
        if m.kind == "fault":
            if m.step is not None and m.step >= s.steps:
                out.append(f"manipulators[{i}] ({describe(m)}): step {m.step} is at or after the run's last step "
                           f"({s.steps - 1}, t_end = {s.spec.run.t_end:g} s): it never fires")
        elif window_ns(m)[0] >= horizon:
            out.append(f"manipulators[{i}] ({m.kind}): its window {window_text(m)} starts at or after the run's "
                       f"t_end = {s.spec.run.t_end:g} s: it never acts")
    return out


def window_ns(m: ManipulatorSpec) -> tuple[int, int | None]:
    w = m.window
    return round(w[0] * NS_PER_S), (round(w[1] * NS_PER_S) if len(w) == 2 else None)


def window_text(m: ManipulatorSpec) -> str:
    w = m.window
    return f"[{w[0]:g}, {w[1]:g}] s" if len(w) == 2 else f"[{w[0]:g} s, end]"


def target_text(m: ManipulatorSpec) -> str:
    if m.kind == "switching":
        edges = m.graph.directed_edges()
        return f"a graph of {len(edges)} edges"
    if m.kind == "fault":
        return f"{m.role} {m.agents[0]}"
    if m.edges is not None:
        return "edges " + ", ".join(f"{a}->{b}" for a, b in m.edges)
    sig = m.signal or _SIGNAL_OF.get(m.kind) or ("u, v" if m.kind == "dropout" else "")
    who = "agents " + ", ".join(m.agents) if m.agents is not None else "every agent"
    return f"{sig} of {who}" if m.kind != "dropout" else f"controllers {', '.join(m.agents or ['(all)'])}"


def describe(m: ManipulatorSpec) -> str:
    par = {"delay": f"n = {m.n}", "loss": f"p = {m.p}", "noise": f"sigma = {m.sigma}",
           "saturation": f"limit = {m.limit}", "quantization": f"quantum = {m.quantum}",
           "fault": f"action = {m.action}, step = {m.step}", "dropout": "", "switching": ""}[m.kind]
    if m.kind == "switching":
        return f"switching to {target_text(m)}"
    return f"{m.kind} on {target_text(m)}" + (f" ({par})" if par else "")


def windows(s) -> list[dict[str, Any]]:
    """Every manipulator's window, as the log's ``manipulator`` events record it."""
    out = []
    for i, m in enumerate(s.spec.manipulators):
        t0, t1 = window_ns(m)
        if m.kind == "fault":
            t0 = t1 = m.step * s.h_ns
        out.append({"index": i, "manipulator": m.kind, "target": target_text(m), "description": describe(m),
                    "t_start_ns": t0, "t_end_ns": t1 if t1 is not None else s.steps * s.h_ns,
                    "open_end": t1 is None, "agents": list(m.agents) if m.agents else None,
                    "edges": [list(e) for e in m.edges] if m.edges else None})
    return out


def log_windows(log, s) -> None:
    """Write the manipulators' windows to the log: one ``manipulator`` event at each window's start and end
    (``/run/events`` and Foxglove's ``/run/log``), plus a ``warning`` per switching graph failing Assumption 1."""
    horizon = s.steps * s.h_ns
    for w in windows(s):
        if w["manipulator"] == "fault" or w["t_start_ns"] > horizon:
            continue  # a fault names itself when it fires (the run's fault event); a window after the end
        w["t_end_ns"] = min(w["t_end_ns"], horizon)
        fields = {k: v for k, v in w.items() if v is not None}
        log.event(w["t_start_ns"], "manipulator", f"manipulators[{w['index']}] {w['description']}: active",
                  phase="start", **fields)
        log.event(w["t_end_ns"], "manipulator", f"manipulators[{w['index']}] {w['description']}: inactive",
                  phase="end", **fields)
    for msg in assumption1_warnings(s):
        log.event(0, "warning", msg)


# ------------------------------------------------------------------------------------ random draws


def uniform(seed: int, index: int, wire: str, k: int, c: int = 0) -> float:
    """A uniform draw in [0, 1) keyed by (seed, manipulator index, wire, step, component): the same in
    every process and every order of computation (a counter-based generator: BLAKE2b of the key)."""
    d = hashlib.blake2b(f"{seed}:{index}:{wire}:{k}:{c}".encode(), digest_size=8).digest()
    return (int.from_bytes(d, "little") >> 11) * (1.0 / 9007199254740992.0)


def gaussian(seed: int, index: int, wire: str, k: int, c: int = 0) -> float:
    """A standard normal draw (Box-Muller on two keyed uniforms)."""
    u1 = uniform(seed, index, wire, k, 2 * c)
    u2 = uniform(seed, index, wire, k, 2 * c + 1)
    return math.sqrt(-2.0 * math.log1p(-u1)) * math.cos(2.0 * math.pi * u2)


# ------------------------------------------------------------------------------------ wires


class _Op:
    """One manipulator on one wire: ``op(k, value) -> value`` (values are tuples of floats)."""

    def __init__(self, k0: int, k1: int | None) -> None:
        self.k0, self.k1 = k0, k1

    def active(self, k: int) -> bool:
        return k >= self.k0 and (self.k1 is None or k < self.k1)


class _Delay(_Op):
    """The value sent ``n`` steps earlier arrives (before step n: the value of step 0)."""

    def __init__(self, k0, k1, n: int) -> None:
        super().__init__(k0, k1)
        self.n = n
        self.hist: dict[int, Any] = {}

    def __call__(self, k: int, value):
        hist = self.hist
        hist[k] = value
        hist.pop(k - self.n - 1, None)  # only n + 1 values are ever needed
        if not self.active(k):
            return value
        return hist.get(max(0, k - self.n), value)


class _Hold(_Op):
    """Loss (with probability p) or drop-out (always, p = 1): the receiver holds the last value it got."""

    def __init__(self, k0, k1, p: float, seed: int, index: int, wire: str) -> None:
        super().__init__(k0, k1)
        self.p, self.seed, self.index, self.wire = p, seed, index, wire
        self.last = None

    def __call__(self, k: int, value):
        if self.last is not None and self.active(k) and (
                self.p >= 1.0 or uniform(self.seed, self.index, self.wire, k) < self.p):
            return self.last
        self.last = value
        return value


class _Noise(_Op):
    def __init__(self, k0, k1, sigma: float, seed: int, index: int, wire: str) -> None:
        super().__init__(k0, k1)
        self.sigma, self.seed, self.index, self.wire = sigma, seed, index, wire

    def __call__(self, k: int, value):
        if not self.active(k):
            return value
        s, seed, idx, w = self.sigma, self.seed, self.index, self.wire
        return tuple([x + s * gaussian(seed, idx, w, k, c) for c, x in enumerate(value)])


class _Saturate(_Op):
    def __init__(self, k0, k1, limit: float) -> None:
        super().__init__(k0, k1)
        self.limit = limit

    def __call__(self, k: int, value):
        if not self.active(k):
            return value
        lim = self.limit
        return tuple([lim if x > lim else (-lim if x < -lim else x) for x in value])


class _Quantize(_Op):
    def __init__(self, k0, k1, quantum: float) -> None:
        super().__init__(k0, k1)
        self.q = quantum

    def __call__(self, k: int, value):
        if not self.active(k):
            return value
        q = self.q
        return tuple([q * round(x / q) for x in value])


def _chain(ops: list[Callable]) -> Callable | None:
    if not ops:
        return None
    if len(ops) == 1:
        return ops[0]

    def chained(k: int, value):
        for op in ops:
            value = op(k, value)
        return value

    return chained


class InjectedFault(CosimError, RuntimeError):
    """A ``fault`` manipulator with ``action = "raise"`` fired: the run stops there, as meant (the CLI says so in
    one line, exit 1)."""


@dataclass
class Fault:
    """A ``fault`` manipulator for one node: at step ``step`` the node raises, hangs or kills its process."""

    index: int
    action: str
    step: int
    node: str

    def fire(self) -> None:
        if self.action == "kill":
            import os
            import signal

            os.kill(os.getpid(), signal.SIGKILL)
        if self.action == "hang":  # a busy loop: the process stays alive and heartbeats (bounded)
            import time

            t_end = time.monotonic() + 600.0
            while time.monotonic() < t_end:
                pass
        raise InjectedFault(f"injected fault (manipulators[{self.index}]) in {self.node} at step {self.step}")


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
    """The scenario's manipulators, resolved per agent and wire (see the module docstring)."""

    def __init__(self, s, in_neighbors: dict[str, Sequence[str]]) -> None:
        """``in_neighbors[i]``: every sender j of a v to controller i (the union over switching graphs)."""
        self.s = s
        self.specs: list[ManipulatorSpec] = list(s.spec.manipulators)
        self.in_neighbors = in_neighbors
        self.seed = int(s.spec.run.seed)
        self.h_ns = s.h_ns
        self.switching = [(i, m) for i, m in enumerate(self.specs) if m.kind == "switching"]

    def _k(self, m: ManipulatorSpec) -> tuple[int, int | None]:
        t0, t1 = window_ns(m)
        h = self.h_ns
        return -(-t0 // h), (None if t1 is None else -(-t1 // h))  # first step with t_k >= t

    def for_agent(self, i: str) -> AgentManipulation:
        am = AgentManipulation()
        y_ops: list = []
        u_in: list = []
        u_out: list = []
        v_ops: dict[str, list] = {j: [] for j in self.in_neighbors.get(i, ())}
        seed = self.seed
        for idx, m in enumerate(self.specs):
            k0, k1 = self._k(m)
            agents = m.agents
            mine = agents is None or i in agents

            def make(wire: str):
                if m.kind == "delay":
                    return _Delay(k0, k1, m.n)
                if m.kind == "loss":
                    return _Hold(k0, k1, m.p, seed, idx, wire)
                if m.kind == "dropout":
                    return _Hold(k0, k1, 1.0, seed, idx, wire)
                if m.kind == "noise":
                    return _Noise(k0, k1, m.sigma, seed, idx, wire)
                if m.kind == "saturation":
                    return _Saturate(k0, k1, m.limit)
                return _Quantize(k0, k1, m.quantum)

            if m.kind == "fault":
                if agents[0] == i:
                    f = Fault(idx, m.action, m.step, f"{m.role} {i}")
                    if m.role == "plant":
                        am.plant_fault = f
                    else:
                        am.controller_fault = f
                continue
            if m.kind == "switching":
                continue
            if m.kind == "dropout":  # controller j stops sending: u_j to its plant, v_j to everyone
                if mine:
                    u_in.append(make(f"u:{i}"))
                for j in v_ops:
                    if agents is None or j in agents:
                        v_ops[j].append(make(f"v:{j}>{i}"))
                continue
            if m.edges is not None:
                for a, b in m.edges:
                    if b == i and a in v_ops:
                        v_ops[a].append(make(f"v:{a}>{i}"))
                continue
            sig = m.signal or _SIGNAL_OF[m.kind]
            if sig == "y" and mine:
                y_ops.append(make(f"y:{i}"))
            elif sig == "u" and mine:
                (u_out if m.kind in ("saturation", "quantization") else u_in).append(make(f"u:{i}"))
            elif sig == "v":  # the values the agents send (to every out-neighbour)
                for j in v_ops:
                    if agents is None or j in agents:
                        v_ops[j].append(make(f"v:{j}>{i}"))
        am.y, am.u_in, am.u_out = _chain(y_ops), _chain(u_in), _chain(u_out)
        am.v = {j: c for j, ops in v_ops.items() if (c := _chain(ops)) is not None}
        return am

    def graph_schedule(self) -> list[tuple[int, int | None, int]]:
        """``(k0, k1, g)``: steps k0 <= k < k1 use switching graph g (1-based; 0 is the scenario's graph)."""
        return [(*self._k(m), g + 1) for g, (_i, m) in enumerate(self.switching)]

    def refuse_inprocess(self) -> None:
        """Faults that would stop the test process itself (hang, kill) are for node processes only."""
        for idx, m in enumerate(self.specs):
            if m.kind == "fault" and m.action != "raise":
                from cosim.scenario import ScenarioError

                where = str(self.s.path) if self.s.path is not None else "<scenario>"
                raise ScenarioError([f"{where}: manipulators[{idx}].action: {m.action!r} acts on a node process; "
                                     "run it distributed (in process only 'raise' applies)"])


__all__ = ["AgentManipulation", "Fault", "InjectedFault", "Manipulation", "ManipulatorSpec",
           "assumption1_warnings", "describe", "gaussian", "horizon_warnings", "log_windows", "manipulator_problems", "uniform",
           "windows"]
