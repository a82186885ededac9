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
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from cosim import runstop
from cosim.errors import OptionsError
from cosim.lockstep.participants import DivergenceError
from cosim.lockstep.rules import HEARTBEAT_S
from cosim.runtime import integrity as I
from cosim.runtime import liveness as L
from cosim.runtime import protocol as P
from cosim.runtime import senders as S
from cosim.runtime.launch import Launcher, process_age_s
from cosim.runtime.node_main import AUTH_DICTIONARY_ENV
from cosim.runtime.nodeconfig import node_section
from cosim.runtime.nodes import RunConfig
from cosim.runtime.recorder import Recorder
from cosim.runtime.rundir import make_run_dir
from cosim.runtime.scheduler import RunFailure, RunTerminated, Scheduler, make_pacing
from cosim.runtime.transport import (
    NetworkOptions,
    Transport,
    free_tcp_port,
    free_tcp_ports,
    wait_accepting,
    write_auth_dictionary,
)

if TYPE_CHECKING:
    from cosim.result import RunResult

DEFAULT_WINDOW = 128
DEFAULT_ACK_EVERY = 32
STOP_GRACE_S = 2.0  # how long the hub of a run with hand-started nodes waits for them to leave after STOP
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
    # from the start of this process (e.g. `cosim run`, interpreter included) to the first GRANT; nan if unknown
    first_step_since_process_start_s: float = float("nan")


class NodeDivergence(RunFailure, DivergenceError):
    """A node's signal became non-finite: a :class:`RunFailure` naming the node and the step, and the
    :class:`~cosim.lockstep.DivergenceError` every runner raises for a diverging loop."""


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


@dataclass
class DistributedOptions:
    """How a distributed run is carried out: everything :func:`run_distributed` takes besides the scenario.

    ``None`` means the scenario's value (``[network]``, ``[run]``), else the default of this module or of
    :mod:`cosim.runtime.liveness`.

    * ``out``: the MCAP log (``None``: no log); ``progress``: the progress display (``None``: on a terminal).
    * ``connect``, ``listen``: Zenoh endpoints of the hub; ``group_size``: nodes per worker process (1: a
      process each); ``topology``: ``"mesh"`` (default for launched runs without authentication or TLS:
      every node process is a Zenoh peer linked directly to the processes it exchanges data with;
      ``mesh_link="unixsock"`` uses Unix-socket links instead of loopback TCP) or ``"hub"`` (nodes are
      clients of the scheduler's session, which routes everything: always for external nodes, auth and TLS).
    * ``external=True`` launches nothing: the scheduler waits (``startup_timeout``, default 600 s) for nodes
      started by hand (``cosim node plant|controller --run-id ID --connect ...``); ``run_id`` names the run;
      ``secret_file`` holds the run secret for them (issue 9).
    * ``pacing`` (``asap`` | ``realtime``), ``rt_factor``; ``window``, ``ack_every`` (flow control),
      ``early_exchange`` (default: the observer laws), ``publish_state`` (plants publish ``analysis/i/x``).
    * ``user``, ``password``: Zenoh user/password authentication. ``zenoh_auth``: ``"secret"`` (Zenoh
      user/password derived from the run secret: a process without it cannot open a session to the hub or
      any node; the default of launched runs), ``"password"`` (``user``/``password``; the default when
      they are given) or ``"none"`` (the default with ``external``; tags still guard every message).
    * Failure-detector knobs [s] (``docs/PROTOCOL.md``): ``heartbeat_timeout``, ``lease`` (Zenoh link lease),
      ``step_timeout``, ``stall_timeout``, ``startup_timeout``.
    * Callbacks: ``on_listening(endpoints)`` once the hub accepts connections, ``on_started(info)`` once every
      node is ready (run id, pids, endpoints, keys, processes, READY messages), ``on_tick(step)`` while
      stepping; ``live`` (a :class:`~cosim.log.writer.LogTap`, the live view) and ``log_finish`` (callbacks
      run as the log is finished) go to the log writer; ``node_log_dir`` keeps the nodes' stderr files.
    """

    out: str | Path | None = None
    progress: bool | None = None
    connect: list[str] | None = None
    listen: list[str] | None = None
    group_size: int | None = None
    pacing: str | None = None
    rt_factor: float | None = None
    run_id: str | None = None
    external: bool = False
    window: int | None = None
    ack_every: int | None = None
    early_exchange: bool | None = None
    user: str | None = None
    password: str | None = None
    step_timeout: float | None = None
    heartbeat_timeout: float | None = None
    startup_timeout: float | None = None
    lease: float | None = None
    stall_timeout: float | None = None
    on_listening: Callable[[list[str]], None] | None = None
    mesh_link: str = "tcp"
    node_log_dir: str | Path | None = None
    publish_state: bool = False
    topology: str | None = None
    on_started: Callable[[dict[str, Any]], None] | None = None
    on_tick: Callable[[int], None] | None = None
    secret_file: str | Path | None = None
    zenoh_auth: str | None = None
    live: Any = None
    cluster: str | None = None  # a Dask scheduler's address: the nodes run on its workers (cosim.runtime.cluster)
    log_finish: Any = ()


def run_distributed(scenario, options: DistributedOptions | None = None, /, **overrides: Any) -> RunResult:
    """Run ``scenario`` with every plant and controller in its own process (or ``group_size`` nodes
    per worker process) over Zenoh; write the MCAP log to ``options.out``. Returns a
    :class:`~cosim.result.RunResult` (with ``.stats``: :class:`DistributedStats`).

    ``options`` (:class:`DistributedOptions`) says how; keyword ``overrides`` replace single fields
    (``run_distributed(s, out=path, progress=False)``). Raises
    :class:`~cosim.runtime.scheduler.RunFailure` when a node dies, hangs or fails (:class:`NodeDivergence`,
    also a :class:`~cosim.lockstep.DivergenceError`, when its loop diverged), and
    :class:`~cosim.errors.OptionsError` for options that do not fit together.
    """
    opts = replace(options or DistributedOptions(), **overrides)
    return _DistributedRun(scenario, opts).run()


class _DistributedRun:
    """One distributed run, in the order it happens: resolve the options, set up the network, write the
    CONFIG, open the log, launch, step, finish the log. Each method is one of those steps."""

    def __init__(self, s, opts: DistributedOptions) -> None:
        from cosim.build import build_design, build_graph, check_macro_step

        self.t_call = time.perf_counter()
        self.s, self.opts = s, opts
        self.run_id = opts.run_id or _run_id(s.name)
        self.keys = P.Keys(self.run_id)
        self.graph = build_graph(s)
        self.design = build_design(s, self.graph)
        level, advice = check_macro_step(s, self.design, self.graph)
        self.warnings = [advice] if level != "ok" else []
        self.steps, self.h_ns, self.every = s.steps, s.h_ns, s.log_every()
        self._flow_control()
        self.procs = plan_processes(s.agent_names, self.group_size)
        self.tmo = self._timeouts()
        self.lease_ms = max(1, int(round(self.tmo.lease * 1000)))
        net = s.spec.network
        self.user = opts.user if opts.user is not None else net.username
        self.cluster = opts.cluster or net.cluster
        if self.cluster and opts.external:
            raise OptionsError("--cluster starts the nodes on the Dask workers; --external waits for nodes started "
                               "by hand: use one of them")
        self.password = opts.password if opts.password is not None else net.password
        self.log = self.hub = self.sched = None
        self._local: dict[str, int] = {}  # hand-started processes on this host: name -> pid
        self.stats = DistributedStats(processes=0 if opts.external else len(self.procs))
        self.status = "failed"
        self.failure: BaseException | None = None

    def _flow_control(self) -> None:
        from cosim.scenario import OBSERVER_LAWS

        s, o = self.s, self.opts
        self.group_size = int(o.group_size or s.spec.network.group_size or 1)
        # grouped workers host many nodes: acknowledge less often (one ACK per node per ack_every steps)
        self.window = int(o.window or (DEFAULT_WINDOW if self.group_size <= 1 else 2 * DEFAULT_WINDOW))
        self.ack_every = int(o.ack_every or min(DEFAULT_ACK_EVERY if self.group_size <= 1 else 2 * DEFAULT_ACK_EVERY,
                                                max(1, self.window // 4)))
        if self.ack_every > self.window:
            raise OptionsError(f"ack_every {self.ack_every} must not exceed the window {self.window}")
        self.early = bool(s.spec.law.kind in OBSERVER_LAWS if o.early_exchange is None else o.early_exchange)
        self.pacing_kind = o.pacing or s.spec.run.pacing
        self.pace = make_pacing(self.pacing_kind, self.h_ns * 1e-9, float(o.rt_factor or s.spec.run.realtime_factor))

    def _timeouts(self) -> L.Timeouts:
        # the detector needs no short time-out to be quick: death is the OS's word (waitpid), a stopped
        # process is /proc's; the heartbeat time-out is relative to the other processes and the lease
        # only guards links to other hosts. So the defaults are long and hold on a busy machine.
        o, net, n = self.opts, self.s.spec.network, len(self.procs)
        default_startup = L.STARTUP_EXTERNAL_S if o.external else L.STARTUP_BASE_S + L.STARTUP_PER_PROCESS_S * n
        return L.Timeouts(
            heartbeat=float(o.heartbeat_timeout or net.heartbeat_timeout or L.DEFAULT_HEARTBEAT_TIMEOUT_S),
            lease=float(o.lease or net.lease or L.DEFAULT_LEASE_S),
            step=float(o.step_timeout or net.step_timeout or L.DEFAULT_STEP_TIMEOUT_S),
            stall=float(o.stall_timeout or net.stall_timeout or L.DEFAULT_STALL_TIMEOUT_S),
            startup=float(o.startup_timeout or net.startup_timeout or default_startup))

    # ---- set-up (before anything is started; every failure here cleans up what it made)

    def _network(self) -> None:
        """Hub and node Zenoh options, the topology, the authentication dictionary (in ``self.tmpdir``)."""
        o, net = self.opts, self.s.spec.network
        listen = list(o.listen or net.listen)
        if self.cluster:  # nodes on other hosts: listen where the workers reach this host (cosim.runtime.cluster)
            from cosim.runtime.cluster import hub_endpoints_for, reachable

            listen = hub_endpoints_for(self.cluster, listen)
        self.listen_eps, self.connect_eps = _hub_endpoints(listen)
        if self.cluster:
            self.connect_eps = reachable(self.listen_eps, self.cluster)
        auth_dict = None
        user, password = self.user, self.password
        self.zenoh_auth = _zenoh_auth(o, user, password)
        if self.zenoh_auth == "secret":  # issue 21: no session without the run secret
            user, password = I.zenoh_credentials(self.secret)
        if user is not None or password is not None:
            if not (user and password):
                raise OptionsError("Zenoh user/password authentication needs both a user name and a password")
            auth_dict = write_auth_dictionary(os.path.join(self.tmpdir.name, "users.txt"), user, password)
        derived = self.zenoh_auth == "secret"
        tls = dict(tls_root_ca=net.tls_root_ca, tls_certificate=net.tls_cert, tls_private_key=net.tls_key)
        self.hub_opts = NetworkOptions(mode="peer", listen=tuple(self.listen_eps), connect=tuple(o.connect or net.connect),
                                       user=user, password=password, auth_dictionary=auth_dict, lease_ms=self.lease_ms,
                                       **tls)
        self.node_opts = NetworkOptions(mode="client", connect=tuple(self.connect_eps), user=user, password=password,
                                        tls_root_ca=net.tls_root_ca, lease_ms=self.lease_ms, auth_from_secret=derived)
        self.auth_dict = auth_dict
        self.tls_on = any(e.startswith("tls/") for e in self.listen_eps)
        # derived credentials reach every node process (it has the secret): the mesh works with them
        secured = bool((user or password) and not derived or net.tls_root_ca or net.tls_cert or self.tls_on)
        topology = o.topology or ("hub" if (o.external or secured) else "mesh")
        if topology not in ("hub", "mesh"):
            raise OptionsError(f"topology {topology!r}: use 'hub' or 'mesh'")
        if topology == "mesh" and (o.external or secured):
            raise OptionsError("the mesh topology is for launched runs without authentication or TLS; use 'hub'")
        if o.mesh_link not in ("tcp", "unixsock"):
            raise OptionsError(f"mesh_link {o.mesh_link!r}: use 'tcp' or 'unixsock'")
        self.topology = topology

    def _config_payload(self) -> bytes:
        """The CONFIG reply (docs/PROTOCOL.md): the scenario, the design and the node section."""
        from cosim.runinfo import redacted_source

        s = self.s
        spec = s.spec.model_dump(mode="json")
        if spec["network"].get("password") is not None:
            spec["network"]["password"] = I.REDACTED
        flow = dict(steps=self.steps, h_ns=self.h_ns, every=self.every, window=self.window,
                    ack_every=self.ack_every, early_exchange=self.early)
        tmo = self.tmo
        cfg = RunConfig(run_id=self.run_id, spec=spec, source_text=redacted_source(s),
                        path=str(s.path.resolve()) if s.path is not None else None, design=self.design.to_dict(),
                        publish_state=self.opts.publish_state,
                        node=node_section(s, self.graph, design=self.design, **flow),
                        liveness={"heartbeat_period_s": HEARTBEAT_S, "heartbeat_timeout_s": tmo.heartbeat,
                                  "lease_ms": self.lease_ms, "step_timeout_s": tmo.step,
                                  "stall_timeout_s": tmo.stall, "startup_timeout_s": tmo.startup},
                        session=self.session.hex(), **flow)
        return P.encode_control(P.Kind.CONFIG, 0, cfg.to_json())

    def _open_log(self):
        from cosim.log.writer import RunLogWriter
        from cosim.runinfo import redacted_source, run_meta

        o, s = self.opts, self.s
        if o.out is None:
            return None
        meta = run_meta(s, "distributed", self.run_id, self.every)
        meta.update({"window": str(self.window), "ack_every": str(self.ack_every), "group_size": str(self.group_size),
                     "pacing": self.pacing_kind, "processes": str(0 if o.external else len(self.procs)),
                     "topology": self.topology,
                     # issue 9: what protected the run (never the secrets themselves)
                     "integrity": "blake2b-mac16 per-sender keys" if I.enabled() else "off",
                     "zenoh_auth": _AUTH_META.get(self.zenoh_auth, "none"), "tls": "on" if self.tls_on else "off"})
        if self.cluster:
            meta["cluster"] = self.cluster
        try:
            return RunLogWriter(o.out, run_meta=meta, scenario_text=redacted_source(s), design=self.design.to_dict(),
                                flush_every_s=1.0, tap=o.live, on_finish=o.log_finish)
        except BaseException as exc:
            raise runstop.as_write_error(exc, o.out) from None

    def _set_up(self) -> None:
        """Everything before the hub opens; on failure the temporary folder and the secret file go."""
        o = self.opts
        _prebuild_fmus(self.s)
        self.tmpdir = make_run_dir()  # issue 21: and the folders of killed runs go
        self.secret_path, self.made_secret = None, False
        try:
            # issue 9: the run secret (fresh per run; a file for hand-started nodes) and no password in CONFIG
            self.secret, self.secret_path, self.made_secret = _run_secret(o.external, o.secret_file, self.run_id)
            # protocol 2: a fresh nonce at every start, bound into every tag (a reused id and secret
            # do not let a previous run's messages in)
            self.session = I.new_session()
            self._network()  # after the secret: Zenoh's user/password may be derived from it
            self.config_payload = self._config_payload()
            self.launcher = self._cluster_launcher() if self.cluster else None  # before the log: reach Dask first
            self.log = self._open_log()
        except BaseException:
            self.tmpdir.cleanup()  # issue 9: temporary folders go on every exit path
            _forget_secret(self.secret_path, self.made_secret)
            if getattr(self, "launcher", None) is not None:
                self.launcher.shutdown()
            raise
        self.recorder = Recorder(self.log, self.s.agent_names, self.steps, self.h_ns, self.every)
        # node stderr goes to files (in the run's temporary directory unless node_log_dir is given), so
        # that a node that fails at start-up is reported with its own last words
        env = {I.SECRET_ENV: I.encode_secret(self.secret)}
        if self.password and self.zenoh_auth != "secret":
            env[PASSWORD_ENV] = self.password
        if self.zenoh_auth == "secret" and self.auth_dict:
            env[AUTH_DICTIONARY_ENV] = self.auth_dict  # mesh peers accept only the run's credentials
        if self.launcher is None:
            self.launcher = Launcher(self._node_log_dir(), env=env, label=self.run_id)
        if not o.external:
            self.launcher.start()  # the fork server imports the node code while the hub opens

    def _node_log_dir(self) -> Path:
        return Path(self.opts.node_log_dir) if self.opts.node_log_dir else Path(self.tmpdir.name) / "nodes"

    def _cluster_launcher(self):
        """The nodes run on the workers of a Dask cluster (cosim.runtime.cluster); their stderr comes back to
        the node log folder; the secret (and password) go in each node task's arguments."""
        from cosim.runtime.cluster import ClusterLauncher

        env = {I.SECRET_ENV: I.encode_secret(self.secret)}
        if self.password:
            env[PASSWORD_ENV] = self.password
        return ClusterLauncher(self.cluster, self._node_log_dir(), env, self.run_id, self.s.agent_names,
                               self.s.spec.placement)

    # ---- the run

    def run(self):
        from cosim.result import RunResult

        self._set_up()
        self.wall0 = time.perf_counter()
        try:
            self._step()
        except KeyboardInterrupt as exc:  # Ctrl-C and SIGTERM (cosim.runstop)
            self.failure = exc
            if self.sched is not None:
                self.sched.stop("interrupted")
        except RunTerminated as exc:  # a plant's model ended the simulation: a clean end at that step
            self.failure = exc
            if self.sched is not None:
                self.sched.stop("terminated")
        except BaseException as exc:  # noqa: BLE001 - always shut down and finish the log
            self.failure = runstop.as_write_error(exc, self.opts.out)
            if self.cluster and isinstance(self.failure, RunFailure) and self.failure.node:  # "... on worker hostB"
                where = self.launcher.placed(self.failure.node)
                msg = str(self.failure)
                if where and msg.startswith(self.failure.node + " "):
                    self.failure.args = (f"{self.failure.node} {where}{msg[len(self.failure.node):]}",)
            if self.sched is not None:
                self.sched.stop(f"failed: {self.failure}")
        finally:
            self._shut_down()
        done, failure = self.steps, self.failure
        if isinstance(failure, RunTerminated):  # not a failure: the run ends at that step, warned
            done = max(self.recorder.written, 0)
            self.warnings.append(_terminated_message(failure, done))
        elif failure is not None:
            if type(failure) is RunFailure and ": DivergenceError: " in str(failure):
                # a node's loop diverged: the exception type of every runner (cosim.lockstep.DivergenceError)
                raise NodeDivergence(str(failure), failure.node, failure.step) from None
            raise failure
        final, distance = _final(self.recorder.last, self.s)
        o = self.opts
        result = RunResult(steps=done, wall_s=time.perf_counter() - self.wall0, final=final,
                           hull_distance_final=distance, log_path=None if o.out is None else str(o.out),
                           mode="distributed", run_id=self.run_id, warnings=self.warnings)
        result.stats = self.stats  # type: ignore[attr-defined]
        return result

    def _step(self) -> None:
        """Open the hub, launch (or wait for) the nodes, run the scheduler to the last step."""
        o, log, h_ns = self.opts, self.log, self.h_ns
        if log is not None:
            for w in self.warnings:
                log.event(0, "warning", w)
            if self.s.spec.manipulators:  # their windows (docs/MANIPULATORS.md)
                from cosim.manipulators import log_windows

                log_windows(log, self.s)
        if self.s.spec.manipulators:
            from cosim.manipulators import assumption1_warnings, horizon_warnings

            self.warnings += assumption1_warnings(self.s) + horizon_warnings(self.s)
        self.hub = Transport("scheduler", self.hub_opts,
                             integrity=I.Integrity(self.secret, self.keys.root, self.session) if I.enabled() else None)
        self.hub.token(self.keys.alive("scheduler", "0"))
        # say "listening" only once a connection is accepted (zenoh may bind after open() returns)
        wait_accepting(self.listen_eps, timeout_s=min(30.0, self.tmo.startup))
        if o.on_listening is not None:
            o.on_listening(list(self.listen_eps))

        def on_event(kind: str, message: str, node: str | None) -> None:
            if log is not None:
                log.event(max(self.recorder.written, 0) * h_ns, kind, message, node=node)

        nodes = [(role, a) for a in self.s.agent_names for role in ("plant", "controller")]
        tmo, launcher = self.tmo, self.launcher
        self.sched = sched = Scheduler(
            self.hub, self.keys, nodes, steps=self.steps, window=self.window, ack_every=self.ack_every,
            config_payload=self.config_payload, recorder=self.recorder, pacing=self.pace, step_timeout=tmo.step,
            heartbeat_timeout=tmo.heartbeat, stall_timeout=tmo.stall,
            child_check=None if o.external else self._child_check,
            probe=None if o.external else (lambda proc: launcher.state(proc.replace("-", " ", 1))), on_event=on_event,
            locate=self._locate, lease_s=tmo.lease)
        t_start = time.perf_counter()
        launcher.on_exit = sched.wake  # issue 21: a node's exit reaches the scheduler's loop at once
        if not o.external:
            self._launch()
        sched.wait_ready(tmo.startup, o.progress, waiting=o.external)
        if o.external:  # issue 21: hand-started nodes on this host are watched through /proc too
            self._local = L.local_processes(sched.ready, self.run_id)
            if self._local:
                sched.probe = self._external_state
        self.stats.startup_s = time.perf_counter() - t_start
        self.recorder.register()
        if o.on_started is not None:
            o.on_started({"run_id": self.run_id, "pids": launcher.pids(), "connect": self.connect_eps,
                          "listen": self.listen_eps, "keys": self.keys, "processes": [p[0] for p in self.procs],
                          "ready": dict(sched.ready)})
        self.stats.first_step_s = time.perf_counter() - self.t_call
        age = process_age_s()
        if age is not None:
            self.stats.first_step_since_process_start_s = age
        wall = sched.run(o.progress, o.on_tick)
        self.status = "completed"
        sched.stop("completed")
        self.stats.steps_per_s = (self.steps + 1) / max(wall, 1e-9)
        self.stats.scheduler_delay_max_s = sched.own_delay_max

    def _locate(self, proc: str) -> tuple[int, Path | None] | None:
        """(pid, stderr file) of a process this host's OS shows (launched, or hand-started here)."""
        if not self.opts.external:
            return self.launcher.locate(proc.replace("-", " ", 1))
        pid = self._local.get(proc)
        return (pid, None) if pid is not None and L.is_run_process(pid, self.run_id) else None

    def _external_state(self, proc: str) -> L.ProcState:
        """What the OS says of a hand-started process of this run on this host (it is not our child:
        gone, or its pid reused by another program, is an exit)."""
        pid = self._local.get(proc)
        if pid is None:
            return L.UNKNOWN
        if not L.is_run_process(pid, self.run_id):
            return L.ProcState("exited", "process gone")
        return L.proc_state(pid, None)

    def _child_check(self) -> tuple[str, tuple[str, str] | None] | None:
        gone = self.launcher.server_failure()  # issue 21: its nodes died with it; it, not they, is named
        if gone is not None:
            return f"{gone}: every node process it forked died with it", None
        for c in self.launcher.exited():
            tail = self.launcher.stderr_tail(c.name).strip().splitlines()
            why = f": {tail[-1]}" if tail else ""
            role, _, agent = c.name.partition(" ")
            node = (role, agent) if role in ("plant", "controller") else None
            detail = getattr(c.proc, "detail", None) or L.exit_detail(c.proc.returncode)  # a cluster node: how it ended
            return f"{c.name} died {{at}}({detail}){why}", node
        return None

    def _launch(self) -> None:
        """Start one process per entry of the process plan (mesh: each a peer linked to its partners)."""
        procs, lease_ms = self.procs, self.lease_ms
        per_proc = {name: self.node_opts for name, _, _ in procs}
        if self.topology == "mesh":
            from cosim.lockstep.participants import union_graph

            partners = mesh_partners(procs, union_graph(self.s, self.graph))  # switching graphs' edges too
            if self.cluster:  # a free port on each node's worker (cosim.runtime.cluster)
                own = self.launcher.mesh_endpoints(procs)
            elif self.opts.mesh_link == "unixsock":  # Zenoh Unix-socket links (one host): no TCP/IP stack
                own = {name: f"unixsock-stream/{self.tmpdir.name}/n{i}.sock" for i, (name, _, _) in enumerate(procs)}
            else:
                own = {name: f"tcp/127.0.0.1:{port}" for (name, _, _), port in zip(procs, free_tcp_ports(len(procs)))}
            order = {name: i for i, (name, _, _) in enumerate(procs)}
            for name, _, _ in procs:  # each pair linked once: the later process connects
                earlier = sorted((p for p in partners[name] if order[p] < order[name]), key=order.get)
                per_proc[name] = NetworkOptions(mode="peer", listen=(own[name],), lease_ms=lease_ms,
                                                connect=tuple(self.connect_eps) + tuple(own[p] for p in earlier),
                                                auth_from_secret=self.node_opts.auth_from_secret)
        # many processes per CPU: lower the nodes' priority a little so that the scheduler (one
        # process among hundreds) still gets the CPU it needs to grant windows and record
        load = len(procs) / max(1, os.cpu_count() or 1)
        nice = ["--nice", "5"] if load > 8 else []
        for name, plants, ctrls in procs:
            self.launcher.spawn(name, node_args(name, plants, ctrls, self.run_id, per_proc[name], None,
                                                startup_timeout=self.tmo.startup) + nice)

    # ---- the end (always)

    def _shut_down(self) -> None:
        """Stop every process, finish the log (each step on its own), close the hub, remove temporaries."""
        out = self.opts.out
        exit_faults: list[str] = []
        if not self.opts.external:
            # completed: every node ends by itself at once; the bound only matters for one that does not.
            # Otherwise the run's data is final and the nodes are ended now (issue 21: the command's exit
            # waits for this)
            if self.status == "completed":
                self.launcher.wait_all(10.0)
                exit_faults = self._exit_faults()
            self.launcher.shutdown(grace_s=0.5)
        try:
            for msg in exit_faults:  # the run's data is complete; a crash on the way out is still shown
                self.warnings.append(msg)
                if self.log is not None:
                    self.log.event(self.steps * self.h_ns, "warning", msg)
            if self.cluster and self.log is not None:  # nodes on other hosts: their stderr into the run's log
                for node, where, text in self.launcher.stderr_texts():
                    self.log.event(max(self.recorder.written, 0) * self.h_ns, "info", f"stderr of {node} {where}:\n"
                                   f"{text}", node=node)
            if self.sched is not None:
                try:
                    self.recorder.drain(self.sched.min_acked)
                except Exception as exc:  # noqa: BLE001
                    if self.failure is None:
                        self.failure = runstop.as_write_error(exc, out)
            if self.log is not None and not runstop.is_write_error(self.failure):
                self._finish_log()
                _log_rejections(self.log, self.hub, self.sched, self.h_ns, self.recorder, self.warnings)  # issue 9
        except OSError as exc:  # issue 9: a full disk while finishing the log
            if not runstop.is_write_error(exc):
                raise
            self.failure = runstop.as_write_error(exc, out)
        finally:
            # issue 9: each step on its own, so a failing one (a full disk) skips none of the others
            write_error = runstop.close_log(self.log)
            if write_error is not None and not runstop.is_write_error(self.failure):
                self.failure = write_error
            if self.hub is not None:
                if self.sched is not None and self.opts.external:
                    # hand-started nodes: the hub stays until they have seen STOP (launched ones have exited)
                    self.sched.wait_gone(STOP_GRACE_S)
                self.hub.close()
            self.tmpdir.cleanup()
            _forget_secret(self.secret_path, self.made_secret)

    def _exit_faults(self) -> list[str]:
        """Node processes that ended on their own with a failure status after the last step: every value
        is in the log already, but a process that crashes at exit is a fault to report, not to hide."""
        faults = []
        for c in self.launcher.exited():
            if c.proc.returncode != 0:
                tail = self.launcher.stderr_tail(c.name, 400).strip().splitlines()
                last = f": {tail[-1]}" if tail else ""
                faults.append(f"{c.name} ended with {L.exit_detail(c.proc.returncode)} after the run completed{last}")
        return faults

    def _finish_log(self) -> None:
        """The end of the log: summary (completed, terminated or failed) and the stop event."""
        log, rec, s, failure, stats = self.log, self.recorder, self.s, self.failure, self.stats
        k_done, h_ns = rec.written, self.h_ns
        if failure is None:
            _, distance = _final(rec.last, s)
            lat = stats.step_latency_ms = _latency(rec)
            if self.pacing_kind == "realtime":
                late = [self.pace.lateness(k, rec.wall_end[k] - rec.t0) for k in range(self.steps + 1)]
                stats.max_lateness_s = float(max(late)) if late else 0.0
                stats.overruns = int(sum(1 for x in late if x > 0))
            log.set_summary({"steps": str(self.steps), "wall_s": repr(time.perf_counter() - self.wall0),
                             "status": "completed", "hull_distance_final": repr(distance), "mode": "distributed",
                             "steps_per_s": repr(stats.steps_per_s), "step_latency_ms": lat,
                             "max_lateness_s": repr(stats.max_lateness_s), "overruns": str(stats.overruns),
                             "processes": str(stats.processes), "startup_s": repr(stats.startup_s),
                             "first_step_s": repr(stats.first_step_s),
                             "first_step_since_process_start_s": repr(stats.first_step_since_process_start_s)})
        elif isinstance(failure, RunTerminated):
            _, distance = _final(rec.last, s)
            agent = (failure.node or "").partition(" ")[2]
            log.event(max(k_done, 0) * h_ns, "terminated", _terminated_message(failure, k_done),
                      agent=agent, node=failure.node, step=failure.step, last_complete_step=k_done)
            log.set_summary({"steps": str(k_done), "wall_s": repr(time.perf_counter() - self.wall0),
                             "status": "terminated", "agent": agent, "t_terminated": repr(failure.t),
                             "hull_distance_final": repr(distance), "mode": "distributed",
                             "last_complete_step": str(k_done)})
        else:
            k_fail = getattr(failure, "step", None)
            k_fail = k_done + 1 if k_fail is None else k_fail
            stop = isinstance(failure, KeyboardInterrupt)
            msg = runstop.interrupt_reason(failure) if stop else str(failure)
            extra = {"reason": "interrupted"} if stop else {"node": getattr(failure, "node", None)}
            log.event(max(k_done, 0) * h_ns, "stop" if stop else "fault", f"run stopped at step {k_fail}: {msg}",
                      step=k_fail, last_complete_step=k_done, **extra)
            log.set_summary({"status": "interrupted" if stop else "failed", "failed_step": str(k_fail),
                             "error": msg, "last_complete_step": str(k_done)})


def _terminated_message(failure: RunTerminated, k_done: int) -> str:
    return (f"run ended at step {failure.step} (t = {failure.t:.9g} s), recorded to step {k_done}: {failure}")


#: the log's ``zenoh_auth`` metadata per access-control mode
_AUTH_META = {"secret": "usrpwd from the run secret", "password": "usrpwd"}


def _zenoh_auth(o: DistributedOptions, user: str | None, password: str | None) -> str:
    """The run's Zenoh access control (docs/DISTRIBUTED.md, Access control): ``secret``, ``password``, ``none``."""
    mode = o.zenoh_auth or ("password" if (user or password) else ("none" if o.external else "secret"))
    if mode not in ("secret", "password", "none"):
        raise OptionsError(f"zenoh_auth {mode!r}: use 'secret', 'password' or 'none'")
    if mode == "password" and not (user or password):
        raise OptionsError("zenoh_auth 'password': Zenoh user/password authentication needs both a user name and a "
                           "password (network.username, network.password)")
    if mode == "secret" and (user or password):
        raise OptionsError("zenoh_auth 'secret' derives the user and password from the run secret; give no "
                           "user name or password with it")
    return mode


def _run_secret(external: bool, secret_file: str | Path | None, run_id: str) -> tuple[bytes, Path | None, bool]:
    """The run secret (issue 9): ``(secret, file, whether this run wrote the file)``. Launched runs
    hand a fresh secret to their nodes in the environment. With hand-started nodes it is in a file
    (mode 0600): ``secret_file`` if it exists (made by the user), else written there (default
    ``<run id>.secret`` in the current directory) for the user to give to each node."""
    path = Path(secret_file) if secret_file is not None else Path(f"{run_id}.secret")
    if path.exists() and (secret_file is not None or external):
        _refuse_left_secret(path)  # issue 21: a file a killed scheduler left is not silently reused
        return I.read_secret_file(path), path, False
    secret = I.new_secret()
    if not external and secret_file is None:
        return secret, None, False
    I.write_secret_file(path, secret)
    _owner_file(path).write_text(f"{os.getpid()} {_start_ticks(os.getpid())}\n")
    return secret, path, True


def _owner_file(path: Path) -> Path:
    """``FILE.owner``: the scheduler that wrote the secret file FILE (pid and start time), removed with it."""
    return path.with_name(path.name + ".owner")


def _start_ticks(pid: int) -> str:
    """The start time of process ``pid`` (``/proc/PID/stat`` field 22; empty if unknown): a pid is reused."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[19]
    except (OSError, IndexError):
        return ""


def _refuse_left_secret(path: Path) -> None:
    """An existing secret file written by a cosim scheduler (its ``.owner`` file says which) is reused only
    while nobody wrote it for another run: one left by a scheduler that is gone (killed before it could
    remove it) or still running is refused, naming the file and the fix."""
    owner = _owner_file(path)
    try:
        pid_text, _, ticks = owner.read_text().strip().partition(" ")
        pid = int(pid_text)
    except (OSError, ValueError):
        return  # made by the user (no owner file): theirs to reuse
    alive = _start_ticks(pid) == ticks and ticks != ""
    if alive:
        raise OptionsError(f"{path}: the run secret of a running cosim scheduler (pid {pid}); give this run "
                           "another --run-id or --secret-file")
    raise OptionsError(f"{path}: a run secret left by a cosim scheduler (pid {pid}) that ended without removing "
                       f"it (killed?); it is not reused. Delete {path} and {owner} to start with a fresh secret "
                       "(or make your own file for a secret you reuse on purpose)")


def _forget_secret(path: Path | None, made: bool) -> None:
    """Remove the secret file this run wrote (the secret is worthless after the run)."""
    if path is not None and made:
        for p in (path, _owner_file(path)):
            try:
                p.unlink()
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


__all__ = ["DistributedOptions", "DistributedStats", "NodeDivergence", "OptionsError", "RunFailure", "node_args",
           "plan_processes", "run_distributed"]
