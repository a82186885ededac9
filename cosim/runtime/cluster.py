"""Runs whose nodes run on a Dask cluster (``cosim run SCENARIO --cluster tcp://HOST:8786``).

The scheduler (this process) connects to a running Dask scheduler with a ``distributed.Client`` and
starts every plant and controller node as one Dask task on the worker that ``[placement]`` names
(:mod:`cosim.runtime.placement`); the task (:func:`cosim.runtime.cluster_node.run_node_task`)
launches the node as a local run does, waits for it and returns its exit status and stderr.
:class:`ClusterLauncher` offers what the run needs of :class:`~cosim.runtime.launch.Launcher`
(``spawn``, ``state``, ``exited``, ``stderr_tail``, ``wait_all``, ``shutdown``), so the execution and the
failure detector are the same: a node's end is its task's result, a worker that leaves the Dask
cluster ends its nodes (``controller 3 on worker hostB died at step k (worker hostB left the Dask
cluster)``), and a node that stops heartbeating is probed on its worker (``/proc``, through
``Client.run``).

Whatever started the Dask cluster (``dask worker`` by hand, dask-jobqueue, dask-kubernetes) does not
matter: only the scheduler's address does. The run secret travels as a task argument over the
Dask connection (encrypted when the cluster uses TLS, ``tls://`` addresses) and reaches the node
processes in their environment only.
"""

from __future__ import annotations

import re
import socket
import subprocess
import threading
import time
from pathlib import Path
from typing import Any

from cosim.errors import CosimError
from cosim.runtime import cluster_node as W
from cosim.runtime.launch import Child, cosim_command
from cosim.runtime.liveness import UNKNOWN, ProcState, exit_detail
from cosim.runtime.placement import WorkerInfo, place_nodes, workers_from_info

#: how often the worker list and the remote probes are refreshed [s]
WATCH_S = 0.25
#: how long a remote probe's answer is used before it is asked again [s]
PROBE_FRESH_S = 0.5
CONNECT_TIMEOUT_S = 30.0


class ClusterError(CosimError, RuntimeError):
    """The Dask cluster cannot be reached or cannot run the nodes; names the address."""


def local_address_towards(address: str) -> str:
    """This host's IP address on the route to ``address`` (``tcp://HOST:PORT``): the address nodes on
    the Dask workers can reach the scheduler at (a UDP ``connect`` sends nothing)."""
    m = re.match(r"^(?:[a-z]+://)?(\[[^\]]+\]|[^:/]+)(?::(\d+))?", address)
    if not m:
        raise ClusterError(f"--cluster {address!r}: not an address like tcp://HOST:8786")
    host = m.group(1).strip("[]")
    try:
        ip = str(socket.getaddrinfo(host, None, type=socket.SOCK_DGRAM)[0][4][0])
        fam = socket.AF_INET6 if ":" in ip else socket.AF_INET
        with socket.socket(fam, socket.SOCK_DGRAM) as s:
            s.connect((ip, int(m.group(2) or 8786)))
            return s.getsockname()[0]
    except OSError as exc:
        raise ClusterError(f"--cluster {address}: no route to {host}: {exc}") from None


DEFAULT_LISTEN = ["tcp/127.0.0.1:0"]  # the scenario's default [network] listen


def hub_endpoints_for(address: str, listen: list[str] | None) -> list[str]:
    """The hub's listen endpoints of a cluster run: ``listen`` if given (other than the loopback default),
    else a free port on the address of this host that faces the Dask scheduler (loopback for a cluster on
    127.0.0.1)."""
    if listen and list(listen) != DEFAULT_LISTEN:
        return list(listen)
    return [f"tcp/{local_address_towards(address)}:0"]


def reachable(listen: list[str], address: str) -> list[str]:
    """Connect endpoints for nodes on other hosts, from the hub's listen endpoints (free ports chosen): a
    wildcard host (0.0.0.0, [::]) becomes this host's address facing the Dask scheduler."""
    out = []
    for ep in listen:
        m = re.match(r"^(tcp|tls|quic|udp)/(0\.0\.0\.0|\[::\])(:\d+)", ep)
        out.append(f"{m.group(1)}/{local_address_towards(address)}{m.group(3)}" if m else ep.split("#")[0])
    return out


#: how long one request to the Dask scheduler may take before the run says so [s]
CALL_TIMEOUT_S = 60.0


def bounded(what: str, timeout_s: float, fn, *args: Any, **kwargs: Any) -> Any:
    """``fn(*args, **kwargs)`` (a blocking Dask call), or :class:`ClusterError` naming ``what`` after
    ``timeout_s``: a Dask client waits for an unreachable scheduler without bound."""
    box: dict[str, Any] = {}

    def call() -> None:
        try:
            box["value"] = fn(*args, **kwargs)
        except BaseException as exc:  # noqa: BLE001 - re-raised in the caller's thread below
            box["error"] = exc

    t = threading.Thread(target=call, name="cosim-dask-call", daemon=True)
    t.start()
    t.join(timeout_s)
    if t.is_alive():
        raise ClusterError(f"the Dask cluster did not answer {what} within {timeout_s:g} s")
    if "error" in box:
        raise box["error"]
    return box.get("value")


class RemoteProc:
    """A node process on a worker, with the part of ``subprocess.Popen`` the run uses (``pid``,
    ``returncode``, ``poll``, ``wait``); ``detail`` says how it ended when no exit status is known."""

    stdin = None

    def __init__(self, worker: WorkerInfo) -> None:
        self.worker = worker
        self.pid: int | None = None
        self.returncode: int | None = None
        self.detail: str | None = None
        self.stderr = ""
        self._done = threading.Event()

    def finish(self, code: int, stderr: str = "", detail: str | None = None) -> bool:
        if self._done.is_set():
            return False
        self.stderr, self.detail, self.returncode = stderr, detail, code
        self._done.set()
        return True

    def poll(self) -> int | None:
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        if not self._done.wait(timeout):
            raise subprocess.TimeoutExpired(f"node on {self.worker.label}", timeout or 0.0)
        return self.returncode  # type: ignore[return-value]


class ClusterLauncher:
    """Starts a run's nodes on the workers of the Dask scheduler at ``address`` and guarantees their end."""

    def __init__(self, address: str, log_dir: Path | None, env: dict[str, str], label: str,
                 agents: list[str], placement: Any = None) -> None:
        try:
            from distributed import Client
        except ImportError as exc:  # pragma: no cover - a dependency of cosim
            raise ClusterError(f"--cluster needs dask.distributed: {exc}") from None
        self.address, self.run_id, self.log_dir = address, label, log_dir
        self.env = dict(env)  # only what the nodes need from this run (the secret): the worker has its own env
        try:
            self.client = Client(address, timeout=CONNECT_TIMEOUT_S, set_as_default=False)
        except (OSError, TimeoutError) as exc:
            raise ClusterError(f"cannot reach the Dask scheduler at {address}: {exc}") from None
        self.children: list[Child] = []
        self._futures: dict[str, Any] = {}
        self._lock = threading.Lock()
        self._probes: dict[str, tuple[float, ProcState]] = {}
        self._asked: set[str] = set()
        self._closed = threading.Event()
        self._closing = threading.Event()  # shutdown() began: a cancelled task is this run's doing
        try:
            self.workers = workers_from_info(bounded("the list of its workers", CALL_TIMEOUT_S,
                                                     self.client.scheduler_info, n_workers=-1))
            tables = placement.model_dump() if placement is not None else {}
            self.where = place_nodes(agents, self.workers, tables.get("controllers"), tables.get("plants"))
        except BaseException:
            self.client.close()
            raise
        self._watcher = threading.Thread(target=self._watch, name="cosim-cluster-watch", daemon=True)
        self._watcher.start()

    # ---- placement and endpoints

    def worker_of(self, name: str, plants: list[str], controllers: list[str]) -> WorkerInfo:
        """The worker of process ``name`` (a grouped worker process goes with its first controller)."""
        if name in self.where:
            return self.where[name]
        first = (controllers or plants)[0]
        return self.where[f"controller {first}" if controllers else f"plant {first}"]

    def mesh_endpoints(self, procs: list[tuple[str, list[str], list[str]]]) -> dict[str, str]:
        """A free TCP endpoint on its worker's address for every process (mesh links)."""
        by_worker: dict[str, list[str]] = {}
        for name, plants, ctrls in procs:
            w = self.worker_of(name, plants, ctrls)
            self.where[name] = w
            by_worker.setdefault(w.address, []).append(name)
        out: dict[str, str] = {}
        for addr, names in by_worker.items():
            eps = bounded(f"a request for free ports on {self.where[names[0]].label}", CALL_TIMEOUT_S,
                          self.client.run, W.free_endpoints, len(names), workers=[addr])[addr]
            out.update(zip(names, eps, strict=True))  # one endpoint per node asked for
        return out

    def start(self) -> None:
        """Nothing to start here (each worker starts its fork server with the run's first node)."""

    # ---- nodes

    def spawn(self, name: str, args: list[str]) -> Child:
        """Start node ``name`` (``cosim node ARGS``) as a Dask task on its worker."""
        if name not in self.where:  # a grouped worker process: where its agents' nodes go
            agents = {flag: args[args.index(flag) + 1].split(",") if flag in args else []
                      for flag in ("--plants", "--controllers")}
            self.where[name] = self.worker_of(name, [a for a in agents["--plants"] if a],
                                              [a for a in agents["--controllers"] if a])
        w = self.where[name]
        proc = RemoteProc(w)
        key = f"cosim-node-{self.run_id}-{name.replace(' ', '-')}"
        fut = self.client.submit(W.run_node_task, self.run_id, name, args, self.env, key=key, workers=[w.address],
                                 allow_other_workers=False, pure=False, retries=0)
        child = Child(name, proc, cosim_command() + ["node"] + args)  # the worker adds --parent-pid
        with self._lock:
            self._futures[name] = fut
            self.children.append(child)
        fut.add_done_callback(lambda f, c=child: self._done(c, f))
        return child

    def _done(self, child: Child, fut: Any) -> None:
        proc: RemoteProc = child.proc
        w = proc.worker.label
        if fut.status == "finished":
            r = fut.result()
            proc.pid = r.get("pid")
            ended = proc.finish(int(r["code"]), r.get("stderr", ""))
        elif fut.status == "cancelled":
            if not self._closing.is_set():
                # not by this run: the client lost the Dask scheduler (the node itself may well be running);
                # the detector goes on with tokens and heartbeats, as for nodes started by hand
                return
            ended = proc.finish(-15, "", f"its Dask task on worker {w} was cancelled")
        else:
            exc = fut.exception()
            ended = proc.finish(1, "", f"its Dask task failed on worker {w}: {type(exc).__name__}: {exc}")
        if ended:
            self._keep_stderr(child)

    def _keep_stderr(self, child: Child) -> None:
        """The node's stderr into this run's node log folder (``node_log_dir``), as a local node's is."""
        if self.log_dir is None:
            return
        self.log_dir.mkdir(parents=True, exist_ok=True)
        text = child.proc.stderr + (f"{child.proc.detail}\n" if child.proc.detail else "")
        (self.log_dir / f"{child.name.replace(' ', '-')}.log").write_text(text)

    def _watch(self) -> None:
        """Every WATCH_S: workers that left end their nodes; asked-for remote probes are refreshed."""
        while not self._closed.wait(WATCH_S):
            try:
                present = set(self.client.scheduler_info(n_workers=-1).get("workers", {}))
            except Exception:  # noqa: BLE001, S112 - the Dask scheduler unreachable: asked again next round
                continue
            for c in list(self.children):
                p: RemoteProc = c.proc
                if (p.returncode is None and p.worker.address not in present
                        and p.finish(-9, "", f"worker {p.worker.label} left the Dask cluster")):
                    self._keep_stderr(c)
            with self._lock:
                asked, self._asked = self._asked, set()
            for name in asked:
                self._probe(name)

    def _probe(self, name: str) -> None:
        c = self.child(name)
        if c is None or c.proc.returncode is not None:
            return
        addr = c.proc.worker.address
        try:
            kind, detail = self.client.run(W.probe, self.run_id, name, workers=[addr])[addr]
        except Exception:  # noqa: BLE001 - the worker does not answer: nothing known
            kind, detail = "unknown", ""
        with self._lock:
            self._probes[name] = (time.monotonic(), ProcState(kind, detail))

    def pids(self) -> list[int]:
        return [c.proc.pid for c in self.children if c.proc.pid is not None]

    def child(self, name: str) -> Child | None:
        for c in self.children:
            if c.name == name:
                return c
        return None

    def server_failure(self) -> str | None:
        """None: each worker's fork server is watched by its own node tasks, whose ends name the worker."""
        return None

    def state(self, name: str) -> ProcState:
        """What is known about node ``name`` without waiting: its task's end, its worker leaving, else the
        last answer of its worker's ``/proc`` (asked again in the background when older than PROBE_FRESH_S)."""
        c = self.child(name)
        if c is None:
            return UNKNOWN
        p: RemoteProc = c.proc
        if p.returncode is not None:
            return ProcState("exited", p.detail or exit_detail(p.returncode))
        with self._lock:
            t, st = self._probes.get(name, (0.0, UNKNOWN))
            if time.monotonic() - t > PROBE_FRESH_S:
                self._asked.add(name)
        return st

    def exited(self) -> list[Child]:
        return [c for c in self.children if c.proc.poll() is not None]

    def stderr_tail(self, name: str, n: int = 2000) -> str:
        c = self.child(name)
        if c is None:
            return ""
        return c.proc.stderr[-n:]  # (how it ended, when no status is known, is its ``detail``)

    def stderr_texts(self, n: int = 8000) -> list[tuple[str, str, str]]:
        """``(node, "on worker W", the end of its stderr)`` of every node that wrote to stderr."""
        return [(c.name, f"on worker {c.proc.worker.label}", c.proc.stderr[-n:]) for c in self.children
                if c.proc.stderr.strip()]

    def placed(self, node: str | None) -> str | None:
        """``"on worker hostB"`` for a node of the run (None for another name)."""
        w = self.where.get(node or "")
        return None if w is None else f"on worker {w.label}"

    def wait_all(self, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        for c in self.children:
            try:
                c.proc.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                return False
        return True

    def shutdown(self, grace_s: float = 1.0) -> None:
        """End every node on every worker (``stop_run``: SIGCONT, SIGTERM, SIGKILL after ``grace_s``), wait
        (bounded) for their tasks, cancel what is left, close the Dask connection."""
        self._closing.set()
        try:
            if any(c.proc.poll() is None for c in self.children):
                bounded("the request to stop the run's nodes", CALL_TIMEOUT_S / 4, self.client.run, W.stop_run,
                        self.run_id, grace_s, on_error="ignore")
            self.wait_all(grace_s + 10.0)
            with self._lock:
                left = [f for name, f in self._futures.items() if not f.done()]
            if left:
                bounded("the cancellation of the node tasks", CALL_TIMEOUT_S / 4, self.client.cancel, left,
                        force=True)
        except ClusterError:  # teardown: Dask unreachable; the nodes leave once the scheduler's session is gone
            pass
        finally:
            for c in self.children:  # what never reported its end is called so (the run's detector is done)
                if c.proc.poll() is None:
                    c.proc.finish(-9, "", f"its Dask task on worker {c.proc.worker.label} did not end")
            self._closed.set()
            self._watcher.join(5.0)
            try:
                bounded("closing the connection", 15.0, self.client.close, timeout=10)
            except ClusterError:  # teardown: the connection's threads are daemons
                pass


__all__ = ["ClusterError", "ClusterLauncher", "RemoteProc", "hub_endpoints_for", "local_address_towards",
           "reachable"]
