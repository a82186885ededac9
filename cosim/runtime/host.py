"""The host process of a distributed run: one Zenoh session and the nodes it runs.

:class:`Host` is one process (``cosim node plant``, ``cosim node controller``: one node; ``cosim node
worker``: several, same keys and messages). Messages between nodes of one host are delivered
in-process (a trampoline, no recursion); a message goes over Zenoh when a node outside the host
subscribes to it. The nodes themselves are in :mod:`cosim.runtime.nodes`.
"""

from __future__ import annotations

import os
import sys
import threading
import time
import traceback
from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np

from cosim.errors import CosimError
from cosim.lockstep.rules import HEARTBEAT_S  # heartbeat period of a host process (also in CONFIG)
from cosim.runtime import integrity as I
from cosim.runtime import protocol as P
from cosim.runtime import senders as S
from cosim.runtime.nodes import ControllerNode, Node, PlantNode, RunConfig
from cosim.runtime.transport import NetworkOptions, Transport

#: a host whose nodes made no progress this long re-sends what it retained (docs/PROTOCOL.md,
#: Recovery): messages lost with a link whose lease lapsed on a busy machine are delivered again
RESEND_AFTER_S = 1.0


class NodeFailure(CosimError, RuntimeError):
    """A node of this host failed; the message names the node and the step."""


class Host:
    """One process: a Zenoh session and the nodes it hosts (see the module docstring).

    Lifecycle (``docs/PROTOCOL.md``): LAUNCHED (session open) -> CONFIGURED (``get`` the run
    configuration, build plants / laws, declare subscriptions) -> ALIVE (liveliness tokens) -> READY
    (READY per node) -> STEPPING (first GRANT) -> DONE (last ACK) -> STOPPED (STOP received), or
    FAILED at any point (FAIL sent with the node and step, then exit status 1).
    """

    profiler: Any = None  # a cProfile.Profile when COSIM_NODE_PROFILE is set (developer aid)

    def __init__(self, name: str, run_id: str, opts: NetworkOptions, base_dir: str | None = None,
                 launched: bool = False, secret: bytes | None = None) -> None:
        self.name = name
        self.launched = launched  # started by the scheduler's launcher (it ends us if the scheduler dies)
        self.keys = P.Keys(run_id)
        self.base_dir = base_dir
        self.nodes: list[Node] = []
        self.stop_event = threading.Event()
        self.stop_reason = ""
        self.error: BaseException | None = None
        self._lock = threading.Lock()
        self._queue: deque = deque()
        self._local: dict[str, list[Callable[[str, int, Any], None]]] = {}
        self._remote_subscribed: set[str] = set()
        self._pubs: dict[str, Any] = {}
        self._remote_keys: set[str] | None = None  # keys with a subscriber outside this host
        self.cfg: RunConfig | None = None
        self.partners: set[tuple[str, str]] = set()
        # issue 9: every message sealed and checked with the run secret's keys; rejections reported
        self.integrity = I.Integrity(secret, self.keys.root) if secret is not None else None
        self._rejects_told: dict[tuple[str, str], int] = {}
        self.transport = Transport(name, opts, on_error=self._fail, integrity=self.integrity,
                                   on_reject=self._on_reject)
        self._node_pub: dict[str, Any] = {}
        self._retained: list[tuple[Any, deque]] = []  # (zenoh put, last encoded DATA messages) per key

    # ---------------------------------------------------------------- messaging
    def subscribe(self, key: str, handler: Callable[[str, int, np.ndarray], None]) -> None:
        """``handler(key, step, values)`` for every DATA message on ``key`` (local or remote)."""
        self._local.setdefault(key, []).append(handler)
        if key not in self._remote_subscribed:
            self._remote_subscribed.add(key)
            deliver = self._deliver
            decode = P.decode_data

            def on_sample(k: str, buf: bytes) -> None:
                step, values = decode(buf)
                deliver(k, step, values)

            self.transport.subscribe(key, on_sample)

    def publisher(self, key: str) -> Callable[[int, np.ndarray], None]:
        """``put(step, values)`` for ``key``: in-process to local subscribers (the array itself, no
        encoding), over Zenoh (a DATA message) when the key has subscribers outside this host (all
        keys, unless the host knows the whole key graph)."""
        pub = self.transport.publisher(key, remote_only=True)
        self._pubs[key] = pub
        local = self._local
        queue = self._queue
        remote = self._remote_keys
        zput: Callable[[bytes], None] | None = pub.put
        if remote is not None and key not in remote:
            zput = None

        encode = P.encode_data
        # a window's worth of sent messages (no node is further behind), re-sent by resend()
        cfg = self.cfg
        kept: deque = deque(maxlen=(cfg.window + 2 * cfg.ack_every + 4) if cfg else 256)
        keep = kept.append
        if zput is not None:
            self._retained.append((zput, kept))

        def put(step: int, values: np.ndarray) -> None:
            if values.dtype != np.float64 or values.ndim != 1:
                values = np.ascontiguousarray(values, dtype=np.float64).reshape(-1)
            if key in local:
                queue.append((key, step, values))
            if zput is not None:
                msg = encode(step, values)
                keep(msg)
                zput(msg)

        return put

    def send_node(self, key: str, payload: bytes) -> None:
        pub = self._node_pub.get(key)
        if pub is None:
            pub = self._node_pub[key] = self.transport.publisher(key)
        pub.put(payload)

    def _deliver(self, key: str, step: int, data: Any) -> None:
        """Zenoh callback: queue the message, then run the queue unless another thread already does.

        Never blocks on the host lock: a Zenoh thread waiting for it could starve the thread
        that must transmit the lock holder's puts (a deadlock with small thread pools). Whoever
        holds the lock drains the queue, then re-checks it after releasing (so nothing is stranded).
        Messages that handlers publish to local subscribers join the same queue (no recursion).
        """
        if self.stop_event.is_set():
            return
        queue = self._queue
        queue.append((key, step, data))
        lock = self._lock
        while queue:
            if not lock.acquire(blocking=False):
                return
            prof = self.profiler
            try:
                if prof is not None:
                    prof.enable()
                # _drain, inlined (the hot path: once per message received)
                popleft, local = queue.popleft, self._local
                while queue:
                    k, st, d = popleft()
                    for h in local.get(k, ()):
                        h(k, st, d)
            except BaseException as exc:  # noqa: BLE001
                queue.clear()
                self._fail(exc)
            finally:
                if prof is not None:
                    prof.disable()
                lock.release()

    def _on_reject(self, key: str) -> None:
        """A message failed the integrity check (issue 9); reported by :meth:`report_rejections`."""

    def report_rejections(self) -> None:
        """Tell the scheduler (REJECT) and stderr about messages dropped since the last report."""
        if self.integrity is None:
            return
        new = [r for r in self.integrity.rejected.items() if self._rejects_told.get((r.key, r.reason)) != r.count]
        if not new:
            return
        for r in new:
            if (r.key, r.reason) not in self._rejects_told:
                sys.stderr.write(f"cosim node: {self.name}: dropped a message on {r.key}: {r.reason}\n")
            self._rejects_told[(r.key, r.reason)] = r.count
        key = self.keys.node("process", self.name.replace(" ", "-"))
        self.send_node(key, P.encode_json(P.Kind.REJECT, -1, S.rejection_report(new)))

    def _on_ctl(self, key: str, _step: int, buf: bytes) -> None:
        kind, step, text = P.decode_text(buf)
        if kind == P.Kind.GRANT:
            for n in self.nodes:
                n.on_grant(step)
        elif kind == P.Kind.STOP:
            self.stop_reason = text or "stop"
            self.stop_event.set()

    def _fail(self, exc: BaseException) -> None:
        if self.error is not None:
            return
        self.error = exc
        node = self._current_node(exc)
        step = node.k if node is not None else -1
        who = node.name if node is not None else self.name
        fail = P.failure_of(exc, who, node.role if node is not None else None, step)  # docs/PROTOCOL.md, 6a
        terminated = fail.kind is P.FailKind.TERMINATED  # the plant's model asked to end the run: not an error
        msg = fail.text()
        try:
            key = node._node_key if node is not None else self.keys.node("process", self.name.replace(" ", "-"))
            self.transport.put(key, P.encode_fail(fail))
        except Exception:  # noqa: BLE001 - the scheduler also sees the token vanish
            pass
        if terminated:
            sys.stderr.write(f"cosim node: {who}: {exc}\n")
        else:
            sys.stderr.write(f"cosim node: {msg}\n{''.join(traceback.format_exception(exc))[-3000:]}")
        self.stop_event.set()

    def _current_node(self, exc: BaseException) -> Node | None:
        tb = exc.__traceback__
        found = None
        while tb is not None:
            obj = tb.tb_frame.f_locals.get("self")
            if isinstance(obj, Node):
                found = obj
            tb = tb.tb_next
        if found is None and len(self.nodes) == 1:
            found = self.nodes[0]
        return found

    # ---------------------------------------------------------------- lifecycle
    def configure(self, timeout_s: float = 60.0) -> RunConfig:
        """CONFIGURE: fetch the run configuration from the scheduler (retried, bounded)."""
        # from now on a vanished scheduler ends a hand-started node (see _on_scheduler)
        self.transport.watch_liveliness(self.keys.alive("scheduler", "0"), self._on_scheduler)
        deadline = time.monotonic() + timeout_s
        text, told = None, False
        while text is None:
            if self.stop_event.is_set():
                raise NodeFailure(str(self.error or f"{self.name}: stopped while waiting for the configuration"))
            text = self.transport.get(self.keys.config, timeout_s=min(2.0, max(0.1, deadline - time.monotonic())))
            if text is None:
                refused = self._config_refused()
                if refused is not None and not told:
                    # another protocol or a wrong secret file, most likely: said now, not after the time-out
                    # (still waiting: a stranger's forged reply must not end a node)
                    told = True
                    sys.stderr.write(f"cosim node: {refused}; still waiting\n")
                if time.monotonic() >= deadline:
                    if refused is not None:
                        raise refused
                    said = f"; the scheduler said: {self.transport.last_error}" if self.transport.last_error else ""
                    raise NodeFailure(f"{self.name}: no run configuration on {self.keys.config} within "
                                      f"{timeout_s:g} s (is the scheduler of run {self.keys.run_id} up?){said}")
                time.sleep(0.05)
        kind, _, body = P.decode_text(text)
        if kind != P.Kind.CONFIG:
            raise P.ProtocolError(f"{self.name}: bad configuration message kind {kind}")
        self.cfg = RunConfig.from_json(body)
        if self.integrity is not None:  # protocol 2: every later tag is bound to this start's nonce
            self.integrity.start_session(I.decode_session(self.cfg.session, self.keys.config))
        return self.cfg

    def _config_refused(self) -> NodeFailure | None:
        """A clear error when the scheduler's replies cannot be ours: another protocol (its header
        says so) or another run secret. None while nothing was refused."""
        if self.integrity is None:
            return None
        bad = [r for r in self.integrity.rejected.items() if r.key == self.keys.config]
        if not bad:
            return None
        why = bad[0].reason.replace("speaks protocol", "the scheduler speaks protocol").replace(
            "this run protocol", "this node protocol")
        return NodeFailure(f"{self.name}: the run configuration on {self.keys.config} was refused: {why} "
                           f"(is the run secret the one of run {self.keys.run_id}?)")

    def build(self, plants: list[str], controllers: list[str]) -> None:
        """Build the hosted nodes (plants and laws exactly as :mod:`cosim.build` builds them)."""
        from cosim.build import build_graph
        from cosim.lockstep.participants import in_neighbors

        cfg = self.cfg
        assert cfg is not None, "configure() first"
        s = cfg.scenario(self.base_dir)
        hosted_p, hosted_c = set(plants), set(controllers)
        graph = build_graph(s)
        nbrs = in_neighbors(s, graph)  # with switching graphs: the union over the graphs
        out_nbrs: dict[str, set[str]] = {}
        for i in s.agent_names:
            for j in nbrs[i]:
                out_nbrs.setdefault(j, set()).add(i)
        # the nodes outside this host it exchanges data with (their tokens gate READY)
        partners: set[tuple[str, str]] = set()
        for i in plants:
            partners.add(("controller", i))
        for i in controllers:
            partners.add(("plant", i))
            partners.update(("controller", j) for j in nbrs[i])
            partners.update(("controller", j) for j in out_nbrs.get(i, ()))
        self.partners = {n for n in partners if n not in {("plant", a) for a in plants}
                         and n not in {("controller", a) for a in controllers}}
        # keys with subscribers outside this host: y_i -> controller i, u_i -> plant i, v_i -> out-nbrs
        if cfg.extra.get("know_key_graph", True) and (plants and controllers):
            remote: set[str] = set()
            for i in plants:
                if i not in hosted_c:
                    remote.add(self.keys.y(i))
                remote.add(self.keys.x(i))
            for i in controllers:
                if i not in hosted_p:
                    remote.add(self.keys.u(i))
                if out_nbrs.get(i, set()) - hosted_c:
                    remote.add(self.keys.v(i))
            self._remote_keys = remote
        self.nodes.extend(make_nodes(self, s, graph, plants, controllers))
        self._local.setdefault(self.keys.ctl, []).append(self._on_ctl)
        ctl = self.keys.ctl
        self.transport.subscribe(ctl, lambda _key, buf: self._deliver(ctl, -1, buf))

    def _drain(self) -> None:
        queue = self._queue
        local = self._local
        while queue:
            k, st, d = queue.popleft()
            for h in local.get(k, ()):
                h(k, st, d)

    def announce(self, timeout_s: float = 60.0) -> None:
        """ALIVE, then (once every partner node is reachable) READY for every hosted node."""
        for n in self.nodes:
            self.transport.token(self.keys.alive(n.role, n.agent))
            n.life.to(P.Phase.ALIVE)
        self.transport.token(self.keys.alive("process", self.name.replace(" ", "-")))
        self.wait_partners(timeout_s)
        for n in self.nodes:
            # READY in the node's own state before it goes out: the GRANT it unlocks may arrive (on a
            # receive thread) before this loop reaches the next line
            n.life.to(P.Phase.READY)
            self.send_node(n._node_key, P.encode_json(P.Kind.READY, -1, n.ready_info()))

    def _on_scheduler(self, _key: str, alive: bool) -> None:
        """A hand-started node leaves as soon as its scheduler's token is gone. A launched node
        waits: its parent's death ends it (PR_SET_PDEATHSIG, stdin EOF), and a token lost while the
        scheduler lives is a lapsed lease on a busy machine, not the end of the run."""
        if not alive and not self.stop_event.is_set() and not self.launched:
            self._fail(NodeFailure(f"{self.name}: the scheduler of run {self.keys.run_id} is gone"))

    def wait_partners(self, timeout_s: float) -> None:
        """Until the liveliness token of every partner node is seen. A token arrives after the
        subscriptions declared before it on the same link, and Zenoh peers do not forward other
        peers' declarations: seeing it means data sent to that node now reaches it (hub: through
        the hub; mesh: over the direct link)."""
        want = {self.keys.alive(r, a) for r, a in self.partners}
        if not want:
            return
        seen: set[str] = set()
        ev = threading.Event()

        def on_token(key: str, alive: bool) -> None:
            if alive:
                seen.add(key)
                if want <= seen:
                    ev.set()

        sub = self.transport.watch_liveliness(self.keys.root + "/alive/*/*", on_token)
        try:
            deadline = time.monotonic() + timeout_s
            while not ev.wait(0.1):  # bounded, and ended early by STOP or a vanished scheduler
                if self.stop_event.is_set():
                    raise NodeFailure(str(self.error or f"{self.name}: stopped while waiting for its partners"))
                if time.monotonic() > deadline:
                    missing = sorted(want - seen)
                    raise NodeFailure(f"{self.name}: partner node(s) not reachable after {timeout_s:g} s: "
                                      + ", ".join(k.split("/alive/")[1].replace("/", " ") for k in missing[:6])
                                      + " (raise --startup-timeout if they start later)")
        finally:
            try:
                sub.undeclare()
            except Exception:  # noqa: BLE001
                pass

    def resend(self) -> int:
        """Send again what a lapsed link may have lost: the retained DATA messages of every key and
        the ACKs the scheduler may lack (receivers drop what they already have). Returns the count."""
        n = 0
        for zput, kept in self._retained:
            for msg in list(kept):  # a copy: the receive thread may append meanwhile
                zput(msg)
                n += 1
        for node in self.nodes:
            for msg in list(node.sent_acks):
                self.send_node(node._node_key, msg)
                n += 1
        return n

    def serve(self, max_s: float = 1e9) -> int:
        """Heartbeat until STOP (or failure); re-send READY until the first GRANT and the retained
        messages while no hosted node progresses. Returns the process exit status."""
        key = self.keys.node("process", self.name.replace(" ", "-"))
        t_end = time.monotonic() + max_s
        last_k, t_moved, t_resent = None, time.monotonic(), 0.0
        seq = 0  # protocol 2: from 1, strictly increasing (a replayed heartbeat is told by it)
        while not self.stop_event.wait(HEARTBEAT_S):
            now = time.time()
            busy = max((now - n.busy_since for n in self.nodes if n.busy_since), default=0.0)
            step = min((n.k for n in self.nodes), default=0) - 1  # the last step every node completed
            seq += 1
            try:
                self.send_node(key, P.encode_heartbeat(step, busy, seq))
                self.report_rejections()  # issue 9
                mono = time.monotonic()
                ks = tuple(n.k for n in self.nodes)
                if ks != last_k:
                    last_k, t_moved = ks, mono
                elif mono - t_moved > RESEND_AFTER_S and mono - t_resent > RESEND_AFTER_S and not busy:
                    t_resent = mono
                    phases = {n.life.phase for n in self.nodes}
                    if P.Phase.READY in phases:  # no GRANT yet: READY may have been lost
                        for n in self.nodes:
                            if n.life.phase == P.Phase.READY:
                                self.send_node(n._node_key, P.encode_json(P.Kind.READY, -1, n.ready_info()))
                    elif phases - {P.Phase.DONE}:
                        # without the host lock (a receive thread never waits for it); the copies
                        # are taken under the GIL, and receivers accept messages in any order
                        self.resend()
            except Exception as exc:  # noqa: BLE001
                self._fail(exc)
            if time.monotonic() > t_end:
                self._fail(TimeoutError(f"{self.name}: no STOP within {max_s:g} s"))
        return 1 if self.error is not None else 0

    def close(self) -> None:
        self.stop_event.set()
        for n in self.nodes:
            n.life.to(P.Phase.FAILED if self.error is not None else P.Phase.STOPPED)
        with self._lock:
            for n in self.nodes:
                n.close()
        self.transport.close()


def make_nodes(host: Any, s: Any, graph: Any, plants: list[str], controllers: list[str]) -> list[Node]:
    """The plant and controller nodes of ``host`` (a :class:`Host`, or any object with its node-facing
    interface: ``keys``, ``cfg``, ``name``, ``subscribe``, ``publisher``, ``send_node``) for scenario ``s``
    and its ``graph``: the laws of the configuration's design, the scheduler's ZOH maps (this process
    computes no exponential), controllers first (their subscriptions exist before a local plant publishes)."""
    from controllers.design import Design
    from cosim.build import build_laws, build_plant
    from cosim.lockstep.participants import make_controllers, make_plant_participant

    cfg = host.cfg
    maps = _zoh_maps(cfg.node)
    nodes: list[Node] = []
    if controllers:
        design = Design.from_dict(cfg.design)
        laws = build_laws(s, design, graph, maps)
        ctrls = make_controllers(s, design, graph, laws, controllers, maps=maps)
        for i in controllers:
            nodes.append(ControllerNode(host, i, ctrls[i], s.spec.law.kind))
    for i in plants:
        plant = build_plant(s, i, maps)
        nodes.append(PlantNode(host, i, plant, make_plant_participant(s, plant)))
    # the controller's u dimension: from its plant when hosted, else from the model's B
    p = int(np.asarray(s.model_matrices()["B"]).shape[1])
    for n in nodes:
        if isinstance(n, ControllerNode):
            n.set_input_dim(p)
    return nodes


def _zoh_maps(node: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """The discrete-time maps of CONFIG's ``node`` section, per agent (``cosim.build.zoh_maps``'s layout;
    ``rate_maps``' observer maps as ``"observer_rates"``)."""
    def arr(m: Any) -> np.ndarray | None:
        return None if m is None else np.array(m, dtype=float)

    out: dict[str, dict[str, Any]] = {}
    for a, e in node.get("agents", {}).items():
        out[a] = {"plant": arr(e["plant"].get("zoh")), "observer": arr(e.get("law", {}).get("observer_zoh"))}
        rates = {int(r["period"]): arr(r["observer_zoh"]) for r in e.get("rate_maps", ())
                 if r.get("observer_zoh") is not None}
        if rates:  # the observer maps over its rate windows' periods (cosim.build.zoh_maps)
            out[a]["observer_rates"] = rates
    return out


def run_host(name: str, run_id: str, opts: NetworkOptions, plants: list[str], controllers: list[str],
             base_dir: str | None = None, config_timeout_s: float = 60.0, launched: bool = False,
             secret: bytes | None = None) -> int:
    """The body of ``cosim node plant|controller|worker``: connect, configure, announce, step, stop.
    ``config_timeout_s`` bounds each wait of the start-up (hub, configuration, partners)."""
    prof_dir = os.environ.get("COSIM_NODE_PROFILE")  # developer aid: cProfile each host process
    if prof_dir:
        import cProfile

        prof = Host.profiler = cProfile.Profile()
        try:
            return _run_host(name, run_id, opts, plants, controllers, base_dir, config_timeout_s, launched, secret)
        finally:
            prof.dump_stats(os.path.join(prof_dir, name.replace(" ", "-") + ".prof"))
    return _run_host(name, run_id, opts, plants, controllers, base_dir, config_timeout_s, launched, secret)


def _run_host(name: str, run_id: str, opts: NetworkOptions, plants: list[str], controllers: list[str],
              base_dir: str | None, config_timeout_s: float, launched: bool = False,
              secret: bytes | None = None) -> int:
    if not launched and opts.mode == "client":
        sys.stderr.write(f"cosim node: {name}: connecting to the scheduler of run {run_id} at "
                         f"{', '.join(opts.connect)} (retrying with back-off for up to "
                         f"{opts.connect_timeout_ms / 1000:g} s)\n")
        sys.stderr.flush()
    host = Host(name, run_id, opts, base_dir, launched=launched, secret=secret)
    if not launched:
        sys.stderr.write(f"cosim node: {name}: connected; waiting for the run configuration\n")
    try:
        try:
            host.configure(config_timeout_s)
            host.build(plants, controllers)
            host.announce(config_timeout_s)
        except BaseException as exc:  # noqa: BLE001
            host._fail(exc)
            return 1
        return host.serve()
    finally:
        host.close()


__all__ = ["HEARTBEAT_S", "Host", "NodeFailure", "make_nodes", "run_host"]
