"""The progress display without a terminal: a line at the start, every 10 % (at most one a second)
or every 10 s, and one at the end; counts are steps done."""

from __future__ import annotations

import io

import cosim.progress as progress


class _Clock:
    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


def test_lines_without_a_terminal(monkeypatch):
    clock = _Clock()
    monkeypatch.setattr(progress.time, "monotonic", clock)
    out = io.StringIO()  # not a TTY
    p = progress.StepProgress(1000, 1e-3, None, stream=out)
    assert p.bar is None and out.getvalue() == "cosim: stepping: 1000 steps of 0.001 s (t_end = 1 s)\n"
    for k in range(1, 1001):
        clock.now += 1 / 64  # 10 % = 1.5625 s (binary-exact, so the test does not hinge on round-off)
        p.update(k)
    p.close()
    lines = out.getvalue().splitlines()
    assert len(lines) == 1 + 10 + 1, lines  # start, each 10 %, end
    assert lines[1].startswith("cosim: stepping: step 100/1000 (10 %), t = 0.1 s")
    assert lines[-1].startswith("cosim: stepping: done, 1000 steps in 15.62 s")


def test_slow_run_prints_every_10_s_and_fast_run_only_start_and_end(monkeypatch):
    clock = _Clock()
    monkeypatch.setattr(progress.time, "monotonic", clock)
    out = io.StringIO()
    p = progress.StepProgress(100_000, 1e-3, None, stream=out)
    for k in range(1, 3001):
        clock.now += 1 / 128  # 23.4 s for 3 % of the run: a line each 10 s
        p.update(k)
    p.close("interrupted")
    lines = out.getvalue().splitlines()
    assert len(lines) == 1 + 2 + 1, lines
    assert lines[-1].startswith("cosim: stepping: interrupted after step 3000/100000 (t = 3 s")
    out = io.StringIO()
    p = progress.StepProgress(1000, 1e-3, None, stream=out)
    for k in range(1, 1001):
        clock.now += 1e-5  # 10 ms in all: no line in between
        p.update(k)
    p.close()
    assert len(out.getvalue().splitlines()) == 2


def test_disabled_prints_nothing():
    out = io.StringIO()
    p = progress.StepProgress(10, 1.0, False, stream=out)
    p.update(5)
    p.close()
    s = progress.StartupProgress(16, False, stream=out)
    s.update(3)
    s.close()
    assert out.getvalue() == ""


def test_startup_line_without_a_terminal():
    out = io.StringIO()
    s = progress.StartupProgress(16, None, stream=out)
    s.update(12)
    s.close()
    assert out.getvalue() == "cosim: starting 16 nodes\n"


def test_bar_on_demand_counts_steps_done():
    out = io.StringIO()
    p = progress.StepProgress(2000, 1e-3, True, stream=out)
    p.update(1000)
    assert p.bar.n == 1000 and "t=1.000s" in str(p.bar.postfix)
    p.update(999)  # never backwards
    assert p.bar.n == 1000
    p.close()
    s = progress.StartupProgress(16, True, stream=out)
    s.update(12)
    assert "starting 16 nodes: 12 ready" in str(s.bar)
    s.close()


def test_bar_t_matches_the_steps_drawn():
    """Each drawn frame's t= is the time of the step count it shows (no lag of one update)."""
    import re

    out = io.StringIO()
    p = progress.StepProgress(3000, 1e-3, True, stream=out)
    p.bar.mininterval = 0  # draw every update
    p.bar.miniters = 1
    for k in (500, 1200, 2999, 3000):
        p.update(k)
    p.close()
    frames = re.findall(r"(\d+)/3000 \[[^\]]*t=([0-9.]+)s", out.getvalue())
    assert frames, out.getvalue()
    assert all(abs(int(n) * 1e-3 - float(t)) < 1e-9 for n, t in frames), frames
