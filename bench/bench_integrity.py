"""Cost of message integrity (issue 9): per message, and on a distributed run's steps/s.

    python bench/bench_integrity.py                 # 8-agent observer example, 3 s, 3 pairs
    python bench/bench_integrity.py --t-end 1 --repeat 1

Prints (1) the CPU time of sealing and of checking one message (a y/u/v DATA message of the
example and an ACK of 32 steps), and (2) the distributed steps/s and CPU per node-step of the example
with integrity on (the default) and off (``COSIM_INTEGRITY=off``, measurements only), runs
interleaved on/off, the medians and their ratios (CPU per node-step is the steadier figure on a busy
machine). Target: on within 5 % of off.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import timeit
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))


def per_message() -> None:
    from cosim.runtime import protocol as P
    from cosim.runtime.integrity import Integrity, new_secret, new_session

    integ = Integrity(new_secret(), "cosim/bench-0123456789", new_session())
    key = "cosim/bench-0123456789/agent/1/y"
    msgs = {"DATA (2 floats)": P.encode_data(7, np.array([1.0, 2.0])),
            "ACK (32 steps, 1 record)": P.encode_ack(31, np.zeros((32, 2)), np.array([30]), np.ones((1, 5)))}
    for name, msg in msgs.items():
        tag, open_ = integ.tagger(key), integ.opener(key)  # what publishers and subscribers use
        sealed = msg + tag(msg)
        n = 50_000
        seal = min(timeit.repeat(lambda: msg + tag(msg), number=n, repeat=5)) / n * 1e6
        check = min(timeit.repeat(lambda: open_(sealed), number=n, repeat=5)) / n * 1e6
        print(f"  {name:26s} {len(msg):5d} B   seal {seal:5.2f} us   check {check:5.2f} us")


def distributed(t_end: float, repeat: int) -> None:
    from bench_distributed import run_one
    from cosim.scenario import load_scenario

    s = load_scenario(ROOT / "examples" / "paper_observer.toml").with_overrides(t_end=t_end)
    rates: dict[str, list[float]] = {"on": [], "off": []}
    cpus: dict[str, list[float]] = {"on": [], "off": []}
    with tempfile.TemporaryDirectory() as d:
        for i in range(repeat):
            for mode in ("on", "off") if i % 2 == 0 else ("off", "on"):
                if mode == "off":
                    os.environ["COSIM_INTEGRITY"] = "off"
                else:
                    os.environ.pop("COSIM_INTEGRITY", None)
                r = run_one(s, Path(d) / f"{mode}{i}.mcap")
                rates[mode].append(r["steps_per_s"])
                cpus[mode].append(r["cpu_per_node_step_us"])
                print(f"  run {i + 1} integrity {mode:3s}: {r['steps_per_s']:8.0f} steps/s, "
                      f"CPU {r['cpu_per_node_step_us']:5.0f} us per node-step (load {os.getloadavg()[0]:.1f})",
                      flush=True)
    os.environ.pop("COSIM_INTEGRITY", None)
    on, off = statistics.median(rates["on"]), statistics.median(rates["off"])
    con, coff = statistics.median(cpus["on"]), statistics.median(cpus["off"])
    pairs = [a / b for a, b in zip(rates["on"], rates["off"])]
    print(f"  median: on {on:.0f} steps/s, off {off:.0f} steps/s, on/off = {on / off:.3f} "
          f"({(1 - on / off) * 100:+.1f} % cost; target < 5 %); median of the pairs' ratios "
          f"{statistics.median(pairs):.3f}")
    print(f"  CPU per node-step (less sensitive to a busy machine): on {con:.0f} us, off {coff:.0f} us, "
          f"on/off = {con / coff:.3f} ({(con / coff - 1) * 100:+.1f} %)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--t-end", type=float, default=3.0, help="horizon of each distributed run [s] (h = 1 ms)")
    ap.add_argument("--repeat", type=int, default=3, help="on/off pairs (interleaved)")
    a = ap.parse_args()
    print(f"load average {os.getloadavg()[0]:.1f} {os.getloadavg()[1]:.1f} {os.getloadavg()[2]:.1f}")
    print("per message (BLAKE2b keyed, 16-byte tag; best of 5):")
    per_message()
    print(f"distributed, 8-agent observer example, t_end = {a.t_end:g} s, one process per node:")
    distributed(a.t_end, a.repeat)


if __name__ == "__main__":
    main()
