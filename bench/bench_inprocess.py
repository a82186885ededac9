"""In-process speed: macro steps per second of the 8-agent paper example (prints figures, asserts nothing).

    python bench/bench_inprocess.py [--repeats 3] [--t-end 10] [--compare-with DIR]

``--compare-with DIR`` (or ``--baseline DIR``): run every case alternately with the ``cosim`` package of
another checkout (e.g. a ``git worktree`` of an older commit) and with this one, each in a fresh child
process (``sys.path`` led by that checkout), the order of the pair swapped every repeat, and print the
medians and the new/old ratios.

Target: >= 15,000 macro steps/s for ``examples/paper_observer.toml`` with logging (the 50 s run at
h = 1 ms in under 3.4 s of loop), whatever the BLAS settings. Medians over interleaved repeats (the machine
is shared and noisy). Two figures per case: steps per wall-clock second of the stepping loop, and steps per
CPU second of this process (``time.process_time``; on a loaded machine this is the better estimate of the
quiet-machine figure, since wall time also counts the time other processes held the CPU). The BLAS library
numpy runs on (threadpoolctl) and the OpenBLAS environment variables are printed beside the figures: the
stepping loop makes no BLAS calls, so they should not change it.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

from cosim.inprocess import run_inprocess
from cosim.scenario import load_scenario

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
TARGET = 15_000
BLAS_ENV = ("OPENBLAS_CORETYPE", "OPENBLAS_L2_SIZE", "OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def blas_configuration() -> list[str]:
    """One line per BLAS library loaded by numpy/scipy, and the environment variables that steer it."""
    lines = []
    try:
        from threadpoolctl import threadpool_info
    except ImportError:
        lines.append("BLAS: threadpoolctl not installed (pip install threadpoolctl) -- library unknown")
    else:
        import numpy  # noqa: F401 - load the BLAS before asking
        import scipy.linalg  # noqa: F401

        for lib in threadpool_info():
            lines.append(f"BLAS: {lib.get('internal_api')} {lib.get('version')} kernel={lib.get('architecture')} "
                         f"threads={lib.get('num_threads')} ({Path(lib.get('filepath', '?')).name})")
    env = ", ".join(f"{k}={os.environ[k]}" if k in os.environ else f"{k} unset" for k in BLAS_ENV)
    lines.append(f"environment: {env}")
    return lines


def one(example: str, t_end: float | None, log: bool) -> tuple[float, float, float, int]:
    """(loop wall s, loop CPU s, total wall s, steps) of one run."""
    s = load_scenario(EXAMPLES / example)
    if t_end is not None:
        s = s.with_overrides(t_end=t_end)
    cpu_loop: list[float] = []
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        marks: dict[str, float] = {}

        def on_step(k: int) -> None:  # CPU time from the end of step 0 to the last step: the loop only
            if k == 0:
                marks["c0"], marks["w0"] = time.process_time(), time.perf_counter()

        r = run_inprocess(s, out=Path(tmp) / "b.mcap" if log else None, progress=False, on_step=on_step)
        c1 = time.process_time()
        total = time.perf_counter() - t0
        cpu_loop.append(c1 - marks["c0"])
        return r.wall_s, cpu_loop[0], total, r.steps


_BASELINE_CHILD = """
import json, sys, time
sys.path.insert(0, sys.argv[1])
sys.path.insert(1, sys.argv[2])
from bench_inprocess import one
print(json.dumps(one(sys.argv[3], None if sys.argv[4] == 'None' else float(sys.argv[4]), sys.argv[5] == '1')))
"""


def one_baseline(root: str, example: str, t_end: float | None, log: bool) -> tuple[float, float, float, int]:
    """:func:`one` in a child process whose ``cosim`` is the checkout at ``root`` (the examples are this
    checkout's, so both sides run the same scenarios)."""
    import json
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-c", _BASELINE_CHILD, str(Path(root).resolve()),
                          str(Path(__file__).resolve().parent), example, str(t_end), "1" if log else "0"],
                         capture_output=True, text=True, check=True, cwd=root, timeout=3600)
    return tuple(json.loads(out.stdout.strip().splitlines()[-1]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--t-end", type=float, default=None, help="shorter horizon for a quick look")
    ap.add_argument("--compare-with", "--baseline", dest="baseline", default=None,
                    help="another checkout to compare with (old/new, interleaved child processes)")
    args = ap.parse_args()
    this = str(Path(__file__).resolve().parents[1])
    cases = [("paper_observer.toml", args.t_end, True), ("paper_observer.toml", args.t_end, False),
             ("paper_adaptive.toml", args.t_end if args.t_end else 10.0, True),
             ("paper_static.toml", args.t_end, True)]
    walls: dict[tuple, list[float]] = {c: [] for c in cases}
    cpus: dict[tuple, list[float]] = {c: [] for c in cases}
    totals: dict[tuple, list[float]] = {c: [] for c in cases}
    steps: dict[tuple, int] = {}
    base: dict[tuple, list[tuple[float, float]]] = {c: [] for c in cases}
    load0 = os.getloadavg()
    for rep in range(args.repeats):  # interleaved, so drift on a shared machine hits every case alike
        for c in cases:
            old_first = args.baseline and rep % 2 == 1
            if old_first:
                bw, bc, _, _ = one_baseline(args.baseline, *c)
                base[c].append((bw, bc))
            # compared: this checkout in a child process too, so both sides start alike
            wall, cpu, total, n = one_baseline(this, *c) if args.baseline else one(*c)
            walls[c].append(wall)
            cpus[c].append(cpu)
            totals[c].append(total)
            steps[c] = n
            if args.baseline and not old_first:
                bw, bc, _, _ = one_baseline(args.baseline, *c)
                base[c].append((bw, bc))
    load1 = os.getloadavg()
    for line in blas_configuration():
        print(line)
    print(f"load average (1 min) {load0[0]:.2f} before, {load1[0]:.2f} after; {os.cpu_count()} CPUs")
    print("loop = the stepping loop (with logging where log = yes); total = also load, LMI design and set-up")
    print(f"{'example':24s} {'log':>4s} {'steps':>7s} {'loop [s]':>9s} {'total [s]':>9s} {'steps/s':>9s} "
          f"{'steps/CPU-s':>12s}")
    for c in cases:
        med = statistics.median(walls[c])
        print(f"{c[0]:24s} {'yes' if c[2] else 'no':>4s} {steps[c]:7d} {med:9.3f} "
              f"{statistics.median(totals[c]):9.3f} {steps[c] / med:9,.0f} "
              f"{steps[c] / statistics.median(cpus[c]):12,.0f}")
    if args.baseline:
        print("old = the --compare-with checkout, new = this checkout (medians of the same runs, interleaved; "
              "ratio = new/old)")
        print(f"{'example':24s} {'log':>4s} {'old steps/s':>15s} {'new':>9s} {'ratio':>6s} "
              f"{'old steps/CPU-s':>19s} {'new':>9s} {'ratio':>6s}")
        for c in cases:
            bw = steps[c] / statistics.median(x[0] for x in base[c])
            bc = steps[c] / statistics.median(x[1] for x in base[c])
            aw = steps[c] / statistics.median(walls[c])
            ac = steps[c] / statistics.median(cpus[c])
            print(f"{c[0]:24s} {'yes' if c[2] else 'no':>4s} {bw:15,.0f} {aw:9,.0f} {aw / bw:6.2f} "
                  f"{bc:19,.0f} {ac:9,.0f} {ac / bc:6.2f}")
    obs_log, obs_nolog = cases[0], cases[1]
    overhead = statistics.median(walls[obs_log]) / statistics.median(walls[obs_nolog])
    print(f"logging overhead (observer): {overhead:.2f}x")
    rate = steps[obs_log] / statistics.median(walls[obs_log])
    rate_cpu = steps[obs_log] / statistics.median(cpus[obs_log])
    print(f"target {TARGET:,} steps/s (observer, logging): {'met' if rate >= TARGET else 'NOT met'} "
          f"({rate:,.0f} steps/s wall, {rate_cpu:,.0f} steps/CPU-s); the 50 s observer run takes "
          f"{50_000 / rate:.2f} s in the loop")


if __name__ == "__main__":
    main()
