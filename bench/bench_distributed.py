"""Benchmark of the distributed runtime against the in-process runner, measured in one go.

    python bench/bench_distributed.py                   # paper run + scaling 8..64 + 256 grouped
    python bench/bench_distributed.py --quick           # shorter horizons
    python bench/bench_distributed.py --sizes 8,16 --grouped 0 --t-end 3
    python bench/bench_distributed.py --compare-with DIR [--repeats 3] [--t-end 2]

``--compare-with DIR``: only the paper run (distributed and in process), alternately with the ``cosim``
package of another checkout (e.g. a ``git worktree`` of an older commit) and with this one, each in a
fresh child process (the order of the pair swapped every repeat); prints the medians and new/old ratios.

First the paper run against its floor: the same messaging pattern over bare Zenoh with trivial nodes
on the same graph and endpoints (``bench/zenoh_floor.py``), with steps/s, their ratio, start-up
(``cosim run`` to the first step, 17 processes) and CPU per node-step of both. Then, per
configuration: macro steps/s, per-step latency (median and p99 of the interval between
consecutive step completions), start-up time (processes launched until every node is ready), the
number of processes and their resident memory (VmRSS from /proc, mean and max), and the in-process
figure of the same scenario. Targets on a 2-core machine (issue 4): >= 1,000 steps/s for the 8-agent
observer example with one process per node; >= 200 steps/s for 256 agents in grouped mode.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def rss_mb(pid: int) -> float | None:
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


def cpu_s(pid: int) -> float:
    """utime + stime of a process [s] (/proc/PID/stat)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return float("nan")


def run_one(s, out: Path, *, group_size: int = 1, topology: str | None = None, mesh_link: str = "tcp") -> dict:
    from cosim.runtime import run_distributed

    info: dict = {}
    mem: list[float] = []
    sampled = {"done": False}
    sample_at = max(10, s.steps // 3)
    cpu: dict = {}

    def on_tick(m: int) -> None:
        if "m0" not in cpu and m >= 0:
            cpu["m0"], cpu["c0"] = m, sum(cpu_s(p) for p in info.get("pids", []))
        if m < s.steps - 2 * 256:  # the last sample before the nodes finish
            cpu["m1"], cpu["c1"] = m, sum(cpu_s(p) for p in info.get("pids", []))
        if not sampled["done"] and m >= sample_at:
            sampled["done"] = True
            mem.extend(x for x in (rss_mb(p) for p in info.get("pids", [])) if x is not None)

    t0 = time.perf_counter()
    r = run_distributed(s, out=out, progress=False, group_size=group_size, topology=topology,
                        mesh_link=mesh_link, on_started=lambda i: info.update(i), on_tick=on_tick)
    total = time.perf_counter() - t0
    st = r.stats  # type: ignore[attr-defined]  # run_distributed's RunResult carries its DistributedStats
    n_nodes = 2 * len(s.agent_names)
    dm = cpu.get("m1", 0) - cpu.get("m0", 0)
    cpu_us = 1e6 * (cpu["c1"] - cpu["c0"]) / (n_nodes * dm) if dm > 0 else float("nan")
    return {"steps_per_s": st.steps_per_s, "cpu_per_node_step_us": cpu_us, "first_step_s": st.first_step_s,
            "sched_delay_max_s": st.scheduler_delay_max_s,
            "lat_median_ms": st.step_latency_ms.get("median", float("nan")),
            "lat_p99_ms": st.step_latency_ms.get("p99", float("nan")), "startup_s": st.startup_s,
            "procs": st.processes, "rss_mean": sum(mem) / len(mem) if mem else float("nan"),
            "rss_max": max(mem) if mem else float("nan"), "total_s": total}


def run_inproc(s, out: Path) -> dict:
    from cosim.inprocess import run_inprocess

    t0 = time.perf_counter()
    r = run_inprocess(s, out=out, progress=False)
    wall = time.perf_counter() - t0
    return {"steps_per_s": (s.steps + 1) / r.wall_s, "lat_ms": 1e3 * r.wall_s / (s.steps + 1), "total_s": wall}


def generated(n_agents: int, t_end: float, seed: int = 1):
    from cosim.generate import generate_scenario
    from cosim.scenario import parse_scenario

    leaders = max(2, n_agents // 8)
    text = generate_scenario(n_agents - leaders, leaders, seed=seed, t_end=t_end, step_check="off")
    return parse_scenario(text)


def fmt_row(name: str, d: dict, inproc: dict | None) -> str:
    ip = f"{inproc['steps_per_s']:>10,.0f}" if inproc else f"{'-':>10}"
    return (f"{name:<34} {d['steps_per_s']:>9,.0f} {d['lat_median_ms']:>8.2f} {d['lat_p99_ms']:>8.2f} "
            f"{d['startup_s']:>7.1f} {d['procs']:>5} {d['rss_mean']:>7.0f} {d['rss_max']:>7.0f} {ip}")


def cli_to_first_step(path: Path, tmp: Path) -> tuple[float, float]:
    """``cosim run PATH --t-end 0.002`` (3 steps) as a user runs it: ``(first step, whole command)`` [s].
    The first is the run's own figure (log summary ``first_step_since_process_start_s``: from the start of
    the ``cosim`` process, interpreter included, to the first GRANT); the second adds shutdown and the summary."""
    import subprocess

    from cosim.log import read_log

    out = tmp / "first.mcap"
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "cosim", "run", str(path), "--t-end", "0.002", "--out", str(out),
                    "--no-progress"], check=True, capture_output=True, env=dict(os.environ, PYTHONPATH=str(ROOT)),
                   timeout=900)
    whole = time.perf_counter() - t0
    summary = read_log(out).summary
    if summary is None:
        raise RuntimeError(f"{out}: the run left no summary")
    return float(summary["first_step_since_process_start_s"]), whole


_COMPARE_CHILD = """
import json, sys, tempfile
from pathlib import Path
sys.path.insert(0, sys.argv[2])
import bench_distributed as B
sys.path.insert(0, sys.argv[1])  # after the import: this child's cosim is the checkout at argv[1]
import cosim
from cosim.scenario import load_scenario
assert Path(cosim.__file__).resolve().is_relative_to(Path(sys.argv[1]).resolve()), cosim.__file__
s = load_scenario(B.ROOT / "examples" / "paper_observer.toml").with_overrides(t_end=float(sys.argv[3]))
tmp = Path(tempfile.mkdtemp(prefix="cosim-bench-cmp-"))
ip = B.run_inproc(s, tmp / "inproc.mcap")
d = B.run_one(s, tmp / "dist.mcap")
from cosim.analysis.compare import compare_logs
print(json.dumps({"dist": d["steps_per_s"], "cpu_us": d["cpu_per_node_step_us"], "inproc": ip["steps_per_s"],
                  "equal": bool(compare_logs(tmp / "dist.mcap", tmp / "inproc.mcap").passed)}))
"""


def compare_child(root: str, t_end: float) -> dict:
    """The paper run (distributed and in process) in a child process whose ``cosim`` is ``root``'s."""
    import json
    import subprocess

    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    out = subprocess.run([sys.executable, "-c", _COMPARE_CHILD, str(Path(root).resolve()), str(ROOT / "bench"),
                          str(t_end)], capture_output=True, text=True, check=True, cwd=root, env=env, timeout=3600)
    return json.loads(out.stdout.strip().splitlines()[-1])


def compare(old: str, repeats: int, t_end: float) -> None:
    """``--compare-with``: old and new alternately, medians and new/old ratios."""
    import statistics

    runs: dict[str, list[dict]] = {"old": [], "new": []}
    for rep in range(repeats):
        order = [("old", old), ("new", str(ROOT))] if rep % 2 == 0 else [("new", str(ROOT)), ("old", old)]
        for side, root in order:
            runs[side].append(compare_child(root, t_end))
            print(f"  repeat {rep + 1} {side}: {runs[side][-1]}", flush=True)
    print(f"paper_observer, t_end {t_end:g} s, medians of {repeats} interleaved runs (ratio = new/old):")
    for key, label in (("dist", "distributed steps/s"), ("cpu_us", "CPU per node-step [us]"),
                       ("inproc", "in-process steps/s")):
        o = statistics.median(r[key] for r in runs["old"])
        n = statistics.median(r[key] for r in runs["new"])
        print(f"  {label:<26} old {o:>10,.1f}  new {n:>10,.1f}  ratio {n / o:5.2f}")
    print(f"  distributed log equal to in-process: old {all(r['equal'] for r in runs['old'])}, "
          f"new {all(r['equal'] for r in runs['new'])}")


def _parse_args() -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--t-end", type=float, default=10.0, help="horizon of the paper run [s] (h = 1 ms)")
    ap.add_argument("--sizes", default="8,16,32,64", help="agent counts of the scaling runs (one process per node)")
    ap.add_argument("--scale-t-end", type=float, default=2.0, help="horizon of the scaling runs [s]")
    ap.add_argument("--grouped", type=int, default=256, help="agents of the grouped run (0: skip)")
    ap.add_argument("--group-size", type=int, default=256, help="nodes per worker process in the grouped run")
    ap.add_argument("--grouped-t-end", type=float, default=1.0)
    ap.add_argument("--topology", default=None, help="mesh (default) or hub")
    ap.add_argument("--mesh-link", default="tcp", choices=("tcp", "unixsock"),
                    help="links between node processes in the paper run and its floor (same endpoints)")
    ap.add_argument("--quick", action="store_true", help="short horizons (smoke test of the benchmark)")
    ap.add_argument("--hogs", type=int, default=0, help="also run the paper example with this many CPU hogs "
                    "beside it and print the slowdown (e.g. 4)")
    ap.add_argument("--startup-repeats", type=int, default=3, help="runs of `cosim run` measured for start-up")
    ap.add_argument("--compare-with", default=None, metavar="DIR",
                    help="compare the paper run with another checkout's cosim (old/new, interleaved)")
    ap.add_argument("--repeats", type=int, default=3, help="runs per side with --compare-with")
    return ap.parse_args()


def main() -> None:
    a = _parse_args()
    if a.compare_with:
        compare(a.compare_with, a.repeats, 2.0 if a.quick else a.t_end)
        return
    if a.quick:
        a.t_end, a.scale_t_end, a.grouped_t_end = 2.0, 0.5, 0.3
    from cosim.scenario import load_scenario

    tmp = Path(tempfile.mkdtemp(prefix="cosim-bench-"))
    print(f"cosim distributed benchmark: {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f}", flush=True)
    head = (f"{'configuration':<34} {'steps/s':>9} {'med ms':>8} {'p99 ms':>8} {'start s':>7} {'procs':>5} "
            f"{'RSS MB':>7} {'max MB':>7} {'inproc/s':>10}")
    print(head)
    print("-" * len(head), flush=True)
    s = load_scenario(ROOT / "examples" / "paper_observer.toml").with_overrides(t_end=a.t_end)
    sys.path.insert(0, str(ROOT / "bench"))
    from zenoh_floor import run_floor

    ip = run_inproc(s, tmp / "paper_inproc.mcap")
    d = run_one(s, tmp / "paper_dist.mcap", topology=a.topology, mesh_link=a.mesh_link)
    fl = run_floor(s, s.steps, link=a.mesh_link)
    cli = sorted(cli_to_first_step(ROOT / "examples" / "paper_observer.toml", tmp) for _ in range(a.startup_repeats))
    first_cli, whole_cli = cli[len(cli) // 2]
    firsts = ", ".join(f"{f:.1f}" for f, _ in cli)
    print(fmt_row(f"paper_observer 8 agents ({s.steps} st)", d, ip), flush=True)
    from cosim.analysis.compare import compare_logs

    c = compare_logs(tmp / "paper_dist.mcap", tmp / "paper_inproc.mcap")
    print(f"  log equal to in-process: {c.passed} (max |diff| {c.max_abs()})  "
          f"50 s at h = 1 ms would take {50_001 / d['steps_per_s']:.1f} s distributed, "
          f"{50_001 / ip['steps_per_s']:.1f} s in-process", flush=True)
    print(f"  floor (bare Zenoh, trivial nodes, same graph and endpoints, {a.mesh_link} links): "
          f"{fl['steps_per_s']:,.0f} steps/s; "
          f"cosim / floor = {d['steps_per_s'] / fl['steps_per_s']:.2f}; target 1,000 steps/s: "
          f"{'met' if d['steps_per_s'] >= 1000 else 'not met'}", flush=True)
    print(f"  CPU per node-step: cosim {d['cpu_per_node_step_us']:.0f} us, floor {fl['cpu_per_node_step_us']:.0f} us",
          flush=True)
    print(f"  start-up, 17 processes: `cosim run` to first step, median of {len(cli)}: {first_cli:.1f} s "
          f"({firsts}; target < 5 s; the command "
          f"in all {whole_cli:.1f} s), run_distributed to first step {d['first_step_s']:.1f} s (nodes ready "
          f"{d['startup_s']:.1f} s); floor ready "
          f"{fl['startup_s']:.1f} s; scheduler's worst scheduling delay {d['sched_delay_max_s'] * 1e3:.0f} ms",
          flush=True)
    if a.hogs:
        import subprocess

        hogs = [subprocess.Popen([sys.executable, "-c", "while 1: pass"]) for _ in range(a.hogs)]
        try:
            dh = run_one(s, tmp / "paper_dist_hogs.mcap", topology=a.topology, mesh_link=a.mesh_link)
        finally:
            for p in hogs:
                p.kill()
                p.wait()
        ch = compare_logs(tmp / "paper_dist_hogs.mcap", tmp / "paper_inproc.mcap")
        print(fmt_row(f"  with {a.hogs} CPU hogs beside it", dh, ip), flush=True)
        print(f"  slowdown with {a.hogs} hogs: x{d['steps_per_s'] / dh['steps_per_s']:.1f}; log equal: {ch.passed}",
              flush=True)
    for g in (2, 16):
        dg = run_one(s, tmp / f"paper_dist_g{g}.mcap", group_size=g, topology=a.topology)
        label = "plant+controller/proc" if g == 2 else "all 16 nodes in one proc"
        print(fmt_row(f"paper_observer, {label}", dg, ip), flush=True)
    for n in [int(x) for x in a.sizes.split(",") if x.strip()]:
        g = generated(n, a.scale_t_end)
        ipg = run_inproc(g, tmp / f"g{n}_inproc.mcap")
        dg = run_one(g, tmp / f"g{n}_dist.mcap", topology=a.topology)
        print(fmt_row(f"generated {n} agents ({g.steps} st)", dg, ipg), flush=True)
    if a.grouped:
        g = generated(a.grouped, a.grouped_t_end)
        ipg = run_inproc(g, tmp / "grouped_inproc.mcap")
        dg = run_one(g, tmp / "grouped_dist.mcap", group_size=a.group_size, topology=a.topology)
        print(fmt_row(f"generated {a.grouped} grouped by {a.group_size}", dg, ipg), flush=True)
    print(f"(logs in {tmp})")


if __name__ == "__main__":
    main()
