"""Starting and stopping the node processes of a run.

Each process is ``cosim node plant|controller|worker ...`` (``python -m cosim node ...``), so its
command line names its role and agent(s). How it starts (:func:`launch_method`, ``COSIM_LAUNCH``):

* ``fork`` (default on Linux): forked from the run's fork server (:mod:`cosim.runtime.forkserver`),
  which has imported the node code once; the child takes the same command line as its process title;
* ``exec``: a new interpreter per node (``subprocess.Popen``).

Either way, children cannot outlive the parent: each one

* is started in its own process group (Ctrl-C in a terminal reaches only the scheduler, which then
  stops the run cleanly),
* sets ``PR_SET_PDEATHSIG`` (SIGKILL when its parent dies: the launching process, or the fork server,
  which has it to the launching process) -- see :func:`cosim.runtime.parentwatch.die_with_parent`, called
  by ``cosim node`` when given ``--parent-pid`` (always the launching process),
* watches its stdin, a pipe from the launching process: EOF (the parent is gone) ends it.

:meth:`Launcher.shutdown` is bounded in time: SIGCONT (a stopped child cannot handle SIGTERM),
SIGTERM, and SIGKILL after a grace period, then it reaps every child and ends the fork server.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cosim.runtime.forkserver import ForkServerClient

#: the BLAS libraries' thread counts. cosim's matrices are tiny (n <= 10) and a run's processes share the CPUs;
#: idle OpenBLAS threads alone cost ~0.1 s of CPU per process at start-up. Node processes get 1 (child_env),
#: and so does the ``cosim`` command itself (cosim.cli, before numpy loads) unless the user set them.
BLAS_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def process_age_s() -> float | None:
    """Seconds since this process started (Linux ``/proc``, 10 ms resolution), else ``None``: the start-up a
    user of ``cosim run`` waits through, interpreter start included."""
    try:
        with open("/proc/self/stat") as f:
            start_ticks = int(f.read().rsplit(")", 1)[1].split()[19])
        with open("/proc/uptime") as f:
            uptime = float(f.read().split()[0])
    except (OSError, ValueError, IndexError):
        return None
    return max(0.0, uptime - start_ticks / os.sysconf("SC_CLK_TCK"))


def cosim_command() -> list[str]:
    """``[python, -m, cosim]``: the interpreter running now, the package of this checkout."""
    return [sys.executable, "-m", "cosim"]


def child_env(extra: dict[str, str] | None = None) -> dict[str, str]:
    env = dict(os.environ)
    root = str(Path(__file__).resolve().parents[2])
    pp = env.get("PYTHONPATH", "")
    if root not in pp.split(os.pathsep):
        env["PYTHONPATH"] = root + (os.pathsep + pp if pp else "")
    env.setdefault("PYTHONUNBUFFERED", "1")
    for var in BLAS_THREAD_VARS:  # one numpy thread per process: 17 processes on 2 cores
        env.setdefault(var, "1")
    if extra:
        env.update(extra)
    return env


@dataclass
class Child:
    name: str  # "plant 3", "controller 3", "worker 0"
    proc: Any  # subprocess.Popen, or a ForkedProcess (pid, returncode, poll, wait)
    argv: list[str]


LAUNCH_ENV = "COSIM_LAUNCH"  # "fork" (default on Linux): from cosim.runtime.forkserver; "exec": a new interpreter each


def launch_method() -> str:
    """How node processes start: ``fork`` from a per-run fork server (imports done once; Linux) or ``exec``."""
    method = os.environ.get(LAUNCH_ENV, "fork" if sys.platform.startswith("linux") else "exec")
    if method not in ("fork", "exec"):
        from cosim.errors import OptionsError

        raise OptionsError(f"{LAUNCH_ENV}={method!r}: use 'fork' or 'exec'")
    return method


class Launcher:
    """Spawns node processes and guarantees their end (bounded in count and time)."""

    def __init__(self, log_dir: Path | None = None, env: dict[str, str] | None = None, label: str = "") -> None:
        self.label = label  # names the fork server's process (the run id)
        self.children: list[Child] = []
        self.env = child_env(env)
        self.log_dir = log_dir
        self._lock = threading.Lock()
        self.method = launch_method()
        self._server: ForkServerClient | None = None
        self.on_exit = None  # called when a forked child (or the fork server) ends: wakes the scheduler

    def _log_path(self, name: str) -> Path | None:
        if self.log_dir is None:
            return None
        self.log_dir.mkdir(parents=True, exist_ok=True)
        return self.log_dir / f"{name.replace(' ', '-')}.log"

    def start(self) -> None:
        """Start the fork server now (its imports overlap whatever the caller does next); no-op for exec."""
        if self.method == "fork" and self._server is None:
            self._server = ForkServerClient(self.env, self._log_path("forkserver"), self.label,
                                            on_exit=lambda: self.on_exit() if self.on_exit is not None else None)

    def spawn(self, name: str, args: list[str]) -> Child:
        """Start node process ``name``: ``cosim node ARGS --parent-pid P`` (P: the process that starts it)."""
        if self.method == "fork":
            self.start()
            node_argv = ["node"] + args + ["--parent-pid", str(os.getpid())]
            assert self._server is not None  # started just above
            proc: Any = self._server.spawn(node_argv, self._log_path(name))
            argv = cosim_command() + node_argv
        else:
            argv = cosim_command() + ["node"] + args + ["--parent-pid", str(os.getpid())]
            path = self._log_path(name)
            stderr: Any = open(path, "wb") if path is not None else subprocess.DEVNULL  # noqa: SIM115
            proc = subprocess.Popen(
                argv, stdin=subprocess.PIPE, stdout=stderr, stderr=stderr, env=self.env,  # FMU prints: to stderr
                start_new_session=True, close_fds=True,
            )
            if stderr is not subprocess.DEVNULL:
                stderr.close()
        child = Child(name, proc, argv)
        with self._lock:
            self.children.append(child)
        return child

    def pids(self) -> list[int]:
        return [c.proc.pid for c in self.children]

    def child(self, name: str) -> Child | None:
        for c in self.children:
            if c.name == name:
                return c
        return None

    def state(self, name: str):
        """What the OS says about child ``name`` (``waitpid`` via ``poll``, then ``/proc/PID/stat``):
        a :class:`~cosim.runtime.liveness.ProcState`."""
        from cosim.runtime.liveness import UNKNOWN, proc_state

        c = self.child(name)
        if c is None:
            return UNKNOWN
        return proc_state(c.proc.pid, c.proc.poll())

    def locate(self, name: str) -> tuple[int, Path | None] | None:
        """``(pid, stderr file)`` of child ``name`` while it runs (for /proc and stack dumps), else ``None``."""
        c = self.child(name)
        if c is None or c.proc.poll() is not None:
            return None
        return c.proc.pid, self._log_path(name)

    def server_failure(self) -> str | None:
        """``"the fork server of this run (pid N) died {at}(killed by SIGKILL)"`` if it ended mid-run, else ``None``."""
        return self._server.failure() if self._server is not None else None

    def exited(self) -> list[Child]:
        """Children that have ended (non-blocking)."""
        return [c for c in self.children if c.proc.poll() is not None]

    def stderr_tail(self, name: str, n: int = 2000) -> str:
        if self.log_dir is None:
            return ""
        p = self.log_dir / f"{name.replace(' ', '-')}.log"
        try:
            return p.read_bytes()[-n:].decode(errors="replace")
        except OSError:
            return ""

    def wait_all(self, timeout_s: float) -> bool:
        """Wait (bounded) until every child exited by itself."""
        deadline = time.monotonic() + timeout_s
        for c in self.children:
            left = deadline - time.monotonic()
            if left <= 0:
                return False
            try:
                c.proc.wait(left)
            except subprocess.TimeoutExpired:
                return False
        return True

    def shutdown(self, grace_s: float = 1.0) -> None:
        """End every child: SIGCONT + SIGTERM to its process group, SIGKILL after ``grace_s``."""
        live = [c for c in self.children if c.proc.poll() is None]
        for c in live:
            for sig in (signal.SIGCONT, signal.SIGTERM):
                try:
                    os.killpg(c.proc.pid, sig)
                except (ProcessLookupError, PermissionError):
                    pass
        deadline = time.monotonic() + grace_s
        for c in live:
            try:
                c.proc.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass
        for c in self.children:
            if c.proc.poll() is None:
                try:
                    os.killpg(c.proc.pid, signal.SIGKILL)
                except (ProcessLookupError, PermissionError):
                    pass
        for c in self.children:
            try:
                c.proc.wait(5.0)
            except subprocess.TimeoutExpired:  # pragma: no cover - SIGKILL does not fail
                pass
            for f in (c.proc.stdin,):
                try:
                    if f is not None:
                        f.close()
                except OSError:
                    pass
        if self._server is not None:
            self._server.close()
            self._server = None


__all__ = ["BLAS_THREAD_VARS", "LAUNCH_ENV", "Child", "Launcher", "child_env", "cosim_command", "launch_method",
           "process_age_s"]
