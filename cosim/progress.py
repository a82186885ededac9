"""Run progress for people: a bar on a terminal, plain lines without one (CI, log files, pipes).

One implementation shared by both runners. The step display counts macro steps *done* (step k done
means the plants were advanced to ``t_{k+1}``), and ``t =`` is the simulation time reached, so the two
always agree and an interrupted run stops at the step shown.

* On a terminal (stderr is a TTY): a tqdm bar (steps/s, ETA); distributed runs first show the start-up
  (``starting 16 nodes: 12 ready``).
* Without a terminal: one line when stepping starts, one every :data:`LINE_EVERY_FRACTION` of the
  run (at most one per :data:`LINE_MIN_S`) or every :data:`LINE_EVERY_S` seconds, and one at the end.
* ``enabled=False`` (``--no-progress``): nothing. ``enabled=True`` forces the bar.
"""

from __future__ import annotations

import sys
import time
from typing import TextIO

LINE_EVERY_FRACTION = 0.1
LINE_EVERY_S = 10.0
LINE_MIN_S = 1.0

__all__ = ["StartupProgress", "StepProgress", "on_terminal"]


def on_terminal(stream: TextIO | None = None) -> bool:
    s = stream if stream is not None else sys.stderr
    try:
        return bool(s.isatty())
    except (AttributeError, ValueError):  # closed or replaced streams
        return False


class StepProgress:
    """Progress of ``total`` macro steps; :meth:`update` with the steps done, :meth:`close` at the end."""

    def __init__(self, total: int, h_s: float, enabled: bool | None = None, *, label: str = "stepping",
                 stream: TextIO | None = None) -> None:
        self.total, self.h_s, self.label = int(total), float(h_s), label
        self.stream = stream if stream is not None else sys.stderr
        self.done = 0
        self.bar = None
        self.lines = False
        self.t0 = time.monotonic()
        if enabled is False:
            return
        if enabled or on_terminal(self.stream):
            from tqdm.auto import tqdm

            self.bar = tqdm(total=self.total, unit="step", leave=False, mininterval=0.25, smoothing=0.1,
                            file=self.stream, disable=False)
        else:
            self.lines = True
            self._last_line = (self.t0, 0)
            self._line(f"{label}: {self.total} steps of {self.h_s:g} s (t_end = {self.total * self.h_s:g} s)")

    def _line(self, text: str) -> None:
        print(f"cosim: {text}", file=self.stream, flush=True)

    def update(self, done: int) -> None:
        """``done`` macro steps are complete (monotone; clipped to ``total``)."""
        done = min(int(done), self.total)
        if done <= self.done:
            return
        if self.bar is not None:  # postfix first: update() draws, and t= must be the step drawn
            self.bar.set_postfix_str(f"t={done * self.h_s:.3f}s", refresh=False)
            self.bar.update(done - self.done)
        self.done = done
        if self.lines:
            now = time.monotonic()
            t_last, mark_last = self._last_line
            mark = int(done / max(self.total, 1) / LINE_EVERY_FRACTION + 1e-9)  # 10 % marks passed
            if now - t_last >= LINE_EVERY_S or (mark > mark_last and now - t_last >= LINE_MIN_S):
                self._last_line = (now, mark)
                rate = done / max(now - self.t0, 1e-9)
                self._line(f"{self.label}: step {done}/{self.total} ({100 * done / max(self.total, 1):.0f} %), "
                           f"t = {done * self.h_s:g} s, {rate:,.0f} steps/s")

    def close(self, status: str = "completed") -> None:
        """End the display; without a terminal, one closing line (``status``: completed, interrupted,
        failed)."""
        if self.bar is not None:
            self.bar.refresh()
            self.bar.close()
            self.bar = None
        if self.lines:
            self.lines = False
            wall = time.monotonic() - self.t0
            if status == "completed":
                self._line(f"{self.label}: done, {self.total} steps in {wall:.2f} s "
                           f"({self.total / max(wall, 1e-9):,.0f} steps/s)")
            else:
                self._line(f"{self.label}: {status} after step {self.done}/{self.total} "
                           f"(t = {self.done * self.h_s:g} s, {wall:.2f} s)")


class StartupProgress:
    """``starting 16 nodes: 12 ready`` while a distributed run starts (a status line on a terminal;
    one line without one). ``waiting=True`` (nodes started by hand, ``--external``): ``waiting for 16 nodes:
    3 ready``, and without a terminal a line whenever that count changed (at most one per LINE_MIN_S)."""

    def __init__(self, total: int, enabled: bool | None = None, stream: TextIO | None = None,
                 waiting: bool = False) -> None:
        self.total = int(total)
        self.stream = stream if stream is not None else sys.stderr
        self.bar = None
        self.ready = -1
        self.t0 = time.monotonic()
        self.what = "waiting for" if waiting else "starting"
        self.lines = False
        if enabled is False:
            return
        if enabled or on_terminal(self.stream):
            from tqdm.auto import tqdm

            self.bar = tqdm(total=self.total, leave=False, file=self.stream, disable=False, mininterval=0.2,
                            bar_format=self.what + " {total} nodes: {n} ready ({elapsed})")
        elif waiting:
            self.lines, self._told, self._t_told = True, -1, 0.0
        else:
            print(f"cosim: starting {self.total} nodes", file=self.stream, flush=True)

    def update(self, ready: int) -> None:
        if self.bar is not None and ready != self.ready:
            self.bar.update(ready - self.bar.n)
        self.ready = ready
        now = time.monotonic()
        if self.lines and ready != self._told and (now - self._t_told >= LINE_MIN_S or ready == self.total):
            self._told, self._t_told = ready, now
            print(f"cosim: {self.what} {self.total} nodes: {ready} ready", file=self.stream, flush=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None
