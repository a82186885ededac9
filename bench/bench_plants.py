"""Cost per macro step of the plant backends: FMU (FMI 2 and FMI 3 Co-Simulation, optionally Model
Exchange) vs the state-space backend. One "step" = get_outputs + set_inputs + step, the runner's per-agent
plant work in one lockstep step. Median of several repeats.

    python bench/bench_plants.py                 # plant micro-benchmark
    python bench/bench_plants.py --full          # + the full in-process observer example (50 s, h = 1 ms,
                                                 #   8 agents = 400,000 FMU steps) with FMU and with
                                                 #   state-space plants
    python bench/bench_plants.py --me            # + the Model Exchange path (CVode)

Not a test: it prints numbers (the target from issue 3: the full observer example with FMU plants < 20 s).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from cosim.fmu.build import LinearLayout, build_linear_fmu  # noqa: E402
from cosim.plants.fmu import FMUPlant  # noqa: E402
from cosim.plants.statespace import StateSpacePlant  # noqa: E402

A = np.array([[0.0, 1.0], [-1.0, 1.0]])
B = np.array([[0.0], [1.0]])
C = np.array([[1.0, 0.0]])
X0 = np.array([-1.247052, -1.914195])
K = np.array([-1.6203, -4.7567])
H_NS = 1_000_000


def fmu_plant(fmi: int, interface: str = "cs") -> FMUPlant:
    n, p, q = 2, 1, 1
    lay = LinearLayout(n, p, q)
    names = lay.names(fmi)
    pn = lay.parameter_names(fmi)
    params: dict = {}
    for key, M in (("A", A), ("B", B), ("C", C), ("x0", X0)):
        flat = np.ravel(M)
        if fmi == 3:
            params[key] = flat.tolist()
        else:
            params.update(dict(zip(pn[key], flat.tolist())))
    return FMUPlant("bench", build_linear_fmu(n, p, q, fmi), names["inputs"], names["outputs"], names["states"],
                    parameters=params, interface=interface)  # type: ignore[arg-type]


def per_step_us(plant, steps: int, repeats: int) -> float:
    """Median wall time per step [us] of get_outputs + set_inputs + step (u from a fixed gain)."""
    times = []
    u = np.zeros(1)
    for _ in range(repeats):
        plant.reset()
        get, set_, step = plant.get_outputs, plant.set_inputs, plant.step
        t0 = time.perf_counter()
        for k in range(steps):
            y = get()
            u[0] = -0.5 * y[0]
            set_(u)
            step(k * H_NS, H_NS)
        times.append((time.perf_counter() - t0) / steps * 1e6)
    return statistics.median(times)


def full_example(name: str) -> float:
    from cosim.inprocess import run_inprocess
    from cosim.scenario import load_scenario

    s = load_scenario(ROOT / "examples" / f"{name}.toml")
    t0 = time.perf_counter()
    run_inprocess(s, progress=False)
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=20_000)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--full", action="store_true", help="also time the full in-process observer example")
    ap.add_argument("--me", action="store_true", help="also time the Model Exchange path (CVode)")
    args = ap.parse_args()

    rows = []
    ss = StateSpacePlant("bench", A, B, C, None, X0)
    base = per_step_us(ss, args.steps, args.repeats)
    rows.append(("statespace (numpy ZOH)", base))
    for fmi in (2, 3):
        p = fmu_plant(fmi)
        rows.append((f"fmu FMI {fmi}.0 Co-Simulation", per_step_us(p, args.steps, args.repeats)))
        p.close()
    if args.me:
        for fmi in (2, 3):
            p = fmu_plant(fmi, "me")
            rows.append((f"fmu FMI {fmi}.0 Model Exchange (CVode)", per_step_us(p, max(1000, args.steps // 20),
                                                                                 max(3, args.repeats // 2))))
            p.close()
    print(f"plant cost per macro step (get_outputs + set_inputs + step), n=2 p=1 q=1, median of "
          f"{args.repeats} x {args.steps} steps")
    print(f"  {'backend':<42} {'us/step':>9} {'vs statespace':>14}")
    for name, us in rows:
        print(f"  {name:<42} {us:9.2f} {us / base:13.2f}x")
    if args.full:
        t_fmu = full_example("paper_observer_fmu")
        t_ss = full_example("paper_observer")
        print("full in-process observer example (50 s, h = 1 ms, 8 agents, 400,000 plant steps), incl. setup:")
        print(f"  FMU plants (FMI 3)   {t_fmu:7.2f} s   (target < 20 s)")
        print(f"  state-space plants   {t_ss:7.2f} s   ratio {t_fmu / t_ss:.2f}x")


if __name__ == "__main__":
    main()
