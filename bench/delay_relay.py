"""A TCP relay that delays every byte by a fixed one-way time: a network delay without ``tc netem``.

    python bench/delay_relay.py --listen IP:PORT --to IP:PORT --delay-ms D [--max-s S]
    python bench/delay_relay.py --probe --delay-ms D      # the relay's own round trip on loopback

Each accepted connection gets a connection to ``--to``; in both directions a reader thread timestamps each
chunk it reads (``t_read``) and a writer thread writes it out at ``t_read + D`` (order kept), so every byte
crosses the relay D later than it arrived, whatever the traffic: a fixed one-way delay per pass, like netem's
``delay D`` on one interface, plus the relay's own cost (a read, a queue hand-over, a write; measured by
``--probe``). The relay exits after ``--max-s`` seconds (a bound; default 3600) or on SIGTERM.

Used by ``bench/bench_cluster.py`` on kernels without ``sch_netem``.
"""

from __future__ import annotations

import argparse
import queue
import signal
import socket
import statistics
import sys
import threading
import time

_CHUNK = 65536


def _pump(src: socket.socket, dst: socket.socket, delay_s: float) -> None:
    """Copy ``src`` to ``dst``, each chunk written ``delay_s`` after it was read."""
    q: queue.Queue = queue.Queue()

    def reader() -> None:
        try:
            while True:
                data = src.recv(_CHUNK)
                q.put((time.perf_counter() + delay_s, data))
                if not data:
                    return
        except OSError:
            q.put((0.0, b""))

    threading.Thread(target=reader, daemon=True).start()
    try:
        while True:
            due, data = q.get()
            if not data:
                break
            wait = due - time.perf_counter()
            if wait > 0:
                time.sleep(wait)
            dst.sendall(data)
    except OSError:
        pass
    for s in (dst, src):  # one side closed: close both so the other pump ends too
        try:
            s.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass


def _handle(conn: socket.socket, to: tuple[str, int], delay_s: float) -> None:
    try:
        up = socket.create_connection(to, timeout=10)
    except OSError:
        conn.close()
        return
    up.settimeout(None)
    for s in (conn, up):
        s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    threading.Thread(target=_pump, args=(conn, up, delay_s), daemon=True).start()
    threading.Thread(target=_pump, args=(up, conn, delay_s), daemon=True).start()


def serve(listen: tuple[str, int], to: tuple[str, int], delay_s: float, max_s: float,
          ready: threading.Event | None = None) -> None:
    """Accept on ``listen`` and relay to ``to`` with ``delay_s`` each way, for at most ``max_s`` seconds."""
    srv = socket.create_server(listen, reuse_port=False)
    srv.settimeout(0.5)
    if ready is not None:
        ready.set()
    end = time.monotonic() + max_s
    print(f"relay {listen[0]}:{listen[1]} -> {to[0]}:{to[1]}, {delay_s * 1e3:g} ms each way", flush=True)
    while time.monotonic() < end:
        try:
            conn, _ = srv.accept()
        except TimeoutError:
            continue
        _handle(conn, to, delay_s)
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
