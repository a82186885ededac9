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

Failure detection (every ``POLL_S`` in the main thread, and at once in the Zenoh callbacks), by the
rules of :mod:`cosim.runtime.liveness` (``docs/PROTOCOL.md``, Failure semantics): a node is *dead*
when the operating system says its process ended (a vanished liveliness token only triggers the
question; a token lost while the process lives is a stall to wait out), *stopped* when
``/proc/PID/stat`` says ``T``, *not responding* when its heartbeats are late by ``heartbeat_timeout``
relative to the other processes and the scheduler's own scheduling delay, *hung* when one step
runs past ``step_timeout`` while its process keeps responding, and the run is *stalled* when no node
progressed for ``stall_timeout`` while none is computing. A node reports its own errors (FAIL).

Each stops the run with :class:`RunFailure` naming the node, the step and the knob to turn.
"""

from __future__ import annotations

import json
import math
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any

from cosim import runstop
from cosim.errors import CosimError, OptionsError
from cosim.runtime import liveness as L
from cosim.runtime import protocol as P
from cosim.runtime import senders as S
from cosim.runtime.diagnosis import UNCHALLENGED, RejectionWatch
from cosim.runtime.recorder import Recorder
from cosim.runtime.stackdump import StackDumps, own_stacks
from cosim.runtime.transport import Transport

POLL_S = 0.02
#: a process silent (relative to the rest) this fraction of heartbeat_timeout is suspected: the
#: scheduler notes what the OS shows of it and asks it for a stack dump (issue 21)
SUSPECT_AT = 0.5
#: no progress this long: the scheduler sends its last GRANT again (docs/PROTOCOL.md, Recovery)
RESEND_AFTER_S = 1.0


class RunFailure(CosimError, RuntimeError):
    """The distributed run stopped early; names the node and the step. ``kind``: the FAIL kind when a
    node said why (``docs/PROTOCOL.md`` section 6a), None for the scheduler's own verdicts."""

    def __init__(self, message: str, node: str | None = None, step: int | None = None,
                 kind: P.FailKind | None = None) -> None:
        super().__init__(message)
        self.node, self.step, self.kind = node, step, kind


class RunTerminated(RunFailure):
    """A plant's model asked to end the simulation at ``step`` (time ``t`` [s]): the run ends there
    cleanly (summary ``status = terminated``), not as a failure."""

    def __init__(self, message: str, node: str | None, step: int | None, t: float) -> None:
        super().__init__(message, node, step)
        self.t = t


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
            raise OptionsError(f"real-time factor {factor!r}: must be > 0")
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
    raise OptionsError(f"pacing {kind!r}: use 'asap' or 'realtime'")


# ------------------------------------------------------------------------------------ scheduler


class GrantSender:
    """Publishes the GRANTs that ACKs unlock, on its own thread (issue 21).

    A Zenoh put with BLOCK congestion control waits while a receiver's link is full; made from the
    receive callback, it held one of the session's two runtime threads, so the scheduler stopped
    receiving from *every* node (heartbeats, ACKs) until the slow node drained its link: every
    link's lease lapsed at once, and the node whose heartbeats were queued longest was called not
    responding. Here the callback only records the target; grants are monotone, so the latest suffices.
    """

    def __init__(self, put: Callable[[bytes], None], on_error: Callable[[BaseException], None]) -> None:
        self._put, self._on_error = put, on_error
        self._ev = threading.Event()
        self._lock = threading.Lock()
        self._latest = self._sent = -1
        self._stopped = False
        self._thread = threading.Thread(target=self._run, name="cosim-grant-sender", daemon=True)
        self._thread.start()

    def send(self, step: int) -> None:
        with self._lock:
            self._latest = max(self._latest, step)
        self._ev.set()

    def _run(self) -> None:
        while not self._stopped:
            self._ev.wait(0.5)  # bounded: the flag is re-checked
            self._ev.clear()
            with self._lock:
                step = self._latest
            if step > self._sent:
                try:
                    self._put(P.encode_control(P.Kind.GRANT, step))
                except BaseException as exc:  # noqa: BLE001 - the run fails with it, naming the call
                    self._on_error(exc)
                    return
                self._sent = step

    def close(self, timeout_s: float = 2.0) -> None:
        self._stopped = True
        self._ev.set()
        self._thread.join(timeout_s)



class Scheduler:
    """Runs the handshake and the granted-window lockstep for the ``nodes`` (role, agent) pairs.

    ``probe(process_name)`` asks the operating system about a launched process
    (:class:`~cosim.runtime.liveness.ProcState`); ``None`` (nodes started by hand) leaves the
    detector to tokens and heartbeats. ``on_event(kind, message, node)`` records what the detector
    waited out (a lease that lapsed while the process lived) in the log.
    """

    def __init__(self, transport: Transport, keys: P.Keys, nodes: list[tuple[str, str]], *, steps: int,
                 window: int, ack_every: int, config_payload: bytes, recorder: Recorder, pacing,
                 step_timeout: float = L.DEFAULT_STEP_TIMEOUT_S,
                 heartbeat_timeout: float = L.DEFAULT_HEARTBEAT_TIMEOUT_S,
                 stall_timeout: float = L.DEFAULT_STALL_TIMEOUT_S,
                 child_check: Callable[[], tuple[str, tuple[str, str] | None] | None] | None = None,
                 probe: Callable[[str], L.ProcState] | None = None,
                 on_event: Callable[[str, str, str | None], None] | None = None,
                 locate: Callable[[str], tuple[int, Any] | None] | None = None,
                 lease_s: float = L.DEFAULT_LEASE_S) -> None:
        self.t = transport
        self.keys = keys
        self.nodes = list(nodes)
        self.node_set = set(self.nodes)
        self.steps = steps  # last step index N
        self.window, self.ack_every = int(window), int(ack_every)
        self.recorder = recorder
        self.pacing = pacing
        self.step_timeout, self.heartbeat_timeout = float(step_timeout), float(heartbeat_timeout)
        self.stall_timeout = float(stall_timeout)
        self.child_check = child_check
        self.probe = probe
        self.on_event = on_event
        # issue 21: (pid, stderr file or None) of a process the OS of this host shows: its threads
        # (/proc/PID/task) tell slow from blocked, and SIGUSR1 asks it for a stack dump
        self.locate = locate
        self.lease_s = float(lease_s)
        self.dumps = StackDumps()
        self._suspects: dict[str, tuple[float, L.Activity | None]] = {}  # process -> (since, OS view then)
        self._slow_told: set[str] = set()
        self._own_dumped = False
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
        self.hb_count: dict[str, int] = {}
        self.busy: dict[str, float] = {}
        self.hb_step: dict[str, int] = {}  # the step each process was in at its last heartbeat
        self.hb_seq: dict[str, int] = {}  # protocol 2: the last accepted heartbeat seq per process
        self.last_progress: dict[str, float] = {}  # process -> when its step or ACK last advanced
        self._busy_over: dict[str, tuple[int, int]] = {}  # process -> (hb count, step) when busy > step_timeout
        self.token_lost: dict[tuple[str, str], float] = {}  # node -> when its token vanished
        self._lapse_told: set[tuple[str, str]] = set()
        self.t0 = 0.0
        self.t_detect: float | None = None
        self.own_delay_max = 0.0  # the scheduler's worst scheduling delay in this run [s]
        self._delays: deque = deque()  # (time, delay) of the main loop's late wake-ups
        self._config = config_payload
        self._grant_pub = transport.publisher(keys.grant)
        transport.queryable(keys.config, lambda _k: self._config, on_unchallenged=self._on_unchallenged)
        transport.watch_liveliness(keys.alive_all, self._on_alive)
        # issue 9: input from the network never raises into Zenoh (no traceback); nodes' REJECT reports
        self.node_rejections: dict[tuple[str, str, str], dict[str, Any]] = {}
        self.diag = RejectionWatch(transport.integrity, self.node_rejections)  # issue 21
        transport.subscribe(keys.node_all, S.guard(self._on_node, self._bad_input))

    # ---------------------------------------------------------------- zenoh callbacks
    def _on_unchallenged(self, key: str) -> None:
        """A CONFIG request without the challenge of protocol 2 (a protocol-1 node), counted (issue 21)."""
        self.diag.last_unchallenged = time.monotonic()
        self._count_reject(key, None, UNCHALLENGED)

    def _senders(self) -> dict[str, str]:
        """Claimed sender -> node name, for the run's nodes and their processes (``process plant-3``)."""
        out = {}
        for n in self.nodes:
            name = P.node_name(*n)
            out[name] = name
            out["process " + self.process_of.get(n, name.replace(" ", "-"))] = name
        return out

    def _tell_rejections(self) -> None:
        """One warning, on the run's first rejected message (issue 21): stderr and the log."""
        w = self.diag.first_warning()
        if w is not None:
            sys.stderr.write(f"cosim: warning: {w}\n")
            if self.on_event is not None:
                self.on_event("warning", w, None)

    def _rejection_cause(self) -> tuple[tuple[str, str], str] | None:
        """``(node, text)`` when messages claiming to be from one of the run's nodes are being rejected."""
        found = self.diag.cause(self._senders())
        if found is None:
            return None
        role, _, agent = found[0].partition(" ")
        return (role, agent), found[1]

    def _count_reject(self, key: str, sender: str | None, reason: str) -> None:
        """A message that passed the tag check but is dropped all the same (a replayed heartbeat)."""
        integ = self.t.integrity
        if integ is not None:
            integ.rejected.add(key, sender, reason)

    def _bad_input(self, key: str, exc: BaseException) -> None:
        """A message that passed the integrity check but breaks the protocol: its sender is a run
        participant, so the run fails naming it (issue 9)."""
        try:
            node: tuple[str, str] | None = self.keys.parse_node(key)
        except P.ProtocolError:
            node = None
        who = P.node_name(*node) if node else key
        self._fail(f"refused a message from {who} on {key}: {S.describe(exc)}",
                   node if node in self.node_set else None, getattr(exc, "step", None))

    def wake(self) -> None:
        """Run the main loop's checks now (the launcher calls it when a node process ends)."""
        self._wake.set()

    def _fail(self, message: str, node: tuple[str, str] | None = None, step: int | None = None,
              kind: P.FailKind | None = None) -> None:
        with self._lock:
            if self.failure is None:
                self.failure = RunFailure(message, P.node_name(*node) if node else None, step, kind)
                self.t_detect = time.monotonic()
        self._wake.set()

    def _on_alive(self, key: str, alive: bool) -> None:
        role, agent = self.keys.parse_node(key)
        node = (role, agent)
        if role == "process":
            return
        with self._lock:
            if alive:
                self.alive.add(node)
                self.token_lost.pop(node, None)
            else:
                was = node in self.alive
                self.alive.discard(node)
                if was and node in self.node_set and self.acked.get(node, -1) < self.steps:
                    # only a hint: the main thread asks the OS whether the process is gone
                    self.token_lost.setdefault(node, time.monotonic())
        self._wake.set()

    def _on_node(self, key: str, buf: bytes) -> None:
        role, agent = self.keys.parse_node(key)
        kind, count, step = P.decode_header(buf)
        if kind == P.Kind.ACK:
            self._on_ack(key, role, agent, step, buf)
        elif kind == P.Kind.HEARTBEAT:
            self._on_heartbeat(key, role, agent, buf)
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
        elif kind == P.Kind.REJECT:  # issue 9: messages a node dropped
            _, _, text = P.decode_text(buf)
            for r in json.loads(text):
                with self._lock:
                    self.node_rejections[(agent, str(r["key"]), str(r["reason"]))] = dict(r, at=agent)
        elif kind == P.Kind.FAIL:
            self._on_fail(role, agent, P.decode_fail(buf))

    def _on_ack(self, key: str, role: str, agent: str, step: int, buf: bytes) -> None:
        node = (role, agent)
        grant = None
        if step > self.granted:  # issue 9: rejected where it arrives
            raise S.SenderError(key, P.node_name(role, agent), step,
                                f"an ACK beyond the granted window (granted up to step {self.granted})")
        first = step - P.ack_timing_count(buf) + 1  # an ACK covers the steps since the node's last
        with self._lock:
            old = self.acked.get(node)
            # a re-sent ACK already taken, or one after a lost one (taken when that is re-sent)
            if old is None or first != old + 1:
                return
        last = self.recorder.on_ack(role, agent, buf)
        with self._lock:
            self.acked[node] = last
            proc = self.process_of.get(node)
            if proc is not None:
                self.last_progress[proc] = time.monotonic()
            c = self._counts
            c[last] = c.get(last, 0) + 1
            c[old] -= 1
            if not c[old]:
                del c[old]
                if old == self.min_acked:
                    self.min_acked = min(c)
                    grant = self._grant_target_locked(time.monotonic())
        if grant is not None:
            self._grants.send(grant)  # never a put on the receive thread (GrantSender)
        if self.min_acked >= self.steps:
            self._wake.set()

    def _on_heartbeat(self, key: str, role: str, agent: str, buf: bytes) -> None:
        hb_last, busy, seq = P.decode_heartbeat(buf)
        hb_step = hb_last + 1  # the wire says the last completed step; kept here as the next one
        now = time.monotonic()
        with self._lock:
            if seq <= self.hb_seq.get(agent, 0):  # protocol 2: a replayed heartbeat proves nothing
                replayed = True
            else:
                replayed = False
                self.hb_seq[agent] = seq
        if replayed:
            self._count_reject(key, P.node_name(role, agent), "replayed heartbeat")
            return
        with self._lock:
            self.last_hb[agent] = now
            self.hb_count[agent] = self.hb_count.get(agent, 0) + 1
            self.busy[agent] = busy
            if hb_step != self.hb_step.get(agent):
                self.last_progress[agent] = now
            self.hb_step[agent] = hb_step

    def _on_fail(self, role: str, agent: str, fail: P.FailReport) -> None:
        """A node's (or host process's) FAIL: the run ends with its text; a plant's ``terminated`` ends
        it cleanly at that step (docs/PROTOCOL.md, section 6a)."""
        node = (role, agent) if role != "process" else None
        if role == "plant" and fail.kind is P.FailKind.TERMINATED:
            with self._lock:
                if self.failure is None:
                    t = fail.t if fail.t is not None else math.nan
                    self.failure = RunTerminated(fail.message, P.node_name(role, agent), fail.step, t)
                    self.t_detect = time.monotonic()
            self._wake.set()
            return
        self._fail(fail.text(), node, fail.step, kind=fail.kind)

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
    def wait_ready(self, timeout_s: float, progress: bool | None = None, waiting: bool = False) -> None:
        """The start-up handshake: every node alive (token) and READY, bounded by ``timeout_s``
        (``progress``: show ``starting N nodes: k ready``, or ``waiting for N nodes: k ready`` for nodes
        started by hand (``waiting``), see :mod:`cosim.progress`)."""
        from cosim.progress import StartupProgress

        deadline = time.monotonic() + timeout_s
        shown = StartupProgress(len(self.nodes), progress, waiting=waiting)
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
            self._tell_rejections()
            verdict = self.diag.startup_verdict([P.node_name(*n) for n in missing],
                                                {P.node_name(*n) for n in self.alive & self.node_set}, self._senders(),
                                                time.monotonic())
            if verdict is not None:  # issue 21: a node that can never become ready, named
                raise RunFailure(f"start-up failed: {verdict}", P.node_name(*missing[0]), 0)
            if self.child_check is not None:
                exited = self.child_check()
                if exited:
                    msg, node = exited
                    raise RunFailure(f"start-up failed: {msg.replace('{at}', '')}",
                                     P.node_name(*node) if node else None, 0)
            self._check_tokens(time.monotonic(), -1)
            if self.failure is not None:
                raise self.failure
            if time.monotonic() > deadline:
                names = ", ".join(P.node_name(*n) for n in missing[:8]) + (" ..." if len(missing) > 8 else "")
                cause = self._rejection_cause()
                why = f"; {cause[1]}" if cause else ""
                raise RunFailure(f"start-up: {len(missing)} node(s) not alive and ready after {timeout_s:g} s: "
                                 f"{names}{why} (on a busy machine raise {L.knob_hint('startup', timeout_s)})")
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
        self._grants = GrantSender(self._grant_pub.put,
                                   lambda exc: self._fail(f"the scheduler could not send a GRANT: {exc}"))
        with self._lock:
            self.started = True
            now = time.monotonic()
            for n in self.nodes:
                proc = self.process_of.get(n, "")
                self.last_hb[proc] = now
                self.last_progress[proc] = now
            first = self._grant_target_locked(now)
            if first is None and self.granted < 0:
                first = self.granted = min(self.window, self.steps) if self.pacing.limit(now) is None else 0
        if first is not None:
            self._grant_pub.put(P.encode_control(P.Kind.GRANT, first))
        self._run_progress = (-1, time.monotonic())
        t_regrant = time.monotonic()
        wake_at = time.monotonic()
        stop = runstop.StopBetweenSteps().__enter__()  # Ctrl-C / SIGTERM between iterations, not mid-write
        try:
            while True:
                if stop.pending is not None:
                    stop.check()
                now = time.monotonic()
                self._note_delay(now, now - wake_at)
                with self._lock:
                    fail = self.failure
                    m = self.min_acked
                    grant = self._grant_target_locked(now) if self.pacing.limit(now) is not None else None
                if grant is not None:
                    self._grant_pub.put(P.encode_control(P.Kind.GRANT, grant))
                if fail is None:
                    self.recorder.drain(m)
                if fail is not None:
                    if self.dumps.requests:  # issue 21: the dumps asked for go into the log too
                        self.log_dumps(now, final=True)
                    raise fail
                self._tell_rejections()
                if m >= self.steps:
                    bar.update(m)
                    status = "completed"
                    return time.time() - self.t0
                if m > self._run_progress[0]:
                    self._run_progress = (m, now)
                elif now - self._run_progress[1] > RESEND_AFTER_S and now - t_regrant > RESEND_AFTER_S:
                    # no progress: the last GRANT may have gone with a lapsed link; nodes drop repeats
                    t_regrant = now
                    self._grant_pub.put(P.encode_control(P.Kind.GRANT, self.granted))
                self._watch(now, m)
                bar.update(m)  # every node acknowledged step m: t_m reached (as in process)
                if on_tick is not None:
                    on_tick(m)
                sleep = self.pacing.sleep_hint(now, self.granted + 1)
                wake_at = time.monotonic() + sleep
                if self._wake.wait(sleep):
                    wake_at = time.monotonic()  # woken early: no delay to measure
                self._wake.clear()
        except KeyboardInterrupt:
            status = "interrupted"
            raise
        finally:
            self._grants.close()
            stop.__exit__(None, None, None)
            bar.close(status)

    def _note_delay(self, now: float, delay: float) -> None:
        """The scheduler's own scheduling delay (how late its wake-up came): heartbeats that this
        process had no CPU to receive are not missing."""
        d = self._delays
        if delay > 0.002:
            d.append((now, delay))
            self.own_delay_max = max(self.own_delay_max, delay)
        while d and d[0][0] < now - 2 * self.heartbeat_timeout:
            d.popleft()

    def own_delay(self) -> float:
        """The largest scheduling delay of the scheduler's loop in the last ``2 heartbeat_timeout``."""
        return max((x for _, x in self._delays), default=0.0)

    def _who(self, node: tuple[str, str] | None, proc: str) -> str:
        who = P.node_name(*node) if node else proc
        if node and proc != who.replace(" ", "-"):
            who += f" (process {proc})"
        return who

    def _check_tokens(self, now: float, m: int) -> None:
        """Nodes whose token vanished: ask the OS. Dead or stopped ends the run; alive is a lapsed
        lease (a starved machine) to wait out; a node the OS cannot see (started by hand) is lost
        once its token stays away for ``heartbeat_timeout``."""
        with self._lock:
            lost = dict(self.token_lost)
        for node, t_lost in lost.items():
            proc = self.process_of.get(node, P.node_name(*node).replace(" ", "-"))
            k = self._step_of(node, proc, m)
            name = P.node_name(*node)
            st = self.probe(proc) if self.probe is not None else L.UNKNOWN
            if st.kind == "exited":
                if self._child_failed(m):  # the launcher's account (e.g. the fork server died) comes first
                    return
                self._fail(f"{name} died at step {k} ({st.detail}; its liveliness token disappeared)", node, k)
                return
            if st.kind == "stopped":
                self._fail(f"{name} is stopped at step {k} ({st.detail}, e.g. SIGSTOP)", node, k)
                return
            if st.kind == "running":
                if node not in self._lapse_told:
                    self._lapse_told.add(node)
                    if self.on_event is not None:
                        self.on_event("warning", f"{name}: liveliness token lost at step {k} while its process "
                                      f"lives ({st.detail}): a lapsed Zenoh lease on a busy machine; waiting "
                                      f"(the lease is {L.KNOBS['lease'][0]})", name)
                continue
            with self._lock:
                t_hb = self.last_hb.get(proc)
            if t_hb is not None and t_lost - t_hb < 0.5 * self.lease_s - self.own_delay() \
                    and now - max(t_lost, t_hb) > L.STOP_PROBE_S:
                # issue 21: heartbeats were arriving when the token went, so no lease lapsed: its link was
                # closed (the process ended, or its connection was reset), and none came since
                self._fail(f"{name} lost at step {k}: its liveliness token vanished {now - t_lost:.1f} s ago while "
                           f"its heartbeats were arriving (its link was closed: the process ended or its "
                           f"connection was reset), and no heartbeat came since", node, k)
                return
            if now - t_lost > self.heartbeat_timeout:
                self._fail(f"{name} lost at step {k}: its liveliness token has been gone for {now - t_lost:.1f} s "
                           f"(the process was killed, or a network fault cut it off; on a slow network raise "
                           f"{L.knob_hint('heartbeat', self.heartbeat_timeout)})", node, k)
                return

    def _watch(self, now: float, m: int) -> None:
        """The failure rules of :mod:`cosim.runtime.liveness`, once per loop."""
        if self.dumps.requests:
            self.log_dumps(now)
        if self._child_failed(m):
            return
        self._check_tokens(now, m)
        if self.failure is not None:
            return
        with self._lock:
            procs = dict(self.last_hb)
            busy = dict(self.busy)
            counts = dict(self.hb_count)
            steps = dict(self.hb_step)
            progress = dict(self.last_progress)
        silence = {p: now - t for p, t in procs.items()}
        own = self.own_delay()
        for proc, sil in silence.items():
            node = self._node_of_process(proc)
            k = self._step_of(node, proc, m)
            # stopped or gone: the OS knows (launched processes only)
            if sil > L.STOP_PROBE_S and self.probe is not None:
                st = self.probe(proc)
                if st.kind == "exited":
                    if not self._child_failed(m):  # the launcher's account (the fork server died) first
                        self._fail(f"{self._who(node, proc)} died at step {k} ({st.detail})", node, k)
                    return
                if st.kind == "stopped":
                    self._fail(f"{self._who(node, proc)} is stopped at step {k} ({st.detail}, e.g. SIGSTOP; "
                               f"no heartbeat for {sil:.1f} s)", node, k)
                    return
            # late relative to the rest, and not progressing
            others = [v for p, v in silence.items() if p != proc]
            excess = L.silence_excess(sil, others, own)
            quiet = now - progress.get(proc, 0.0)
            if min(excess, quiet) > SUSPECT_AT * self.heartbeat_timeout:
                self._suspect(proc, f"no heartbeat for {sil:.1f} s at step {k}", now)
            elif proc in self._suspects and sil < L.STOP_PROBE_S and busy.get(proc, 0.0) <= self.step_timeout:
                self._suspects.pop(proc, None)  # it answers again: a later silence is a new episode
                self._slow_told.discard(proc)
            if excess > self.heartbeat_timeout and quiet > self.heartbeat_timeout:
                if self._os_sees_alive(proc, node, k, sil, now):
                    continue  # slow or blocked, not dead: only the OS's word or the stall rule ends the run
                st = self.probe(proc) if self.probe is not None else L.UNKNOWN
                state = f"; {st.detail}" if st.detail else ""
                self._fail(f"{self._who(node, proc)} is not responding at step {k}: no heartbeat for {sil:.1f} s "
                           f"while the other processes' came {L.median(others):.1f} s ago{state} (frozen, hung "
                           f"outside Python or cut off; if the machine is this slow, raise "
                           f"{L.knob_hint('heartbeat', self.heartbeat_timeout)}){self._dump_note(proc)}", node, k)
                return
            # one step far too long while the process keeps responding
            b = busy.get(proc, 0.0)
            if b > self.step_timeout and sil < L.STOP_PROBE_S:
                self._suspect(proc, f"computing step {k} for {b:.1f} s", now)
                first = self._busy_over.setdefault(proc, (counts.get(proc, 0), steps.get(proc, -1)))
                if first[1] != steps.get(proc, -1):
                    self._busy_over[proc] = (counts.get(proc, 0), steps.get(proc, -1))
                elif counts.get(proc, 0) - first[0] >= L.HUNG_HEARTBEATS:
                    self._fail(f"{self._who(node, proc).split(' (process')[0]} hung at step {k}: computing one "
                               f"step for {b:.1f} s while its process keeps responding (step timeout: "
                               f"{L.knob_hint('step', self.step_timeout)}){self._dump_note(proc)}", node, k)
                    return
            else:
                self._busy_over.pop(proc, None)
        self._check_stall(now, m, busy, silence, progress)

    def _check_stall(self, now: float, m: int, busy: dict[str, float], silence: dict[str, float],
                     progress: dict[str, float]) -> None:
        """Stalled: nobody progressed for ``stall_timeout`` and nobody is computing."""
        last_any = max(list(progress.values()) + [self._run_progress[1]], default=now)
        if now - last_any > self.stall_timeout:
            computing = [p for p, b in busy.items() if b > 0 and silence.get(p, 1e9) < self.heartbeat_timeout]
            if not computing:
                rejected = self._rejection_cause()  # issue 21: the node whose messages are dropped, not the slowest
                if rejected is not None:
                    self._fail(f"run stalled at step {m + 1}: {rejected[1]}; no node made progress for "
                               f"{now - last_any:.1f} s", rejected[0], m + 1)
                    return
                slow = min(self.acked, key=lambda n: self.acked[n])
                responding = sum(1 for v in silence.values() if v < self.heartbeat_timeout)
                cause, proc = f"slowest node {P.node_name(*slow)}", None
                if responding < len(silence):  # issue 21: the silent process is the cause, not the slowest
                    proc = max(silence, key=silence.__getitem__)
                    node = self._node_of_process(proc)
                    slow = node or slow
                    cause = (f"{self._who(node, proc)} silent for {silence[proc]:.1f} s"
                             f"{self._os_note(proc)}")
                self._fail(f"run stalled at step {m + 1}: no node made progress for {now - last_any:.1f} s "
                           f"({responding} of {len(silence)} processes responding, none computing; {cause}; "
                           f"for nodes this slow raise {L.knob_hint('stall', self.stall_timeout)})"
                           f"{self._dump_note(proc) if proc else ''}", slow, m + 1)

    def _child_failed(self, m: int) -> bool:
        """A launched process (or the fork server) ended: fail the run with the launcher's account."""
        exited = self.child_check() if self.child_check is not None else None
        if not exited:
            return False
        msg, node = exited
        k = self._step_of(node, self.process_of.get(node) if node else None, m)
        self._fail(msg.replace('{at}', f'at step {k} '), node, k)
        return True

    def _activity(self, proc: str) -> tuple[int, L.Activity | None] | None:
        loc = self.locate(proc) if self.locate is not None else None
        return None if loc is None else (loc[0], L.task_activity(loc[0]))

    def _suspect(self, proc: str, why: str, now: float) -> None:
        """First suspicion of ``proc`` in an episode: note what the OS shows, ask for a stack dump (once)."""
        if proc in self._suspects:
            return
        seen = self._activity(proc)
        if not self._own_dumped and self.on_event is not None:  # the first suspicion of the run: our side too
            self._own_dumped = True
            self.on_event("stackdump", f"scheduler (first suspicion: {proc.replace('-', ' ', 1)}, {why}): stack "
                          f"dump of all threads:\n{own_stacks()}", None)
        self._suspects[proc] = (now, seen[1] if seen else None)
        loc = self.locate(proc) if seen is not None and self.locate is not None else None
        if loc is not None:
            self.dumps.ask(proc, loc[0], loc[1], why)

    def _os_sees_alive(self, proc: str, node: tuple[str, str] | None, k: int, sil: float, now: float) -> bool:
        """The rule of docs/PROTOCOL.md section 6: a silent process that this host's OS shows alive
        (neither exited nor stopped: the probe said so before) is waited for. Runnable threads or CPU
        time gained mean it is slow; neither means it is blocked (the stall rule bounds that wait).
        ``False``: the OS cannot see it (a node on another host)."""
        seen = self._activity(proc)
        if seen is None or seen[1] is None:
            return False
        act = seen[1]
        since, base = self._suspects.get(proc, (now, None))
        if proc not in self._slow_told:
            self._slow_told.add(proc)
            slow = L.progressing(act, base)
            what = "slow, not dead" if slow else "blocked (no runnable thread, no CPU time gained)"
            if self.on_event is not None:
                self.on_event("warning", f"{self._who(node, proc)}: no heartbeat for {sil:.1f} s at step {k}, but "
                              f"its process lives ({act.describe(base)} in {now - since:.1f} s): {what}; waiting",
                              P.node_name(*node) if node else proc)
        return True

    def _os_note(self, proc: str) -> str:
        seen = self._activity(proc)
        if seen is None or seen[1] is None:
            return ""
        base = self._suspects.get(proc, (0.0, None))[1]
        return f" ({seen[1].describe(base)})"

    def _dump_note(self, proc: str | None) -> str:
        """The stack dump asked of ``proc`` (if any), for the error message."""
        text = self.dumps.text(proc) if proc else ""
        if not text or proc is None:
            return ""
        return f"\nstack dump of {proc.replace('-', ' ', 1)} (all threads, {self.dumps.requests[proc].why}):\n{text}"

    def log_dumps(self, now: float, final: bool = False) -> None:
        """Put every stack dump that came in into the log (an event ``stackdump``)."""
        for proc, why, text in self.dumps.poll(now, final):
            node = self._node_of_process(proc)
            who = P.node_name(*node) if node else proc
            if self.on_event is not None:
                self.on_event("stackdump", f"{self._who(node, proc)} ({why}): stack dump of all threads:\n{text}", who)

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

    def wait_gone(self, timeout_s: float) -> bool:
        """After :meth:`stop`: wait (bounded) until no node's liveliness token is left, i.e. every node has
        seen STOP and closed its session. Closing the hub before that could drop a STOP still queued in the
        transport, and a node started by hand would see the scheduler vanish instead of the end of the run
        (PROTOCOL.md, section 6)."""
        deadline = time.monotonic() + timeout_s
        while True:
            with self._lock:
                left = bool(self.alive & self.node_set)
            if not left:
                return True
            wait = deadline - time.monotonic()
            if wait <= 0:
                return False
            self._wake.wait(min(wait, 0.05))
            self._wake.clear()


__all__ = ["AsapPacing", "RealtimePacing", "RunFailure", "RunTerminated", "Scheduler", "make_pacing"]
