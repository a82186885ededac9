"""The heartbeat judge of the checker on recorded times (no processes): a gap is late only by what
remains after the machine's own silence then, as the scheduler's failure detector judges (issue 23)."""

from __future__ import annotations

from cosim.runtime.conformance.delay import DelayMeter
from cosim.runtime.conformance.judges import Judges
from cosim.runtime.conformance.options import CheckOptions
from cosim.runtime.conformance.rules import Report


class _Recorded(Judges):
    """A session's heartbeat record: READY at 0 s, the node's heartbeats, the STOP time, the ticker."""

    def __init__(self, node_hb: list[float], ticks: list[float], t_stop: float) -> None:
        self.report, self.label, self.opts = Report("plant", "3"), "", CheckOptions()
        self.t_ready, self.ready_info = 0.0, {"process": "plant-3"}
        self.heartbeats = {"plant-3": [(t, -1) for t in node_hb]}
        self.t_stop, self.t_vanish, self.t_exit = t_stop, None, None
        self.delay = DelayMeter(0.1)
        self.delay.ticks = list(ticks)


def _every(t0: float, t1: float, dt: float = 0.1) -> list[float]:
    return [round(t0 + i * dt, 6) for i in range(round((t1 - t0) / dt) + 1)]


def test_a_gap_the_whole_machine_had_is_not_late():
    # the node and the ticker were both silent from 1.0 s to 2.6 s (a starved machine)
    node = _every(0.1, 1.0) + _every(2.6, 4.0)
    ticks = _every(0.0, 1.0) + _every(2.6, 4.1)
    s = _Recorded(node, ticks, 4.05)
    s._judge_heartbeats()
    assert not s.report.rules["heartbeat"].failures, s.report.text()


def test_the_same_gap_on_a_machine_that_kept_time_is_late():
    node = _every(0.1, 1.0) + _every(2.6, 4.0)
    s = _Recorded(node, _every(0.0, 4.1), 4.05)
    s._judge_heartbeats()
    fails = s.report.rules["heartbeat"].failures
    assert len(fails) == 1 and "no HEARTBEAT for 1.60 s" in fails[0] and "ticker 0.10 s" in fails[0], fails


def test_a_slow_median_is_judged_against_the_tickers_median():
    node = _every(0.3, 6.0, 0.3)  # every 0.3 s: 3 periods
    assert not _judged(node, _every(0.0, 6.1, 0.25))  # the machine's 0.1 s ticker itself came every 0.25 s
    assert any("median HEARTBEAT interval 0.30 s" in f for f in _judged(node, _every(0.0, 6.1)))


def _judged(node: list[float], ticks: list[float]) -> list[str]:
    s = _Recorded(node, ticks, node[-1] + 0.05)
    s._judge_heartbeats()
    return s.report.rules["heartbeat"].failures


def test_silence_over_counts_a_gap_still_open():
    m = DelayMeter(0.1)
    m.ticks = [0.0, 0.1, 0.2]
    assert abs(m.silence_over(0.15, 1.2) - 1.0) < 1e-9  # no tick since 0.2 s: silent for 1.0 s at 1.2 s
    assert abs(m.silence_over(0.0, 0.2) - 0.1) < 1e-9
