"""The machine's scheduling delay, measured while the node under test runs.

The scheduler's failure detector (:mod:`cosim.runtime.liveness`, ``docs/PROTOCOL.md`` section 6) calls
a process late only by how much longer it has been silent than the other processes and than the
scheduler's own scheduling delay. The checker has no other node processes, so it runs a stand-in: a
thread that "sends a heartbeat" every heartbeat period (it sleeps one period at a time) and records
when it woke up. On a busy machine its gaps grow like a node's; the checker's main loop adds its own
late wake-ups. A heartbeat gap of the node is judged by what remains after the larger of the two.
"""

from __future__ import annotations

import bisect
import threading
import time
from itertools import pairwise


class DelayMeter:
    """Wake-up times of a heartbeat-like ticker thread and the main loop's late wake-ups."""

    #: a bound on the ticker's life (a hang guard: a check never runs this long) [s]
    MAX_S = 3600.0

    def __init__(self, period_s: float) -> None:
        self.period = float(period_s)
        self.ticks: list[float] = []  # the ticker's wake-ups (monotonic, ascending)
        self.stalls: list[tuple[float, float]] = []  # (end, length) of the main loop's late wake-ups
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="checker delay meter", daemon=True)

    def start(self) -> None:
        self.ticks.append(time.monotonic())
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(5.0)

    def _run(self) -> None:
        t_end = time.monotonic() + self.MAX_S
        while not self._stop.wait(self.period) and time.monotonic() < t_end:
            self.ticks.append(time.monotonic())

    def note_loop(self, now: float, late_s: float) -> None:
        """The main loop woke ``late_s`` after it meant to (only stalls above 2 ms are kept)."""
        if late_s > 0.002:
            self.stalls.append((now, late_s))

    def silence_over(self, t0: float, t1: float) -> float:
        """The ticker's longest gap that overlaps ``[t0, t1]``: how long a process that never misses a
        heartbeat was silent at that time on this machine (its period included)."""
        ticks = self.ticks
        if not ticks:
            return t1 - t0
        i = max(bisect.bisect_left(ticks, t0) - 1, 0)
        j = bisect.bisect_right(ticks, t1)
        window = ticks[i:j + 1]
        gaps = [b - a for a, b in pairwise(window)]
        if j >= len(ticks):  # the ticker has not woken since t1 (or it stopped): the open gap counts
            gaps.append(t1 - ticks[-1])
        return max(gaps, default=t1 - t0)

    def own_delay_over(self, t0: float, t1: float) -> float:
        """The main loop's largest late wake-up overlapping ``[t0, t1]``."""
        return max((d for end, d in self.stalls if end >= t0 and end - d <= t1), default=0.0)

    def median_interval(self) -> float:
        """The ticker's median interval (its period plus the machine's typical delay)."""
        from cosim.runtime.liveness import median

        return median([b - a for a, b in pairwise(self.ticks)]) if len(self.ticks) > 1 else self.period


__all__ = ["DelayMeter"]
