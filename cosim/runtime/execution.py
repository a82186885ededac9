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

from cosim import runstop
from cosim.runtime import integrity as I
from cosim.runtime import liveness as L
from cosim.runtime import protocol as P
from cosim.runtime.launch import Launcher
from cosim.runtime.nodeconfig import node_section
from cosim.runtime.nodes import RunConfig
from cosim.runtime import senders as S
from cosim.runtime.recorder import Recorder
from cosim.runtime.scheduler import RunFailure, RunTerminated, Scheduler, make_pacing
from cosim.runtime.transport import NetworkOptions, Transport, free_tcp_port, free_tcp_ports, wait_accepting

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
    scheduler_delay_max_s: float = 0.0  # the scheduler loop's worst scheduling delay
    first_step_s: float = 0.0  # from the call of run_distributed to the first GRANT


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
              base_dir: str | None = None, startup_timeout: float | None = None) -> list[str]:
    """The ``cosim node ...`` arguments (after ``node``) of one process."""
    role, _, ident = proc.partition(" ")
    if role == "worker":
        args = ["worker", "--name", ident, "--plants", ",".join(plants), "--controllers", ",".join(controllers)]
    else:
        args = [role, "--agent", ident]
    args += ["--run-id", run_id] + opts.to_args()
    if base_dir:
        args += ["--base-dir", base_dir]
    if startup_timeout:
        args += ["--startup-timeout", f"{startup_timeout:g}"]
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
    lease: float | None = None,
    stall_timeout: float | None = None,
    on_listening: Callable[[list[str]], None] | None = None,
    mesh_link: str = "tcp",
    node_log_dir: str | Path | None = None,
    publish_state: bool = False,
    topology: str | None = None,
    on_started: Callable[[dict[str, Any]], None] | None = None,
    on_tick: Callable[[int], None] | None = None,
    secret_file: str | Path | None = None,
    live=None,
    log_finish=(),
):
    """Run ``scenario`` with every plant and controller in its own process (or ``group_size`` nodes
    per worker process) over Zenoh; write the MCAP log to ``out``. Returns a
    :class:`~cosim.result.RunResult` (with ``.stats``: :class:`DistributedStats`).

    ``topology``: ``"mesh"`` (default for launched runs without authentication or TLS): every node
    process is a Zenoh peer listening on its own loopback port and linked directly to the processes
    it exchanges data with, so data never passes through the hub (``mesh_link="unixsock"``: Zenoh
    Unix-socket links between the node processes instead of loopback TCP); ``"hub"``: nodes are clients of the
    scheduler's session, which routes everything (always used for external nodes, auth and TLS).

    ``external=True`` launches nothing: the scheduler waits (``startup_timeout``, default 600 s) for
    nodes started by hand (``cosim node plant|controller --run-id ID --connect ...``).
    ``on_started(info)`` is called once every node is ready (info: run id, pids, endpoints);
    ``on_listening(endpoints)`` once the hub accepts connections on its listen endpoints.

    Failure detector knobs (seconds; ``None``: the scenario's ``[network]`` value, else the
    default of :mod:`cosim.runtime.liveness`): ``heartbeat_timeout``, ``lease`` (Zenoh link lease),
    ``step_timeout``, ``stall_timeout``, ``startup_timeout``. See ``docs/PROTOCOL.md``.
    ``live`` (a :class:`~cosim.log.writer.LogTap`: the live view, fed by the recorder's writer in
    this process) and ``log_finish`` (callbacks run as the log is finished) go to the log writer.
    Raises :class:`~cosim.runtime.scheduler.RunFailure` when a node dies, hangs or fails.
    """
    from cosim.build import build_design, build_graph, check_macro_step
    from cosim.runinfo import redacted_source, run_meta
    from cosim.log.writer import RunLogWriter
    from cosim.result import RunResult
    from cosim.scenario import OBSERVER_LAWS

    t_call = time.perf_counter()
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
    # the detector needs no short time-out to be quick: death is the OS's word (waitpid), a stopped
    # process is /proc's; the heartbeat time-out is relative to the other processes and the lease
    # only guards links to other hosts. So the defaults are long and hold on a busy machine.
    n_procs = len(plan_processes(s.agent_names, group_size))
    load = n_procs / max(1, os.cpu_count() or 1)
    default_startup = L.STARTUP_EXTERNAL_S if external else L.STARTUP_BASE_S + L.STARTUP_PER_PROCESS_S * n_procs
    tmo = L.Timeouts(
        heartbeat=float(heartbeat_timeout or net.heartbeat_timeout or L.DEFAULT_HEARTBEAT_TIMEOUT_S),
        lease=float(lease or net.lease or L.DEFAULT_LEASE_S),
        step=float(step_timeout or net.step_timeout or L.DEFAULT_STEP_TIMEOUT_S),
        stall=float(stall_timeout or net.stall_timeout or L.DEFAULT_STALL_TIMEOUT_S),
        startup=float(startup_timeout or net.startup_timeout or default_startup))
    lease_ms = max(1, int(round(tmo.lease * 1000)))
    user = user if user is not None else net.username
    password = password if password is not None else net.password
    _prebuild_fmus(s)

    listen_eps, connect_eps = _hub_endpoints(list(listen or net.listen))
    tmpdir = tempfile.TemporaryDirectory(prefix="cosim-run-")
    auth_dict = None
    if user is not None or password is not None:
        if not (user and password):
            tmpdir.cleanup()  # issue 9: temporary folders go on every exit path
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
    if topology not in ("hub", "mesh") or (topology == "mesh" and (external or secured)):
        tmpdir.cleanup()
    if topology not in ("hub", "mesh"):
        raise ValueError(f"topology {topology!r}: use 'hub' or 'mesh'")
    if topology == "mesh" and (external or secured):
        raise ValueError("the mesh topology is for launched runs without authentication or TLS; use 'hub'")

    # issue 9: the run secret (fresh per run; a file for hand-started nodes) and no password in CONFIG
    try:
        secret, secret_path, made_secret = _run_secret(external, secret_file, run_id)
    except BaseException:
        tmpdir.cleanup()
        raise
    spec = s.spec.model_dump(mode="json")
    if spec["network"].get("password") is not None:
        spec["network"]["password"] = I.REDACTED
    cfg = RunConfig(run_id=run_id, spec=spec, source_text=redacted_source(s),
                    path=str(s.path.resolve()) if s.path is not None else None, design=design.to_dict(),
                    steps=steps, h_ns=h_ns, every=every, window=window, ack_every=ack_every,
                    early_exchange=bool(early_exchange), publish_state=publish_state,
                    node=node_section(s, graph, steps=steps, h_ns=h_ns, every=every, window=window,
                                      ack_every=ack_every, early_exchange=bool(early_exchange)),
                    liveness={"heartbeat_period_s": 0.1, "heartbeat_timeout_s": tmo.heartbeat,
                              "lease_ms": lease_ms, "step_timeout_s": tmo.step, "stall_timeout_s": tmo.stall,
                              "startup_timeout_s": tmo.startup})
    config_payload = P.encode_control(P.Kind.CONFIG, 0, cfg.to_json())

    nodes = [(role, a) for a in names for role in ("plant", "controller")]
    procs = plan_processes(names, group_size)

    log = None
    if out is not None:
        meta = run_meta(s, "distributed", run_id, every)
        meta.update({"window": str(window), "ack_every": str(ack_every), "group_size": str(group_size),
                     "pacing": pacing_kind, "processes": str(0 if external else len(procs)),
                     "topology": topology,
                     # issue 9: what protected the run (never the secrets themselves)
                     "integrity": "blake2b-mac16 per-sender keys" if I.enabled() else "off", "zenoh_auth": "usrpwd" if user else "none",
                     "tls": "on" if any(e.startswith("tls/") for e in listen_eps) else "off"})
        try:
            log = RunLogWriter(out, run_meta=meta, scenario_text=redacted_source(s), design=design.to_dict(),
                               flush_every_s=1.0, tap=live, on_finish=log_finish)
        except BaseException as exc:
            tmpdir.cleanup()
            _forget_secret(secret_path, made_secret)
            raise runstop.as_write_error(exc, out) from None
    recorder = Recorder(log, names, steps, h_ns, every)
    # node stderr goes to files (in the run's temporary directory unless node_log_dir is given), so
    # that a node that fails at start-up is reported with its own last words
    launcher = Launcher(Path(node_log_dir) if node_log_dir else Path(tmpdir.name) / "nodes",
                        env={PASSWORD_ENV: password, I.SECRET_ENV: I.encode_secret(secret)} if password
                        else {I.SECRET_ENV: I.encode_secret(secret)})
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
        hub = Transport("scheduler", hub_opts, integrity=I.Integrity(secret, keys.root) if I.enabled() else None)
        hub.token(keys.alive("scheduler", "0"))
        # say "listening" only once a connection is accepted (zenoh may bind after open() returns)
        wait_accepting(listen_eps, timeout_s=min(30.0, tmo.startup))
        if on_listening is not None:
            on_listening(list(listen_eps))

        def on_event(kind: str, message: str, node: str | None) -> None:
            if log is not None:
                log.event(max(recorder.written, 0) * h_ns, kind, message, node=node)

        def child_check() -> tuple[str, tuple[str, str] | None] | None:
            for c in launcher.exited():
                tail = launcher.stderr_tail(c.name).strip().splitlines()
                why = f": {tail[-1]}" if tail else ""
                role, _, agent = c.name.partition(" ")
                node = (role, agent) if role in ("plant", "controller") else None
                return f"{c.name} died {{at}}({L.exit_detail(c.proc.returncode)}){why}", node
            return None

        sched = Scheduler(hub, keys, nodes, steps=steps, window=window, ack_every=ack_every,
                          config_payload=config_payload, recorder=recorder, pacing=pace,
                          step_timeout=tmo.step, heartbeat_timeout=tmo.heartbeat, stall_timeout=tmo.stall,
                          child_check=None if external else child_check,
                          probe=None if external else (lambda proc: launcher.state(proc.replace("-", " ", 1))),
                          on_event=on_event)
        base_dir = None
        if not external:
            per_proc = {name: node_opts for name, _, _ in procs}
            if topology == "mesh":
                partners = mesh_partners(procs, graph)
                ports = free_tcp_ports(len(procs))
                if mesh_link == "unixsock":  # Zenoh Unix-socket links (one host): no TCP/IP stack
                    own = {name: f"unixsock-stream/{tmpdir.name}/n{i}.sock" for i, (name, _, _) in enumerate(procs)}
                elif mesh_link == "tcp":
                    own = {name: f"tcp/127.0.0.1:{port}" for (name, _, _), port in zip(procs, ports)}
                else:
                    raise ValueError(f"mesh_link {mesh_link!r}: use 'tcp' or 'unixsock'")
                order = {name: i for i, (name, _, _) in enumerate(procs)}
                for name, _, _ in procs:  # each pair linked once: the later process connects
                    earlier = sorted((p for p in partners[name] if order[p] < order[name]), key=order.get)
                    per_proc[name] = NetworkOptions(mode="peer", listen=(own[name],), lease_ms=lease_ms,
                                                    connect=tuple(connect_eps) + tuple(own[p] for p in earlier))
            # many processes per CPU: lower the nodes' priority a little so that the scheduler (one
            # process among hundreds) still gets the CPU it needs to grant windows and record
            nice = ["--nice", "5"] if load > 8 else []
            for name, plants, ctrls in procs:
                launcher.spawn(name, node_args(name, plants, ctrls, run_id, per_proc[name], base_dir,
                                               startup_timeout=tmo.startup) + nice)
        t_start = time.perf_counter()
        sched.wait_ready(tmo.startup, progress)
        stats.startup_s = time.perf_counter() - t_start
        recorder.register()
        if on_started is not None:
            on_started({"run_id": run_id, "pids": launcher.pids(), "connect": connect_eps,
                        "listen": listen_eps, "keys": keys, "processes": [p[0] for p in procs],
                        "ready": dict(sched.ready)})
        stats.first_step_s = time.perf_counter() - t_call
        wall = sched.run(progress, on_tick)
        status = "completed"
        sched.stop("completed")
        stats.steps_per_s = (steps + 1) / max(wall, 1e-9)
        stats.scheduler_delay_max_s = sched.own_delay_max
    except KeyboardInterrupt as exc:  # Ctrl-C and SIGTERM (cosim.runstop)
        failure = exc
        if sched is not None:
            sched.stop("interrupted")
    except RunTerminated as exc:  # a plant's model ended the simulation: a clean end at that step
        failure = exc
        if sched is not None:
            sched.stop("terminated")
    except BaseException as exc:  # noqa: BLE001 - always shut down and finish the log
        failure = runstop.as_write_error(exc, out)
        if sched is not None:
            sched.stop(f"failed: {failure}")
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
                        failure = runstop.as_write_error(exc, out)
            if log is not None and not runstop.is_write_error(failure):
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
                elif isinstance(failure, RunTerminated):
                    final, distance = _final(recorder.last, s)
                    agent = (failure.node or "").partition(" ")[2]
                    log.event(max(k_done, 0) * h_ns, "terminated", _terminated_message(failure, k_done),
                              agent=agent, node=failure.node, step=failure.step, last_complete_step=k_done)
                    log.set_summary({"steps": str(k_done), "wall_s": repr(time.perf_counter() - wall0),
                                     "status": "terminated", "agent": agent, "t_terminated": repr(failure.t),
                                     "hull_distance_final": repr(distance), "mode": "distributed",
                                     "last_complete_step": str(k_done)})
                else:
                    k_fail = getattr(failure, "step", None)
                    k_fail = k_done + 1 if k_fail is None else k_fail
                    kind = "stop" if isinstance(failure, KeyboardInterrupt) else "fault"
                    msg = runstop.interrupt_reason(failure) if isinstance(failure, KeyboardInterrupt) else str(failure)
                    extra = {"reason": "interrupted"} if kind == "stop" else {"node": getattr(failure, "node", None)}
                    log.event(max(k_done, 0) * h_ns, kind, f"run stopped at step {k_fail}: {msg}",
                              step=k_fail, last_complete_step=k_done, **extra)
                    log.set_summary({"status": "interrupted" if kind == "stop" else "failed",
                                     "failed_step": str(k_fail), "error": msg,
                                     "last_complete_step": str(k_done)})
                _log_rejections(log, hub, sched, h_ns, recorder, warnings)  # issue 9
        except OSError as exc:  # issue 9: a full disk while finishing the log
            if not runstop.is_write_error(exc):
                raise
            failure = runstop.as_write_error(exc, out)
        finally:
            # issue 9: each step on its own, so a failing one (a full disk) skips none of the others
            write_error = runstop.close_log(log)
            if write_error is not None and not runstop.is_write_error(failure):
                failure = write_error
            if hub is not None:
                hub.close()
            tmpdir.cleanup()
            _forget_secret(secret_path, made_secret)
    done = steps
    if isinstance(failure, RunTerminated):  # not a failure: the run ends at that step, warned
        done = max(recorder.written, 0)
        warnings.append(_terminated_message(failure, done))
    elif failure is not None:
        raise failure
    final, distance = _final(recorder.last, s)
    result = RunResult(steps=done, wall_s=time.perf_counter() - wall0, final=final,
                       hull_distance_final=distance, log_path=None if out is None else str(out),
                       mode="distributed", run_id=run_id, warnings=warnings)
    result.stats = stats  # type: ignore[attr-defined]
    return result


def _terminated_message(failure: RunTerminated, k_done: int) -> str:
    return (f"run ended at step {failure.step} (t = {failure.t:.9g} s), recorded to step {k_done}: {failure}")


def _run_secret(external: bool, secret_file: str | Path | None, run_id: str) -> tuple[bytes, Path | None, bool]:
    """The run secret (issue 9): ``(secret, file, whether this run wrote the file)``. Launched runs
    hand a fresh secret to their nodes in the environment. With hand-started nodes it is in a file
    (mode 0600): ``secret_file`` if it exists (made by the user), else written there (default
    ``<run id>.secret`` in the current directory) for the user to give to each node."""
    if secret_file is not None and Path(secret_file).exists():
        return I.read_secret_file(secret_file), Path(secret_file), False
    secret = I.new_secret()
    if not external and secret_file is None:
        return secret, None, False
    path = Path(secret_file) if secret_file is not None else Path(f"{run_id}.secret")
    I.write_secret_file(path, secret)
    return secret, path, True


def _forget_secret(path: Path | None, made: bool) -> None:
    """Remove the secret file this run wrote (the secret is worthless after the run)."""
    if path is not None and made:
        try:
            path.unlink()
        except FileNotFoundError:
            pass


def _log_rejections(log, hub, sched, h_ns: int, recorder: Recorder, warnings: list[str]) -> None:
    """One event per (receiver, key, reason) of dropped messages, with its count (issue 9)."""
    rows: list[dict[str, Any]] = []
    if hub is not None and hub.integrity is not None:
        rows += [dict(r, at="scheduler") for r in S.rejection_report(hub.integrity.rejected.items())]
    if sched is not None:
        rows += list(sched.node_rejections.values())
    total = 0
    for r in sorted(rows, key=lambda r: (r["at"], r["key"], r["reason"])):
        total += int(r["count"])
        log.event(max(recorder.written, 0) * h_ns, "rejected",
                  f"{r['at']} dropped {r['count']} message(s) on {r['key']}: {r['reason']}",
                  key=r["key"], sender=r.get("sender"), reason=r["reason"], count=int(r["count"]), at=r["at"])
    if log._summary is not None:
        log._summary["rejected_messages"] = str(total)
    if total:
        warnings.append(f"{total} message(s) failed the integrity check and were dropped (events 'rejected' "
                        "in the log)")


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
