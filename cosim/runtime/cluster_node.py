"""The worker's side of a run on a Dask cluster: the functions a Dask worker process runs.

A node is a process the worker starts and watches: :func:`run_node_task` (one Dask task per node)
launches ``cosim node plant|controller ...`` exactly as a local run does (:class:`~cosim.runtime.launch.Launcher`:
the run's fork server on this worker, its own process group, ``PR_SET_PDEATHSIG``, stdin pipe) and
waits for it; the task returns its exit status and stderr. All nodes of one run in one worker
process share a :class:`_RunHost` (one fork server per run and worker). The run secret arrives as a
task argument and goes only into the children's environment (never a file on the worker).

``PR_SET_PDEATHSIG`` fires when the parent *thread* ends, so the fork server is started from a
keeper thread that lives until the host is closed, not from a task thread. :func:`stop_run` (through
``Client.run``) ends every node of a run on this worker (SIGCONT, SIGTERM, SIGKILL after a grace
period) and the fork server; a host whose last node ended closes itself.
"""

from __future__ import annotations

import shutil
import tempfile
import threading
from pathlib import Path
from typing import Any

_HOSTS: dict[str, _RunHost] = {}
_LOCK = threading.Lock()
#: the longest stderr a task returns [bytes] (the end of it)
STDERR_MAX = 64 * 1024


class _RunHost:
    """The nodes of one run in this worker process: one launcher (one fork server) and its keeper thread."""

    def __init__(self, run_id: str, env: dict[str, str]) -> None:
        from cosim.runtime.launch import Launcher

        self.run_id = run_id
        self.dir = tempfile.mkdtemp(prefix=f"cosim-{run_id}-")  # the nodes' stderr files only
        self.launcher = Launcher(Path(self.dir), env=env, label=run_id)
        self.users = 0
        self.closed = False
        self._spawn_lock = threading.Lock()  # one request at a time to the fork server
        self._stop = threading.Event()
        started = threading.Event()
        errors: list[BaseException] = []

        def keep() -> None:  # the fork server's parent thread (PR_SET_PDEATHSIG)
            try:
                self.launcher.start()
            except BaseException as exc:  # noqa: BLE001 - re-raised in the task below
                errors.append(exc)
            started.set()
            self._stop.wait()

        self.keeper = threading.Thread(target=keep, name=f"cosim-keeper-{run_id}", daemon=True)
        self.keeper.start()
        started.wait()
        if errors:
            self.close()
            raise errors[0]

    def spawn(self, name: str, args: list[str]):
        with self._spawn_lock:
            if self.closed:
                raise RuntimeError(f"run {self.run_id} was stopped on this worker before {name} started")
            return self.launcher.spawn(name, args)

    def close(self, grace_s: float = 0.5) -> None:
        """End every node of the run here (SIGCONT, SIGTERM, SIGKILL after ``grace_s``) and the fork server."""
        with self._spawn_lock:
            if self.closed:  # stop_run and the last node's end may both get here
                return
            self.closed = True
        try:
            self.launcher.shutdown(grace_s=grace_s)
        finally:
            self._stop.set()
            self.keeper.join(5.0)
            shutil.rmtree(self.dir, ignore_errors=True)


def _acquire(run_id: str, env: dict[str, str]) -> _RunHost:
    with _LOCK:
        host = _HOSTS.get(run_id)
        if host is None or host.closed:
            host = _HOSTS[run_id] = _RunHost(run_id, env)
        host.users += 1
        return host


def _release(host: _RunHost) -> None:
    with _LOCK:
        host.users -= 1
        last = host.users <= 0
        if last and _HOSTS.get(host.run_id) is host:
            del _HOSTS[host.run_id]
    if last and not host.closed:
        host.close()


def run_node_task(run_id: str, name: str, args: list[str], env: dict[str, str]) -> dict[str, Any]:
    """A Dask task: start node ``name`` (``cosim node ARGS``) on this worker and wait until it ends.

    Returns ``{"code": exit status (negative: killed by that signal), "stderr": its end, "pid": ...}``."""
    try:
        from distributed import secede

        secede()  # a node lasts the whole run: it must not hold one of the worker's task threads
    except (ImportError, ValueError, KeyError):  # not inside a Dask worker (a direct call)
        pass
    host = _acquire(run_id, env)
    try:
        child = host.spawn(name, args)
        while True:  # bounded by the node's own life; stop_run ends it
            try:
                code = child.proc.wait(1.0)
                break
            except Exception as exc:  # subprocess.TimeoutExpired
                if type(exc).__name__ != "TimeoutExpired":
                    raise
        stderr = host.launcher.stderr_tail(name, STDERR_MAX)
        return {"code": int(code), "stderr": stderr, "pid": child.proc.pid}
    finally:
        _release(host)


def stop_run(run_id: str, grace_s: float = 0.5) -> int:
    """``Client.run`` on every worker: end the nodes of ``run_id`` here (in a thread: the worker's
    event loop is not blocked). Returns how many node processes were still running."""
    with _LOCK:
        host = _HOSTS.pop(run_id, None)
    if host is None:
        return 0
    live = sum(1 for c in host.launcher.children if c.proc.poll() is None)
    threading.Thread(target=host.close, args=(grace_s,), name=f"cosim-stop-{run_id}", daemon=True).start()
    return live


def probe(run_id: str, name: str) -> tuple[str, str]:
    """``Client.run`` on one worker: what its operating system says about node ``name`` (kind, detail)."""
    with _LOCK:
        host = _HOSTS.get(run_id)
    if host is None:
        return ("unknown", "")
    st = host.launcher.state(name)
    return (st.kind, st.detail)


def free_endpoints(n: int, dask_worker: Any = None) -> list[str]:
    """``Client.run`` on one worker: ``n`` free TCP endpoints on this worker's address (mesh links)."""
    from cosim.runtime.placement import WorkerInfo
    from cosim.runtime.transport import free_tcp_ports

    host = WorkerInfo(dask_worker.address, "").host
    return [f"tcp/{host}:{p}" for p in free_tcp_ports(n, host)]


__all__ = ["STDERR_MAX", "free_endpoints", "probe", "run_node_task", "stop_run"]
