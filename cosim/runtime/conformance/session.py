"""One session of a check: the checker plays the scheduler and the partners of the node under test
(its CONFIG, tokens, DATA, GRANT windows with a held grant, STOP or a vanished scheduler) and routes
every message the node sends to the checks of :mod:`.messages`; :mod:`.judges` give the verdicts that
need the whole session."""

from __future__ import annotations

import os
import shlex
import signal
import subprocess
import tempfile
import time
import uuid
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np

from cosim.runtime import protocol as P
from cosim.runtime.conformance.delay import DelayMeter
from cosim.runtime.conformance.inject import Injector
from cosim.runtime.conformance.judges import Judges
from cosim.runtime.conformance.matching import SubscriptionProbe
from cosim.runtime.conformance.messages import MessageChecks
from cosim.runtime.conformance.options import CheckOptions
from cosim.runtime.conformance.reference import Reference
from cosim.runtime.conformance.rules import HEARTBEAT_PERIOD_S, Report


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



class Session(MessageChecks, Judges):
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
        self.t_exit: float | None = None  # when the node's process was seen to have exited during the run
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
        self.grants: list[tuple[float, int]] = []  # (time, step) of every GRANT sent
        self.t_msg = 0.0  # arrival time of the message being handled
        self.delay = DelayMeter(HEARTBEAT_PERIOD_S)  # the machine's scheduling delay (heartbeat lateness)
        # the receiving side: the input key whose replays and stale copies are sent
        self.primary_input = self.keys.u(agent) if role == "plant" else self.keys.y(agent)
        self.inject = Injector(self)

    # ---------------------------------------------------------------- zenoh side (callbacks only queue)
    def _open(self) -> None:
        k = self.keys
        self.t.queryable(k.config, self._on_query, on_unchallenged=lambda key: self.events.append(
            (time.monotonic(), "unchallenged", key, None)))
        self.t.subscribe(k.all, lambda key, buf: self.events.append((time.monotonic(), "msg", key, buf)))
        self.t.watch_liveliness(k.alive_all,
                                lambda key, alive: self.events.append((time.monotonic(), "alive", key, alive)))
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
        probes = dict(self.pubs)
        probes.update({k.grant: self.pub_grant, k.stop: self.pub_stop})
        self.sub_probe = SubscriptionProbe(self.t, k, list(self.s.agent_names), probes)
        _wait_accepting(self.endpoint, 30.0)

    def _token(self, key: str):
        self.tokens_mine.add(key)
        return self.t.token(key)

    def _config_payload(self) -> bytes:
        """A CONFIG like a run's (the run's builder), with the failure detector's default figures."""
        from cosim.runtime import liveness as LV
        from cosim.runtime.config_reply import Flow, config_reply, liveness_section
        from cosim.runtime.transport import DEFAULT_LEASE_MS

        flow = Flow(steps=self.N, h_ns=self.h_ns, every=self.every, window=self.W, ack_every=self.A,
                    early_exchange=self.early)
        return config_reply(self.s, run_id=self.run_id, design=self.ref.design, graph=self.ref.graph, flow=flow,
                            liveness=liveness_section(LV.Timeouts(), DEFAULT_LEASE_MS, self.opts.startup_timeout_s),
                            session=self.integrity.session.hex() if self.integrity and self.integrity.session else "")

    def _on_query(self, _key: str) -> bytes:
        self.events.append((time.monotonic(), "query", None, None))
        return self._payload

    # ---------------------------------------------------------------- main thread
    def run(self) -> None:
        rep, L = self.report, self.label
        self._payload = self._config_payload()
        self._open()
        self.delay.start()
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
            rep.ok("connect", f"{L}CONFIG fetched {(self.t_config or self.t_start) - self.t_start:.2f} s after the "
                   f"checker listened")
            self._pump(lambda: False, self.opts.hold_s)  # nothing may come before the first GRANT
            hold = min(self.A - 1, self.N)
            self._grant(hold)
            if not self._pump(lambda: self.acked >= hold, self.opts.progress_timeout_s):
                rep.fail("ack", f"{L}no ACK for step {hold} within {self.opts.progress_timeout_s:g} s of GRANT {hold} "
                         f"(ACK when (k + 1) % ack_every == 0 or k = N; ack_every = {self.A})" + self._progress_note())
                return
            self.inject.forged_grant()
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
                if not self._pump(lambda before=before: self.acked > before, self.opts.progress_timeout_s):
                    nxt = self._next_ack(before)
                    rep.fail("ack", f"{L}no ACK for step {nxt} within {self.opts.progress_timeout_s:g} s "
                             f"(granted {self.granted}; ACK when (k + 1) % ack_every == 0 or k = N)"
                             + self._progress_note())
                    return
            self._pump(lambda: False, 0.2)
            # the heartbeat step after the last ACK is judged: two heartbeats (a hang guard bounds the wait)
            t_last = self.acks[-1][0] if self.acks else 0.0
            self._pump(lambda: self._heartbeats_after(t_last) >= 2, self.opts.progress_timeout_s)
            self._stop()
        finally:
            self._finish()

    def _pump(self, until, timeout_s: float) -> bool:
        """Handle events until ``until()`` or ``timeout_s`` (a bound, never a figure that is judged)."""
        deadline = time.monotonic() + timeout_s
        ev = self.events
        wake_at = time.monotonic()
        while True:
            now = time.monotonic()
            self.delay.note_loop(now, now - wake_at)
            while ev:
                self._handle(*ev.popleft())
            if until():
                return True
            if now > deadline:
                return False
            if self.proc is not None and self.proc.poll() is not None and self.t_stop is None and self.t_vanish is None:
                self.t_exit = self.t_exit or now
                self._drain_briefly()
                if until():
                    return True
                self.report.fail("connect" if self.ready_info is None else "stop",
                                 f"{self.label}the node exited with status {self.proc.returncode} before the end "
                                 f"of the run" + self._stderr_tail())
                self.inject.blame(now, f"it exited with status {self.proc.returncode}")
                return False
            wake_at = time.monotonic() + 0.002
            time.sleep(0.002)

    def _drain_briefly(self) -> None:
        t_end = time.monotonic() + 0.2
        while time.monotonic() < t_end:
            while self.events:
                self._handle(*self.events.popleft())
            time.sleep(0.01)

    def _grant(self, k: int) -> None:
        self.granted = k
        self.grants.append((time.monotonic(), k))
        self.pub_grant.put(P.encode_control(P.Kind.GRANT, k))
        if self.role == "controller":
            self._feed_controller()

    def _stop(self) -> None:
        self.t_stop = time.monotonic()
        self.pub_stop.put(P.encode_control(P.Kind.STOP, self.N, "completed"))
        left = self._pump(self._node_gone, self.opts.leave_timeout_s)
        self._judge_stop(left, self._wait_exit())

    def _vanish(self) -> None:
        self.t_vanish = time.monotonic()
        self.tokens_mine.discard(self.keys.alive("scheduler", "0"))
        self.sched_token.undeclare()
        left = self._pump(self._node_gone, self.opts.leave_timeout_s)
        self._judge_vanish(left, self._wait_exit())
        self._drain_briefly()
        self._judge_fail_on_vanish()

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
                         (f"start {self.role} {self.agent} now (within {self.opts.startup_timeout_s:g} s), e.g. "
                          f"cosim node {self.role} --agent {self.agent} --run-id {self.run_id} "
                          f"--connect {self.endpoint}")]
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
        self.delay.stop()
        self._judge_session()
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
            assert key is not None  # a liveliness event always names its key
            if data:
                self.tok_seen.setdefault(key, t)
                self.tok_gone.pop(key, None)
            else:
                self.tok_gone[key] = t
            if key not in (self.node_token,) and "/alive/process/" not in key and data:
                self.report.fail("tokens", f"{self.label}unexpected liveliness token {key}")
            return
        assert key is not None  # a message always arrives on a key
        self._on_message(t, key, data)


__all__ = ["Session"]
