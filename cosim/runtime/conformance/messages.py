"""Checks of each message the node under test sends, as it arrives: DATA, READY, ACK, FAIL
(methods of the :class:`~cosim.runtime.conformance.session.Session`, which holds the state)."""

from __future__ import annotations

import json
import time
from struct import error as struct_error  # a truncated ACK sub-header

import numpy as np

from cosim.lockstep.rules import controller_record_layout, next_ack, plant_record_layout, recorded_steps
from cosim.runtime import protocol as P


class MessageChecks:
    """DATA, READY, ACK and FAIL as they arrive (mixed into the session)."""

    def _on_data(self, t: float, key: str, sig: str, step: int, values: np.ndarray) -> None:
        rep, L = self.report, self.label
        limit = self.granted + (1 if (sig == "v" and self.early) else 0)
        if self.granted < 0:
            rep.fail("grant", f"{L}{sig}(t_{step}) on {key} before the first GRANT")
        elif step > limit:
            rep.fail("grant", f"{L}{sig}(t_{step}) beyond the granted step {self.granted}")
            self.inject.blame(t, f"it sent {sig}(t_{step}) beyond the granted step {self.granted}")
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
            ku = self.keys.u(self.agent)
            self.inject.before_input(ku, "u", step, self.ref.u, self.agent, self.pubs[ku])
            self.pubs[ku].put(P.encode_data(step, self.ref.u[self.agent][step]))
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
            self.inject.blame(self.t_msg, f"its {sig}(t_{step}) differs from the reference")

    def _feed_controller(self) -> None:
        """Partners of a controller under test: plant i publishes y(t_k) once k is granted and u(t_{k-1})
        arrived; every in-neighbour j publishes v_j(t_k) once k is granted."""
        a, k = self.agent, self.keys
        while self.v_next <= min(self.granted, self.N):
            for j in self.nb_in:
                self.inject.before_input(k.v(j), "v", self.v_next, self.ref.v, j, self.pubs[k.v(j)])
                self.pubs[k.v(j)].put(P.encode_data(self.v_next, self.ref.v[j][self.v_next]))
            self.v_next += 1
        while self.y_next <= min(self.granted, self.N) and self.y_next <= self.u_seen + 1:
            self.inject.before_input(k.y(a), "y", self.y_next, self.ref.y, a, self.pubs[k.y(a)])
            self.pubs[k.y(a)].put(P.encode_data(self.y_next, self.ref.y[a][self.y_next]))
            self.y_next += 1

    def _layout(self) -> list[tuple[str, int]]:
        if self.role == "plant":
            return plant_record_layout(self.q, self.n)
        return controller_record_layout(self.ref.kind, self.ref.roles[self.agent], self.p, self.n)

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

    def _need_keys(self) -> list[str]:
        """The DATA keys the node must hear (section 2, information discipline)."""
        k, a = self.keys, self.agent
        return [k.u(a)] if self.role == "plant" else [k.y(a)] + [k.v(j) for j in self.nb_in]

    def _check_discipline(self, subs: list[str], pubs: list[str]) -> None:
        k, a, rep, L = self.keys, self.agent, self.report, self.label
        need = self._need_keys()
        allowed_pub = {k.y(a), k.x(a)} if self.role == "plant" else {k.u(a), k.v(a)}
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
        return next_ack(prev, self.A, self.N)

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
        want_steps = recorded_steps(self.every, self.N, prev + 1, last)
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
            self.inject.blame(self.t_msg, f"it failed: {text[:160]!r}")


__all__ = ["MessageChecks"]
