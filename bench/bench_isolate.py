"""Cost of ``plant.isolate = true`` in process: examples/vendor_fmi3_arrays.toml (six FMI 3 FMU followers)
with every FMU in the runner's process vs each in a child process of its own. Prints the in-process loop
speed of both (median of ``--repeat`` runs, measured in one run of this script) and their ratio.

    python bench/bench_isolate.py [--t-end 1.0] [--repeat 3]
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

from cosim.inprocess import run_inprocess
from cosim.scenario import parse_scenario

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "vendor_fmi3_arrays.toml"


def steps_per_s(isolate: bool, t_end: float) -> float:
    text = EXAMPLE.read_text()
    if isolate:
        text = text.replace('x0_at = "event"\n', 'x0_at = "event"\nisolate = true\n')
    s = parse_scenario(text, EXAMPLE).with_overrides(t_end=t_end)
    r = run_inprocess(s, progress=False)
    return r.steps / r.wall_s


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--t-end", type=float, default=1.0)
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args()
    res = {}
    for iso in (False, True):
        res[iso] = statistics.median(steps_per_s(iso, a.t_end) for _ in range(a.repeat))
    print(f"in process, FMUs in the runner's process: {res[False]:10,.0f} steps/s")
    print(f"in process, plant.isolate = true:         {res[True]:10,.0f} steps/s")
    print(f"ratio (isolated / not):                   {res[True] / res[False]:10.3f}")
    print(f"load average: {' '.join(f'{x:.2f}' for x in __import__('os').getloadavg())}  ({time.strftime('%H:%M:%S')})")


if __name__ == "__main__":
    main()
