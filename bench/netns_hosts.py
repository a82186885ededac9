"""Test "hosts" for runs on a Dask cluster: a hand-started Dask cluster on 127.0.0.1, or one whose
scheduler and workers each live in their own Linux network namespace (root only).

Network namespaces: one namespace per host (``sched``, ``hostA``, ``hostB``, ...) and a ``switch``
namespace holding a bridge; each host has a veth pair to the bridge with a private address
10.R.0.N/24 (R random) that exists only inside these namespaces. :meth:`NetnsHosts.set_rtt` puts a
``tc netem`` delay on every host's interface. Everything is removed by :meth:`NetnsHosts.close`
(``ip netns del``), also after a failure.

Used by ``tests/runtime/test_cluster.py`` and ``bench/bench_cluster.py``.
"""

from __future__ import annotations

import os
import random
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _sh(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(list(args), capture_output=True, text=True, check=check, timeout=30)


def netns_unavailable() -> str | None:
    """Why network namespaces cannot be made here (None: they can)."""
    if shutil.which("ip") is None:
        return "iproute2 (ip) is not installed"
    if os.geteuid() != 0:
        return "creating network namespaces needs root"
    name = f"cosimprobe{os.getpid()}"
    r = _sh("ip", "netns", "add", name, check=False)
    if r.returncode != 0:
        return f"ip netns add failed: {r.stderr.strip()}"
    _sh("ip", "netns", "del", name, check=False)
    return None


def tc_unavailable() -> str | None:
    """Why ``tc netem`` delays cannot be set here (None: they can): no ``tc``, or a kernel without sch_netem."""
    if shutil.which("tc") is None:
        return "tc (iproute2) is not installed"
    name = f"cosimtc{os.getpid()}"
    if _sh("ip", "netns", "add", name, check=False).returncode != 0:
        return "ip netns add failed"
    try:
        ex = ["ip", "netns", "exec", name]
        _sh(*ex, "ip", "link", "add", "tca", "type", "veth", "peer", "name", "tcb")
        r = _sh(*ex, "tc", "qdisc", "add", "dev", "tca", "root", "netem", "delay", "1ms", check=False)
        if r.returncode != 0:
            return f"tc qdisc add ... netem failed: {r.stderr.strip()} (a kernel without sch_netem)"
        return None
    finally:
        _sh("ip", "netns", "del", name, check=False)


def _free_port(host: str = "127.0.0.1") -> int:
    with socket.socket() as s:
        s.bind((host, 0))
        return s.getsockname()[1]


class DaskCluster:
    """``dask scheduler`` + ``dask worker`` processes started by hand (optionally each in a namespace).

    ``hosts``: worker name -> (namespace or None, IP address to bind)."""

    def __init__(self, sched_ns: str | None, sched_ip: str, workers: dict[str, tuple[str | None, str]],
                 log_dir: Path, port: int | None = None) -> None:
        self.procs: list[subprocess.Popen] = []
        self.log_dir = log_dir
        self.port = port or (_free_port(sched_ip) if sched_ns is None else random.randint(20000, 30000))
        self.address = f"tcp://{sched_ip}:{self.port}"
        self.workers = workers
        self.worker_procs: dict[str, subprocess.Popen] = {}
        env = dict(os.environ, PYTHONPATH=str(ROOT))
        self.env = env
        try:
            self.procs.append(self._start(sched_ns, "scheduler", ["scheduler", "--host", sched_ip, "--port",
                                                                   str(self.port), "--no-dashboard"]))
            for name, (ns, ip) in workers.items():
                p = self._start(ns, name, ["worker", self.address, "--name", name, "--host", ip, "--nthreads", "1",
                                           "--no-dashboard", "--no-nanny", "--death-timeout", "60"])
                self.worker_procs[name] = p
                self.procs.append(p)
            self.wait_workers(len(workers))
        except BaseException:
            self.close()
            raise

    def _start(self, ns: str | None, name: str, args: list[str]) -> subprocess.Popen:
        pre = ["ip", "netns", "exec", ns] if ns else []
        err = open(self.log_dir / f"dask-{name}.log", "wb")  # noqa: SIM115 - closed with the process
        p = subprocess.Popen(pre + [sys.executable, "-m", "distributed.cli.dask_" + args[0]] + args[1:],
                             stdout=subprocess.DEVNULL, stderr=err, stdin=subprocess.DEVNULL, env=self.env,
                             start_new_session=True, cwd=self.log_dir)
        err.close()
        return p

    def wait_workers(self, n: int, timeout_s: float = 180.0) -> None:
        """Until ``n`` workers are registered (the scheduler's log says so)."""
        deadline = time.monotonic() + timeout_s
        log = self.log_dir / "dask-scheduler.log"
        while time.monotonic() < deadline:
            text = log.read_text(errors="replace") if log.exists() else ""
            if text.count("Register worker") >= n:
                return
            for p in self.procs:
                if p.poll() is not None:
                    raise RuntimeError(f"a Dask process ended: {p.args} (logs in {self.log_dir})")
            time.sleep(0.2)
        raise RuntimeError(f"Dask workers not registered after {timeout_s} s (logs in {self.log_dir})")

    def kill_worker(self, name: str) -> None:
        os.killpg(self.worker_procs[name].pid, signal.SIGKILL)

    def close(self) -> None:
        for p in reversed(self.procs):
            if p.poll() is None:
                try:
                    os.killpg(p.pid, signal.SIGTERM)
                except OSError:
                    pass
        for p in self.procs:
            try:
                p.wait(15)
            except subprocess.TimeoutExpired:
                try:
                    os.killpg(p.pid, signal.SIGKILL)
                except OSError:
                    pass
                p.wait(10)


class NetnsHosts:
    """Namespaces ``sched`` and ``names`` joined by a bridge in a ``switch`` namespace (see the module)."""

    def __init__(self, names: list[str]) -> None:
        tag = f"{os.getpid() % 10000}{random.randint(0, 99)}"
        self.tag = tag
        self.net = random.randint(16, 250)
        self.switch = f"csw{tag}"
        self.hosts = ["sched"] + list(names)
        self.ns = {h: f"c{h[:5]}{tag}" for h in self.hosts}
        self.ip = {h: f"10.{self.net}.0.{i + 1}" for i, h in enumerate(self.hosts)}
        self.dev = {h: f"cv{i}h{tag}" for i, h in enumerate(self.hosts)}
        self._made: list[str] = []
        try:
            self._build()
        except BaseException:
            self.close()
            raise

    def _build(self) -> None:
        for ns in [self.switch] + [self.ns[h] for h in self.hosts]:
            _sh("ip", "netns", "add", ns)
            self._made.append(ns)
        sw = ["ip", "netns", "exec", self.switch]
        _sh(*sw, "ip", "link", "add", "br0", "type", "bridge")
        _sh(*sw, "ip", "link", "set", "br0", "up")
        for i, h in enumerate(self.hosts):
            dev, peer, ns = self.dev[h], f"cv{i}s{self.tag}", self.ns[h]
            _sh("ip", "link", "add", dev, "type", "veth", "peer", "name", peer)
            _sh("ip", "link", "set", dev, "netns", ns)
            _sh("ip", "link", "set", peer, "netns", self.switch)
            _sh(*sw, "ip", "link", "set", peer, "master", "br0")
            _sh(*sw, "ip", "link", "set", peer, "up")
            ex = ["ip", "netns", "exec", ns]
            _sh(*ex, "ip", "addr", "add", f"{self.ip[h]}/24", "dev", dev)
            _sh(*ex, "ip", "link", "set", dev, "up")
            _sh(*ex, "ip", "link", "set", "lo", "up")

    def exec_prefix(self, host: str) -> list[str]:
        return ["ip", "netns", "exec", self.ns[host]]

    def set_rtt(self, rtt_ms: float) -> None:
        """A round trip of ``rtt_ms`` between any two hosts: netem delays what leaves an interface, and a packet
        from A to B leaves only A's host interface, so ``rtt/2`` on each gives A -> B rtt/2 and B -> A rtt/2."""
        for h in self.hosts:
            ex = self.exec_prefix(h)
            _sh(*ex, "tc", "qdisc", "del", "dev", self.dev[h], "root", check=False)
            if rtt_ms > 0:
                _sh(*ex, "tc", "qdisc", "add", "dev", self.dev[h], "root", "netem", "delay", f"{rtt_ms / 2:g}ms",
                    "limit", "100000")

    def tcp_rtt_ms(self, a: str, ip: str, port: int, n: int = 7) -> float:
        """The round trip from host ``a`` to ``ip:port`` (a listening TCP port): the median time of ``n`` TCP
        connects (SYN, SYN-ACK: one round trip each) [ms]."""
        code = ("import socket, statistics, time\nd = []\n"
                f"for _ in range({n}):\n    t = time.perf_counter()\n"
                f"    socket.create_connection(({ip!r}, {port}), timeout=5).close()\n"
                "    d.append(time.perf_counter() - t)\nprint(statistics.median(d) * 1e3)")
        r = _sh(*self.exec_prefix(a), sys.executable, "-c", code, check=False)
        try:
            return float(r.stdout.strip())
        except ValueError:
            return float("nan")

    def close(self) -> None:
        for ns in reversed(self._made):
            _sh("ip", "netns", "del", ns, check=False)
        self._made = []


__all__ = ["DaskCluster", "NetnsHosts", "netns_unavailable", "tc_unavailable"]
