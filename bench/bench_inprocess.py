"""In-process speed: macro steps per second of the 8-agent paper example (prints figures, asserts nothing).

    python bench/bench_inprocess.py [--repeats 3] [--t-end 10]

Target on a 2-core machine: >= 10,000 macro steps/s; the 50 s observer run at h = 1 ms in under 5 s.
Medians over interleaved repeats (the machine is shared and noisy).
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

from cosim.inprocess import run_inprocess
from cosim.scenario import load_scenario

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def one(example: str, t_end: float | None, log: bool) -> tuple[float, int]:
    s = load_scenario(EXAMPLES / example)
    if t_end is not None:
        s = s.with_overrides(t_end=t_end)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        r = run_inprocess(s, out=Path(tmp) / "b.mcap" if log else None, progress=False)
        total = time.perf_counter() - t0
        return r.wall_s, total, r.steps


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--t-end", type=float, default=None, help="shorter horizon for a quick look")
    args = ap.parse_args()
    cases = [("paper_observer.toml", args.t_end, True), ("paper_observer.toml", args.t_end, False),
             ("paper_adaptive.toml", args.t_end if args.t_end else 10.0, True),
             ("paper_static.toml", args.t_end, True)]
    times: dict[tuple, list[float]] = {c: [] for c in cases}
    totals: dict[tuple, list[float]] = {c: [] for c in cases}
    steps: dict[tuple, int] = {}
    for _ in range(args.repeats):  # interleaved, so drift on a shared machine hits every case alike
        for c in cases:
            wall, total, n = one(*c)
            times[c].append(wall)
            totals[c].append(total)
            steps[c] = n
    print("loop = the stepping loop with logging; total = also load, LMI design and set-up")
    print(f"{'example':32s} {'log':>4s} {'steps':>8s} {'loop [s]':>9s} {'total [s]':>9s} {'steps/s':>10s}")
    for c in cases:
        med = statistics.median(times[c])
        print(f"{c[0]:32s} {'yes' if c[2] else 'no':>4s} {steps[c]:8d} {med:9.3f} "
              f"{statistics.median(totals[c]):9.3f} {steps[c] / med:10,.0f}")
    obs_log, obs_nolog = cases[0], cases[1]
    print(f"logging overhead (observer): {statistics.median(times[obs_log]) / statistics.median(times[obs_nolog]):.2f}x")
    rate = steps[obs_log] / statistics.median(times[obs_log])
    print(f"target 10,000 steps/s: {'met' if rate >= 10_000 else 'NOT met'} ({rate:,.0f}); "
          f"50 s observer run would take {50_000 / rate:.2f} s in the loop (target < 5 s)")


if __name__ == "__main__":
    main()
