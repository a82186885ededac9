"""A loopback host: the distributed nodes (:mod:`cosim.runtime.nodes`) run in this process, no Zenoh.

:class:`LoopbackHost` offers the interface a node uses of its host (:class:`cosim.runtime.host.Host`:
``keys``, ``cfg``, ``name``, ``subscribe``, ``publisher``, ``send_node``) and delivers each published
DATA message to the local subscribers through a queue (a trampoline, as the real host does), encoded
and decoded as on the wire. The node messages (ACK) are kept in order and handed to ``on_node_message``;
:meth:`LoopbackHost.grant` plays the scheduler's GRANT. :func:`run_loopback` runs a whole scenario with
it under a granted window, as the scheduler does, and returns every node's records, which equal
:func:`lockstep_records` (the same records from :func:`cosim.lockstep.run_steps`) bit for bit.

:class:`LoopbackTransport` is the other side: what the scheduler (:class:`cosim.runtime.scheduler.Scheduler`)
uses of :class:`cosim.runtime.transport.Transport`, wired to a loopback host, so the real scheduler can
drive real nodes in one process (the mock nodes of scheduler unit tests; no heartbeats, no integrity tags).
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from cosim.errors import CosimError
from cosim.lockstep.loop import LoopState, lane, run_steps
from cosim.lockstep.rules import logged_internals

__all__ = ["LoopbackError", "LoopbackHost", "LoopbackRun", "LoopbackTransport", "lockstep_records", "loopback_config",
           "run_loopback"]

NodeId = tuple[str, str]  # (role, agent)
Records = dict[NodeId, dict[int, np.ndarray]]  # node -> recorded step -> its record (layout of the node)


class LoopbackError(CosimError, RuntimeError):
    """The loopback run could not go on (no node progressed under a new grant, or too many messages)."""


class LoopbackHost:
    """The node-facing interface of :class:`cosim.runtime.host.Host`, delivered in process (see the module
    docstring). ``wire``: DATA values go through :func:`~cosim.runtime.protocol.encode_data` /
    ``decode_data`` (the bytes a remote node gets); otherwise the array itself is delivered."""

    def __init__(self, cfg: Any, name: str = "loopback", *, wire: bool = True,
                 on_node_message: Callable[[str, bytes], None] | None = None) -> None:
        from cosim.runtime import protocol as P

        self.cfg = cfg
        self.name = name
        self.keys = P.Keys(cfg.run_id)
        self.wire = wire
        self.on_node_message = on_node_message
        self.nodes: list[Any] = []
        self.node_messages: list[tuple[str, bytes]] = []
        self._local: dict[str, list[Callable[[str, int, np.ndarray], None]]] = {}
        self._queue: deque[tuple[str, int, np.ndarray]] = deque()

    def subscribe(self, key: str, handler: Callable[[str, int, np.ndarray], None]) -> None:
        """``handler(key, step, values)`` for every DATA message published on ``key``."""
        self._local.setdefault(key, []).append(handler)

    def publisher(self, key: str) -> Callable[[int, np.ndarray], None]:
        """``put(step, values)``: queued for ``key``'s subscribers (delivered by :meth:`drain`)."""
        from cosim.runtime import protocol as P

        queue = self._queue
        encode, decode = P.encode_data, P.decode_data
        wire = self.wire

        def put(step: int, values: np.ndarray) -> None:
            if values.dtype != np.float64 or values.ndim != 1:
                values = np.ascontiguousarray(values, dtype=np.float64).reshape(-1)
            if wire:
                step, values = decode(encode(step, values))
            queue.append((key, step, values))

        return put

    def send_node(self, key: str, payload: bytes) -> None:
        """A node's message to the scheduler (ACK, READY, FAIL): kept, and handed to ``on_node_message``."""
        self.node_messages.append((key, payload))
        if self.on_node_message is not None:
            self.on_node_message(key, payload)

    def drain(self, max_messages: int = 100_000_000) -> int:
        """Deliver the queued messages (and those their handlers publish) in order; the count delivered."""
        queue, local = self._queue, self._local
        n = 0
        while queue:
            key, step, values = queue.popleft()
            for handler in local.get(key, ()):
                handler(key, step, values)
            n += 1
            if n >= max_messages:
                raise LoopbackError(f"{self.name}: more than {max_messages} messages in one drain")
        return n

    def grant(self, k: int) -> None:
        """The scheduler's GRANT of steps up to ``k`` to every node, then deliver what follows."""
        for node in self.nodes:
            node.on_grant(k)
        self.drain()


class _Token:
    def undeclare(self) -> None:
        pass


class _Publisher:
    def __init__(self, put: Callable[[bytes], None]) -> None:
        self.put = put


class LoopbackTransport:
    """What the scheduler uses of :class:`cosim.runtime.transport.Transport` (``publisher``, ``subscribe``,
    ``queryable``, ``watch_liveliness``, ``integrity``), delivered in process to and from the nodes of
    ``host``. A GRANT the scheduler publishes reaches every node (one thread at a time: the scheduler
    publishes from its main thread and its grant sender); a node's message reaches the scheduler's
    subscription at once. ``grants`` lists the GRANTs sent, in order; :meth:`announce` plays the nodes'
    start-up (liveliness tokens, READY)."""

    integrity = None  # no integrity tags in process

    def __init__(self, host: LoopbackHost) -> None:
        self.host = host
        self.grants: list[int] = []
        self.config_reply: Callable[[str], bytes] | None = None
        self._subs: list[tuple[str, Callable[[str, bytes], None]]] = []
        self._alive: list[tuple[str, Callable[[str, bool], None]]] = []
        self._lock = threading.Lock()
        host.on_node_message = self.from_node

    @staticmethod
    def _matches(pattern: str, key: str) -> bool:
        return key.startswith(pattern[:-2]) if pattern.endswith("/**") else key == pattern

    def publisher(self, key: str, remote_only: bool = False) -> _Publisher:
        return _Publisher(lambda payload: self._to_nodes(key, payload))

    def subscribe(self, key: str, callback: Callable[[str, bytes], None]) -> _Token:
        self._subs.append((key, callback))
        return _Token()

    def queryable(self, key: str, reply: Callable[[str], bytes], on_unchallenged: Any = None) -> _Token:
        self.config_reply = reply  # the nodes of a loopback host are configured already
        return _Token()

    def watch_liveliness(self, key: str, callback: Callable[[str, bool], None]) -> _Token:
        self._alive.append((key, callback))
        return _Token()

    def from_node(self, key: str, payload: bytes) -> None:
        """A node's message (ACK, READY, a test's forged one) to the scheduler's subscriptions."""
        for pattern, callback in list(self._subs):
            if self._matches(pattern, key):
                callback(key, payload)

    def token(self, role: str, agent: str, alive: bool = True) -> None:
        """Liveliness token ``alive/<role>/<agent>`` appears (or vanishes) for the scheduler."""
        key = self.host.keys.alive(role, agent)
        for pattern, callback in list(self._alive):
            if self._matches(pattern, key):
                callback(key, alive)

    def announce(self) -> None:
        """Every hosted node: liveliness token, ALIVE, READY (with its record layout), as a host announces."""
        from cosim.runtime import protocol as P

        for node in self.host.nodes:
            self.token(node.role, node.agent)
            node.life.to(P.Phase.ALIVE)
        for node in self.host.nodes:
            node.life.to(P.Phase.READY)
            self.from_node(self.host.keys.node(node.role, node.agent),
                           P.encode_json(P.Kind.READY, -1, node.ready_info()))

    def _to_nodes(self, key: str, payload: bytes) -> None:
        from cosim.runtime import protocol as P

        if key != self.host.keys.grant:
            return
        kind, step, _text = P.decode_text(payload)
        if kind != P.Kind.GRANT:
            return
        with self._lock:  # the nodes are not thread-safe: one delivery at a time, as the host's lock
            self.grants.append(step)
            self.host.grant(step)


def loopback_config(s: Any, *, window: int = 8, ack_every: int = 4, early_exchange: bool = False,
                    run_id: str = "loopback") -> Any:
    """The CONFIG a scheduler would send the nodes of scenario ``s`` (its design, ZOH maps, node section)."""
    from cosim.build import build_design, build_graph, zoh_maps
    from cosim.runinfo import redacted_source
    from cosim.runtime.nodeconfig import node_section
    from cosim.runtime.nodes import RunConfig

    graph = build_graph(s)
    design = build_design(s, graph)
    flow = dict(steps=s.steps, h_ns=s.h_ns, every=s.log_every(), window=window, ack_every=ack_every,
                early_exchange=early_exchange)
    node = node_section(s, graph, design=design, maps=zoh_maps(s, design), **flow)
    return RunConfig(run_id=run_id, spec=s.spec.model_dump(mode="json"), source_text=redacted_source(s),
                     path=str(s.path.resolve()) if s.path is not None else None, design=design.to_dict(),
                     node=node, **flow)


@dataclass
class LoopbackRun:
    """A finished loopback run: every node's records and record layout, and the grants given."""

    records: Records
    layouts: dict[NodeId, list[tuple[str, int]]]
    grants: list[int] = field(default_factory=list)
    acks: dict[NodeId, list[int]] = field(default_factory=dict)  # the steps each node acknowledged, in order


def _collect(run: LoopbackRun, keys: Any) -> Callable[[str, bytes], None]:
    from cosim.runtime import protocol as P

    def on_message(key: str, payload: bytes) -> None:
        node = keys.parse_node(key)
        kind, _count, _step = P.decode_header(payload)
        if kind != P.Kind.ACK:
            return
        last, _timing, steps, recs = P.decode_ack(payload)
        run.acks.setdefault(node, []).append(last)
        book = run.records.setdefault(node, {})
        for i in range(steps.shape[0]):
            book[int(steps[i])] = recs[i].copy()

    return on_message


def run_loopback(s: Any, *, window: int = 8, ack_every: int = 4, wire: bool = True) -> LoopbackRun:
    """Run scenario ``s``'s plant and controller nodes on one :class:`LoopbackHost`, granting (as the
    scheduler) up to ``window`` steps beyond the last step every node acknowledged."""
    from cosim.build import build_graph
    from cosim.runtime import protocol as P
    from cosim.runtime.host import make_nodes

    cfg = loopback_config(s, window=window, ack_every=ack_every)
    run = LoopbackRun(records={}, layouts={})
    host = LoopbackHost(cfg, wire=wire)
    host.on_node_message = _collect(run, host.keys)
    names = list(s.agent_names)
    host.nodes = make_nodes(host, s, build_graph(s), names, names)
    try:
        for node in host.nodes:
            run.layouts[(node.role, node.agent)] = list(node.record_layout)
            for phase in (P.Phase.ALIVE, P.Phase.READY):
                node.life.to(phase)
        granted = -1
        while not all(node.life.phase == P.Phase.DONE for node in host.nodes):
            acked = min(run.acks.get((n.role, n.agent), [-1])[-1] for n in host.nodes)
            target = min(s.steps, acked + window)
            if target <= granted:
                raise LoopbackError(f"no node progressed under grant {granted} (acknowledged through {acked})")
            granted = target
            run.grants.append(granted)
            host.grant(granted)
    finally:
        for node in host.nodes:
            node.close()
    return run


class _Records:
    """The observer of :func:`run_steps` that keeps every node's record in the nodes' layouts (plant:
    ``y``, ``x``; controller: ``u``, ``v``, logged internal states)."""

    def __init__(self, s: Any, parts: dict[str, Any], ctrls: dict[str, Any]) -> None:
        self.agents = [(a, parts[a], ctrls[a], logged_internals(s.spec.law.kind, ctrls[a].role))
                       for a in s.agent_names]
        self.records: Records = {}

    def recorded(self, k: int, t_ns: int, t: float, Y: list[Any], V: list[Any], U: list[Any]) -> None:
        for i, (a, part, ctrl, logged) in enumerate(self.agents):
            y = np.array(Y[i], dtype=float)
            x = part.state()
            self.records.setdefault(("plant", a), {})[k] = np.concatenate((y, x)) if x is not None else y
            parts = [np.asarray(U[i], dtype=float).ravel(), np.asarray(V[i], dtype=float).ravel()]
            if logged:
                now = ctrl.internals()
                parts.append(np.array([float(now[name]) for name in logged]))
            self.records.setdefault(("controller", a), {})[k] = np.concatenate(parts)


def lockstep_records(s: Any) -> Records:
    """Every node's records of scenario ``s`` as :func:`run_steps` computes them (in process: the laws,
    plants and ZOH maps of :func:`cosim.inprocess.run_inprocess`), in the nodes' record layouts."""
    from cosim.build import build_design, build_graph, build_laws, build_plants, zoh_maps
    from cosim.lockstep.participants import make_controllers, make_plant_participant

    graph = build_graph(s)
    design = build_design(s, graph)
    maps = zoh_maps(s, design)
    laws = build_laws(s, design, graph, maps)
    ctrls = make_controllers(s, design, graph, laws, maps=maps)
    plants = build_plants(s, maps)
    names = list(s.agent_names)
    index = {a: i for i, a in enumerate(names)}
    try:
        for p in plants.values():
            p.reset()
        parts = {a: make_plant_participant(s, plants[a]) for a in names}
        lanes = [lane(index[a], parts[a], ctrls[a], [index[j] for j in ctrls[a].neighbors]) for a in names]
        observer = _Records(s, parts, ctrls)
        run_steps(lanes, LoopState(len(names), s.model_matrices()["A"].shape[0]), steps=s.steps, h_ns=s.h_ns,
                  every=s.log_every(), observer=observer)
    finally:
        for p in plants.values():
            p.close()
    return observer.records
