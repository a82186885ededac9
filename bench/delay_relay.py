"""A TCP relay that delays every byte by a fixed one-way time: a network delay without ``tc netem``.

    python bench/delay_relay.py --listen IP:PORT --to IP:PORT --delay-ms D [--max-s S]
    python bench/delay_relay.py --probe --delay-ms D      # the relay's own round trip on loopback

Each accepted connection gets a connection to ``--to``; in both directions the relay timestamps each
chunk it reads (``t_read``) and writes it out at ``t_read + D`` (order kept; one thread, one ``select``
loop), so every byte crosses the relay D later than it arrived, whatever the traffic: a fixed one-way delay
per pass, like netem's ``delay D`` on one interface, plus the relay's own cost (a read, a queue hand-over, a write; measured by
``--probe``). The relay exits after ``--max-s`` seconds (a bound; default 3600) or on SIGTERM.

Used by ``bench/bench_cluster.py`` on kernels without ``sch_netem``.
"""

from __future__ import annotations

import argparse
import collections
import select
import signal
import socket
import statistics
import sys
import threading
import time

_CHUNK = 65536


class _Relay:
    """One thread, one ``select`` loop (microsecond time-outs, no GIL hand-offs between threads): every chunk
    read from one socket of a pair is queued with its due time ``t_read + delay`` and written to the other."""

    def __init__(self, srv: socket.socket, to: tuple[str, int], delay_s: float) -> None:
        self.srv, self.to, self.delay = srv, to, delay_s
        self.peer: dict[socket.socket, socket.socket] = {}
        self.queue: dict[socket.socket, collections.deque] = {}  # destination -> (due, data), in order

    def _accept(self) -> None:
        conn, _ = self.srv.accept()
        try:
            up = socket.create_connection(self.to, timeout=10)
        except OSError:
            conn.close()
            return
        for s in (conn, up):
            s.settimeout(None)
            s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self.queue[s] = collections.deque()
        self.peer[conn], self.peer[up] = up, conn

    def _close(self, s: socket.socket) -> None:
        for x in (s, self.peer.get(s)):
            if x is not None and x in self.peer:
                self.peer.pop(x)
                self.queue.pop(x, None)
                x.close()

    def _flush(self, now: float) -> float | None:
        """Write every chunk that is due; the time until the next one [s] (None: nothing queued)."""
        nxt = None
        for dst, q in list(self.queue.items()):
            while q and q[0][0] <= now:
                try:
                    dst.sendall(q.popleft()[1])
                except OSError:
                    self._close(dst)
                    break
            if q:
                nxt = q[0][0] - now if nxt is None else min(nxt, q[0][0] - now)
        return nxt

    def loop(self, end: float) -> None:
        while time.monotonic() < end:
            wait = self._flush(time.perf_counter())
            ready, _, _ = select.select([self.srv, *self.peer], [], [], 0.5 if wait is None else max(wait, 0.0))
            now = time.perf_counter()
            for s in ready:
                if s is self.srv:
                    self._accept()
                    continue
                if s not in self.peer:
                    continue
                try:
                    data = s.recv(_CHUNK)
                except OSError:
                    data = b""
                if not data:
                    self._close(s)
                    continue
                self.queue[self.peer[s]].append((now + self.delay, data))


def serve(listen: tuple[str, int], to: tuple[str, int], delay_s: float, max_s: float,
          ready: threading.Event | None = None) -> None:
    """Accept on ``listen`` and relay to ``to`` with ``delay_s`` each way, for at most ``max_s`` seconds."""
    srv = socket.create_server(listen)
    if ready is not None:
        ready.set()
    print(f"relay {listen[0]}:{listen[1]} -> {to[0]}:{to[1]}, {delay_s * 1e3:g} ms each way", flush=True)
    try:
        _Relay(srv, to, delay_s).loop(time.monotonic() + max_s)
    finally:
        srv.close()


def probe(delay_s: float, n: int = 200) -> tuple[float, float]:
    """Median round trip [ms] of 64-byte pings to an echo server on loopback, direct and through a relay
    delaying ``delay_s`` each way: the relay's own added latency is their difference minus ``2 delay_s``."""
    echo = socket.create_server(("127.0.0.1", 0))
    eport = echo.getsockname()[1]

    def echo_loop() -> None:
        c, _ = echo.accept()
        c.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        while data := c.recv(_CHUNK):
            c.sendall(data)

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        rport = s.getsockname()[1]
    ready = threading.Event()
    threading.Thread(target=serve, args=(("127.0.0.1", rport), ("127.0.0.1", eport), delay_s, 60.0, ready),
                     daemon=True).start()
    ready.wait(10)
    out = []
    for port in (eport, rport):
        # the echo server's next accept: this client directly, then the relay's upstream connection
        threading.Thread(target=echo_loop, daemon=True).start()
        c = socket.create_connection(("127.0.0.1", port), timeout=10)
        c.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        d = []
        for _ in range(n):
            t = time.perf_counter()
            c.sendall(b"x" * 64)
            got = 0
            while got < 64:
                got += len(c.recv(_CHUNK))
            d.append(time.perf_counter() - t)
        c.close()
        out.append(statistics.median(d) * 1e3)
    return out[0], out[1]


def _addr(s: str) -> tuple[str, int]:
    host, _, port = s.rpartition(":")
    return host, int(port)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--listen")
    ap.add_argument("--to")
    ap.add_argument("--delay-ms", type=float, default=0.0, help="one-way delay of each pass [ms]")
    ap.add_argument("--max-s", type=float, default=3600.0)
    ap.add_argument("--probe", action="store_true")
    a = ap.parse_args()
    if a.probe:
        direct, via = probe(a.delay_ms / 1e3)
        print(f"{direct:.4f} {via:.4f}")
        return
    if not (a.listen and a.to):
        sys.exit("delay_relay: --listen and --to are needed (or --probe)")
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
    serve(_addr(a.listen), _addr(a.to), a.delay_ms / 1e3, a.max_s)


if __name__ == "__main__":
    main()
