"""The floor: the paper's messaging pattern over bare Zenoh with trivial nodes (no plant, no law, no
scheduler, no recording), on the same graph, the same endpoints (mesh: one loopback port per
process, linked to the processes it exchanges data with and to a hub) and the same session
configuration as cosim's runtime. What this reaches on a machine is the most cosim can reach there.

    python bench/zenoh_floor.py --steps 5000        # 16 node processes + this one as hub

Each plant i publishes ``y_i(k)`` once ``u_i(k-1)`` arrived; each controller i publishes ``v_i(k+1)``
and ``u_i(k)`` once ``y_i(k)`` and every in-neighbour's ``v_j(k)`` arrived (the observer laws'
early exchange), with the 16-byte header of cosim's DATA messages and float64 payloads.
"""

from __future__ import annotations

import argparse
import json
import os
import struct
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

HDR = struct.Struct("<2sBBIq")


def _session(listen: list[str], connect: list[str]):
    from cosim.runtime.transport import NetworkOptions, _zenoh, session_config

    z = _zenoh()
    conf = z.Config()
    for k, v in session_config(NetworkOptions(mode="peer", listen=tuple(listen), connect=tuple(connect))).items():
        conf.insert_json5(k, json.dumps(v))
    return z, z.open(conf)


def node_main(a: argparse.Namespace) -> None:
    """One trivial node process (``--node plant:3`` or ``--node controller:3``)."""
    from cosim.runtime.transport import _pin_thread_state

    role, agent = a.node.split(":")
    nbrs = [x for x in a.nbrs.split(",") if x]
    z, ses = _session([a.listen], a.connect)
    root = f"floor/{a.run}"
    pubs = {}
    cc = z.CongestionControl.BLOCK
    done = threading.Event()
    steps = a.steps
    go = threading.Event()
    payload = b"\0" * 8 * a.dim

    import queue as _queue

    inq = _queue.SimpleQueue() if os.environ.get("FLOOR_DISPATCH") == "queue" else None

    def handler(fn):
        if inq is None:
            return z.handlers.Callback(fn, indirect=False)
        put = inq.put
        return z.handlers.Callback(lambda smp: put((fn, smp)), indirect=False)

    def pub(key):
        p = ses.declare_publisher(key, congestion_control=cc, reliability=z.Reliability.RELIABLE, express=False)
        pubs[key] = p
        return p.put

    if role == "plant":
        put_y = pub(f"{root}/{agent}/y")
        state = {"k": 0}

        def on_u(sample):
            _pin_thread_state()
            k = HDR.unpack_from(sample.payload.to_bytes())[4]
            if k >= steps:
                done.set()
                return
            state["k"] = k + 1
            put_y(HDR.pack(b"cz", 1, 1, a.dim, k + 1) + payload)

        subs = [ses.declare_subscriber(f"{root}/{agent}/u", handler(on_u))]

        def start():
            put_y(HDR.pack(b"cz", 1, 1, a.dim, 0) + payload)
    else:
        put_u = pub(f"{root}/{agent}/u")
        put_v = pub(f"{root}/{agent}/v")
        need = len(nbrs)
        inbox: dict[int, list] = {}
        st = {"k": 0}
        lock = threading.Lock()

        def try_step():
            while True:
                k = st["k"]
                slot = inbox.get(k)
                if slot is None or not slot[0] or slot[1] < need:
                    return
                del inbox[k]
                st["k"] = k + 1
                if k < steps:
                    put_v(HDR.pack(b"cz", 1, 1, a.dim, k + 1) + payload)
                put_u(HDR.pack(b"cz", 1, 1, a.dim, k) + payload)
                if k >= steps:
                    done.set()
                    return

        def on_y(sample):
            _pin_thread_state()
            k = HDR.unpack_from(sample.payload.to_bytes())[4]
            with lock:
                inbox.setdefault(k, [False, 0])[0] = True
                try_step()

        def on_v(sample):
            _pin_thread_state()
            k = HDR.unpack_from(sample.payload.to_bytes())[4]
            with lock:
                inbox.setdefault(k, [False, 0])[1] += 1
                try_step()

        subs = [ses.declare_subscriber(f"{root}/{agent}/y", handler(on_y))]
        subs += [ses.declare_subscriber(f"{root}/{j}/v", handler(on_v)) for j in nbrs]

        def start():
            put_v(HDR.pack(b"cz", 1, 1, a.dim, 0) + payload)

    keep = [ses.declare_subscriber(f"{root}/go", z.handlers.Callback(lambda _s: go.set(), indirect=False)),
            ses.liveliness().declare_token(f"{root}/alive/{role}/{agent}")]  # alive while referenced
    # ready once every partner's token is seen (as cosim's nodes do)
    want = {f"{root}/alive/{r}/{x}" for r, x in (p.split(":") for p in a.partners.split(",") if p)}
    seen: set = set()
    ev = threading.Event()

    def on_tok(sample):
        seen.add(str(sample.key_expr))
        if want <= seen:
            ev.set()

    keep.append(ses.liveliness().declare_subscriber(f"{root}/alive/**", on_tok, history=True))
    if want:
        ev.wait(300)
    ses.put(f"{root}/ready/{role}/{agent}", b"1")
    go.wait(600)
    c0 = time.process_time()
    start()
    if inq is None:
        done.wait(600)
    else:
        t_end = time.monotonic() + 600
        while not done.is_set() and time.monotonic() < t_end:
            try:
                fn, smp = inq.get(timeout=0.5)
            except _queue.Empty:
                continue
            fn(smp)
    cpu = time.process_time() - c0
    ses.put(f"{root}/done/{role}/{agent}", json.dumps({"cpu": cpu}).encode())
    time.sleep(0.5)
    sys.stdout.flush()
    os._exit(0)  # bench child: zenoh's threads need no orderly teardown here


def run_floor(scenario, steps: int, dim: int = 2, link: str = "tcp") -> dict:
    """Run the floor pattern on ``scenario``'s graph for ``steps`` steps; returns steps/s, start-up
    time and CPU per node-step. ``link``: the mesh links between node processes, as cosim's
    ``run_distributed(mesh_link=...)``: ``"tcp"`` (loopback) or ``"unixsock"`` (Unix sockets)."""
    from cosim.build import build_graph
    from cosim.runtime.execution import mesh_partners, plan_processes
    from cosim.runtime.transport import free_tcp_ports

    graph = build_graph(scenario)
    names = scenario.agent_names
    procs = plan_processes(names, 1)
    partners = mesh_partners(procs, graph)
    ports = free_tcp_ports(len(procs) + 1)
    hub_ep = f"tcp/127.0.0.1:{ports[0]}"
    sock_dir = tempfile.TemporaryDirectory(prefix="cosim-floor-")
    if link == "unixsock":
        own = {name: f"unixsock-stream/{sock_dir.name}/n{i}.sock" for i, (name, _, _) in enumerate(procs)}
    elif link == "tcp":
        own = {name: f"tcp/127.0.0.1:{p}" for (name, _, _), p in zip(procs, ports[1:])}
    else:
        raise ValueError(f"link {link!r}: use 'tcp' or 'unixsock'")
    order = {name: i for i, (name, _, _) in enumerate(procs)}
    run = f"r{os.getpid()}"
    t0 = time.perf_counter()
    z, hub = _session([hub_ep], [])
    root = f"floor/{run}"
    ready: set = set()
    done: dict = {}
    lock = threading.Lock()
    ev_ready, ev_done = threading.Event(), threading.Event()

    def on_ready(sample):
        with lock:
            ready.add(str(sample.key_expr))
            if len(ready) == len(procs):
                ev_ready.set()

    def on_done(sample):
        with lock:
            done[str(sample.key_expr)] = json.loads(sample.payload.to_bytes())
            if len(done) == len(procs):
                ev_done.set()

    keep = [hub.declare_subscriber(f"{root}/ready/**", on_ready),  # alive while referenced
            hub.declare_subscriber(f"{root}/done/**", on_done)]
    children = []
    env = dict(os.environ, PYTHONPATH=str(ROOT), OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
    for name, plants, ctrls in procs:
        role, _, agent = name.partition(" ")
        nbrs = [j for j, _w in graph.in_neighbors(agent)] if role == "controller" else []
        parts = []
        for pn in partners[name]:
            r, _, x = pn.partition(" ")
            parts.append(f"{r}:{x}")
        earlier = [own[p] for p in sorted(partners[name], key=order.get) if order[p] < order[name]]
        argv = [sys.executable, str(Path(__file__).resolve()), "--node", f"{role}:{agent}", "--run", run,
                "--steps", str(steps), "--dim", str(dim), "--listen", own[name], "--nbrs", ",".join(nbrs),
                "--partners", ",".join(parts)]
        for ep in [hub_ep] + earlier:
            argv += ["--connect", ep]
        children.append(subprocess.Popen(argv, env=env, stdin=subprocess.DEVNULL))
    try:
        if not ev_ready.wait(600):
            raise RuntimeError(f"floor: only {len(ready)} of {len(procs)} nodes ready")
        startup = time.perf_counter() - t0
        t1 = time.perf_counter()
        hub.put(f"{root}/go", b"1")
        if not ev_done.wait(600):
            raise RuntimeError(f"floor: only {len(done)} of {len(procs)} nodes done")
        wall = time.perf_counter() - t1
    finally:
        for c in children:
            try:
                c.wait(30)
            except subprocess.TimeoutExpired:
                c.kill()
                c.wait(30)
        del keep
        hub.close()
        sock_dir.cleanup()
    cpu = sum(d["cpu"] for d in done.values())
    return {"steps_per_s": (steps + 1) / wall, "startup_s": startup, "procs": len(procs),
            "cpu_per_node_step_us": 1e6 * cpu / (len(procs) * (steps + 1))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=5000)
    ap.add_argument("--node", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--run", default="", help=argparse.SUPPRESS)
    ap.add_argument("--dim", type=int, default=2, help=argparse.SUPPRESS)
    ap.add_argument("--listen", default="", help=argparse.SUPPRESS)
    ap.add_argument("--connect", action="append", default=[], help=argparse.SUPPRESS)
    ap.add_argument("--nbrs", default="", help=argparse.SUPPRESS)
    ap.add_argument("--partners", default="", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.node:
        node_main(a)
        return
    from cosim.scenario import load_scenario

    s = load_scenario(ROOT / "examples" / "paper_observer.toml")
    r = run_floor(s, a.steps)
    print(f"bare Zenoh floor, paper_observer graph, {r['procs']} processes: {r['steps_per_s']:,.0f} steps/s, "
          f"start-up {r['startup_s']:.1f} s, CPU {r['cpu_per_node_step_us']:.0f} us per node-step")


if __name__ == "__main__":
    main()
