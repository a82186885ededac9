"""Verdicts that need the whole session: heartbeats, integrity (methods of the session)."""

from __future__ import annotations

import statistics
import time

from cosim.runtime.conformance.rules import HEARTBEAT_PERIOD_S


class Judges:
    """The end-of-session judgements (mixed into the session)."""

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
        if max(steps) > self.N + 1:
            rep.fail("heartbeat", f"{L}HEARTBEAT step {max(steps)} beyond N + 1 = {self.N + 1}")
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


__all__ = ["Judges"]
