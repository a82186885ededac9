"""Benchmark of the live view (issue 15): run speed with a connected Foxglove viewer vs without.

    python bench/bench_live.py                         # in process, 5 repetitions of each case
    python bench/bench_live.py --mode distributed --t-end 4 --reps 3
    python bench/bench_live.py --quick

Cases, interleaved (so a load change on the machine hits all of them alike), each writing its log:
``off`` (no --live), ``live`` (the live view serving, nobody connected) and ``viewer`` (a Foxglove
WebSocket client in its own process, subscribed to every channel and decoding every message, as
the Foxglove app would). Prints the median steps/s of each case, the ratio to ``off`` and the
messages the viewer received. Target: ``viewer`` within 10 % of ``off``.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

VIEWER = r"""
import sys, time
from cosim.live.client import FoxgloveClient
n = 0
with FoxgloveClient(sys.argv[1]) as c:
    print("connected", flush=True)
    deadline = time.monotonic() + float(sys.argv[2])
    idle = 0
    while time.monotonic() < deadline:
        r = c.receive(timeout=1.0)
        if r is None:
            idle += 1
            if idle > 3 and n:
                break
            continue
        idle = 0
        n += 1
print(n, flush=True)
"""


def one(s, mode: str, case: str, out: Path, t_guard: float) -> tuple[float, int]:
    from cosim.analysis.metrics import write_metrics

    view = viewer = None
    if case != "off":
        from cosim.live import LiveView

        view = LiveView.for_scenario(s, "127.0.0.1", 0)
    if case == "viewer":
        viewer = subprocess.Popen([sys.executable, "-c", VIEWER, view.url, str(t_guard)], stdout=subprocess.PIPE,
                                  text=True, cwd=ROOT, env=dict(os.environ, PYTHONPATH=str(ROOT)))
        assert viewer.stdout.readline().strip() == "connected"
        time.sleep(0.5)  # let it subscribe to the advertised channels
    try:
        if mode == "inprocess":
            from cosim.inprocess import run_inprocess

            r = run_inprocess(s, out=out, progress=False, live=view, log_finish=[write_metrics])
        else:
            from cosim.runtime import run_distributed

            r = run_distributed(s, out=out, progress=False, live=view, log_finish=[write_metrics])
    finally:
        if view is not None:
            view.stop()
    received = 0
    if viewer is not None:
        received = int(viewer.communicate(timeout=t_guard)[0].split()[-1])
    steps_per_s = (r.stats.steps_per_s if mode == "distributed" else s.steps / r.wall_s)
    return steps_per_s, received


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--mode", choices=["inprocess", "distributed"], default="inprocess")
    ap.add_argument("--scenario", default=str(ROOT / "examples" / "paper_observer.toml"))
    ap.add_argument("--t-end", type=float, default=None)
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--quick", action="store_true")
    a = ap.parse_args()
    from cosim.scenario import load_scenario

    t_end = a.t_end or (5.0 if a.quick else 20.0 if a.mode == "inprocess" else 6.0)
    reps = 2 if a.quick else a.reps
    s = load_scenario(a.scenario).with_overrides(t_end=t_end)
    s = s.__class__(s.spec.model_copy(update={"log": s.spec.log.model_copy(update={"every": 1})}), s.source_text,
                    s.path)  # record every step: the most the writer (and the live view) sees
    cases = ("off", "live", "viewer")
    figures: dict[str, list[float]] = {c: [] for c in cases}
    got: list[int] = []
    with tempfile.TemporaryDirectory(prefix="cosim-bench-live-") as d:
        for rep in range(reps):
            for c in cases:
                sps, n = one(s, a.mode, c, Path(d) / f"{c}-{rep}.mcap", 600.0)
                figures[c].append(sps)
                if c == "viewer":
                    got.append(n)
    load = os.getloadavg()
    print(f"live view benchmark: {a.mode}, {Path(a.scenario).name}, t_end {t_end:g} s, {s.steps} steps, "
          f"every step recorded, {reps} repetitions; load average {load[0]:.1f} {load[1]:.1f} {load[2]:.1f}")
    base = statistics.median(figures["off"])
    for c in cases:
        med = statistics.median(figures[c])
        runs = ", ".join(f"{x:,.0f}" for x in figures[c])
        print(f"  {c:7s} median {med:10,.0f} steps/s   ratio to off {med / base:5.3f}   ({runs})")
    print(f"  viewer received {statistics.median(got):,.0f} messages per run (median)")
    ratio = statistics.median(figures["viewer"]) / base
    print(f"  with a connected viewer: {100 * (ratio - 1):+.1f} % ({'within' if ratio >= 0.9 else 'outside'} 10 %)")


if __name__ == "__main__":
    main()
