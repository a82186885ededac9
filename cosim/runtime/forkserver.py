"""A fork server for the node processes of one launched run: the node code is imported once, not 16 times.

A node process spends ~0.4 s of CPU before it can open its Zenoh session: the interpreter, numpy,
pydantic and the scenario models, the runtime (``docs/DISTRIBUTED.md``, Start-up). Sixteen of them
on 2 cores made most of the ~4-6 s from ``cosim run`` to the first step. So the launcher starts one
server process per run (``python -m cosim.runtime.forkserver``) that imports what every node needs,
and ``fork()``s each node from it: a node then only opens its session, fetches CONFIG and builds its
plant or law (~0.05-0.1 s). It is Python's ``multiprocessing`` "forkserver" idea, with the node
processes keeping what the exec launcher gives them:

* **a command line naming the role**: the child sets its process title to the same
  ``python -m cosim node plant --agent 3 ...`` an exec'd node has (``setproctitle``), so ``ps``, the
  tests and the scheduler's messages read the same;
* **its own process group and stderr file**, stdin a pipe whose writer is the launching process (EOF:
  it is gone; :func:`cosim.runtime.launch.die_with_parent`), and ``PR_SET_PDEATHSIG`` to this server,
  which has it to the launching process;
* **its exit status**: the server reaps its children and reports each status to the launcher
  (``Popen.returncode`` conventions: negative for a signal).

The server has no thread (``fork`` copies only the calling thread) and opens no Zenoh session before it
forks; ``tests/runtime/test_forkserver.py`` checks it has one thread after its imports.

Wire protocol (JSON lines): launcher -> server ``{"argv": [...after "cosim"...], "stderr": path|null}``;
server -> launcher ``{"ready": true}`` once imported, ``{"spawned": pid}`` per request (or
``{"error": text}``), and ``{"exited": pid, "code": int}`` whenever a child ends. EOF on its stdin ends
the server (its remaining children get SIGKILL with it).
"""

from __future__ import annotations

import json
import os
import queue
import select
import signal
import subprocess
import sys
import threading
from pathlib import Path

# what every node process imports (cosim.runtime.node_main -> host, nodes, stepping, build, the laws, the
# plants); preloaded here once. fmpy too: an FMU plant needs it and it is ~0.2 s of CPU on its own.
PRELOAD = ("numpy", "zenoh", "fmpy", "cosim.runtime.node_main", "cosim.runtime.host", "cosim.runtime.nodes",
           "cosim.runtime.transport", "cosim.scenario", "cosim.build", "cosim.lockstep", "cosim.manipulators",
           "controllers.laws", "controllers.design", "cosim.plants.factory", "cosim.plants.statespace",
           "cosim.plants.measured", "cosim.plants.leader", "cosim.fmu.instance", "setproctitle")


def _report(obj: dict) -> None:
    os.write(1, (json.dumps(obj) + "\n").encode())


def _run_child(req: dict, alive_fd: int, wake_fds: tuple[int, int]) -> None:
    """In the forked child: become the node process of ``req`` and run it to its end (never returns)."""
    signal.set_wakeup_fd(-1)  # the server's SIGCHLD wake-up is not the node's
    signal.signal(signal.SIGCHLD, signal.SIG_DFL)
    for fd in wake_fds:
        os.close(fd)
    os.setsid()
    os.dup2(alive_fd, 0)  # EOF when the launching process is gone (die_with_parent's watchdog)
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 1)  # not the server's report pipe
    if req.get("stderr"):
        err = os.open(req["stderr"], os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        os.dup2(err, 2)
        os.dup2(err, 1)  # an FMU's prints (stdout) go where the node's stderr goes
        os.close(err)
    os.close(devnull)
    os.close(alive_fd)
    argv = list(req["argv"])
    import setproctitle

    setproctitle.setproctitle(" ".join([sys.executable, "-m", "cosim"] + argv))
    sys.argv = ["cosim"] + argv
    from cosim.runtime.node_main import main_launched

    status = main_launched(argv)
    if status is None:  # the launcher writes only command lines this parser reads
        sys.stderr.write(f"cosim node: error: not a launched node's command line: {argv}\n")
        status = 2
    raise SystemExit(status)  # the ordinary interpreter exit of this process: a crash there still shows


def _reap(children: set[int]) -> None:
    while children:
        try:
            pid, status = os.waitpid(-1, os.WNOHANG)
        except ChildProcessError:
            return
        if pid == 0:
            return
        children.discard(pid)
        _report({"exited": pid, "code": os.waitstatus_to_exitcode(status)})


def serve(parent_pid: int, alive_fd: int) -> int:
    """The server's loop: requests on stdin, reports on stdout, each child reported as it ends (SIGCHLD
    wakes the loop at once, so the scheduler learns of a death in milliseconds; issue 21)."""
    from cosim.runtime.launch import die_with_parent_signal

    die_with_parent_signal(parent_pid)
    import importlib

    for name in PRELOAD:
        importlib.import_module(name)
    wake_r, wake_w = os.pipe()
    os.set_blocking(wake_r, False)
    os.set_blocking(wake_w, False)
    signal.signal(signal.SIGCHLD, lambda *_: None)  # a handler, so that the wake-up fd is written
    signal.set_wakeup_fd(wake_w, warn_on_full_buffer=False)
    _report({"ready": True})
    children: set[int] = set()
    buf = b""
    while True:
        readable, _, _ = select.select([0, wake_r], [], [], 0.5)
        if wake_r in readable:
            try:
                os.read(wake_r, 4096)
            except BlockingIOError:
                pass
        _reap(children)
        if 0 not in readable:
            continue
        chunk = os.read(0, 65536)
        if not chunk:  # the launcher closed the pipe (or is gone)
            _reap(children)
            # issue 21: the end of every run waits for this exit. Everything the server says went out
            # with os.write and it holds no other resource, while the interpreter's teardown of its
            # preloaded modules (numpy, zenoh, fmpy) costs ~0.4 s of CPU (seconds on a loaded machine)
            os._exit(0)
        buf += chunk
        while b"\n" in buf:
            line, buf = buf.split(b"\n", 1)
            try:
                req = json.loads(line)
            except ValueError as exc:
                _report({"error": f"bad request: {exc}"})
                continue
            pid = os.fork()
            if pid == 0:
                _run_child(req, alive_fd, (wake_r, wake_w))
            children.add(pid)
            _report({"spawned": pid})


# ------------------------------------------------------------------------------ the launcher's end


class ForkedProcess:
    """A node forked by the server, with the part of ``subprocess.Popen`` the launcher uses: ``pid``,
    ``returncode``, ``poll()``, ``wait(timeout)`` (its status comes from the server, which reaps it)."""

    stdin = None

    def __init__(self, pid: int) -> None:
        self.pid = pid
        self.returncode: int | None = None
        self._done = threading.Event()

    def _exited(self, code: int) -> None:
        self.returncode = code
        self._done.set()

    def poll(self) -> int | None:
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        if not self._done.wait(timeout):
            raise subprocess.TimeoutExpired(f"node {self.pid}", timeout)
        return self.returncode  # type: ignore[return-value]


class ForkServerClient:
    """Starts the server (``python -m cosim.runtime.forkserver``) and forks nodes from it."""

    def __init__(self, env: dict[str, str], log_path: Path | None, label: str = "",
                 ready_timeout_s: float = 300.0, on_exit=None) -> None:
        self._alive_r, self._alive_w = os.pipe()  # the nodes' stdin; this process holds the writer
        err = open(log_path, "wb") if log_path is not None else subprocess.DEVNULL  # noqa: SIM115
        try:
            # the label (the run id) only names the server on its command line (ps, leftover checks)
            self.proc = subprocess.Popen(
                [sys.executable, "-m", "cosim.runtime.forkserver", str(os.getpid()), str(self._alive_r)]
                + ([label] if label else []),
                stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=err, env=env, start_new_session=True,
                close_fds=True, pass_fds=(self._alive_r,))
        finally:
            if err is not subprocess.DEVNULL:
                err.close()
            os.close(self._alive_r)
        self.log_path = log_path
        self.on_exit = on_exit  # called (on the reader thread) when a child or the server ends
        self.closing = False  # close() began: the server's end is expected
        self.ended = False  # its report pipe closed (it exits, or is gone)
        self._children: dict[int, ForkedProcess] = {}
        self._exits: dict[int, int] = {}  # reported before spawn() registered the pid
        self._replies: queue.Queue = queue.Queue()
        self._lock = threading.Lock()
        self._ready_timeout_s = ready_timeout_s
        self._reader = threading.Thread(target=self._read, name="cosim-forkserver-reader", daemon=True)
        self._reader.start()
        self._ready = False

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            msg = json.loads(line)
            if "exited" in msg:
                with self._lock:
                    child = self._children.get(msg["exited"])
                    if child is None:
                        self._exits[msg["exited"]] = msg["code"]
                if child is not None:
                    child._exited(msg["code"])
                if self.on_exit is not None:
                    self.on_exit()
            else:
                self._replies.put(msg)
        self.ended = True  # before the orphans are marked: the run must name the server, not them
        self._replies.put({"error": "the fork server ended"})
        with self._lock:
            orphans = [c for c in self._children.values() if c.returncode is None]
        for c in orphans:  # nobody reports their statuses now: they died with the server (PDEATHSIG, SIGKILL)
            c._exited(-9)
        if self.on_exit is not None:
            self.on_exit()

    def failure(self) -> str | None:
        """How the server ended (``{at}`` marks where the step goes), if it ended while the run still
        needed it (``None``: it runs, or
        :meth:`close` ended it): its nodes died with it, and the run must say so, not blame one of them."""
        if self.closing:
            return None
        code = self.proc.poll()
        if code is None and not self.ended:
            return None
        if code is None:  # its pipe closes as it exits, a moment before it can be reaped
            try:
                code = self.proc.wait(2.0)
            except subprocess.TimeoutExpired:
                return f"the fork server of this run (pid {self.proc.pid}) closed its report pipe {{at}}(it is ending)"
        from cosim.runtime.liveness import exit_detail

        return f"the fork server of this run (pid {self.proc.pid}) died {{at}}({exit_detail(code)})"

    def _reply(self, what: str) -> dict:
        try:
            msg = self._replies.get(timeout=self._ready_timeout_s)
        except queue.Empty:
            raise RuntimeError(f"the fork server sent no reply to {what} within {self._ready_timeout_s:g} s") from None
        if "error" in msg:
            tail = self.log_path.read_bytes()[-2000:].decode(errors="replace").strip() if self.log_path else ""
            raise RuntimeError(f"fork server: {msg['error']}" + (f": {tail.splitlines()[-1]}" if tail else ""))
        return msg

    def spawn(self, argv: list[str], stderr_path: Path | None) -> ForkedProcess:
        """Fork the node ``cosim ARGV`` (``argv`` after ``cosim``), its stderr to ``stderr_path``."""
        if not self._ready:
            self._reply("start-up")  # {"ready": true}: the preload is done
            self._ready = True
        assert self.proc.stdin is not None
        req = {"argv": argv, "stderr": None if stderr_path is None else str(stderr_path)}
        self.proc.stdin.write((json.dumps(req) + "\n").encode())
        self.proc.stdin.flush()
        pid = int(self._reply("a spawn request")["spawned"])
        child = ForkedProcess(pid)
        with self._lock:
            self._children[pid] = child
            code = self._exits.pop(pid, None)
        if code is not None:
            child._exited(code)
        return child

    def close(self, timeout_s: float = 5.0) -> None:
        """End the server (after its children: the launcher ends those first) and the nodes' stdin pipe."""
        self.closing = True
        try:
            if self.proc.stdin is not None:
                self.proc.stdin.close()
        except OSError:  # teardown: the server may be gone already
            pass
        try:
            self.proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(timeout_s)
        self._reader.join(timeout_s)
        try:
            os.close(self._alive_w)
        except OSError:  # closed already
            pass


if __name__ == "__main__":
    sys.exit(serve(int(sys.argv[1]), int(sys.argv[2])))
