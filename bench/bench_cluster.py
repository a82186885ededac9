"""Lockstep speed over a network with a delay: the paper example on a Dask cluster whose scheduler and two
workers are network namespaces ("hosts") joined by a bridge, with ``tc netem`` delays (root only).

    sudo python bench/bench_cluster.py [--rtt 0,0.1,1,5] [--t-end 2] [--repeats 1] [--delay auto|netem|relay]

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

``--delay relay`` (the default where the kernel has no ``sch_netem``): the delay is made by a user-space TCP
relay (``bench/delay_relay.py``) in the scheduler's namespace instead of netem. The run then uses
``topology = "hub"`` and every node connects to the relay, which forwards to the scheduler's hub after
RTT/2 each way: every message goes node -> relay -> hub -> relay -> node, so a node-to-node message takes
one RTT (two passes of RTT/2) whatever the hosts, and a step's chain is y (plant -> controller) then u
(controller -> plant), two RTTs, with the early exchange (v_j(t_{k+1}) overlaps it: bound 1 / (2 RTT)), and
y, v_j, u, three RTTs, without (bound 1 / (3 RTT)). Placement ``spread`` and ``split`` then have the same
pattern. ``hub-direct`` (no relay, RTT 0 only) is the baseline that shows the relay's own cost; the relay's
realized round trip (``delay_relay.py --probe``, loopback) is printed beside.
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
RELAY_PORT, HUB_PORT = 7450, 7451  # in the scheduler's namespace (--delay relay)


def inner(args: argparse.Namespace) -> None:
    """In the scheduler's namespace: one run, its figures as one JSON line."""
    from cosim.analysis.compare import compare_logs
    from cosim.runtime import run_distributed
    from cosim.scenario import load_scenario

    s = load_scenario(args.inner).with_overrides(t_end=args.t_end)
    out = Path(args.out)
    kw: dict = {}
    if args.via:  # --delay relay: the hub listens on --listen, the nodes are told the relay's endpoint
        import cosim.runtime.cluster as cluster_mod

        cluster_mod.reachable = lambda listen, address: [args.via]
        kw = {"topology": "hub", "listen": [args.listen]}
    r = run_distributed(s, out=out, progress=False, cluster=args.cluster, early_exchange=bool(args.early), **kw)
    st = r.stats
    diff = compare_logs(out, args.ref)
    worst = diff.max_abs() or 0.0
    print(json.dumps({"steps_per_s": st.steps_per_s, "median_ms": st.step_latency_ms.get("median"),
                      "p99_ms": st.step_latency_ms.get("p99"), "equal": bool(diff.passed), "max_abs": worst}))


def _bound(config: str, rtt_ms: float, relay: bool) -> float | None:
    if rtt_ms <= 0:
        return None
    if relay:  # every message through the hub: one RTT per node-to-node message (module docstring)
        return 1e3 / (3 * rtt_ms) if config == "spread-no-early" else 1e3 / (2 * rtt_ms)
    return 1e3 / rtt_ms if config == "split" else 1e3 / (rtt_ms / 2)


def _run_one(hosts: NetnsHosts, cluster: DaskCluster, tmp: Path, c: str, args: argparse.Namespace, i: int,
             rtt: float, relay: bool, direct: bool) -> dict:
    """One run of placement ``c`` in the scheduler's namespace; with ``relay`` (and not ``direct``), the nodes
    reach the hub through a delay relay of RTT/2 each way."""
    ip = hosts.ip["sched"]
    cmd = hosts.exec_prefix("sched") + [
        sys.executable, __file__, "--inner", str(tmp / f"{CONFIGS[c][0]}.toml"), "--cluster", cluster.address,
        "--t-end", str(args.t_end), "--early", str(int(CONFIGS[c][2])), "--out", str(tmp / f"run{i}.mcap"),
        "--ref", str(args.ref_path)]
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = None
    if relay:
        port = RELAY_PORT if not direct else HUB_PORT
        cmd += ["--listen", f"tcp/{ip}:{HUB_PORT}", "--via", f"tcp/{ip}:{port}"]
        if not direct:
            proc = subprocess.Popen(hosts.exec_prefix("sched") + [
                sys.executable, str(ROOT / "bench" / "delay_relay.py"), "--listen", f"{ip}:{RELAY_PORT}", "--to",
                f"{ip}:{HUB_PORT}", "--delay-ms", f"{rtt / 2:g}", "--max-s", "1500"],
                stdout=subprocess.DEVNULL, stdin=subprocess.DEVNULL, start_new_session=True)
    try:
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=1200, env=env, check=False)
    finally:
        if proc is not None:
            proc.terminate()
            proc.wait(15)
    if r.returncode != 0:
        sys.exit(f"bench_cluster: run failed ({c}, RTT {rtt} ms):\n{r.stderr[-3000:]}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def _relay_probe_ms(rtt: float) -> float:
    """The relay's realized round trip on loopback at ``rtt`` (two passes of RTT/2 and its own cost) [ms]."""
    r = subprocess.run([sys.executable, str(ROOT / "bench" / "delay_relay.py"), "--probe", "--delay-ms",
                        f"{rtt / 2:g}"], capture_output=True, text=True, timeout=120, check=False)
    return float(r.stdout.split()[-1])


def _parse() -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rtt", default="0,0.1,1,5", help="round-trip times [ms], comma-separated")
    ap.add_argument("--t-end", type=float, default=2.0)
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--configs", default=None, help="placements to run (comma-separated)")
    ap.add_argument("--delay", choices=("auto", "netem", "relay"), default="auto",
                    help="how the delay is made: tc netem, a user-space relay (hub topology); auto: netem if "
                         "the kernel has it")
    ap.add_argument("--inner", help=argparse.SUPPRESS)
    ap.add_argument("--cluster", help=argparse.SUPPRESS)
    ap.add_argument("--early", type=int, default=1, help=argparse.SUPPRESS)
    ap.add_argument("--out", help=argparse.SUPPRESS)
    ap.add_argument("--ref", help=argparse.SUPPRESS)
    ap.add_argument("--listen", help=argparse.SUPPRESS)
    ap.add_argument("--via", help=argparse.SUPPRESS)
    return ap.parse_args()


def main() -> None:
    args = _parse()
    if args.inner:
        inner(args)
        return
    why = netns_unavailable()
    if why:
        sys.exit(f"bench_cluster: {why}")
    rtts = [float(x) for x in args.rtt.split(",")]
    no_netem = tc_unavailable()
    relay = args.delay == "relay" or (args.delay == "auto" and no_netem is not None)
    if args.delay == "netem" and no_netem and any(r > 0 for r in rtts):
        print(f"bench_cluster: no delays here ({no_netem}): measuring RTT 0 only", file=sys.stderr)
        rtts = [r for r in rtts if r <= 0] or [0.0]
    if relay:
        print(f"bench_cluster: delays by a user-space relay, hub topology ({no_netem or 'asked for'})",
              file=sys.stderr)
    from cosim.inprocess import run_inprocess
    from cosim.scenario import load_scenario

    default = "spread,spread-no-early" if relay else ",".join(CONFIGS)
    configs = [c.strip() for c in (args.configs or default).split(",") if c.strip()]
    with tempfile.TemporaryDirectory(prefix="cosim-bench-cluster-") as d:
        tmp = Path(d)
        base = (ROOT / "examples" / "paper_observer.toml").read_text()
        args.ref_path = tmp / "ref.mcap"
        for file, extra, _ in CONFIGS.values():
            (tmp / f"{file}.toml").write_text(base + extra)
        run_inprocess(load_scenario(ROOT / "examples" / "paper_observer.toml").with_overrides(t_end=args.t_end),
                      out=args.ref_path, progress=False)
        hosts = cluster = None
        rows = []
        try:
            hosts = NetnsHosts(["hostA", "hostB"])
            cluster = DaskCluster(hosts.ns["sched"], hosts.ip["sched"],
                                  {h: (hosts.ns[h], hosts.ip[h]) for h in ("hostA", "hostB")}, tmp)
            plan = [(0.0, c, True) for c in configs] if relay and 0.0 in rtts else []
            plan += [(rtt, c, False) for rtt in rtts for c in configs]
            for rtt, c, direct in plan:
                if not relay:
                    hosts.set_rtt(rtt)
                ping = (hosts.tcp_rtt_ms("hostA", hosts.ip["sched"], cluster.port) if not relay or direct
                        else _relay_probe_ms(rtt))
                runs = [_run_one(hosts, cluster, tmp, c, args, i, rtt, relay, direct) for i in range(args.repeats)]

                def med(k: str, runs: list[dict] = runs) -> float:
                    return statistics.median(x[k] for x in runs)

                name = f"{c} (no relay)" if direct else c
                rows.append((rtt, ping, name, med("steps_per_s"), med("median_ms"), med("p99_ms"),
                             _bound(c, rtt, relay), all(x["equal"] for x in runs)))
                print(f"# RTT {rtt:g} ms (measured {ping:.3f} ms), {name}: {rows[-1][3]:,.0f} steps/s "
                      f"{rows[-1][4]:.2f}/{rows[-1][5]:.2f} ms equal={rows[-1][7]}", flush=True)
        finally:
            if cluster is not None:
                cluster.close()
            if hosts is not None:
                hosts.close()
    how = ("relay (hub topology): bound = 1 / (2 RTT) with early exchange, 1 / (3 RTT) without; measured RTT: "
           "TCP connect for no relay, the relay's probe on loopback otherwise" if relay else
           "netem: bound = 1 / (one-way delay) for spread, 1 / RTT for split")
    print(f"\npaper_observer, t_end {args.t_end:g} s (h = 1 ms), medians of {args.repeats}; load average "
          f"{os.getloadavg()[0]:.1f}; delay by {how}\n")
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
