"""Cost of ``plant.isolate = true`` in process, with every FMU in the runner's process vs each in a child
process of its own: ``--plants native`` (default) runs examples/vendor_fmi3_arrays.toml (six FMI 3 C FMU
followers), ``--plants pythonfmu`` examples/vendor_swap.toml (one pythonfmu follower, the other agents
state space), ``--plants pythonfmu6`` the same example with that FMU plant on all six followers. Prints the
in-process loop speed of both (median of ``--repeat`` runs, measured in one run of this script) and their
ratio.

    python bench/bench_isolate.py [--plants native|pythonfmu|pythonfmu6] [--t-end 1.0] [--repeat 3]
"""

from __future__ import annotations

import argparse
import re
import statistics
import time
from pathlib import Path

from cosim.inprocess import run_inprocess
from cosim.scenario import parse_scenario

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
# example, and the line of each FMU plant table after which ``isolate = true`` goes
CASES = {"native": ("vendor_fmi3_arrays.toml", 'x0_at = "event"\n'),
         "pythonfmu": ("vendor_swap.toml", 'states = ["x1", "x2"]                       # the true-state channel '
                       "of the log\n")}
CASES["pythonfmu6"] = CASES["pythonfmu"]


def _on_every_follower(text: str) -> str:
    """vendor_swap.toml with agent 3's FMU plant table given to followers 1, 2, 4, 5, 6 too (each its own
    instance; the nominal check warns only, see below)."""
    block = text[text.index("[agents.plant]\n"):text.index('[[agents]]\nname = "4"')]
    # at the other followers' x0 the plant's cubic term is 17 % of the linear model: the check would refuse
    block += 'nominal_check = "warn"\n'
    for name in ("1", "2", "4", "5", "6"):
        head = re.search(rf'\[\[agents\]\]\nname = "{name}"\nx0 = \[[^\]]*\]\n', text)
        assert head is not None, f"vendor_swap.toml has no follower {name}"
        text = text[:head.end()] + block + text[head.end():]
    return text


def steps_per_s(isolate: bool, t_end: float, plants: str = "native") -> float:
    name, line = CASES[plants]
    example = EXAMPLES / name
    text = example.read_text()
    if plants == "pythonfmu6":
        text = _on_every_follower(text)
    assert line in text, f"{name} no longer has the line {line!r}"
    if isolate:
        text = text.replace(line, line + "isolate = true\n")
    s = parse_scenario(text, example).with_overrides(t_end=t_end)
    r = run_inprocess(s, progress=False)
    return r.steps / r.wall_s


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--t-end", type=float, default=1.0)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--plants", choices=sorted(CASES), default="native")
    a = ap.parse_args()
    res = {}
    for iso in (False, True):
        res[iso] = statistics.median(steps_per_s(iso, a.t_end, a.plants) for _ in range(a.repeat))
    print(f"plants: {a.plants} ({CASES[a.plants][0]}), t_end = {a.t_end:g} s, median of {a.repeat}")
    print(f"in process, FMUs in the runner's process: {res[False]:10,.0f} steps/s")
    print(f"in process, plant.isolate = true:         {res[True]:10,.0f} steps/s")
    print(f"ratio (isolated / not):                   {res[True] / res[False]:10.3f}")
    print(f"slowdown (not / isolated):                {res[False] / res[True]:10.1f}x")
    print(f"load average: {' '.join(f'{x:.2f}' for x in __import__('os').getloadavg())}  ({time.strftime('%H:%M:%S')})")


if __name__ == "__main__":
    main()
