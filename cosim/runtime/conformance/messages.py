"""Checks of each message the node under test sends, as it arrives: its header and key, then DATA,
READY, ACK, HEARTBEAT and FAIL (methods of the :class:`~cosim.runtime.conformance.session.Session`,
which holds the state)."""

from __future__ import annotations

import json
import time
from collections.abc import Mapping, Sequence

import numpy as np

from cosim.lockstep.rules import next_ack, recorded_steps
from cosim.runtime import protocol as P
from cosim.runtime.conformance.state import SessionState


class MessageChecks(SessionState):
    """Every message as it arrives (mixed into the session)."""

    def _on_message(self, t: float, key: str, buf: bytes) -> None:
        rep, L, k = self.report, self.label, self.keys
        self.t_msg = t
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
            self.inject.blame(t, f"it sent {sig}(t_{step}) beyond the granted step {self.granted}", cause="GRANT")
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
        ref = self._ref_value(sig, self.agent, step)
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
        self.layout = got if got is not None and ok else want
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
        except P.ProtocolError as exc:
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
                rep.fail("ack", f"{L}ACK {last}: timing 'compute' must be seconds >= 0 "
                         f"(got {comp.min():g}..{comp.max():g})")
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
        return self._ref_value(sig, a, k) if sig in ("y", "x", "u", "v") else None

    def _ref_value(self, sig: str, agent: str, step: int) -> np.ndarray | None:
        """The reference ``sig`` (y, x, u or v) of ``agent`` at ``step`` (x: None without a state)."""
        tables: dict[str, Mapping[str, Sequence[np.ndarray | None]]] = {
            "y": self.ref.y, "x": self.ref.x, "u": self.ref.u, "v": self.ref.v}
        return tables[sig][agent][step]

    def _on_fail(self, key: str, buf: bytes) -> None:
        """Rule ``fail`` (section 6a): FAIL names the node (or READY's process) and its kind; header step
        the step being executed. A text payload (earlier protocol-2 nodes) must name the node and the step."""
        rep, L = self.report, self.label
        try:
            fail = P.decode_fail(buf)
        except P.ProtocolError as exc:
            rep.fail("fail", f"{L}malformed FAIL on {key}: {exc}")
            return
        text = fail.text()
        self.fails.append((key, fail.step, text))
        process = str((self.ready_info or {}).get("process", ""))
        names = (f"{self.role} {self.agent}", process.replace("-", " "), process)
        if fail.node is None:  # a text payload
            if not any(n and n in text for n in names) or "step" not in text:
                rep.fail("fail", f"{L}FAIL text {text[:120]!r} must name the node ({names[0]!r}) and the step")
            else:
                rep.ok("fail", f"{L}FAIL (a text payload, the earlier format) at step {fail.step}: {text[:120]!r}")
        elif fail.node not in names[:1] + names[2:] or fail.step < -1:
            rep.fail("fail", f"{L}FAIL of node {fail.node!r} at step {fail.step}: the node field must name the "
                     f"node ({names[0]!r}) or READY's process, the step be -1 or more")
        else:
            rep.ok("fail", f"{L}FAIL {fail.kind.value} at step {fail.step}: {text[:120]!r}")
        if self.t_stop is None and self.t_vanish is None:
            rep.fail("values" if "step" in text else "fail", f"{L}the node failed during the run: {text[:200]!r}")
            self.inject.blame(self.t_msg, f"it failed: {text[:160]!r}")


__all__ = ["MessageChecks"]
