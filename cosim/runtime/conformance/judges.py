"""Verdicts that need the whole session: how the node left (STOP, a vanished scheduler), its tokens,
heartbeats (gaps and step field), integrity, subscriptions, and the summaries of its data and values
(methods of the session)."""

from __future__ import annotations

import statistics
import time
from itertools import pairwise

from cosim.runtime import liveness as LV
from cosim.runtime.conformance.rules import HEARTBEAT_PERIOD_S
from cosim.runtime.conformance.state import SessionState


class Judges(SessionState):
    """The end-of-session judgements (mixed into the session)."""

    def _stderr_tail(self) -> str:
        """The node's last words (the session knows its stderr)."""
        raise NotImplementedError

    def _judge_session(self) -> None:
        """Every verdict over the whole session, once the node under test is gone."""
        self._judge_heartbeats()
        self._judge_heartbeat_steps()
        self._judge_integrity()
        self._judge_subscriptions()
        self.inject.judge()
        self._judge_tokens()
        self._judge_summaries()

    def _judge_stop(self, left: bool, code: int | None) -> None:
        """Rule ``stop``: after STOP the node's tokens go and it exits 0, without FAIL."""
        rep, L = self.report, self.label
        if not left:
            rep.fail("stop", f"{L}the node's tokens are still there {self.opts.leave_timeout_s:g} s after STOP")
        elif code not in (None, 0):
            rep.fail("stop", f"{L}exit status {code} after STOP (expected 0)" + self._stderr_tail())
        else:
            gone = max(self.tok_gone.values()) - (self.t_stop or 0.0)
            rep.ok("stop", f"{L}left {gone:.2f} s after STOP" + ("" if code is None else ", exit status 0"))
        if self.fails:
            rep.fail("stop", f"{L}the node sent FAIL in a run that completed: {self.fails[0][2]!r}")

    def _judge_vanish(self, left: bool, code: int | None) -> None:
        """Rule ``vanish``: when the scheduler's token goes, the node's tokens go and it exits not 0."""
        rep, L = self.report, self.label
        if not left:
            rep.fail("vanish", f"{L}the node's tokens are still there {self.opts.leave_timeout_s:g} s after the "
                     f"scheduler's token disappeared")
        elif code == 0:
            rep.fail("vanish", f"{L}exit status 0 after the scheduler vanished (a failed run: expected not 0)")
        else:
            gone = max(self.tok_gone.values()) - (self.t_vanish or 0.0)
            rep.ok("vanish", f"{L}left {gone:.2f} s after the scheduler's token disappeared"
                   + ("" if code is None else f", exit status {code}"))

    def _judge_fail_on_vanish(self) -> None:
        if self.fails:
            self.report.ok("fail", f"{self.label}FAIL on the scheduler's disappearance: {self.fails[0][2]!r}")

    def _judge_tokens(self) -> None:
        """Rule ``tokens``: READY's process has its token, and the node's token came with READY."""
        proc = (self.ready_info or {}).get("process")
        if not (isinstance(proc, str) and proc):
            return
        if self.keys.alive("process", proc) not in self.tok_seen:
            self.report.fail("tokens", f"{self.label}no token {self.keys.alive('process', proc)} (READY's process)")
        elif self.node_token in self.tok_seen:
            # a token and a message travel apart (liveliness vs data), so allow them a second
            lag = self.tok_seen[self.node_token] - (self.t_ready or 0.0)
            if lag > 1.0:
                self.report.fail("tokens", f"{self.label}READY {lag:.1f} s before the token {self.node_token}")
            else:
                self.report.ok("tokens")

    def _judge_summaries(self) -> None:
        """Notes of rules ``data`` (identical re-sends) and ``values`` (the largest differences)."""
        if self.resent:
            self.report.ok("data", f"{self.label}identical values re-sent (allowed): "
                           + ", ".join(f"{n} x {sig}" for sig, n in self.resent.items()))
        if self.err:
            worst = ", ".join(f"{sig} {e:.1e}" for sig, e in self.err.items())
            self.report.ok("values", f"{self.label}largest differences from the reference: {worst}")

    def _node_heartbeats(self) -> tuple[str, list[tuple[float, int]], float]:
        """READY's process name, its heartbeats (arrival time, step) up to the end of the session, and
        that end (STOP, the scheduler's disappearance, or now)."""
        proc = str((self.ready_info or {}).get("process", ""))
        t_end = min(x for x in (self.t_stop, self.t_vanish, self.t_exit, time.monotonic()) if x is not None)
        return proc, [(t, s) for t, s in self.heartbeats.get(proc, []) if t <= t_end], t_end

    def _heartbeats_after(self, t0: float) -> int:
        proc = str((self.ready_info or {}).get("process", ""))
        return sum(1 for t, _ in self.heartbeats.get(proc, []) if t > t0)

    def _judge_heartbeats(self) -> None:
        """Heartbeats come every period from READY on. A gap is late by what remains after this machine's
        own silence at that time (the delay meter's ticker, the checker's loop), as the scheduler's
        failure detector judges a process against the others and its own scheduling delay."""
        rep, L = self.report, self.label
        if self.t_ready is None:
            return
        proc, hb, t_end = self._node_heartbeats()
        others = sorted(set(self.heartbeats) - {proc})
        if others:
            rep.fail("heartbeat", f"{L}HEARTBEAT on node/process/{others[0]}, but READY names process {proc!r}")
        if not hb:
            rep.fail("heartbeat", f"{L}no HEARTBEAT on node/process/{proc} in {t_end - self.t_ready:.1f} s after READY")
            return
        times = [self.t_ready] + [t for t, _ in hb] + [t_end]
        late = []
        for a, b in pairwise(times):
            machine, own = self.delay.silence_over(a, b), self.delay.own_delay_over(a, b)
            excess = LV.silence_excess(b - a, [machine], own)
            if excess > self.opts.heartbeat_late_s:
                late.append((excess, b - a, a, machine, own))
        med = statistics.median([b - a for a, b in pairwise(times[1:-1])] or [0.0])
        machine_med = self.delay.median_interval()
        if late:
            excess, gap, a, machine, own = max(late)
            rep.fail("heartbeat", f"{L}no HEARTBEAT for {gap:.2f} s (from {a - self.t_ready:.2f} s after READY): "
                     f"{excess:.2f} s longer than this machine's own silence then (a {HEARTBEAT_PERIOD_S:g} s ticker "
                     f"{machine:.2f} s, the checker's loop late by {own:.2f} s); late beyond "
                     f"{self.opts.heartbeat_late_s:g} s")
        if med > 2.5 * HEARTBEAT_PERIOD_S + max(0.0, machine_med - HEARTBEAT_PERIOD_S):
            rep.fail("heartbeat", f"{L}median HEARTBEAT interval {med:.2f} s (period {HEARTBEAT_PERIOD_S:g} s; a "
                     f"{HEARTBEAT_PERIOD_S:g} s ticker on this machine: median {machine_med:.2f} s)")
        steps = [s for _, s in hb]
        if any(b < a for a, b in pairwise(steps)):
            rep.fail("heartbeat", f"{L}HEARTBEAT step went back ({steps[:12]}...)")
        if min(steps) < -1:
            rep.fail("heartbeat", f"{L}HEARTBEAT step {min(steps)} below -1 (the last completed step)")
        rep.ok("heartbeat", f"{L}{len(hb)} heartbeats, median interval {med * 1e3:.0f} ms (a ticker on this "
               f"machine: {machine_med * 1e3:.0f} ms)")

    def _judge_heartbeat_steps(self) -> None:
        """The heartbeat's step field is the node's last completed step (section 6): -1 until the first
        GRANT, never above the grant (N at most), and from the second heartbeat after the ACK of step k
        on at least k (the first heartbeat after an ACK may have been sent before it)."""
        rep, L = self.report, self.label
        if self.t_ready is None:
            return
        _proc, hb, _t_end = self._node_heartbeats()
        if not hb:
            return
        word = "the node's last completed step"
        t_first = self.grants[0][0] if self.grants else float("inf")
        before = [s for t, s in hb if t < t_first and s != -1]
        if before:
            rep.fail("heartbeat", f"{L}HEARTBEAT step {before[0]} before the first GRANT (expected -1: the step "
                     f"field is {word})")
        for t, s in hb:
            granted = max((k for tg, k in self.grants if tg <= t), default=-1)
            if s > min(granted, self.N):
                rep.fail("heartbeat", f"{L}HEARTBEAT step {s} while the grant was {granted} (the step field is "
                         f"{word}; N = {self.N})")
                break
        judged = 0
        for t_ack, k in self.acks:
            after = [(t, s) for t, s in hb if t > t_ack]
            if len(after) < 2:
                continue
            judged += 1
            t, s = after[1]
            if s < k:
                rep.fail("heartbeat", f"{L}HEARTBEAT step {s} {t - t_ack:.2f} s after the ACK of step {k} (the "
                         f"step field must be {word}: at least {k} then)")
                return
        note = (f"the step field followed the node's ACKs ({judged} checked)" if judged
                else "too few heartbeats after each ACK to judge the step field")
        rep.ok("heartbeat", f"{L}{note}")

    def _judge_subscriptions(self) -> None:
        """Rule ``subscriptions``: Zenoh's matching status against READY (:mod:`.matching`)."""
        if self.ready_info is None:
            return
        subs = self.ready_info.get("subscriptions")
        subs = [x for x in subs if isinstance(x, str)] if isinstance(subs, list) else []
        self.sub_probe.judge(self.report, self.label, self.role, subs, self._need_keys())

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


__all__ = ["Judges"]
