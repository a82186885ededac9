"""The plant and controller nodes of a distributed run (the host process that runs them: :mod:`cosim.runtime.host`).

* :class:`PlantNode` owns one :class:`~cosim.plants.base.Plant`; it subscribes to its agent's command
  ``u_i`` (and the scheduler's control keys) and publishes only ``y_i`` (optionally the true state on
  the analysis-only key ``cosim/R/analysis/<i>/x``).
* :class:`ControllerNode` owns one :class:`~controllers.laws.AgentLaw`; it subscribes to its own
  ``y_i`` and to the exchanged values ``v_j`` of its graph in-neighbours, nothing else, and publishes
  ``u_i`` and ``v_i``. :attr:`Node.subscriptions` lists the declared key expressions.

A node performs the Jacobi lockstep of ``docs/ARCHITECTURE.md`` by calling the lockstep's participants
(:mod:`cosim.lockstep.participants`, the same objects :func:`cosim.lockstep.run_steps` calls, manipulators
included: per agent ``exchanged`` -> ``command`` -> record -> ``set_inputs``/``step``/``advance``) and
following its rules (:mod:`cosim.lockstep.rules`: recorded steps, ACK cadence, record layouts), so the
logs agree. Steps are data-driven: a plant
executes step k when ``u_i(t_k)`` arrives, a controller when ``y_i(t_k)`` and every ``v_j(t_k)`` have
arrived. The scheduler only bounds the lead: a plant publishes ``y_i(t_k)`` only for granted
``k <= K`` (see ``docs/PROTOCOL.md``).
"""

from __future__ import annotations

import json
import os
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from cosim.lockstep.participants import ControllerParticipant, PlantParticipant, check_finite
from cosim.lockstep.rules import ack_due, controller_record_layout, is_recorded, logged_internals, plant_record_layout
from cosim.runtime import protocol as P
from cosim.runtime import senders as S

# ------------------------------------------------------------------------------------ configuration


@dataclass
class RunConfig:
    """What every node learns in the CONFIGURE step (JSON reply of ``cosim/R/config``)."""

    run_id: str
    spec: dict[str, Any]  # Scenario.spec.model_dump() (after CLI overrides)
    source_text: str
    path: str | None
    design: dict[str, Any]
    steps: int  # the last step index N: steps 0..N are executed (N records only, no advance)
    h_ns: int
    every: int
    window: int
    ack_every: int
    early_exchange: bool
    publish_state: bool = False
    extra: dict[str, Any] = field(default_factory=dict)
    # the failure detector's figures of this run (docs/PROTOCOL.md, Failure semantics)
    liveness: dict[str, Any] = field(default_factory=dict)
    # what a node in any language needs (cosim.runtime.nodeconfig; docs/PROTOCOL.md, CONFIG)
    node: dict[str, Any] = field(default_factory=dict)
    # protocol 2: the session nonce of this start of the run (32 hex digits), bound into every tag
    session: str = ""

    def to_json(self) -> str:
        return json.dumps(self.__dict__, separators=(",", ":"))

    @classmethod
    def from_json(cls, text: str) -> RunConfig:
        return cls(**json.loads(text))

    def scenario(self, base_dir: str | None = None):
        from pathlib import Path

        from cosim.scenario import Scenario, ScenarioModel

        path = Path(base_dir) / "scenario.toml" if base_dir else (Path(self.path) if self.path else None)
        return Scenario(ScenarioModel.model_validate(self.spec), self.source_text, path)


# ------------------------------------------------------------------------------------ nodes


class NodeHost(Protocol):
    """What a node uses of the process hosting it: :class:`cosim.runtime.host.Host` (Zenoh), or
    :class:`cosim.lockstep.loopback.LoopbackHost` (in-process delivery)."""

    keys: P.Keys
    cfg: RunConfig | None
    name: str

    def subscribe(self, key: str, handler: Callable[[str, int, np.ndarray], None]) -> None: ...

    def publisher(self, key: str) -> Callable[[int, np.ndarray], None]: ...

    def send_node(self, key: str, payload: bytes) -> None: ...


class Node:
    """Common part of plant and controller nodes (one agent, one role)."""

    role = "node"

    def __init__(self, host: NodeHost, agent: str) -> None:
        if host.cfg is None:
            raise P.ProtocolError(f"{host.name}: a node is built after CONFIGURE (no run configuration yet)")
        self.host = host
        self.cfg: RunConfig = host.cfg
        self.agent = P.check_name("agent", agent)
        self.name = P.node_name(self.role, agent)
        self.keys = host.keys
        self.life = P.Lifecycle(self.name)
        self.subscriptions: list[str] = []
        self.publications: list[str] = []
        self.k = 0  # next step to execute
        self.last_acked = -1
        # the ACKs the scheduler may not have yet (a flow-control window's worth), for re-sending
        cfg = self.cfg
        self.sent_acks: deque = deque(maxlen=cfg.window // max(1, cfg.ack_every) + 3)
        self.busy_since = 0.0  # wall time the current step's work began (0: waiting for input)
        self._timing: list[tuple[float, float]] = []
        self._rec_steps: list[int] = []
        self._records: list[np.ndarray] = []
        self.record_layout: list[tuple[str, int]] = []
        self._node_key = self.keys.node(self.role, agent)

    # subscriptions / publications are declared through the host (so they are visible per node)
    def subscribe(self, key: str, handler: Callable[[str, int, np.ndarray], None]) -> None:
        self.subscriptions.append(key)
        self.host.subscribe(key, handler)

    def publisher(self, key: str) -> Callable[[int, np.ndarray], None]:
        self.publications.append(key)
        return self.host.publisher(key)

    def ready_info(self) -> dict[str, Any]:
        return {"role": self.role, "agent": self.agent, "records": self.record_layout,
                "process": self.host.name.replace(" ", "-"), "pid": os.getpid(),
                "subscriptions": self.subscriptions, "publications": self.publications}

    def finish_step(self, k: int, t_begin: float, rec: np.ndarray | None) -> None:
        """Book-keeping after step k: timing, record, ACK every ``ack_every`` steps and at the end."""
        now = time.time()
        self._timing.append((now, now - t_begin))
        if rec is not None:
            self._rec_steps.append(k)
            self._records.append(rec)
        self.busy_since = 0.0
        cfg = self.cfg
        if ack_due(k, cfg.ack_every, cfg.steps):
            self.flush_ack(k)

    def flush_ack(self, k: int) -> None:
        if k <= self.last_acked:
            return
        timing = np.array(self._timing, dtype=float).reshape(-1, 2)
        steps = np.array(self._rec_steps, dtype=np.int64)
        recs = np.vstack(self._records) if self._records else np.zeros((0, 0))
        self._timing.clear()
        self._rec_steps.clear()
        self._records.clear()
        self.last_acked = k
        msg = P.encode_ack(k, timing, steps, recs)
        self.sent_acks.append(msg)
        self.host.send_node(self._node_key, msg)

    def on_grant(self, granted: int) -> None:  # plants act on grants
        pass

    def close(self) -> None:
        pass


class PlantNode(Node):
    """Owns one plant (its :class:`~cosim.lockstep.PlantParticipant`); publishes ``y_i(t_k)``; steps when
    ``u_i(t_k)`` arrives."""

    role = "plant"

    def __init__(self, host: NodeHost, agent: str, plant: Any, part: PlantParticipant | None = None) -> None:
        super().__init__(host, agent)
        self.plant = plant
        self.part = part if part is not None else PlantParticipant(plant)
        cfg = self.cfg
        self.steps, self.h_ns, self.every = cfg.steps, cfg.h_ns, cfg.every
        self.granted = -1
        self.y: np.ndarray = np.zeros(0)  # y_i(t_k) of the next step (set once the plant is reset)
        self.pending_u: dict[int, np.ndarray] = {}
        self.record_layout = plant_record_layout(plant.n_outputs, plant.n_states)
        self.life.to(P.Phase.CONFIGURED)
        self.subscribe(self.keys.u(agent), self.on_u)
        self.pub_y = self.publisher(self.keys.y(agent))
        self.pub_x = self.publisher(self.keys.x(agent)) if cfg.publish_state and plant.n_states else None
        plant.reset()
        self.y = np.array(self.part.outputs(), dtype=float)  # a fresh array (sent as is in-process)
        self.published = -1  # last k whose y was published

    def _record(self, k: int) -> np.ndarray | None:
        if not is_recorded(k, self.every, self.steps):
            return None
        y = self.y
        x = self.plant.get_state() if self.plant.n_states else None
        check_finite(self.agent, k, k * self.h_ns * 1e-9, y=y, x=x)
        return np.concatenate((y, x)) if x is not None else y.copy()

    def _publish(self) -> None:
        k = self.k
        self.published = k
        self.pub_y(k, self.y)
        if self.pub_x is not None:
            self.pub_x(k, np.asarray(self.plant.get_state(), dtype=float))

    def on_grant(self, granted: int) -> None:
        if granted <= self.granted:
            return
        if self.life.phase == P.Phase.READY:
            self.life.to(P.Phase.STEPPING)
        self.granted = granted
        if self.published < self.k <= granted:
            self._publish()

    def on_u(self, key: str, k: int, u: np.ndarray) -> None:
        if k != self.k:
            if k > self.k:  # cannot happen with one ordered link; kept for robustness
                # issue 9: u_i(t_k) only for a step whose y_i(t_k) this plant published; a re-sent
                # copy must be the same value
                S.check_step(key, f"controller {self.agent}", k, self.k, self.published)
                old = self.pending_u.get(k)
                if old is not None and not np.array_equal(old, u):
                    raise S.duplicate(key, f"controller {self.agent}", k)
                self.pending_u[k] = u.copy()
            # k < self.k: a re-sent message already used (deterministic: the same values)
            return
        if k > self.published:  # issue 9: before its y was published (beyond the granted window)
            S.check_step(key, f"controller {self.agent}", k, self.k, self.published)
        while True:
            t0 = self.busy_since = time.time()
            rec = self._record(k)
            if k < self.steps:
                h_ns = self.h_ns
                part = self.part
                part.set_inputs(tuple(u.tolist()))  # the floats the in-process runner hands the plant
                part.step(k * h_ns, h_ns)
                self.y = np.array(part.outputs(), dtype=float)
            self.k = k + 1
            if k < self.steps and self.k <= self.granted:
                self._publish()
            self.finish_step(k, t0, rec)
            if k >= self.steps:
                self.life.to(P.Phase.DONE)
                return
            u_next = self.pending_u.pop(self.k, None)
            if u_next is None:
                return
            u, k = u_next, self.k

    def close(self) -> None:
        try:
            self.plant.close()
        except Exception:  # noqa: BLE001 - closing
            pass


class ControllerNode(Node):
    """Owns one controller (its :class:`~cosim.lockstep.ControllerParticipant`, named ``law`` here);
    subscribes to ``y_i`` and the in-neighbours' ``v_j``; publishes ``v_i``, ``u_i``."""

    role = "controller"

    def __init__(self, host: NodeHost, agent: str, law: ControllerParticipant, kind: str) -> None:
        super().__init__(host, agent)
        self.law = law
        cfg = self.cfg
        self.steps, self.h_ns, self.every = cfg.steps, cfg.h_ns, cfg.every
        self.h = self.h_ns * 1e-9
        self.nbrs = tuple(law.neighbors)
        self.n_nbrs = len(self.nbrs)
        self.dim = int(law.exchange_dim)
        self.logged = logged_internals(kind, law.role)  # the law kind's internal states to record (rules)
        self.early = bool(cfg.early_exchange)
        self.window = int(cfg.window)  # issue 9: no input beyond k + window is legitimate
        # inbox[k] = [y or None, V (n_nbrs, dim), count of v received, seen flags]
        self.inbox: dict[int, list] = {}
        self.v_sent: dict[int, np.ndarray] = {}
        self.v_values: dict[int, Any] = {}  # the law's own value behind v_sent[k] (early-exchange check)
        self.life.to(P.Phase.CONFIGURED)
        self.subscribe(self.keys.y(agent), self.on_y)
        self._slot_of = {}
        for idx, j in enumerate(self.nbrs):
            key = self.keys.v(j)
            self._slot_of[key] = idx
            self.subscribe(key, self.on_v)
        self.pub_u = self.publisher(self.keys.u(agent))
        self.pub_v = self.publisher(self.keys.v(agent))
        self.record_layout = controller_record_layout(kind, law.role, -1, self.dim)  # u's dim: set_input_dim

    def set_input_dim(self, p: int) -> None:
        self.record_layout[0] = ("u", int(p))

    def on_grant(self, granted: int) -> None:
        if self.life.phase == P.Phase.READY:
            self.life.to(P.Phase.STEPPING)
            if self.early and self.k == 0 and 0 not in self.v_sent:
                self._send_v(0, self.law.exchanged(None))

    def _slot_for(self, key: str, k: int, sender: str) -> list:
        """A new inbox slot for step k (issue 9: only within the window; a past step is a second value)."""
        S.check_step(key, sender, k, self.k, self.k + self.window)
        return self._slot(k)

    def _slot(self, k: int) -> list:
        s = self.inbox.get(k)
        if s is None:
            s = self.inbox[k] = [None, np.empty((self.n_nbrs, self.dim)), 0, 0]  # y, V, count, slot bits
        return s

    def _early_refused(self) -> P.ProtocolError:
        return P.ProtocolError(f"{self.name}: law {type(self.law.law).__name__}'s exchanged value depends on y(t_k); "
                               "run without early exchange")

    def _send_v(self, k: int, values: Any) -> None:
        """Send the law's exchanged value of step k (kept as given, for the early-exchange check)."""
        if values is None:  # asked before y(t_k) is known (early exchange), and the law needs it
            raise self._early_refused()
        self.v_values[k] = values
        v = self.v_sent[k] = np.array(values, dtype=float)
        self.pub_v(k, v)

    def on_y(self, key: str, k: int, y: np.ndarray) -> None:
        if k < self.k:  # re-sent, already used
            return
        s = self.inbox.get(k)
        if s is None:
            s = self._slot_for(key, k, f"plant {self.agent}")
        elif s[0] is not None:  # a re-sent copy; issue 9: a different value is an error, never an overwrite
            if not np.array_equal(s[0], y):
                raise S.duplicate(key, f"plant {self.agent}", k)
            return
        s[0] = y
        if k == self.k:
            self._try()

    def on_v(self, key: str, k: int, v: np.ndarray) -> None:
        if k < self.k:  # re-sent, already used
            return
        s = self.inbox.get(k)
        idx = self._slot_of[key]
        if s is None:
            s = self._slot_for(key, k, f"controller {self.nbrs[idx]}")
        bit = 1 << idx
        if s[3] & bit:  # a re-sent duplicate (the same values: lockstep is deterministic)
            if not np.array_equal(s[1][idx], v):  # issue 9: a different value is an error
                raise S.duplicate(key, f"controller {self.nbrs[idx]}", k)
            return
        s[3] |= bit
        s[1][idx] = v
        s[2] += 1
        if k == self.k and s[0] is not None:
            self._try()

    def _try(self) -> None:
        law = self.law
        while True:
            k = self.k
            s = self.inbox.get(k)
            if s is None or s[0] is None:
                return
            y = s[0].tolist()  # the participants take Python floats, as in process
            if k not in self.v_sent:
                t0 = self.busy_since = time.time()
                self._send_v(k, law.exchanged(y))
            if s[2] < self.n_nbrs:
                return
            t0 = self.busy_since = time.time()
            del self.inbox[k]
            v = self.v_sent.pop(k)
            v_was = self.v_values.pop(k)
            if self.early:
                # sent one step early: the value must not depend on y(t_k). The observer laws hand out the
                # same (immutable) tuple until they advance, so this is an identity test on the hot path.
                v_now = law.exchanged(y)
                if v_now is not v_was and list(v_now) != list(v_was):
                    raise self._early_refused()
            t = k * self.h_ns * 1e-9
            u = law.command(t, y, s[1].tolist())
            self.pub_u(k, np.array(u, dtype=float))
            rec = None
            if is_recorded(k, self.every, self.steps):
                if self.record_layout[0][1] < 0:
                    self.set_input_dim(np.asarray(u).size)
                parts = [np.asarray(u, dtype=float).ravel(), np.asarray(v, dtype=float).ravel()]
                if self.logged:
                    internals = law.internals()
                    vals = [internals[key] for key in self.logged]
                    check_finite(self.agent, k, t, u=u, internals=zip(self.logged, vals, strict=True))
                    parts.append(np.array([float(val) for val in vals]))
                else:
                    check_finite(self.agent, k, t, u=u)
                rec = np.concatenate(parts)
            if k < self.steps:
                law.advance(self.h, y, u)
            self.k = k + 1
            if self.early and k < self.steps:
                self._send_v(k + 1, law.exchanged(y))
            self.finish_step(k, t0, rec)
            if k >= self.steps:
                if self.life.phase == P.Phase.READY:  # every input came before this node's own GRANT
                    self.life.to(P.Phase.STEPPING)
                self.life.to(P.Phase.DONE)
                return


__all__ = ["ControllerNode", "Node", "NodeHost", "PlantNode", "RunConfig"]
