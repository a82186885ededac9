"""The master scheduler (the *algorithm* of a distributed run): start-up handshake, flow control,
pacing, failure detection.

The scheduler is off the critical path: nodes step on their data dependencies (a plant on its
``u_i(t_k)``, a controller on ``y_i(t_k)`` and its neighbours' ``v_j(t_k)``); the scheduler only
*grants* windows of steps and collects acknowledgements. Bounded lead: it grants up to
``min_acked + window`` (never beyond the wall-clock schedule in real-time pacing), so no node can run
more than ``window`` steps ahead of the slowest and every receive queue stays bounded.

Pacing is a small strategy object (SimPy's real-time environment idea): :class:`AsapPacing` grants as
fast as the nodes go, :class:`RealtimePacing` grants step k only once ``k h / rtf`` wall-clock seconds
have passed and reports lateness and overruns.

Failure detection (every ``POLL_S`` in the main thread, and at once in the Zenoh callbacks):

* a node's liveliness token disappears (process killed: a few ms; frozen: after the 1 s lease),
* a node reports FAIL (an exception in a plant or law),
* a host process sends no heartbeat for ``heartbeat_timeout`` (frozen, e.g. SIGSTOP),
* a node has been computing one step for more than ``step_timeout`` (hung in a plant or law),
* a launched process exited.

Each stops the run with :class:`RunFailure` naming the node and the step.
"""

from __future__ import annotations

import json
import math
import threading
import time
from typing import Any, Callable

from cosim.runtime import protocol as P
from cosim.runtime.recorder import Recorder
from cosim.runtime.transport import Transport

POLL_S = 0.02


class RunFailure(RuntimeError):
    """The distributed run stopped early; names the node and the step."""

    def __init__(self, message: str, node: str | None = None, step: int | None = None) -> None:
        super().__init__(message)
        self.node, self.step = node, step


# ------------------------------------------------------------------------------------ pacing


class AsapPacing:
    """As fast as the slowest node: no wall-clock limit."""

    name = "asap"

    def start(self, t0: float) -> None:
        self.t0 = t0

    def limit(self, now: float) -> int | None:
        """The highest step that may be granted at wall time ``now`` (None: no limit)."""
        return None

    def lateness(self, step: int, wall: float) -> float:
        return 0.0

    def sleep_hint(self, now: float, next_step: int) -> float:
        return POLL_S


class RealtimePacing:
    """Wall-clock pacing: step k may start at ``k h / rtf`` s after t0 and should end by
    ``(k + 1) h / rtf``; the excess is its lateness (> 0: an overrun)."""

    name = "realtime"

    def __init__(self, h_s: float, factor: float = 1.0) -> None:
        if not factor > 0:
            raise ValueError(f"real-time factor {factor!r}: must be > 0")
        self.h, self.rtf = h_s, float(factor)
        self.dt = h_s / self.rtf  # wall seconds per step

    def start(self, t0: float) -> None:
        self.t0 = t0

    def limit(self, now: float) -> int | None:
        return int(math.floor((now - self.t0) / self.dt))

    def lateness(self, step: int, wall: float) -> float:
        return wall - (step + 1) * self.dt

    def sleep_hint(self, now: float, next_step: int) -> float:
        return min(POLL_S, max(0.0005, self.t0 + next_step * self.dt - now))


def make_pacing(kind: str, h_s: float, factor: float = 1.0):
    if kind == "asap":
        return AsapPacing()
    if kind == "realtime":
        return RealtimePacing(h_s, factor)
    raise ValueError(f"pacing {kind!r}: use 'asap' or 'realtime'")


# ------------------------------------------------------------------------------------ scheduler


class Scheduler:
    """Runs the handshake and the granted-window lockstep for the ``nodes`` (role, agent) pairs."""

    def __init__(self, transport: Transport, keys: P.Keys, nodes: list[tuple[str, str]], *, steps: int,
                 window: int, ack_every: int, config_payload: bytes, recorder: Recorder, pacing,
                 step_timeout: float = 2.0, heartbeat_timeout: float = 0.8,
                 child_check: Callable[[], str | None] | None = None) -> None:
        self.t = transport
        self.keys = keys
        self.nodes = list(nodes)
        self.node_set = set(self.nodes)
        self.steps = steps  # last step index N
        self.window, self.ack_every = int(window), int(ack_every)
        self.recorder = recorder
        self.pacing = pacing
        self.step_timeout, self.heartbeat_timeout = step_timeout, heartbeat_timeout
        self.child_check = child_check
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self.alive: set[tuple[str, str]] = set()
        self.ready: dict[tuple[str, str], dict[str, Any]] = {}
        self.acked: dict[tuple[str, str], int] = {n: -1 for n in self.nodes}
        self._counts: dict[int, int] = {-1: len(self.nodes)}
        self.min_acked = -1
        self.granted = -1
        self.started = False
        self.failure: RunFailure | None = None
        self.process_of: dict[tuple[str, str], str] = {}
        self.last_hb: dict[str, float] = {}
        self.busy: dict[str, float] = {}
        self.hb_step: dict[str, int] = {}  # the step each process was in at its last heartbeat
        self.t0 = 0.0
        self.t_detect: float | None = None
        self._config = config_payload
        self._grant_pub = transport.publisher(keys.grant)
        transport.queryable(keys.config, lambda _k: self._config)
        transport.watch_liveliness(keys.alive_all, self._on_alive)
        transport.subscribe(keys.node_all, self._on_node)

    # ---------------------------------------------------------------- zenoh callbacks
    def _fail(self, message: str, node: tuple[str, str] | None = None, step: int | None = None) -> None:
        with self._lock:
            if self.failure is None:
                self.failure = RunFailure(message, P.node_name(*node) if node else None, step)
                self.t_detect = time.monotonic()
        self._wake.set()

    def _on_alive(self, key: str, alive: bool) -> None:
        role, agent = self.keys.parse_node(key)
        node = (role, agent)
        if role == "process":
            return
        if alive:
            with self._lock:
                self.alive.add(node)
            self._wake.set()
            return
        with self._lock:
            was = node in self.alive
            self.alive.discard(node)
            done = self.acked.get(node, -1) >= self.steps
        if was and node in self.node_set and not done:
            with self._lock:
                k = self._step_of(node, self.process_of.get(node), self.acked.get(node, -1))
            self._fail(f"{P.node_name(*node)} died at step {k} (its liveliness token disappeared: the process "
                       f"was killed or lost its connection)", node, k)

    def _on_node(self, key: str, buf: bytes) -> None:
        role, agent = self.keys.parse_node(key)
        kind, count, step = P.decode_header(buf)
        if kind == P.Kind.ACK:
            node = (role, agent)
            last = self.recorder.on_ack(role, agent, buf)
            grant = None
            with self._lock:
                old = self.acked.get(node)
                if old is None or last <= old:
                    return
                self.acked[node] = last
                c = self._counts
                c[last] = c.get(last, 0) + 1
                c[old] -= 1
                if not c[old]:
                    del c[old]
                    if old == self.min_acked:
                        self.min_acked = min(c)
                        grant = self._grant_target_locked(time.monotonic())
            if grant is not None:
                self._grant_pub.put(P.encode_control(P.Kind.GRANT, grant))
            if self.min_acked >= self.steps:
                self._wake.set()
        elif kind == P.Kind.HEARTBEAT:
            hb_step, busy = P.decode_heartbeat(buf)
            with self._lock:
                self.last_hb[agent] = time.monotonic()
                self.busy[agent] = busy
                self.hb_step[agent] = hb_step
        elif kind == P.Kind.READY:
            _, _, text = P.decode_text(buf)
            info = json.loads(text)
            node = (role, agent)
            self.recorder.on_ready(role, agent, info)
            with self._lock:
                self.ready[node] = info
                proc = str(info.get("process", P.node_name(role, agent))).replace(" ", "-")
                self.process_of[node] = proc
                self.last_hb.setdefault(proc, time.monotonic())
            self._wake.set()
        elif kind == P.Kind.FAIL:
            _, step, text = P.decode_text(buf)
            node = (role, agent) if role != "process" else None
            self._fail(f"{text}", node, step)

    def _grant_target_locked(self, now: float) -> int | None:
        """New grant (or None) given ``min_acked``; the caller publishes it."""
        if not self.started:
            return None
        target = min(self.min_acked + self.window, self.steps)
        lim = self.pacing.limit(now)
        if lim is not None:
            target = min(target, lim)
        if target > self.granted and (target - self.granted >= self.ack_every or target == self.steps
                                      or lim is not None):
            self.granted = target
            return target
        return None

    # ---------------------------------------------------------------- main thread
    def wait_ready(self, timeout_s: float, progress: bool | None = None) -> None:
        """The start-up handshake: every node alive (token) and READY, bounded by ``timeout_s``
        (``progress``: show ``starting N nodes: k ready``, see :mod:`cosim.progress`)."""
        from cosim.progress import StartupProgress

        deadline = time.monotonic() + timeout_s
        shown = StartupProgress(len(self.nodes), progress)
        try:
            self._wait_ready(deadline, timeout_s, shown)
        finally:
            shown.close()

    def _wait_ready(self, deadline: float, timeout_s: float, shown) -> None:
        while True:
            with self._lock:
                missing = [n for n in self.nodes if n not in self.alive or n not in self.ready]
                fail = self.failure
            if fail is not None:
                raise fail
            shown.update(len(self.nodes) - len(missing))
            if not missing:
                return
            if self.child_check is not None:
                msg = self.child_check()
                if msg:
                    node = getattr(msg, "node", None)
                    raise RunFailure(f"start-up failed: {msg}", P.node_name(*node) if node else None)
            if time.monotonic() > deadline:
                names = ", ".join(P.node_name(*n) for n in missing[:8]) + (" ..." if len(missing) > 8 else "")
                raise RunFailure(f"start-up: {len(missing)} node(s) not alive and ready after {timeout_s:g} s: {names}")
            self._wake.wait(0.05)
            self._wake.clear()

    def run(self, progress: bool | None = None, on_tick: Callable[[int], None] | None = None) -> float:
        """Grant, collect, record and watch until every node acknowledged the last step.
        Returns the wall-clock seconds from the first grant. Raises :class:`RunFailure`."""
        from cosim.progress import StepProgress

        bar = StepProgress(self.steps, self.recorder.h_ns * 1e-9, progress)
        status = "failed"
        self.t0 = time.time()
        self.recorder.t0 = self.t0
        self.recorder.lateness_of = self.pacing.lateness
        mono0 = time.monotonic()
        self.pacing.start(mono0)
        with self._lock:
            self.started = True
            now = time.monotonic()
            for n in self.nodes:
                self.last_hb[self.process_of.get(n, "")] = now
            first = self._grant_target_locked(now)
            if first is None and self.granted < 0:
                first = self.granted = min(self.window, self.steps) if self.pacing.limit(now) is None else 0
        if first is not None:
            self._grant_pub.put(P.encode_control(P.Kind.GRANT, first))
        last_progress = (-1, time.monotonic())
        try:
            while True:
                now = time.monotonic()
                with self._lock:
                    fail = self.failure
                    m = self.min_acked
                    grant = self._grant_target_locked(now) if self.pacing.limit(now) is not None else None
                if grant is not None:
                    self._grant_pub.put(P.encode_control(P.Kind.GRANT, grant))
                if fail is None:
                    self.recorder.drain(m)
                if fail is not None:
                    raise fail
                if m >= self.steps:
                    bar.update(m)
                    status = "completed"
                    return time.time() - self.t0
                self._watch(now, m, last_progress)
                if m > last_progress[0]:
                    last_progress = (m, now)
                bar.update(m)  # every node acknowledged step m: t_m reached (as in process)
                if on_tick is not None:
                    on_tick(m)
                self._wake.wait(self.pacing.sleep_hint(now, self.granted + 1))
                self._wake.clear()
        except KeyboardInterrupt:
            status = "interrupted"
            raise
        finally:
            bar.close(status)

    def _watch(self, now: float, m: int, last_progress: tuple[int, float]) -> None:
        """Hang detection (heartbeats, busy steps, stalled progress) and exited children."""
        with self._lock:
            procs = dict(self.last_hb)
            busy = dict(self.busy)
        for proc, t_hb in procs.items():
            if now - t_hb > self.heartbeat_timeout:
                node = self._node_of_process(proc)
                k = self._step_of(node, proc, m)
                who = P.node_name(*node) if node else proc
                extra = f" (process {proc})" if node and proc != who.replace(" ", "-") else ""
                self._fail(f"{who}{extra} is not responding at step {k}: no heartbeat for "
                           f"{now - t_hb:.1f} s (frozen, e.g. SIGSTOP, or overloaded)", node, k)
                return
            b = busy.get(proc, 0.0)
            if b > self.step_timeout:
                node = self._node_of_process(proc)
                k = self._step_of(node, proc, m)
                who = P.node_name(*node) if node else proc
                self._fail(f"{who} hung at step {k}: computing one step for {b:.1f} s (step timeout "
                           f"{self.step_timeout:g} s)", node, k)
                return
        if m == last_progress[0] and now - last_progress[1] > max(4 * self.step_timeout, 5.0):
            slow = min(self.acked, key=lambda n: self.acked[n])
            self._fail(f"run stalled at step {m + 1}: no progress for {now - last_progress[1]:.1f} s; "
                       f"slowest node {P.node_name(*slow)}", slow, m + 1)
            return
        if self.child_check is not None:
            msg = self.child_check()
            if msg:
                with self._lock:
                    node = getattr(msg, "node", None)
                    k = self._step_of(node, self.process_of.get(node), m) if node in self.acked else None
                self._fail(str(msg), node, k)

    def _step_of(self, node: tuple[str, str] | None, proc: str | None, m: int) -> int:
        """The step a failed node was in: its last heartbeat's, at least its last ACK + 1."""
        k = (self.acked.get(node, m) if node else m) + 1
        if proc is not None and proc in self.hb_step:
            k = max(k, self.hb_step[proc])
        return k

    def _node_of_process(self, proc: str) -> tuple[str, str] | None:
        nodes = [n for n, p in self.process_of.items() if p == proc]
        if not nodes:
            return None
        return min(nodes, key=lambda n: self.acked.get(n, -1))

    def stop(self, reason: str) -> None:
        """Tell every node to stop (they exit on their own; the launcher enforces it)."""
        try:
            self.t.put(self.keys.stop, P.encode_control(P.Kind.STOP, max(self.min_acked, 0), reason))
        except Exception:  # noqa: BLE001 - the launcher ends the processes anyway
            pass


__all__ = ["AsapPacing", "RealtimePacing", "RunFailure", "Scheduler", "make_pacing"]
