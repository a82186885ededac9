"""``run_distributed``: the *execution* of a distributed run (owns the participants).

It designs once (the same :mod:`cosim.build` calls as the in-process runner), opens the hub session
(the scheduler listens; nodes connect to it as Zenoh clients, so the hub routes between them --
Zenoh peers do not relay for other peers), serves the run configuration, launches (or waits for)
the node processes, runs the :class:`~cosim.runtime.scheduler.Scheduler` with the
:class:`~cosim.runtime.recorder.Recorder` as observer, and always shuts every process down and
finishes the log.
"""

from __future__ import annotations

import os
import re
import tempfile
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from cosim.runtime import protocol as P
from cosim.runtime.launch import Launcher
from cosim.runtime.nodes import RunConfig
from cosim.runtime.recorder import Recorder
from cosim.runtime.scheduler import RunFailure, Scheduler, make_pacing
from cosim.runtime.transport import DEFAULT_LEASE_MS, NetworkOptions, Transport, free_tcp_port, free_tcp_ports

DEFAULT_WINDOW = 128
DEFAULT_ACK_EVERY = 32
PASSWORD_ENV = "COSIM_ZENOH_PASSWORD"


@dataclass
class DistributedStats:
    """Measured figures of one distributed run (also in the log summary)."""

    steps_per_s: float = 0.0
    step_latency_ms: dict[str, float] = field(default_factory=dict)
    startup_s: float = 0.0
    processes: int = 0
    max_lateness_s: float = 0.0
    overruns: int = 0


def _run_id(name: str) -> str:
    base = re.sub(r"[^A-Za-z0-9_.\-]", "-", name)[:40] or "run"
    return f"{base}-{uuid.uuid4().hex[:10]}"


def _prebuild_fmus(s) -> None:
    """Build the project's own FMUs once, here, before many node processes would race to."""
    from cosim.plants.factory import effective_model

    done = set()
    for a in s.spec.agents:
        spec = a.plant
        if spec.type == "fmu" and spec.builtin == "linear_ss":
            m = effective_model(spec, s.model_matrices())
            key = (m["B"].shape[0], m["B"].shape[1], m["C"].shape[0], spec.fmi)
            if key not in done:
                from cosim.fmu.build import build_linear_fmu

                build_linear_fmu(*key)
                done.add(key)


def _hub_endpoints(listen: list[str]) -> tuple[list[str], list[str]]:
    """(listen endpoints with port 0 replaced by a free port, endpoints local nodes connect to)."""
    out_listen, out_connect = [], []
    for ep in listen:
        m = re.match(r"^(tcp|tls|quic|udp)/(\[[^\]]+\]|[^:/]+):(\d+)(.*)$", ep)
        if not m:
            out_listen.append(ep)
            continue
        proto, host, port, rest = m.groups()
        if port == "0":
            port = str(free_tcp_port("127.0.0.1" if host in ("0.0.0.0", "[::]") else host.strip("[]")))
        out_listen.append(f"{proto}/{host}:{port}{rest}")
        chost = "127.0.0.1" if host in ("0.0.0.0", "[::]", "localhost") else host
        out_connect.append(f"{proto}/{chost}:{port}")
    return out_listen, out_connect


def plan_processes(agents: list[str], group_size: int) -> list[tuple[str, list[str], list[str]]]:
    """``(process name, plants, controllers)`` per process. ``group_size`` = nodes per process; an
    agent's plant and controller share a worker so their y/u exchange stays in-process."""
    if group_size <= 1:
        out = []
        for a in agents:
            out.append((f"plant {a}", [a], []))
            out.append((f"controller {a}", [], [a]))
        return out
    per = max(1, group_size // 2)
    out = []
    for w, i in enumerate(range(0, len(agents), per)):
        grp = agents[i:i + per]
        out.append((f"worker {w}", list(grp), list(grp)))
    return out


def mesh_partners(procs: list[tuple[str, list[str], list[str]]], graph) -> dict[str, set[str]]:
    """Process name -> the other processes it exchanges data with (plant i <-> controller i,
    controller i <-> controller j for every graph edge between i and j)."""
    where: dict[tuple[str, str], str] = {}
    for name, plants, ctrls in procs:
        for a in plants:
            where[("plant", a)] = name
        for a in ctrls:
            where[("controller", a)] = name
    out: dict[str, set[str]] = {name: set() for name, _, _ in procs}

    def link(n1, n2):
        p1, p2 = where.get(n1), where.get(n2)
        if p1 and p2 and p1 != p2:
            out[p1].add(p2)
            out[p2].add(p1)

    for name, plants, ctrls in procs:
        for a in plants:
            link(("plant", a), ("controller", a))
        for a in ctrls:
            for j, _w in graph.in_neighbors(a):
                link(("controller", a), ("controller", j))
    return out


def node_args(proc: str, plants: list[str], controllers: list[str], run_id: str, opts: NetworkOptions,
              base_dir: str | None = None) -> list[str]:
    """The ``cosim node ...`` arguments (after ``node``) of one process."""
    role, _, ident = proc.partition(" ")
    if role == "worker":
        args = ["worker", "--name", ident, "--plants", ",".join(plants), "--controllers", ",".join(controllers)]
    else:
        args = [role, "--agent", ident]
    args += ["--run-id", run_id] + opts.to_args()
    if base_dir:
        args += ["--base-dir", base_dir]
    return args


def run_distributed(
    scenario,
    *,
    out: str | Path | None = None,
    progress: bool | None = None,
    connect: list[str] | None = None,
    listen: list[str] | None = None,
    group_size: int | None = None,
    pacing: str | None = None,
    rt_factor: float | None = None,
    run_id: str | None = None,
    external: bool = False,
    window: int | None = None,
    ack_every: int | None = None,
    early_exchange: bool | None = None,
    user: str | None = None,
    password: str | None = None,
    step_timeout: float | None = None,
    heartbeat_timeout: float | None = None,
    startup_timeout: float | None = None,
    node_log_dir: str | Path | None = None,
    publish_state: bool = False,
    topology: str | None = None,
    on_started: Callable[[dict[str, Any]], None] | None = None,
    on_tick: Callable[[int], None] | None = None,
):
    """Run ``scenario`` with every plant and controller in its own process (or ``group_size`` nodes
    per worker process) over Zenoh; write the MCAP log to ``out``. Returns a
    :class:`~cosim.result.RunResult` (with ``.stats``: :class:`DistributedStats`).

    ``topology``: ``"mesh"`` (default for launched runs without authentication or TLS): every node
    process is a Zenoh peer listening on its own loopback port and linked directly to the processes
    it exchanges data with, so data never passes through the hub; ``"hub"``: nodes are clients of the
    scheduler's session, which routes everything (always used for external nodes, auth and TLS).

    ``external=True`` launches nothing: the scheduler waits (``startup_timeout``, default 600 s) for
    nodes started by hand (``cosim node plant|controller --run-id ID --connect ...``).
    ``on_started(info)`` is called once every node is ready (info: run id, pids, endpoints).
    Raises :class:`~cosim.runtime.scheduler.RunFailure` when a node dies, hangs or fails.
    """
    from cosim.build import build_design, build_graph, check_macro_step
    from cosim.inprocess import run_meta
    from cosim.log.writer import RunLogWriter
    from cosim.result import RunResult
    from cosim.scenario import OBSERVER_LAWS

    s = scenario
    net = s.spec.network
    run_id = run_id or _run_id(s.name)
    keys = P.Keys(run_id)
    graph = build_graph(s)
    design = build_design(s, graph)
    level, advice = check_macro_step(s, design, graph)
    warnings = [advice] if level != "ok" else []
    names = s.agent_names
    every = s.log_every()
    steps, h_ns = s.steps, s.h_ns
    group_size = int(group_size or net.group_size or 1)
    # grouped workers host many nodes: acknowledge less often (one ACK per node per ack_every steps)
    window = int(window or (DEFAULT_WINDOW if group_size <= 1 else 2 * DEFAULT_WINDOW))
    ack_every = int(ack_every or min(DEFAULT_ACK_EVERY if group_size <= 1 else 2 * DEFAULT_ACK_EVERY,
                                     max(1, window // 4)))
    if ack_every > window:
        raise ValueError(f"ack_every {ack_every} must not exceed the window {window}")
    if early_exchange is None:
        early_exchange = s.spec.law.kind in OBSERVER_LAWS
    pacing_kind = pacing or s.spec.run.pacing
    factor = float(rt_factor or s.spec.run.realtime_factor)
    pace = make_pacing(pacing_kind, h_ns * 1e-9, factor)
    step_timeout = float(step_timeout or net.step_timeout)
    # 1.2 s without heartbeat (a frozen node is found within 2 s) and a 2 s Zenoh lease; longer
    # when many processes share few CPUs (128 processes importing at once on 2 cores starve Zenoh's
    # keep-alives past a short lease). A killed process is noticed at once either way (socket closed).
    load = len(plan_processes(s.agent_names, group_size)) / max(1, os.cpu_count() or 1)
    if heartbeat_timeout is None:
        heartbeat_timeout = max(1.2, 0.15 * load)
    lease_ms = int(max(DEFAULT_LEASE_MS, 200 * load))
    user = user if user is not None else net.username
    password = password if password is not None else net.password
    _prebuild_fmus(s)

    listen_eps, connect_eps = _hub_endpoints(list(listen or net.listen))
    tmpdir = tempfile.TemporaryDirectory(prefix="cosim-run-")
    auth_dict = None
    if user is not None or password is not None:
        if not (user and password):
            raise ValueError("Zenoh user/password authentication needs both a user name and a password")
        auth_dict = os.path.join(tmpdir.name, "users.txt")
        with open(os.open(auth_dict, os.O_WRONLY | os.O_CREAT, 0o600), "w") as f:
            f.write(f"{user}:{password}\n")
    tls = dict(tls_root_ca=net.tls_root_ca, tls_certificate=net.tls_cert, tls_private_key=net.tls_key)
    hub_opts = NetworkOptions(mode="peer", listen=tuple(listen_eps), connect=tuple(connect or net.connect),
                              user=user, password=password, auth_dictionary=auth_dict, lease_ms=lease_ms, **tls)
    node_opts = NetworkOptions(mode="client", connect=tuple(connect_eps), user=user, password=password,
                               tls_root_ca=net.tls_root_ca, lease_ms=lease_ms)
    secured = bool(user or password or net.tls_root_ca or net.tls_cert or any(e.startswith("tls/") for e in listen_eps))
    if topology is None:
        topology = "hub" if (external or secured) else "mesh"
    if topology not in ("hub", "mesh"):
        raise ValueError(f"topology {topology!r}: use 'hub' or 'mesh'")
    if topology == "mesh" and (external or secured):
        raise ValueError("the mesh topology is for launched runs without authentication or TLS; use 'hub'")

    cfg = RunConfig(run_id=run_id, spec=s.spec.model_dump(mode="json"), source_text=s.source_text,
                    path=str(s.path.resolve()) if s.path is not None else None, design=design.to_dict(),
                    steps=steps, h_ns=h_ns, every=every, window=window, ack_every=ack_every,
                    early_exchange=bool(early_exchange), publish_state=publish_state)
    config_payload = P.encode_control(P.Kind.CONFIG, 0, cfg.to_json())

    nodes = [(role, a) for a in names for role in ("plant", "controller")]
    procs = plan_processes(names, group_size)

    log = None
    if out is not None:
        meta = run_meta(s, "distributed", run_id, every)
        meta.update({"window": str(window), "ack_every": str(ack_every), "group_size": str(group_size),
                     "pacing": pacing_kind, "processes": str(0 if external else len(procs)),
                     "topology": topology})
        log = RunLogWriter(out, run_meta=meta, scenario_text=s.source_text, design=design.to_dict(),
                           flush_every_s=1.0)
    recorder = Recorder(log, names, steps, h_ns, every)
    # node stderr goes to files (in the run's temporary directory unless node_log_dir is given), so
    # that a node that fails at start-up is reported with its own last words
    launcher = Launcher(Path(node_log_dir) if node_log_dir else Path(tmpdir.name) / "nodes",
                        env={PASSWORD_ENV: password} if password else None)
    hub = None
    sched = None
    stats = DistributedStats(processes=0 if external else len(procs))
    wall0 = time.perf_counter()
    status = "failed"
    failure: BaseException | None = None
    try:
        if log is not None:
            for w in warnings:
                log.event(0, "warning", w)
        hub = Transport("scheduler", hub_opts)
        hub.token(keys.alive("scheduler", "0"))

        def child_check() -> str | None:
            for c in launcher.exited():
                tail = launcher.stderr_tail(c.name).strip().splitlines()
                why = f": {tail[-1]}" if tail else ""
                return ChildExit(f"{c.name} exited with status {c.proc.returncode}{why}", c.name)
            return None

        sched = Scheduler(hub, keys, nodes, steps=steps, window=window, ack_every=ack_every,
                          config_payload=config_payload, recorder=recorder, pacing=pace,
                          step_timeout=step_timeout, heartbeat_timeout=heartbeat_timeout,
                          child_check=None if external else child_check)
        base_dir = None
        if not external:
            per_proc = {name: node_opts for name, _, _ in procs}
            if topology == "mesh":
                partners = mesh_partners(procs, graph)
                ports = free_tcp_ports(len(procs))
                own = {name: f"tcp/127.0.0.1:{port}" for (name, _, _), port in zip(procs, ports)}
                order = {name: i for i, (name, _, _) in enumerate(procs)}
                for name, _, _ in procs:  # each pair linked once: the later process connects
                    earlier = sorted((p for p in partners[name] if order[p] < order[name]), key=order.get)
                    per_proc[name] = NetworkOptions(mode="peer", listen=(own[name],), lease_ms=lease_ms,
                                                    connect=tuple(connect_eps) + tuple(own[p] for p in earlier))
            # many processes per CPU: lower the nodes' priority a little so that the scheduler (one
            # process among hundreds) still gets the CPU it needs to grant windows and record
            nice = ["--nice", "5"] if load > 8 else []
            for name, plants, ctrls in procs:
                launcher.spawn(name, node_args(name, plants, ctrls, run_id, per_proc[name], base_dir) + nice)
        t_start = time.perf_counter()
        timeout = startup_timeout or (600.0 if external else 60.0 + 0.5 * len(procs))
        sched.wait_ready(timeout, progress)
        stats.startup_s = time.perf_counter() - t_start
        recorder.register()
        if on_started is not None:
            on_started({"run_id": run_id, "pids": launcher.pids(), "connect": connect_eps,
                        "listen": listen_eps, "keys": keys, "processes": [p[0] for p in procs],
                        "ready": dict(sched.ready)})
        wall = sched.run(progress, on_tick)
        status = "completed"
        sched.stop("completed")
        stats.steps_per_s = (steps + 1) / max(wall, 1e-9)
    except KeyboardInterrupt as exc:
        failure = exc
        if sched is not None:
            sched.stop("interrupted")
    except BaseException as exc:  # noqa: BLE001 - always shut down and finish the log
        failure = exc
        if sched is not None:
            sched.stop(f"failed: {exc}")
    finally:
        if not external:
            launcher.wait_all(0.5 if status == "completed" else 0.1)
            launcher.shutdown(grace_s=0.5)
        try:
            if sched is not None:
                try:
                    recorder.drain(sched.min_acked)
                except Exception as exc:  # noqa: BLE001
                    if failure is None:
                        failure = exc
            if log is not None:
                k_done = recorder.written
                wall_total = time.perf_counter() - wall0
                if failure is None:
                    final, distance = _final(recorder.last, s)
                    lat = _latency(recorder)
                    stats.step_latency_ms = lat
                    if pacing_kind == "realtime":
                        late = [pace.lateness(k, recorder.wall_end[k] - recorder.t0) for k in range(steps + 1)]
                        stats.max_lateness_s = float(max(late)) if late else 0.0
                        stats.overruns = int(sum(1 for x in late if x > 0))
                    log.set_summary({"steps": str(steps), "wall_s": repr(wall_total), "status": "completed",
                                     "hull_distance_final": repr(distance), "mode": "distributed",
                                     "steps_per_s": repr(stats.steps_per_s), "step_latency_ms": lat,
                                     "max_lateness_s": repr(stats.max_lateness_s),
                                     "overruns": str(stats.overruns), "processes": str(stats.processes)})
                else:
                    k_fail = getattr(failure, "step", None)
                    k_fail = k_done + 1 if k_fail is None else k_fail
                    kind = "stop" if isinstance(failure, KeyboardInterrupt) else "fault"
                    msg = "interrupted (Ctrl-C)" if isinstance(failure, KeyboardInterrupt) else str(failure)
                    extra = {"reason": "interrupted"} if kind == "stop" else {"node": getattr(failure, "node", None)}
                    log.event(max(k_done, 0) * h_ns, kind, f"run stopped at step {k_fail}: {msg}",
                              step=k_fail, last_complete_step=k_done, **extra)
                    log.set_summary({"status": "interrupted" if kind == "stop" else "failed",
                                     "failed_step": str(k_fail), "error": msg,
                                     "last_complete_step": str(k_done)})
        finally:
            if log is not None:
                log.close()
            if hub is not None:
                hub.close()
            tmpdir.cleanup()
    if failure is not None:
        raise failure
    final, distance = _final(recorder.last, s)
    result = RunResult(steps=steps, wall_s=time.perf_counter() - wall0, final=final,
                       hull_distance_final=distance, log_path=None if out is None else str(out),
                       mode="distributed", run_id=run_id, warnings=warnings)
    result.stats = stats  # type: ignore[attr-defined]
    return result


class ChildExit(str):
    """A node process's exit, as the launcher saw it: the message, and ``node`` = its process name
    (``controller 3``; ``worker 0`` in grouped mode), so the fault event names it."""

    def __new__(cls, message: str, process: str) -> "ChildExit":
        self = super().__new__(cls, message)
        role, _, ident = process.partition(" ")
        self.node = (role, ident)  # type: ignore[attr-defined]
        return self


def _final(last: dict[str, Any], s):
    from cosim.result import final_summary

    states, gains = {}, {}
    for a in s.agent_names:
        states[a] = last.get(("x", a), last.get(("y", a)))
        if ("d", a) in last:
            gains[a] = float(last[("d", a)][0])
    return final_summary(states, gains, s.followers, s.leaders)


def _latency(rec: Recorder) -> dict[str, float]:
    """Per-step latency [ms]: differences of consecutive step end times (median, p99, max)."""
    w = rec.wall_end[: rec.written + 1]
    if w.size < 3:
        return {}
    d = np.diff(w) * 1e3
    return {"mean": float(d.mean()), "median": float(np.median(d)), "p99": float(np.percentile(d, 99)),
            "max": float(d.max())}


__all__ = ["DistributedStats", "RunFailure", "node_args", "plan_processes", "run_distributed"]
