"""Lockstep speed over a network with a delay: the paper example on a Dask cluster whose scheduler and two
workers are network namespaces ("hosts") joined by a bridge, with ``tc netem`` delays (root only).

    sudo python bench/bench_cluster.py [--rtt 0,0.1,1,5] [--t-end 2] [--repeats 1]

For each round-trip time (ms, between any two hosts) and placement it prints steps/s, the per-step latency
(median, p99) and the physical bound of the pattern, the fewest steps/s a lockstep step can be shorter than:

* ``spread`` (the default placement: controllers spread over the two hosts, each plant with its controller):
  y/u stay on a host; a step waits for the neighbours' v_j across hosts, one one-way delay: bound 1 / (RTT/2).
  With the observer laws' early exchange, v_j(t_{k+1}) is sent right after step k, so its delay overlaps the
  local y/u exchange of step k+1;
* ``spread-no-early`` (the same placement, no early exchange): v_j(t_k) is sent only once y_j(t_k) arrived: the one-way delay adds to the
  local work of each step (same bound, lower rate);
* ``split`` (plants on host A, controllers on host B): every step waits for y (A -> B) and u (B -> A): one
  round trip, bound 1 / RTT.

The log of every run is compared with the in-process log of the same scenario (max |difference|).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))

from netns_hosts import DaskCluster, NetnsHosts, netns_unavailable, tc_unavailable  # noqa: E402

CONFIGS = {  # name -> (scenario file, extra scenario text, early exchange)
    "spread": ("spread", "", True),
    "spread-no-early": ("spread", "", False),
    "split": ("split", '\n[placement]\nplants = { hostA = "*" }\ncontrollers = { hostB = "*" }\n', True),
}


def inner(args: argparse.Namespace) -> None:
    """In the scheduler's namespace: one run, its figures as one JSON line."""
    from cosim.analysis.compare import compare_logs
    from cosim.runtime import run_distributed
    from cosim.scenario import load_scenario

    s = load_scenario(args.inner).with_overrides(t_end=args.t_end)
    out = Path(args.out)
    r = run_distributed(s, out=out, progress=False, cluster=args.cluster, early_exchange=bool(args.early))
    st = r.stats
    diff = compare_logs(out, args.ref)
    worst = diff.max_abs() or 0.0
    print(json.dumps({"steps_per_s": st.steps_per_s, "median_ms": st.step_latency_ms.get("median"),
                      "p99_ms": st.step_latency_ms.get("p99"), "equal": bool(diff.passed), "max_abs": worst}))


def _bound(config: str, rtt_ms: float) -> float | None:
    if rtt_ms <= 0:
        return None
    return 1e3 / rtt_ms if config == "split" else 1e3 / (rtt_ms / 2)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rtt", default="0,0.1,1,5", help="round-trip times [ms], comma-separated")
    ap.add_argument("--t-end", type=float, default=2.0)
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--configs", default=",".join(CONFIGS), help="placements to run (comma-separated)")
    ap.add_argument("--inner", help=argparse.SUPPRESS)
    ap.add_argument("--cluster", help=argparse.SUPPRESS)
    ap.add_argument("--early", type=int, default=1, help=argparse.SUPPRESS)
    ap.add_argument("--out", help=argparse.SUPPRESS)
    ap.add_argument("--ref", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.inner:
        inner(args)
        return
    why = netns_unavailable()
    if why:
        sys.exit(f"bench_cluster: {why}")
    rtts = [float(x) for x in args.rtt.split(",")]
    no_delay = tc_unavailable()
    if no_delay and any(r > 0 for r in rtts):
        print(f"bench_cluster: no delays here ({no_delay}): measuring RTT 0 only", file=sys.stderr)
        rtts = [r for r in rtts if r <= 0] or [0.0]
    from cosim.inprocess import run_inprocess
    from cosim.scenario import load_scenario

    configs = [c.strip() for c in args.configs.split(",") if c.strip()]
    with tempfile.TemporaryDirectory(prefix="cosim-bench-cluster-") as d:
        tmp = Path(d)
        base = (ROOT / "examples" / "paper_observer.toml").read_text()
        ref = tmp / "ref.mcap"
        for file, extra, _ in CONFIGS.values():
            (tmp / f"{file}.toml").write_text(base + extra)
        run_inprocess(load_scenario(ROOT / "examples" / "paper_observer.toml").with_overrides(t_end=args.t_end),
                      out=ref, progress=False)
        hosts = cluster = None
        rows = []
        try:
            hosts = NetnsHosts(["hostA", "hostB"])
            cluster = DaskCluster(hosts.ns["sched"], hosts.ip["sched"],
                                  {h: (hosts.ns[h], hosts.ip[h]) for h in ("hostA", "hostB")}, tmp)
            for rtt in rtts:
                hosts.set_rtt(rtt)
                ping = hosts.tcp_rtt_ms("hostA", hosts.ip["sched"], cluster.port)
                for c in configs:
                    runs = []
                    for i in range(args.repeats):
                        cmd = hosts.exec_prefix("sched") + [
                            sys.executable, __file__, "--inner", str(tmp / f"{CONFIGS[c][0]}.toml"), "--cluster",
                            cluster.address, "--t-end", str(args.t_end), "--early", str(int(CONFIGS[c][2])),
                            "--out", str(tmp / f"run{i}.mcap"), "--ref", str(ref)]
                        r = subprocess.run(cmd, capture_output=True, text=True, timeout=1200,
                                           env=dict(os.environ, PYTHONPATH=str(ROOT)))
                        if r.returncode != 0:
                            sys.exit(f"bench_cluster: run failed ({c}, RTT {rtt} ms):\n{r.stderr[-3000:]}")
                        runs.append(json.loads(r.stdout.strip().splitlines()[-1]))
                    med = lambda k: statistics.median(x[k] for x in runs)  # noqa: E731
                    rows.append((rtt, ping, c, med("steps_per_s"), med("median_ms"), med("p99_ms"), _bound(c, rtt),
                                 all(x["equal"] for x in runs)))
                    print(f"# RTT {rtt:g} ms (measured {ping:.3f} ms), {c}: {rows[-1][3]:,.0f} steps/s", flush=True)
        finally:
            if cluster is not None:
                cluster.close()
            if hosts is not None:
                hosts.close()
    print(f"\npaper_observer, t_end {args.t_end:g} s (h = 1 ms), medians of {args.repeats}; load average "
          f"{os.getloadavg()[0]:.1f}; bound = 1 / (one-way delay) for spread, 1 / RTT for split\n")
    print("| RTT set [ms] | measured RTT [ms] | placement | steps/s | step latency median / p99 [ms] | bound [steps/s] "
          "| steps/s / bound | log equals in-process |")
    print("|---|---|---|---|---|---|---|---|")
    for rtt, ping, c, sps, medl, p99, bound, eq in rows:
        b = "-" if bound is None else f"{bound:,.0f}"
        ratio = "-" if bound is None else f"{sps / bound:.2f}"
        print(f"| {rtt:g} | {ping:.3f} | {c} | {sps:,.0f} | {medl:.2f} / {p99:.2f} | {b} | {ratio} | "
              f"{'yes' if eq else 'NO'} |")


if __name__ == "__main__":
    main()
