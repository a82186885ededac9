"""Protocol conformance checker: plays the rest of a run against one node under test.

``cosim protocol check ROLE --agent I SCENARIO`` opens a hub session (the scheduler's place), serves the
run's CONFIG, declares the liveliness tokens of the node's partners and takes their part on the data
keys, so that one plant or controller node -- written in any language, started by the user or by the
checker (``--node-cmd``) -- runs exactly as in a real run. The partners' values come from a reference
computation with the project's own plant and law objects in the in-process order
(``docs/ARCHITECTURE.md``, Jacobi lockstep), so every value the node sends is compared with the value
it must have. Partners are open loop: a plant under test receives the reference ``u_i(t_k)``, a
controller under test the reference ``y_i(t_k)`` and ``v_j(t_k)``.

Every message goes through :mod:`cosim.runtime.protocol` (decoding, so the checker judges the same
bytes the scheduler would) and :class:`cosim.runtime.transport.Transport` (so the run's integrity
tags are added and checked like in a run). Rules are those of
``docs/PROTOCOL.md``; each finding names its rule (:data:`RULES`).
"""

from __future__ import annotations

import json
import os
import shlex
import signal
import statistics
import subprocess
import tempfile
import threading
import time
import uuid
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cosim.runtime import protocol as P

#: rule name -> what it checks (the order of the report)
RULES: dict[str, str] = {
    "connect": "the node opens its session and fetches CONFIG",
    "tokens": "liveliness tokens alive/<role>/<agent> and alive/process/<name>, before READY",
    "header": "every message: magic 'cz', version byte 1, a known kind, count matching the payload",
    "keys": "messages only on the node's own keys, each key with its kinds",
    "integrity": "every message carries the right integrity tag",
    "ready": "READY once, header step -1, role, agent, records layout, process, pid, subscriptions",
    "grant": "no DATA before the first GRANT, never a step beyond the granted one",
    "data": "one DATA per key and step, steps in order, vectors of the right size",
    "values": "values equal the reference computation",
    "ack": "ACK at (k + 1) % ack_every == 0 and at k = N; timing pairs and records",
    "heartbeat": "HEARTBEAT every 0.1 s from READY on, on node/process/<name>, with its step",
    "stop": "leaves after STOP (tokens gone, exit status 0)",
    "vanish": "leaves when the scheduler's token disappears (tokens gone, exit status not 0)",
    "fail": "FAIL: UTF-8 text naming the node and the step, on the node's key",
}

from cosim.runtime.host import HEARTBEAT_S as HEARTBEAT_PERIOD_S  # noqa: E402


# ------------------------------------------------------------------------------------ report


@dataclass
class RuleResult:
    name: str
    checked: bool = False
    failures: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    @property
    def status(self) -> str:
        if self.failures:
            return "FAIL"
        return "pass" if self.checked else "not checked"


class Report:
    """Rule by rule: what the node did right and wrong."""

    MAX_PER_RULE = 8

    def __init__(self, role: str, agent: str) -> None:
        self.role, self.agent = role, agent
        self.rules = {name: RuleResult(name) for name in RULES}
        self._lock = threading.Lock()

    def ok(self, rule: str, note: str | None = None) -> None:
        with self._lock:
            r = self.rules[rule]
            r.checked = True
            if note and note not in r.notes:
                r.notes.append(note)

    def fail(self, rule: str, message: str) -> None:
        with self._lock:
            r = self.rules[rule]
            r.checked = True
            if len(r.failures) < self.MAX_PER_RULE:
                r.failures.append(message)
            elif len(r.failures) == self.MAX_PER_RULE:
                r.failures.append("... (more)")

    @property
    def passed(self) -> bool:
        return not any(r.failures for r in self.rules.values())

    def text(self) -> str:
        lines = [f"protocol check of {self.role} {self.agent}:"]
        for name, r in self.rules.items():
            lines.append(f"  {r.status:<11} {name:<10} {RULES[name]}")
            for m in r.failures:
                lines.append(f"      - {m}")
            for m in r.notes:
                lines.append(f"      . {m}")
        nfail = sum(1 for r in self.rules.values() if r.failures)
        nskip = sum(1 for r in self.rules.values() if not r.checked)
        if self.passed:
            lines.append(f"PASS: {self.role} {self.agent} follows the protocol "
                         f"({len(self.rules) - nskip} rules checked, {nskip} not checked)")
        else:
            bad = ", ".join(n for n, r in self.rules.items() if r.failures)
            lines.append(f"FAIL: {self.role} {self.agent} breaks {nfail} rule(s): {bad}")
        return "\n".join(lines)

    def to_dict(self) -> dict[str, Any]:
        return {"node": f"{self.role} {self.agent}", "passed": self.passed,
                "rules": {n: {"status": r.status, "failures": r.failures, "notes": r.notes}
                          for n, r in self.rules.items()}}


# ------------------------------------------------------------------------------------ reference


class Reference:
    """Every agent's y, v, u, x (and d) at every step 0..N, with the project's plants and laws in
    the in-process order (``docs/ARCHITECTURE.md``, steps 1-5), through the step driver's participants
    (:mod:`cosim.stepping`)."""

    def __init__(self, s) -> None:
        from cosim.build import build_design, build_graph, build_laws, build_plants
        from cosim.scenario import ADAPTIVE_LAWS
        from cosim.stepping import make_controllers, make_plant_participant

        self.s = s
        self.graph = build_graph(s)
        self.design = build_design(s, self.graph)
        laws = build_laws(s, self.design, self.graph)
        ctrls = make_controllers(s, self.design, self.graph, laws)
        self.neighbors = {a: tuple(ctrls[a].neighbors) for a in s.agent_names}
        self.adaptive = {a: s.spec.law.kind in ADAPTIVE_LAWS and "d" in laws[a].internals() for a in s.agent_names}
        names = s.agent_names
        N, h_ns = s.steps, s.h_ns
        self.N, self.h_ns = N, h_ns
        plants = build_plants(s)
        parts = {a: make_plant_participant(s, plants[a]) for a in names}
        self.y: dict[str, list[np.ndarray]] = {a: [] for a in names}
        self.v: dict[str, list[np.ndarray]] = {a: [] for a in names}
        self.u: dict[str, list[np.ndarray]] = {a: [] for a in names}
        self.x: dict[str, list[np.ndarray | None]] = {a: [] for a in names}
        self.d: dict[str, list[float]] = {a: [] for a in names}
        try:
            for p in plants.values():
                p.reset()
            for k in range(N + 1):
                t = k * h_ns * 1e-9
                Y, V, U = {}, {}, {}
                for a in names:
                    Y[a] = parts[a].outputs()
                    V[a] = ctrls[a].exchanged(Y[a])
                    self.y[a].append(np.array(Y[a], dtype=float))
                    self.v[a].append(np.array(V[a], dtype=float))
                for a in names:
                    U[a] = ctrls[a].command(t, Y[a], [V[j] for j in self.neighbors[a]])
                    self.u[a].append(np.array(U[a], dtype=float).ravel())
                    st = plants[a].get_state() if plants[a].n_states else None
                    self.x[a].append(None if st is None else np.array(st, dtype=float))
                    self.d[a].append(float(ctrls[a].internals()["d"]) if self.adaptive[a] else 0.0)
                if k == N:
                    break
                for a in names:
                    parts[a].set_inputs(U[a])
                    parts[a].step(k * h_ns, h_ns)
                    ctrls[a].advance(h_ns * 1e-9, Y[a], U[a])
        finally:
            for p in plants.values():
                p.close()


# ------------------------------------------------------------------------------------ options


@dataclass
class CheckOptions:
    listen: str | None = None  # the checker's hub endpoint (default tcp/127.0.0.1:<free port>)
    connect: tuple[str, ...] = ()  # endpoints the checker's session connects to (a device's router)
    window: int = 16
    ack_every: int = 4
    every: int | None = None  # log decimation (default: the scenario's)
    startup_timeout_s: float = 60.0  # for the node to fetch CONFIG and send READY
    progress_timeout_s: float = 30.0  # longest wait for the node's next ACK (a hang guard)
    leave_timeout_s: float = 10.0  # for the node to leave after STOP or the scheduler's disappearance
    hold_s: float = 0.3  # quiet periods: before the first GRANT, and with the grant held
    heartbeat_late_s: float = 1.0  # the longest heartbeat gap not explained by the checker's own delay
    rtol: float = 1e-9
    atol: float = 1e-12
    node_cmd: str | None = None  # a command that starts the node under test ({run_id} {endpoint} ...)
    ends: tuple[str, ...] = ("stop",)  # one session per entry: "stop" or "vanish"
    announce: Any = None  # callable(text): how to tell the user to start the node (None: silent)


def _integrity_for(root: str):
    """A fresh run secret and its sealer/checker, as in a run; ``(None, None)`` with integrity off."""
    from cosim.runtime import integrity as I

    if not I.enabled():
        return None, None
    secret = I.new_secret()
    return secret, I.Integrity(secret, root, I.new_session())


def _wait_accepting(endpoint: str, timeout_s: float) -> None:
    import re
    import socket

    m = re.match(r"^(?:tcp|tls)/(\[[^\]]+\]|[^:/]+):(\d+)", endpoint)
    if not m:
        return
    host = m.group(1).strip("[]")
    host = "127.0.0.1" if host in ("0.0.0.0", "localhost") else host
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            with socket.create_connection((host, int(m.group(2))), timeout=1.0):
                return
        except OSError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.02)


# ------------------------------------------------------------------------------------ one session


class Session:
    """One run of the node under test, ended by STOP (``end = "stop"``) or by the scheduler's token
    disappearing (``end = "vanish"``)."""

    def __init__(self, ref: Reference, cfg_scenario, role: str, agent: str, opts: CheckOptions, end: str,
                 report: Report) -> None:
        from cosim.runtime.transport import NetworkOptions, Transport, free_tcp_port

        self.ref, self.s, self.role, self.agent, self.opts, self.end = ref, cfg_scenario, role, agent, opts, end
        self.report = report
        self.label = f"[{end} session] "
        self.run_id = f"check-{role}-{agent}-{uuid.uuid4().hex[:8]}"
        self.keys = P.Keys(self.run_id)
        self.N, self.h_ns = ref.N, ref.h_ns
        s = cfg_scenario
        self.every = int(opts.every or s.log_every())
        self.W, self.A = int(opts.window), int(opts.ack_every)
        if not 1 <= self.A <= self.W:
            raise ValueError(f"ack_every {self.A} must be between 1 and the window {self.W}")
        from cosim.scenario import OBSERVER_LAWS

        self.early = s.spec.law.kind in OBSERVER_LAWS
        m = s.model_matrices()
        self.n, self.p = np.asarray(m["B"]).shape
        self.q = int(ref.y[agent][0].shape[0])
        self.endpoint = opts.listen or f"tcp/127.0.0.1:{free_tcp_port()}"
        self.secret, self.integrity = _integrity_for(self.keys.root)
        self.events: deque = deque()
        net = NetworkOptions(mode="peer", listen=(self.endpoint,), connect=tuple(opts.connect))
        self.t = Transport("protocol checker", net, integrity=self.integrity,
                           on_reject=lambda key: self.events.append((time.monotonic(), "reject", key, None)))
        self.tokens_mine: set[str] = set()
        self.config_queries = 0
        self.t_config = None
        self.t_start = time.monotonic()
        self.wall_start = time.time()
        self.loop_times: list[float] = []
        # the node under test's keys and state
        self.node_key = self.keys.node(role, agent)
        self.node_token = self.keys.alive(role, agent)
        self.tok_seen: dict[str, float] = {}
        self.tok_gone: dict[str, float] = {}
        self.ready_info: dict[str, Any] | None = None
        self.unreadable_ready = False
        self.t_ready: float | None = None
        self.granted = -1
        self.t_stop: float | None = None
        self.t_vanish: float | None = None
        self.last_step: dict[str, int] = {}
        self.sent_values: dict[str, dict[int, np.ndarray]] = {}
        self.resent: dict[str, int] = {}
        self.acked = -1
        self.acks: list[tuple[float, int]] = []
        self.heartbeats: dict[str, list[tuple[float, int]]] = {}
        self.hb_seq: dict[str, int] = {}  # protocol 2: the last heartbeat seq per process
        self.fails: list[tuple[str, int, str]] = []
        self.err: dict[str, float] = {}
        self.proc: subprocess.Popen | None = None
        self.tmp = tempfile.TemporaryDirectory(prefix="cosim-check-")
        # partner publication state (controller under test)
        self.y_next = 0
        self.u_seen = -1
        self.v_next = 0

    # ---------------------------------------------------------------- zenoh side (callbacks only queue)
    def _open(self) -> None:
        k = self.keys
        self.t.queryable(k.config, self._on_query, on_unchallenged=lambda key: self.events.append(
            (time.monotonic(), "unchallenged", key, None)))
        self.t.subscribe(k.all, lambda key, buf: self.events.append((time.monotonic(), "msg", key, buf)))
        self.t.watch_liveliness(k.alive_all, lambda key, alive: self.events.append((time.monotonic(), "alive", key, alive)))
        self.pub_grant = self.t.publisher(k.grant, remote_only=True)
        self.pub_stop = self.t.publisher(k.stop, remote_only=True)
        self.sched_token = self._token(k.alive("scheduler", "0"))
        a = self.agent
        self.pubs: dict[str, Any] = {}
        if self.role == "plant":
            partners = [("controller", a)]
            self.pubs[k.u(a)] = self.t.publisher(k.u(a), remote_only=True)
        else:
            nb_in = list(self.ref.neighbors[a])
            nb_out = [i for i in self.s.agent_names if a in self.ref.neighbors[i]]
            partners = [("plant", a)] + [("controller", j) for j in dict.fromkeys(nb_in + nb_out)]
            self.pubs[k.y(a)] = self.t.publisher(k.y(a), remote_only=True)
            for j in nb_in:
                self.pubs[k.v(j)] = self.t.publisher(k.v(j), remote_only=True)
        for role, ag in partners:
            self._token(k.alive(role, ag))
        self.nb_in = list(self.ref.neighbors[a])
        _wait_accepting(self.endpoint, 30.0)

    def _token(self, key: str):
        self.tokens_mine.add(key)
        return self.t.token(key)

    def _config_payload(self) -> bytes:
        from cosim.runtime.nodeconfig import node_section
        from cosim.runtime.nodes import RunConfig

        s = self.s
        # the failure detector's figures (docs/PROTOCOL.md, CONFIG): the defaults of a run
        from cosim.runtime import liveness as LV
        from cosim.runtime.transport import DEFAULT_LEASE_MS

        tmo = LV.Timeouts()
        liveness = {"heartbeat_period_s": HEARTBEAT_PERIOD_S, "heartbeat_timeout_s": tmo.heartbeat,
                    "lease_ms": DEFAULT_LEASE_MS, "step_timeout_s": tmo.step, "stall_timeout_s": tmo.stall,
                    "startup_timeout_s": self.opts.startup_timeout_s}
        spec = s.spec.model_dump(mode="json")
        source_text = s.source_text
        # no password in CONFIG, as in a run
        from cosim.runinfo import redacted_source
        from cosim.runtime.integrity import REDACTED

        source_text = redacted_source(s)
        if spec.get("network", {}).get("password") is not None:
            spec["network"]["password"] = REDACTED
        cfg = RunConfig(run_id=self.run_id, spec=spec, source_text=source_text,
                        path=str(s.path.resolve()) if s.path is not None else None, design=self.ref.design.to_dict(),
                        steps=self.N, h_ns=self.h_ns, every=self.every, window=self.W, ack_every=self.A,
                        early_exchange=self.early, publish_state=False,
                        node=node_section(s, self.ref.graph, design=self.ref.design, steps=self.N, h_ns=self.h_ns, every=self.every,
                                          window=self.W, ack_every=self.A, early_exchange=self.early),
                        liveness=liveness,
                        session=self.integrity.session.hex() if self.integrity is not None else "")
        return P.encode_control(P.Kind.CONFIG, 0, cfg.to_json())

    def _on_query(self, _key: str) -> bytes:
        self.events.append((time.monotonic(), "query", None, None))
        return self._payload

    # ---------------------------------------------------------------- main thread
    def run(self) -> None:
        rep, L = self.report, self.label
        self._payload = self._config_payload()
        self._open()
        try:
            self._start_node()
            if not self._pump(lambda: (self.ready_info is not None and self.node_token in self.tok_seen)
                              or self.unreadable_ready, self.opts.startup_timeout_s) or self.unreadable_ready:
                what = "fetch CONFIG" if not self.config_queries else "send READY and declare its token"
                what += f" within {self.opts.startup_timeout_s:g} s"
                if self.unreadable_ready:
                    what = "send a READY the checker can read (see rules header and integrity); the run cannot start"
                rule = "connect" if not self.config_queries else "ready"
                rep.fail(rule, f"{L}the node did not {what}" + self._stderr_tail())
                return
            rep.ok("connect", f"{L}CONFIG fetched {self.t_config - self.t_start:.2f} s after the checker listened")
            self._pump(lambda: False, self.opts.hold_s)  # nothing may come before the first GRANT
            hold = min(self.A - 1, self.N)
            self._grant(hold)
            if not self._pump(lambda: self.acked >= hold, self.opts.progress_timeout_s):
                rep.fail("ack", f"{L}no ACK for step {hold} within {self.opts.progress_timeout_s:g} s of GRANT {hold} "
                         f"(ACK when (k + 1) % ack_every == 0 or k = N; ack_every = {self.A})" + self._progress_note())
                return
            self._pump(lambda: False, self.opts.hold_s)  # grant held: nothing beyond step `hold` may come
            rep.ok("grant", f"{L}held at GRANT {hold} for {self.opts.hold_s:g} s")
            if self.end == "vanish":
                self._vanish()
                return
            while self.acked < self.N:
                target = min(self.acked + self.W, self.N)
                if target > self.granted:
                    self._grant(target)
                before = self.acked
                if not self._pump(lambda: self.acked > before, self.opts.progress_timeout_s):
                    nxt = self._next_ack(before)
                    rep.fail("ack", f"{L}no ACK for step {nxt} within {self.opts.progress_timeout_s:g} s "
                             f"(granted {self.granted}; ACK when (k + 1) % ack_every == 0 or k = N)" + self._progress_note())
                    return
            self._pump(lambda: False, 0.2)
            self._stop()
        finally:
            self._finish()

    def _pump(self, until, timeout_s: float) -> bool:
        """Handle events until ``until()`` or ``timeout_s`` (a bound, never a figure that is judged)."""
        deadline = time.monotonic() + timeout_s
        ev = self.events
        while True:
            now = time.monotonic()
            self.loop_times.append(now)
            while ev:
                self._handle(*ev.popleft())
            if until():
                return True
            if now > deadline:
                return False
            if self.proc is not None and self.proc.poll() is not None and self.t_stop is None and self.t_vanish is None:
                self._drain_briefly()
                if until():
                    return True
                self.report.fail("connect" if self.ready_info is None else "stop",
                                 f"{self.label}the node exited with status {self.proc.returncode} before the end "
                                 f"of the run" + self._stderr_tail())
                return False
            time.sleep(0.002)

    def _drain_briefly(self) -> None:
        t_end = time.monotonic() + 0.2
        while time.monotonic() < t_end:
            while self.events:
                self._handle(*self.events.popleft())
            time.sleep(0.01)

    def _grant(self, k: int) -> None:
        self.granted = k
        self.pub_grant.put(P.encode_control(P.Kind.GRANT, k))
        if self.role == "controller":
            self._feed_controller()

    def _stop(self) -> None:
        self.t_stop = time.monotonic()
        self.pub_stop.put(P.encode_control(P.Kind.STOP, self.N, "completed"))
        left = self._pump(self._node_gone, self.opts.leave_timeout_s)
        code = self._wait_exit()
        rep, L = self.report, self.label
        if not left:
            rep.fail("stop", f"{L}the node's tokens are still there {self.opts.leave_timeout_s:g} s after STOP")
        elif code not in (None, 0):
            rep.fail("stop", f"{L}exit status {code} after STOP (expected 0)" + self._stderr_tail())
        else:
            gone = max(self.tok_gone.values()) - self.t_stop
            rep.ok("stop", f"{L}left {gone:.2f} s after STOP" + ("" if code is None else ", exit status 0"))
        if self.fails:
            rep.fail("stop", f"{L}the node sent FAIL in a run that completed: {self.fails[0][2]!r}")

    def _vanish(self) -> None:
        self.t_vanish = time.monotonic()
        self.tokens_mine.discard(self.keys.alive("scheduler", "0"))
        self.sched_token.undeclare()
        left = self._pump(self._node_gone, self.opts.leave_timeout_s)
        code = self._wait_exit()
        rep, L = self.report, self.label
        if not left:
            rep.fail("vanish", f"{L}the node's tokens are still there {self.opts.leave_timeout_s:g} s after the "
                     f"scheduler's token disappeared")
        elif code == 0:
            rep.fail("vanish", f"{L}exit status 0 after the scheduler vanished (a failed run: expected not 0)")
        else:
            gone = max(self.tok_gone.values()) - self.t_vanish
            rep.ok("vanish", f"{L}left {gone:.2f} s after the scheduler's token disappeared"
                   + ("" if code is None else f", exit status {code}"))
        self._drain_briefly()
        if self.fails:
            rep.ok("fail", f"{L}FAIL on the scheduler's disappearance: {self.fails[0][2]!r}")

    def _node_gone(self) -> bool:
        keys = [self.node_token] + [k for k in self.tok_seen if "/alive/process/" in k]
        return all(k in self.tok_gone and self.tok_gone[k] >= self.tok_seen.get(k, 0) for k in keys)

    # ---------------------------------------------------------------- the node under test as a process
    def _start_node(self) -> None:
        cmd = self.opts.node_cmd
        secret_file = None
        if self.secret is not None:
            from cosim.runtime import integrity as I

            secret_file = str(I.write_secret_file(Path(self.tmp.name) / "run.secret", self.secret))
        if cmd is None:
            if self.opts.announce is not None:
                lines = [f"run id: {self.run_id}", f"listening on: {self.endpoint}",
                         f"start {self.role} {self.agent} now (within {self.opts.startup_timeout_s:g} s), e.g. "
                         f"cosim node {self.role} --agent {self.agent} --run-id {self.run_id} --connect {self.endpoint}"]
                if secret_file:
                    lines.insert(2, f"run secret file: {secret_file}")
                    lines[-1] += f" --secret-file {secret_file}"
                self.opts.announce("\n".join(lines))
            return
        subst = {"{run_id}": self.run_id, "{endpoint}": self.endpoint, "{agent}": self.agent,
                 "{secret_file}": secret_file or ""}
        argv = []
        for tok in shlex.split(cmd):
            for k, v in subst.items():
                tok = tok.replace(k, v)
            argv.append(tok)
        env = dict(os.environ)
        if self.secret is not None:
            from cosim.runtime import integrity as I

            env[I.SECRET_ENV] = I.encode_secret(self.secret)
        self.stderr_path = Path(self.tmp.name) / "node.stderr"
        with open(self.stderr_path, "wb") as err:
            self.proc = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=err,
                                         env=env, start_new_session=True)

    def _wait_exit(self) -> int | None:
        if self.proc is None:
            return None
        try:
            return self.proc.wait(self.opts.leave_timeout_s)
        except subprocess.TimeoutExpired:
            return None

    def _stderr_tail(self) -> str:
        if self.proc is None:
            return ""
        try:
            tail = self.stderr_path.read_text(errors="replace").strip().splitlines()[-3:]
        except OSError:
            return ""
        return (" (node stderr: " + " | ".join(tail) + ")") if tail else ""

    def _progress_note(self) -> str:
        keys = ", ".join(f"{k.rsplit('/', 2)[-2]}/{k.rsplit('/', 1)[-1]} at {v}" for k, v in self.last_step.items())
        return f"; last DATA: {keys or 'none'}; last ACK: {self.acked}" + self._stderr_tail()

    def _finish(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            try:  # our own child, in its own session: end it and everything it started
                os.killpg(self.proc.pid, signal.SIGTERM)
                self.proc.wait(2.0)
            except (OSError, subprocess.TimeoutExpired):
                try:
                    os.killpg(self.proc.pid, signal.SIGKILL)
                    self.proc.wait(2.0)
                except (OSError, subprocess.TimeoutExpired):
                    pass
        self._judge_heartbeats()
        self._judge_integrity()
        proc = (self.ready_info or {}).get("process")
        if isinstance(proc, str) and proc:
            if self.keys.alive("process", proc) not in self.tok_seen:
                self.report.fail("tokens", f"{self.label}no token {self.keys.alive('process', proc)} (READY's process)")
            elif self.node_token in self.tok_seen:
                # a token and a message travel apart (liveliness vs data), so allow them a second
                lag = self.tok_seen[self.node_token] - (self.t_ready or 0.0)
                if lag > 1.0:
                    self.report.fail("tokens", f"{self.label}READY {lag:.1f} s before the token {self.node_token}")
                else:
                    self.report.ok("tokens")
        if self.resent:
            self.report.ok("data", f"{self.label}identical values re-sent (allowed): "
                           + ", ".join(f"{n} x {sig}" for sig, n in self.resent.items()))
        if self.err:
            worst = ", ".join(f"{sig} {e:.1e}" for sig, e in self.err.items())
            self.report.ok("values", f"{self.label}largest differences from the reference: {worst}")
        self.t.close()
        self.tmp.cleanup()

    # ---------------------------------------------------------------- event handling
    def _handle(self, t: float, what: str, key: str | None, data: Any) -> None:
        if what == "query":
            self.config_queries += 1
            if self.t_config is None:
                self.t_config = t
            return
        if what == "unchallenged":  # protocol 2: a CONFIG request without the 16-byte challenge
            self.config_queries += 1
            self.report.fail("header", f"{self.label}a CONFIG request on {key} without the 16-byte challenge "
                             f"(speaks protocol 1, this run protocol {P.VERSION}: section 3a)")
            return
        if what == "reject":  # a message failed the integrity check (counted; judged at the end)
            if key == self.node_key and self.ready_info is None:
                self.unreadable_ready = True
            return
        if what == "alive":
            if key in self.tokens_mine:
                return
            if data:
                self.tok_seen.setdefault(key, t)
                self.tok_gone.pop(key, None)
            else:
                self.tok_gone[key] = t
            if key not in (self.node_token,) and "/alive/process/" not in key and data:
                self.report.fail("tokens", f"{self.label}unexpected liveliness token {key}")
            return
        self._on_message(t, key, data)

    def _on_message(self, t: float, key: str, buf: bytes) -> None:
        rep, L, k = self.report, self.label, self.keys
        try:
            kind, count, step = P.decode_header(buf)
        except P.ProtocolError as exc:
            rep.fail("header", f"{L}{key}: {exc}")
            if key == self.node_key and self.ready_info is None:
                self.unreadable_ready = True  # the run cannot start: end the session now
            return
        if kind not in set(P.Kind):
            rep.fail("header", f"{L}{key}: unknown kind {kind}")
            return
        kind = P.Kind(kind)
        size = len(buf) - P.HEADER_SIZE
        want = 8 * count if kind == P.Kind.DATA else (16 if kind == P.Kind.HEARTBEAT else count)
        if size != want or (kind == P.Kind.HEARTBEAT and count != P.HEARTBEAT_COUNT):
            rep.fail("header", f"{L}{key}: {kind.name} with count {count} and {size} payload bytes")
            return
        rep.ok("header")
        if self.t_stop is not None and kind in (P.Kind.DATA, P.Kind.ACK):
            rep.fail("stop", f"{L}{kind.name} on {key} after STOP")
        data_keys = ({k.y(self.agent): "y", k.x(self.agent): "x"} if self.role == "plant"
                     else {k.u(self.agent): "u", k.v(self.agent): "v"})
        rep.ok("keys")
        if key in data_keys:
            if kind != P.Kind.DATA:
                rep.fail("keys", f"{L}{kind.name} on the data key {key}")
                return
            self._on_data(t, key, data_keys[key], *P.decode_data(buf))
        elif key == self.node_key:
            if kind == P.Kind.READY:
                self._on_ready(t, step, buf)
            elif kind == P.Kind.ACK:
                self._on_ack(t, buf)
            elif kind == P.Kind.FAIL:
                self._on_fail(key, buf)
            else:
                rep.fail("keys", f"{L}{kind.name} on {key} (READY, ACK, FAIL go there)")
        elif key.startswith(k.root + "/node/process/"):
            proc = key.rsplit("/", 1)[1]
            if kind == P.Kind.HEARTBEAT:
                hb_step, busy, seq = P.decode_heartbeat(buf)
                last_seq = self.hb_seq.get(proc, 0)
                if seq <= last_seq:
                    rep.fail("heartbeat", f"{L}{key}: seq {seq} after {last_seq} (strictly increasing from 1)")
                    return
                self.hb_seq[proc] = seq
                self.heartbeats.setdefault(proc, []).append((t, hb_step))
                if not (busy >= 0 and np.isfinite(busy)):
                    rep.fail("heartbeat", f"{L}{key}: busy seconds {busy!r} (must be >= 0)")
            elif kind == P.Kind.FAIL:
                self._on_fail(key, buf)
            elif kind.name == "REJECT":
                rep.ok("integrity", f"{L}the node reported dropped messages: {P.decode_text(buf)[2][:200]}")
            else:
                rep.fail("keys", f"{L}{kind.name} on {key} (HEARTBEAT, FAIL go there)")
        else:
            rep.fail("keys", f"{L}{kind.name} on {key}, a key the {self.role} under test does not own")

    def _on_data(self, t: float, key: str, sig: str, step: int, values: np.ndarray) -> None:
        rep, L = self.report, self.label
        limit = self.granted + (1 if (sig == "v" and self.early) else 0)
        if self.granted < 0:
            rep.fail("grant", f"{L}{sig}(t_{step}) on {key} before the first GRANT")
        elif step > limit:
            rep.fail("grant", f"{L}{sig}(t_{step}) beyond the granted step {self.granted}")
        last = self.last_step.get(key, -1)
        first = self.sent_values.setdefault(key, {})
        if step in first:  # re-sent after a pause (recovery from lapsed links): must be the same value
            if np.array_equal(first[step], values):
                self.resent[sig] = self.resent.get(sig, 0) + 1
            else:
                rep.fail("data", f"{L}a second, different {sig}(t_{step}) on {key}")
            return
        if step != last + 1:
            rep.fail("data", f"{L}{sig}(t_{step}) on {key} after {sig}(t_{last}) (one value per step, in order)")
        else:
            rep.ok("data")
        first[step] = values.copy()
        self.last_step[key] = max(last, step)
        if not 0 <= step <= self.N:
            rep.fail("data", f"{L}{sig}(t_{step}): the run has steps 0..{self.N}")
            return
        ref = {"y": self.ref.y, "x": self.ref.x, "u": self.ref.u, "v": self.ref.v}[sig][self.agent][step]
        if ref is None or values.shape != ref.shape:
            rep.fail("data", f"{L}{sig}(t_{step}) has {values.shape[0]} values, expected "
                     f"{'none' if ref is None else ref.shape[0]}")
            return
        self._compare(sig, step, values, ref)
        if self.role == "plant" and sig == "y" and step <= self.N:
            self.pubs[self.keys.u(self.agent)].put(P.encode_data(step, self.ref.u[self.agent][step]))
        elif self.role == "controller" and sig == "u":
            self.u_seen = max(self.u_seen, step)
            self._feed_controller()

    def _compare(self, sig: str, step: int, got: np.ndarray, want: np.ndarray) -> None:
        err = np.abs(got - want)
        e = float(err.max()) if err.size else 0.0
        if not np.isfinite(e):
            e = float("inf")
        self.err[sig] = max(self.err.get(sig, 0.0), e)
        if np.all(err <= self.opts.atol + self.opts.rtol * np.abs(want)):
            self.report.ok("values")
        else:
            self.report.fail("values", f"{self.label}{sig}(t_{step}) = {np.array2string(got, precision=12)}, "
                             f"reference {np.array2string(want, precision=12)}")

    def _feed_controller(self) -> None:
        """Partners of a controller under test: plant i publishes y(t_k) once k is granted and u(t_{k-1})
        arrived; every in-neighbour j publishes v_j(t_k) once k is granted."""
        a, k = self.agent, self.keys
        while self.y_next <= min(self.granted, self.N) and self.y_next <= self.u_seen + 1:
            self.pubs[k.y(a)].put(P.encode_data(self.y_next, self.ref.y[a][self.y_next]))
            self.y_next += 1
        while self.v_next <= min(self.granted, self.N):
            for j in self.nb_in:
                self.pubs[k.v(j)].put(P.encode_data(self.v_next, self.ref.v[j][self.v_next]))
            self.v_next += 1

    def _layout(self) -> list[tuple[str, int]]:
        if self.role == "plant":
            return [("y", self.q), ("x", self.n)]
        return [("u", self.p), ("v", self.n)] + ([("d", 1)] if self.ref.adaptive[self.agent] else [])

    def _on_ready(self, t: float, step: int, buf: bytes) -> None:
        rep, L = self.report, self.label
        _, _, text = P.decode_text(buf)
        if self.ready_info is not None:
            if text == self.ready_text and self.granted < 0:  # re-sent until the first GRANT
                rep.ok("ready", f"{L}READY re-sent (identical) before the first GRANT")
            else:
                rep.fail("ready", f"{L}a second READY" + (" after the first GRANT" if self.granted >= 0
                                                           else " that differs from the first"))
            return
        self.ready_text = text
        try:
            info = json.loads(text)
        except json.JSONDecodeError as exc:
            rep.fail("ready", f"{L}READY is not JSON: {exc}")
            self.ready_info = {}
            return
        self.ready_info = info if isinstance(info, dict) else {}
        self.t_ready = t
        if step != -1:
            rep.fail("ready", f"{L}READY with header step {step} (expected -1)")
        if info.get("role") != self.role or str(info.get("agent")) != self.agent:
            rep.fail("ready", f"{L}READY role/agent {info.get('role')!r}/{info.get('agent')!r}, expected "
                     f"{self.role!r}/{self.agent!r}")
        recs = info.get("records")
        want = self._layout()
        try:
            got = [(str(s), int(d)) for s, d in recs]
        except (TypeError, ValueError):
            got = None
        ok = got is not None and (got == want or (self.role == "plant" and got == want[:1]))
        if not ok:
            rep.fail("ready", f"{L}records {recs!r}, expected {[list(x) for x in want]}"
                     + (" (x optional)" if self.role == "plant" else ""))
        self.layout = got if ok else want
        proc = info.get("process")
        if not isinstance(proc, str) or not proc or not all(c.isalnum() or c in "_.-" for c in proc):
            rep.fail("ready", f"{L}process {proc!r}: the name in alive/process/<name> (letters, digits, _ . -)")
        if not isinstance(info.get("pid"), int):
            rep.fail("ready", f"{L}pid {info.get('pid')!r}: an integer")
        for fld in ("subscriptions", "publications"):
            if not isinstance(info.get(fld), list) or not all(isinstance(x, str) for x in info.get(fld)):
                rep.fail("ready", f"{L}{fld} {info.get(fld)!r}: a list of key expressions")
        self._check_discipline(info.get("subscriptions") or [], info.get("publications") or [])
        rep.ok("ready", f"{L}READY {json.dumps({k: info.get(k) for k in ('role', 'agent', 'records', 'process')})}")

    def _check_discipline(self, subs: list[str], pubs: list[str]) -> None:
        k, a, rep, L = self.keys, self.agent, self.report, self.label
        if self.role == "plant":
            need, allowed_pub = [k.u(a)], {k.y(a), k.x(a)}
        else:
            need = [k.y(a)] + [k.v(j) for j in self.nb_in]
            allowed_pub = {k.u(a), k.v(a)}
        for key in need:
            if key not in subs:
                rep.fail("ready", f"{L}subscriptions lack {key}")
        allowed_sub = set(need) | {k.ctl, k.root + "/ctl/**", k.grant, k.stop}
        for key in subs:
            if key not in allowed_sub:
                rep.fail("ready", f"{L}subscription {key} breaks the information discipline")
        for key in pubs:
            if key not in allowed_pub:
                rep.fail("ready", f"{L}publication {key}: not a key this {self.role} sends on")

    def _next_ack(self, prev: int) -> int:
        k = prev + 1
        while k < self.N and (k + 1) % self.A:
            k += 1
        return min(k, self.N)

    def _on_ack(self, t: float, buf: bytes) -> None:
        rep, L = self.report, self.label
        try:
            last, timing, steps, recs = P.decode_ack(buf)
        except (P.ProtocolError, struct_error) as exc:
            rep.fail("ack", f"{L}malformed ACK: {exc}")
            return
        prev = self.acked
        if last <= prev:  # a repeat (re-sent after a pause): the scheduler drops it
            return
        want = self._next_ack(prev)
        if last != want:
            rep.fail("ack", f"{L}ACK for step {last} after the ACK of step {prev}; expected {want} "
                     f"(ACK when (k + 1) % ack_every == 0 or k = N; ack_every = {self.A}, N = {self.N})")
        if last <= prev:
            return
        if last > self.granted:
            rep.fail("grant", f"{L}ACK for step {last} beyond the granted step {self.granted}")
        nt = timing.shape[0]
        if nt != last - prev:
            rep.fail("ack", f"{L}ACK {last}: {nt} timing pairs, expected {last - prev} (steps {prev + 1}..{last})")
        elif nt:
            end, comp = timing[:, 0], timing[:, 1]
            now_wall = time.time()
            if not (np.all(np.isfinite(timing)) and np.all(np.diff(end) >= 0)
                    and end[0] >= self.wall_start - 5 and end[-1] <= now_wall + 5):
                rep.fail("ack", f"{L}ACK {last}: timing 'end' must be the Unix time each step ended, non-decreasing "
                         f"(got {end[0]:.3f}..{end[-1]:.3f}, now {now_wall:.3f})")
            if not np.all((comp >= 0) & (comp < 3600)):
                rep.fail("ack", f"{L}ACK {last}: timing 'compute' must be seconds >= 0 (got {comp.min():g}..{comp.max():g})")
        want_steps = [k for k in range(prev + 1, last + 1) if k % self.every == 0 or k == self.N]
        if [int(s) for s in steps] != want_steps:
            rep.fail("ack", f"{L}ACK {last}: records for steps {[int(s) for s in steps]}, expected {want_steps} "
                     f"(k % every == 0 or k = N; every = {self.every})")
        else:
            lay = getattr(self, "layout", self._layout())
            rl = sum(d for _s, d in lay)
            if steps.size and recs.shape[1] != rl:
                rep.fail("ack", f"{L}ACK {last}: records of {recs.shape[1]} values, the READY layout has {rl}")
            else:
                for i, k in enumerate(want_steps):
                    off = 0
                    for sig, d in lay:
                        ref = self._ref_record(sig, k)
                        if ref is not None:
                            self._compare(f"recorded {sig}", k, recs[i, off:off + d], ref)
                        off += d
        self.acked = last
        self.acks.append((t, last))
        rep.ok("ack")

    def _ref_record(self, sig: str, k: int) -> np.ndarray | None:
        a = self.agent
        if sig == "d":
            return np.array([self.ref.d[a][k]])
        table = {"y": self.ref.y, "x": self.ref.x, "u": self.ref.u, "v": self.ref.v}.get(sig)
        return None if table is None else table[a][k]

    def _on_fail(self, key: str, buf: bytes) -> None:
        rep, L = self.report, self.label
        _, step, text = P.decode_text(buf)
        self.fails.append((key, step, text))
        names = (f"{self.role} {self.agent}", str((self.ready_info or {}).get("process", "")).replace("-", " "))
        if not any(n and n in text for n in names) or "step" not in text:
            rep.fail("fail", f"{L}FAIL text {text[:120]!r} must name the node ({names[0]!r}) and the step")
        else:
            rep.ok("fail", f"{L}FAIL at step {step}: {text[:120]!r}")
        if self.t_stop is None and self.t_vanish is None:
            rep.fail("values" if "step" in text else "fail", f"{L}the node failed during the run: {text[:200]!r}")

    # ---------------------------------------------------------------- judgements at the end
    def _own_stall(self, t0: float, t1: float) -> float:
        """The longest gap of the checker's own loop in [t0, t1]: a delay the machine, not the node, made."""
        lt = [x for x in self.loop_times if t0 <= x <= t1]
        return max((b - a for a, b in zip(lt, lt[1:])), default=t1 - t0)

    def _judge_heartbeats(self) -> None:
        rep, L = self.report, self.label
        if self.t_ready is None:
            return
        proc = str((self.ready_info or {}).get("process", ""))
        others = sorted(set(self.heartbeats) - {proc})
        if others:
            rep.fail("heartbeat", f"{L}HEARTBEAT on node/process/{others[0]}, but READY names process {proc!r}")
        t_end = min(x for x in (self.t_stop, self.t_vanish, time.monotonic()) if x is not None)
        hb = [(t, s) for t, s in self.heartbeats.get(proc, []) if t <= t_end]
        if not hb:
            rep.fail("heartbeat", f"{L}no HEARTBEAT on node/process/{proc} in {t_end - self.t_ready:.1f} s after READY")
            return
        times = [self.t_ready] + [t for t, _ in hb] + [t_end]
        gaps = [(b - a - self._own_stall(a, b) if b - a > self.opts.heartbeat_late_s else b - a, a)
                for a, b in zip(times, times[1:])]
        late = [(g, a) for g, a in gaps if g > self.opts.heartbeat_late_s]
        med = statistics.median([b - a for a, b in zip(times[1:-1], times[2:-1])] or [0.0])
        if late:
            g, a = max(late)
            rep.fail("heartbeat", f"{L}no HEARTBEAT for {g:.2f} s (from {a - self.t_ready:.2f} s after READY; "
                     f"period {HEARTBEAT_PERIOD_S:g} s, late beyond {self.opts.heartbeat_late_s:g} s)")
        if med > 2.5 * HEARTBEAT_PERIOD_S:
            rep.fail("heartbeat", f"{L}median HEARTBEAT interval {med:.2f} s (period {HEARTBEAT_PERIOD_S:g} s)")
        steps = [s for _, s in hb]
        if any(b < a for a, b in zip(steps, steps[1:])):
            rep.fail("heartbeat", f"{L}HEARTBEAT step went back ({steps[:12]}...)")
        if max(steps) > self.N:
            rep.fail("heartbeat", f"{L}HEARTBEAT step {max(steps)} beyond N = {self.N} (the last completed step)")
        if min(steps) < -1:
            rep.fail("heartbeat", f"{L}HEARTBEAT step {min(steps)} below -1 (the last completed step)")
        rep.ok("heartbeat", f"{L}{len(hb)} heartbeats, median interval {med * 1e3:.0f} ms")

    def _judge_integrity(self) -> None:
        if self.integrity is None:
            return
        mine = {f"{self.role} {self.agent}"}
        proc = (self.ready_info or {}).get("process")
        if proc:
            mine.add(f"process {proc}")
        bad = [r for r in self.integrity.rejected.items() if r.sender in mine or r.sender is None]
        for r in bad:
            self.report.fail("integrity", f"{self.label}{r.count} message(s) dropped on {r.key}: {r.reason}")
        if not bad:
            self.report.ok("integrity", f"{self.label}every message of the node carried its tag")


from struct import error as struct_error  # noqa: E402  (a truncated ACK sub-header)


# ------------------------------------------------------------------------------------ entry point


def check_node(scenario, role: str, agent: str, opts: CheckOptions) -> Report:
    """Check one node (``role`` plant or controller, agent ``agent``) of ``scenario`` against the protocol:
    one session per entry of ``opts.ends``. Returns the :class:`Report`."""
    if role not in ("plant", "controller"):
        raise ValueError(f"role {role!r}: use 'plant' or 'controller'")
    agent = str(agent)
    if agent not in scenario.agent_names:
        raise ValueError(f"agent {agent!r}: not in the scenario (agents: {', '.join(scenario.agent_names)})")
    for end in opts.ends:
        if end not in ("stop", "vanish"):
            raise ValueError(f"end {end!r}: use 'stop' or 'vanish'")
    ref = Reference(scenario)
    report = Report(role, agent)
    for end in opts.ends:
        Session(ref, scenario, role, agent, opts, end, report).run()
    return report


__all__ = ["CheckOptions", "RULES", "Reference", "Report", "Session", "check_node"]
