"""The recorder: the observer of a distributed run (it only watches; it is the only file I/O).

It subscribes to the nodes' ACK messages (``cosim/R/node/**``), which carry each node's recorded
signals and per-step timing in batches, and writes the MCAP log with exactly the channels and
message order of :func:`cosim.inprocess.run_inprocess` (per recorded step, per agent in scenario
order: ``y u v x`` and the law's logged internal states, :mod:`cosim.lockstep.rules`), plus one
``/run/timing`` message per recorded step. A step is written once every node has acknowledged it, so
the log always holds a prefix of complete steps: after a node crash it holds every step up to the
failure, and the writer is always finished (see :meth:`close`).
"""

from __future__ import annotations

import threading
from collections import deque
from typing import Any

import numpy as np

from cosim.lockstep.rules import recorded_steps
from cosim.log.writer import RunLogWriter
from cosim.runtime import protocol as P


class Recorder:
    def __init__(self, log: RunLogWriter | None, agents: list[str], steps: int, h_ns: int, every: int) -> None:
        self.log = log
        self.agents = agents
        self.steps, self.h_ns, self.every = steps, h_ns, every
        self._lock = threading.Lock()
        self._inbox: deque = deque()
        self.layouts: dict[tuple[str, str], list[tuple[str, int]]] = {}
        self._pending: dict[tuple[str, str], deque] = {}
        self.wall_end = np.zeros(steps + 1)
        self.compute = np.zeros(steps + 1)
        self.written = -1  # last step written
        self.t0 = 0.0
        self.lateness_of = None  # callable(step, wall) -> lateness, set by the scheduler's pacing
        self.ch: dict[str, dict[str, int]] = {}
        self.last: dict[tuple[str, str], np.ndarray] = {}  # (signal, agent) -> last recorded value
        self._slices: dict[str, list] = {}

    def register(self) -> None:
        """Once every node is READY: the channels, in the in-process order (``y u v``, ``x`` when
        the plant has a state, then the law's logged internal states: ``d`` for adaptive laws), from the record
        layouts the nodes announced."""
        for a in self.agents:
            play = self.layouts.get(("plant", a))
            clay = self.layouts.get(("controller", a))
            if play is None or clay is None:
                raise P.ProtocolError(f"recorder: no record layout from the plant or controller of agent {a}")
            pd, cd = dict(play), dict(clay)
            ny, nx = pd["y"], pd.get("x", 0)
            nu, nv = cd["u"], cd["v"]
            # (signal, node, start, stop)
            sl = [("y", "plant", 0, ny), ("u", "controller", 0, nu), ("v", "controller", nu, nu + nv)]
            if nx:
                sl.append(("x", "plant", ny, ny + nx))
            lo = nu + nv  # then the law's logged internal states, in the controller's layout order (rules)
            for sig, dim in (e for e in clay if e[0] not in ("u", "v")):
                if dim:
                    sl.append((sig, "controller", lo, lo + dim))
                lo += dim
            self._slices[a] = sl
            if self.log is not None:
                self.ch[a] = {sig: self.log.channel(a, sig) for sig, *_ in sl}

    # ---------------------------------------------------------------- input (zenoh thread)
    def on_ready(self, role: str, agent: str, info: dict[str, Any]) -> None:
        with self._lock:
            self.layouts[(role, agent)] = [(str(s), int(d)) for s, d in info.get("records", [])]
            self._pending.setdefault((role, agent), deque())

    def on_ack(self, role: str, agent: str, buf: bytes) -> int:
        """Queue one ACK; returns its last step (the zenoh thread does no more than decode)."""
        last, timing, steps, recs = P.decode_ack(buf)
        self._inbox.append((role, agent, last, timing.copy(), steps.copy(), recs.copy()))
        return last

    # ---------------------------------------------------------------- output (main thread)
    def drain(self, complete_through: int) -> None:
        """Take queued ACKs, then write every step ``<= complete_through`` (all nodes acked it)."""
        inbox = self._inbox
        while inbox:
            role, agent, last, timing, steps, recs = inbox.popleft()
            nt = timing.shape[0]
            if nt:
                lo = last - nt + 1
                sl = slice(lo, last + 1)
                np.maximum(self.wall_end[sl], timing[:, 0], out=self.wall_end[sl])
                np.maximum(self.compute[sl], timing[:, 1], out=self.compute[sl])
            q = self._pending.setdefault((role, agent), deque())
            for i in range(steps.shape[0]):
                q.append((int(steps[i]), recs[i]))
        self._write_through(min(complete_through, self.steps))

    def _write_through(self, upto: int) -> None:
        if upto <= self.written:
            return
        log = self.log
        first = self.written + 1
        every, steps, h_ns = self.every, self.steps, self.h_ns
        last = self.last
        recorded = recorded_steps(every, steps, first, upto)
        for k in recorded:
            self._write_step(k, log, last)
        if log is not None:
            # timing at the recorded steps ([log] decimation), as the in-process runner writes it; the
            # summary's lateness figures still cover every step (execution.py)
            lat = self.lateness_of
            t0 = self.t0
            wt = log.write_timing
            for k in recorded:
                wall = float(self.wall_end[k] - t0) if self.wall_end[k] else 0.0
                late = float(lat(k, wall)) if lat is not None else 0.0
                wt(k * h_ns, k, wall, float(self.compute[k]), late)
        self.written = upto

    def _write_step(self, k: int, log, last) -> None:
        t_ns = k * self.h_ns
        for a in self.agents:
            recs = {"plant": self._take(("plant", a), k), "controller": self._take(("controller", a), k)}
            chans = self.ch.get(a, {})
            for sig, node, lo, hi in self._slices[a]:
                val = recs[node][lo:hi]
                last[(sig, a)] = val
                if log is not None:
                    log.write_sample(chans[sig], t_ns, val)

    def _take(self, node: tuple[str, str], k: int) -> np.ndarray:
        q = self._pending[node]
        while q and q[0][0] < k:
            q.popleft()
        if not q or q[0][0] != k:
            raise P.ProtocolError(f"recorder: {P.node_name(*node)} acknowledged step {k} without its record")
        return q.popleft()[1]

    def flush(self) -> None:
        if self.log is not None and not self.log.closed:
            self.log.flush()


__all__ = ["Recorder"]
