"""The one choke point for Eclipse Zenoh calls in cosim.

Every ``zenoh`` call of the distributed runtime goes through this module, so that

* every session is configured the same way (see :class:`NetworkOptions` and :func:`session_config`):
  explicit listen/connect endpoints, multicast scouting off, BLOCK congestion control, Zenoh's
  default (batching) unicast transport (``COSIM_ZENOH_LOWLATENCY=1``: the low-latency one with QoS
  off, on every process: it only takes effect when *both* ends set it), the run's link lease, small
  ``ZENOH_RUNTIME`` thread pools, optional user/password authentication and TLS;
* every failure raises :class:`TransportError` naming the node, the key expression and the call.

The measurements behind these choices are in ``docs/DISTRIBUTED.md`` (section Performance).
"""

from __future__ import annotations

import hmac
import json
import os
import re
import socket
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

from cosim.errors import CosimError
from cosim.runtime.integrity import CHALLENGE_BYTES as I_CHALLENGE_BYTES
from cosim.runtime.integrity import PROTOCOL_VERSION as I_VERSION
from cosim.runtime.integrity import TAG_BYTES as I_TAG_BYTES
from cosim.runtime.integrity import new_challenge as I_new_challenge

#: Small thread pools per process: the defaults start 8+ threads per session; a 2-core machine
#: running 17 sessions does better with few. Every Zenoh runtime is handed over to one 2-thread pool:
#: a message then crosses no thread boundary inside a process (round trip 150 -> 75 us measured).
#: Two threads, not one: a put can wait for the transmit task, which must find a free thread.
#: An empty value makes zenoh panic.
DEFAULT_ZENOH_RUNTIME = ("(app: (worker_threads: 2), acc: (handover: app), tx: (handover: app), rx: (handover: app), "
                         "net: (handover: app))")

#: lease [ms] announced by every session: a link silent this long is closed. Long (Zenoh's own
#: default), because nothing needs it short: a killed process closes its sockets (seen at once) and
#: a stopped one is found by the scheduler through the OS (``docs/PROTOCOL.md``, Failure semantics);
#: a short lease only turns a starved machine into false deaths.
DEFAULT_LEASE_MS = 10_000
#: how long a client keeps retrying to reach its hub (``open``), unless told otherwise [ms]
DEFAULT_CONNECT_TIMEOUT_MS = 60_000


class TransportError(CosimError, RuntimeError):
    """A Zenoh call failed. The message names the node, the call and the key expression."""

    def __init__(self, node: str, call: str, key: str | None, reason: object) -> None:
        self.node, self.call, self.key, self.reason = node, call, key, reason
        where = f" on key {key!r}" if key else ""
        super().__init__(f"node {node}: zenoh {call}{where} failed: {reason}")


@dataclass(frozen=True)
class NetworkOptions:
    """How a cosim process joins the run's Zenoh network.

    ``mode`` is ``"peer"`` for the hub (the scheduler listens) and ``"client"`` for the nodes,
    which connect to the hub's endpoint(s): the hub routes between its clients (peers do not relay
    for other peers). ``listen``/``connect`` are Zenoh endpoints such as
    ``tcp/127.0.0.1:7447`` or ``tls/host:7447``. ``user``/``password``: Zenoh user/password
    authentication (a hub with ``auth_dictionary`` accepts only the users listed there).
    ``tls_*``: certificate files for ``tls/`` endpoints.
    """

    mode: str = "client"
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    user: str | None = None
    password: str | None = None
    auth_dictionary: str | None = None  # file "user:password" per line (hub side)
    tls_root_ca: str | None = None
    tls_certificate: str | None = None
    tls_private_key: str | None = None
    tls_verify_name: bool = False
    lease_ms: int = DEFAULT_LEASE_MS
    connect_timeout_ms: int = DEFAULT_CONNECT_TIMEOUT_MS
    # Zenoh user/password derived from the run secret (integrity.zenoh_credentials): a node is told
    # ``--auth-from-secret`` and derives them itself (no password on a command line or in the environment)
    auth_from_secret: bool = False
    # batching: fewer syscalls and wake-ups per message than the low-latency transport (DISTRIBUTED.md)
    lowlatency: bool = os.environ.get("COSIM_ZENOH_LOWLATENCY", "0") == "1"
    extra: dict[str, Any] = field(default_factory=dict)  # raw "a/b/c": value config insertions

    def to_args(self) -> list[str]:
        """Command-line flags of ``cosim node ...`` that reproduce these options."""
        args: list[str] = ["--peer"] if self.mode == "peer" else []
        for ep in self.connect:
            args += ["--connect", ep]
        for ep in self.listen:
            args += ["--listen", ep]
        if self.auth_from_secret:
            args += ["--auth-from-secret"]
        elif self.user is not None:
            args += ["--user", self.user]
        if self.password is not None and not self.auth_from_secret:
            args += ["--password-env", "COSIM_ZENOH_PASSWORD"]
        for flag, val in (("--tls-root-ca", self.tls_root_ca), ("--tls-certificate", self.tls_certificate),
                          ("--tls-private-key", self.tls_private_key)):
            if val:
                args += [flag, val]
        if self.lease_ms != DEFAULT_LEASE_MS:
            args += ["--lease-ms", str(self.lease_ms)]
        return args


def _ephemeral_range() -> tuple[int, int]:
    try:
        with open("/proc/sys/net/ipv4/ip_local_port_range") as f:
            lo, hi = (int(x) for x in f.read().split())
            return lo, hi
    except (OSError, ValueError):
        return 32768, 60999


def free_tcp_ports(n: int, host: str = "127.0.0.1") -> list[int]:
    """``n`` distinct TCP ports that are free now on ``host``: consecutive bindable ports from a
    random start *below* the ephemeral range. (A port the OS hands out for ``bind(0)`` may be taken
    by an outgoing connection before Zenoh listens on it, and independent random picks collide:
    17 random ports out of 12,000 share one in ~1 % of runs.)"""
    import random

    lo, _hi = _ephemeral_range()
    top = max(2000, min(lo, 65536)) - 1
    bottom = max(1024, top - 22000)
    rng = random.SystemRandom()
    out: list[int] = []
    port = rng.randint(bottom, max(bottom, top - 2 * n - 50))
    while len(out) < n and port <= top:
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            try:
                s.bind((host, port))
                out.append(port)
            except OSError:
                pass
        port += 1
    while len(out) < n:  # range exhausted: fall back to the OS's choice
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            s.bind((host, 0))
            p = int(s.getsockname()[1])
            if p not in out:
                out.append(p)
    return out


def free_tcp_port(host: str = "127.0.0.1") -> int:
    """One free TCP port (see :func:`free_tcp_ports`)."""
    return free_tcp_ports(1, host)[0]


def _tcp_targets(endpoints: Iterable[str]) -> list[tuple[str, int]]:
    out = []
    for ep in endpoints:
        m = re.match(r"^(?:tcp|tls)/(\[[^\]]+\]|[^:/]+):(\d+)", ep)
        if m:
            host = m.group(1).strip("[]")
            host = "127.0.0.1" if host in ("0.0.0.0", "localhost") else ("::1" if host == "::" else host)
            out.append((host, int(m.group(2))))
    return out


def wait_accepting(endpoints: Iterable[str], timeout_s: float = 30.0) -> None:
    """Return once every TCP/TLS endpoint in ``endpoints`` accepts a connection (bounded: raises
    :class:`TransportError` after ``timeout_s``). Zenoh may bind a listener after ``open()``
    returns; a hub says "listening" only after this."""
    deadline = time.monotonic() + timeout_s
    for host, port in _tcp_targets(endpoints):
        delay = 0.01
        while True:
            try:
                with socket.create_connection((host, port), timeout=1.0):
                    break
            except OSError as exc:
                if time.monotonic() > deadline:
                    raise TransportError("scheduler", "listen", None,
                                         f"{host}:{port} accepts no connection after {timeout_s:g} s: {exc}") from exc
                time.sleep(delay)
                delay = min(0.2, 2 * delay)


def session_config(opts: NetworkOptions) -> dict[str, Any]:
    """The Zenoh configuration (as ``{"a/b": value}`` insertions) for ``opts``."""
    cfg: dict[str, Any] = {
        "mode": opts.mode,
        "scouting/multicast/enabled": False,
        "scouting/delay": 0,
        "listen/endpoints": list(opts.listen),
        "connect/endpoints": list(opts.connect),
        "transport/link/tx/lease": int(opts.lease_ms),
        "transport/link/tx/keep_alive": 4,
        "transport/unicast/lowlatency": bool(opts.lowlatency),
        "transport/unicast/qos/enabled": not opts.lowlatency,
        "timestamping/enabled": False,
    }
    # back-off 50 ms doubling to 1 s between attempts, up to connect_timeout_ms in all
    retry = {"period_init_ms": 50, "period_max_ms": 1000, "period_increase_factor": 2.0}
    if opts.mode == "client":
        cfg["connect/timeout_ms"] = int(opts.connect_timeout_ms)
        cfg["connect/exit_on_failure"] = True
        cfg["connect/retry"] = retry
    else:
        # a peer keeps trying its connect endpoints in the background (a mesh partner may not be
        # listening yet); readiness is decided by liveliness tokens, not by open()
        cfg["scouting/gossip/enabled"] = False
        if opts.connect:
            cfg["connect/timeout_ms"] = {"peer": -1, "router": -1}
            cfg["connect/exit_on_failure"] = {"peer": False, "router": False}
            cfg["connect/retry"] = retry
    if opts.user is not None or opts.password is not None or opts.auth_dictionary is not None:
        usr: dict[str, Any] = {}
        if opts.user is not None:
            usr["user"] = opts.user
        if opts.password is not None:
            usr["password"] = opts.password
        if opts.auth_dictionary is not None:
            usr["dictionary_file"] = opts.auth_dictionary
        cfg["transport/auth/usrpwd"] = usr
    tls: dict[str, Any] = {}
    if opts.tls_root_ca:
        tls["root_ca_certificate"] = opts.tls_root_ca
    if opts.tls_certificate:
        tls["listen_certificate" if opts.listen else "connect_certificate"] = opts.tls_certificate
    if opts.tls_private_key:
        tls["listen_private_key" if opts.listen else "connect_private_key"] = opts.tls_private_key
    if tls:
        tls["verify_name_on_connect"] = bool(opts.tls_verify_name)
        cfg["transport/link/tls"] = tls
    cfg.update(opts.extra)
    return cfg


_pinned: set[int] = set()


def _pin_thread_state() -> None:
    """Keep a Python thread state for the calling (Zenoh) thread for good.

    A callback on a thread Python did not create gets a fresh thread state per call (create,
    mmap its frame stack, destroy: ~25% of a message's CPU, measured). One extra
    ``PyGILState_Ensure`` that is never released keeps it alive, so later calls reuse it.
    """
    tid = threading.get_ident()
    if tid not in _pinned:
        import ctypes

        ctypes.pythonapi.PyGILState_Ensure()
        _pinned.add(tid)


def _zenoh():
    os.environ.setdefault("ZENOH_RUNTIME", DEFAULT_ZENOH_RUNTIME)
    if not os.environ["ZENOH_RUNTIME"].strip():  # an empty value makes zenoh panic
        os.environ["ZENOH_RUNTIME"] = DEFAULT_ZENOH_RUNTIME
    import zenoh

    return zenoh


class Transport:
    """One Zenoh session of one cosim process (a node, a worker, the scheduler).

    All publishers use reliable delivery with BLOCK congestion control (lockstep must not lose a
    sample). Subscribers take a callback ``f(key: str, payload: bytes)``, run on Zenoh's receive
    thread; exceptions inside are caught and handed to ``on_error`` (the process must then fail).
    """

    def __init__(self, node: str, opts: NetworkOptions, on_error: Callable[[BaseException], None] | None = None,
                 integrity: Any = None, on_reject: Callable[[str], None] | None = None) -> None:
        self.node = node
        self.opts = opts
        self.on_error = on_error
        # issue 9: every message sealed / checked with the run's keys (cosim.runtime.integrity);
        # on_reject(key) is called on the first dropped message of each key and reason
        self.integrity = integrity
        self.on_reject = on_reject
        self._z = _zenoh()
        self._closed = False
        self.last_error: str | None = None  # the text of the last error reply to get()
        self._lock = threading.Lock()
        self._entities: list[Any] = []
        self.subscriptions: list[str] = []  # declared key expressions, in order (for inspection)
        self.publications: list[str] = []
        z = self._z
        try:
            conf = z.Config()
            for key, val in session_config(opts).items():
                conf.insert_json5(key, json.dumps(val))
        except Exception as exc:  # noqa: BLE001 - re-raised with context
            raise TransportError(node, "Config.insert_json5", None, exc) from exc
        try:
            self.session = z.open(conf)
        except Exception as exc:  # noqa: BLE001
            eps = ", ".join(opts.connect or opts.listen) or "no endpoint"
            raise TransportError(node, "open", None, f"{exc} (endpoints: {eps})") from exc

    # ------------------------------------------------------------------ entities
    def publisher(self, key: str, remote_only: bool = False) -> Publisher:
        """A reliable BLOCK publisher. ``remote_only``: Zenoh does not deliver to this session's
        own subscribers (a host delivers in-process messages itself)."""
        z = self._z
        kw = {"allowed_destination": z.Locality.REMOTE} if remote_only else {}
        try:
            pub = self.session.declare_publisher(
                key,
                congestion_control=z.CongestionControl.BLOCK,
                reliability=z.Reliability.RELIABLE,
                express=False,
                **kw,
            )
        except Exception as exc:  # noqa: BLE001
            raise TransportError(self.node, "declare_publisher", key, exc) from exc
        self._entities.append(pub)
        self.publications.append(key)
        return Publisher(self, key, pub)

    def subscribe(self, key: str, callback: Callable[[str, bytes], None]) -> Any:
        on_error = self.on_error
        node = self.node
        pin = _pin_thread_state

        fixed = None if ("*" in key or "$" in key) else key  # a plain key: no per-sample key string
        integ, rejected = self.integrity, self._rejected
        h0 = integ.template(fixed) if (integ is not None and fixed) else None

        def report(exc: BaseException) -> None:
            if on_error is not None:
                on_error(exc)
            else:  # pragma: no cover
                import traceback

                traceback.print_exc()

        if h0 is not None:
            # the hot path of a plain key (issue 9): the check inline, on the key's precomputed
            # keyed state; anything that fails goes to Integrity.open, which counts it with its reason
            copy, eq, n, slow = h0.copy, hmac.compare_digest, I_TAG_BYTES, integ.open
            assert fixed is not None  # h0 is made for a plain key only

            def _cb(sample: Any) -> None:
                pin()
                try:
                    sealed = sample.payload.to_bytes()
                    payload = sealed[:-n]
                    h = copy()
                    h.update(payload)
                    if not eq(h.digest(), sealed[-n:]):  # a too short message fails here too
                        if slow(fixed, sealed) is None:
                            rejected(fixed)
                            return
                    callback(fixed, payload)
                except BaseException as exc:  # noqa: BLE001 - never unwind into zenoh's thread
                    report(exc)
        else:
            def _cb(sample: Any) -> None:
                pin()
                try:
                    k = fixed or str(sample.key_expr)
                    payload = sample.payload.to_bytes()
                    if integ is not None:  # issue 9: drop what the key's one sender did not seal
                        payload = integ.open(k, payload)
                        if payload is None:
                            rejected(k)
                            return
                    callback(k, payload)
                except BaseException as exc:  # noqa: BLE001 - never unwind into zenoh's thread
                    report(exc)

        try:
            # indirect=False: run on Zenoh's receive thread. The default (a hand-off to a separate
            # Python thread per sample) costs ~2.5x the CPU and ~2x the round trip (measured).
            handler = self._z.handlers.Callback(_cb, indirect=False)
        except (AttributeError, TypeError):  # pragma: no cover - older zenoh-python
            handler = _cb
        try:
            sub = self.session.declare_subscriber(key, handler)
        except Exception as exc:  # noqa: BLE001
            raise TransportError(node, "declare_subscriber", key, exc) from exc
        self._entities.append(sub)
        self.subscriptions.append(key)
        return sub

    def _rejected(self, key: str) -> None:
        """A message on ``key`` failed the integrity check (already counted): tell the owner once per
        key and reason (the counts keep growing in ``integrity.rejected``)."""
        cb = self.on_reject
        if cb is not None:
            cb(key)

    def put(self, key: str, payload: bytes) -> None:
        z = self._z
        if self.integrity is not None:  # issue 9
            payload = self.integrity.seal(key, payload)
        try:
            self.session.put(key, payload, congestion_control=z.CongestionControl.BLOCK)
        except Exception as exc:  # noqa: BLE001
            raise TransportError(self.node, "put", key, exc) from exc

    def token(self, key: str) -> Any:
        try:
            tok = self.session.liveliness().declare_token(key)
        except Exception as exc:  # noqa: BLE001
            raise TransportError(self.node, "liveliness.declare_token", key, exc) from exc
        self._entities.append(tok)
        return tok

    def watch_liveliness(self, key: str, callback: Callable[[str, bool], None]) -> Any:
        """``callback(key, alive)`` for every token matching ``key``: current ones (history) and
        every later appearance (True) and disappearance (False)."""
        z = self._z
        on_error = self.on_error

        def _cb(sample: Any) -> None:
            try:
                callback(str(sample.key_expr), sample.kind == z.SampleKind.PUT)
            except BaseException as exc:  # noqa: BLE001
                if on_error is not None:
                    on_error(exc)

        try:
            sub = self.session.liveliness().declare_subscriber(key, _cb, history=True)
        except Exception as exc:  # noqa: BLE001
            raise TransportError(self.node, "liveliness.declare_subscriber", key, exc) from exc
        self._entities.append(sub)
        self.subscriptions.append(key)
        return sub

    def queryable(self, key: str, reply: Callable[[str], bytes],
                  on_unchallenged: Callable[[str], None] | None = None) -> Any:
        """Answer ``get(key)`` with ``reply(selector_key)`` (the configure step). With integrity on
        (protocol 2) the request's payload is the node's 16-byte challenge and the reply's tag covers it
        (:meth:`~cosim.runtime.integrity.Integrity.seal_config`); a request without one (a protocol-1
        node) gets a Zenoh error reply naming the versions, and ``on_unchallenged(key)`` is called."""
        on_error = self.on_error

        integ = self.integrity

        def _cb(query: Any) -> None:
            try:
                if integ is None:
                    query.reply(key, reply(str(query.key_expr)))
                    return
                challenge = query.payload.to_bytes() if query.payload is not None else b""
                if len(challenge) != I_CHALLENGE_BYTES:
                    query.reply_err(f"this run speaks cosim protocol {I_VERSION}; a CONFIG request carries a "
                                    f"{I_CHALLENGE_BYTES}-byte challenge (protocol 1 nodes do not: update the node, "
                                    "docs/PROTOCOL.md, Changelog)")
                    if on_unchallenged is not None:
                        on_unchallenged(key)
                    return
                query.reply(key, integ.seal_config(key, challenge, reply(str(query.key_expr))))
            except BaseException as exc:  # noqa: BLE001
                if on_error is not None:
                    on_error(exc)

        try:
            q = self.session.declare_queryable(key, _cb)
        except Exception as exc:  # noqa: BLE001
            raise TransportError(self.node, "declare_queryable", key, exc) from exc
        self._entities.append(q)
        return q

    def get(self, key: str, timeout_s: float) -> bytes | None:
        """The first reply's payload to ``get(key)``, or ``None`` when nobody answered in time. With
        integrity on, the request carries a fresh challenge and only a reply sealed for it counts (a
        replayed or forged CONFIG is skipped and counted); ``last_error`` keeps an error reply's text."""
        challenge = I_new_challenge() if self.integrity is not None else None
        try:
            kw = {"payload": challenge} if challenge is not None else {}
            for r in self.session.get(key, timeout=timeout_s, **kw):
                if r.ok is not None:
                    payload = r.ok.payload.to_bytes()
                    if self.integrity is not None:  # issue 9: a stranger's reply is skipped
                        payload = self.integrity.open_config(key, challenge, payload)
                        if payload is None:
                            self._rejected(key)
                            continue
                    return payload
                err = getattr(r, "err", None)
                if err is not None:
                    try:
                        self.last_error = err.payload.to_string()
                    except Exception:  # noqa: BLE001 - an undecodable error reply says nothing
                        self.last_error = "an error reply"
            return None
        except Exception as exc:  # noqa: BLE001
            raise TransportError(self.node, "get", key, exc) from exc

    def peers(self) -> list[str]:
        """Zenoh ids of the sessions this one is connected to (routers and peers)."""
        info = self.session.info
        return [str(z) for z in list(info.routers_zid()) + list(info.peers_zid())]

    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
        for ent in reversed(self._entities):
            try:
                ent.undeclare()
            except Exception:  # noqa: BLE001 - closing anyway
                pass
        self._entities.clear()
        try:
            self.session.close()
        except Exception:  # noqa: BLE001
            pass

    def __enter__(self) -> Transport:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class Publisher:
    """A declared publisher; ``put(payload)`` is the hot path (one Zenoh call)."""

    __slots__ = ("_t", "key", "_pub", "put")

    def __init__(self, transport: Transport, key: str, pub: Any) -> None:
        self._t = transport
        self.key = key
        self._pub = pub
        raw = pub.put
        integ = transport.integrity
        if integ is not None:
            integ.tagger(key)  # raises for a key no cosim node publishes on
            copy = integ.template(key).copy

            def put(payload: bytes, _raw=raw, _copy=copy) -> None:
                h = _copy()  # issue 9: sealed with the key's sender's key (precomputed keyed state)
                h.update(payload)
                try:
                    _raw(payload + h.digest())
                except Exception as exc:  # noqa: BLE001
                    raise TransportError(transport.node, "Publisher.put", key, exc) from exc
        else:
            def put(payload: bytes, _raw=raw, _copy=None) -> None:  # the signature of the sealing put
                try:
                    _raw(payload)
                except Exception as exc:  # noqa: BLE001
                    raise TransportError(transport.node, "Publisher.put", key, exc) from exc

        self.put = put

    def matching(self) -> bool:
        try:
            return bool(self._pub.matching_status.matching)
        except Exception as exc:  # noqa: BLE001
            raise TransportError(self._t.node, "Publisher.matching_status", self.key, exc) from exc

    def on_matching(self, callback: Callable[[bool], None]) -> Any:
        """``callback(matching)`` each time subscribers matching this key appear (True) or all go
        (False); with ``remote_only`` only other sessions' subscribers count."""
        def _cb(status: Any) -> None:
            callback(bool(status.matching))

        try:
            lst = self._pub.declare_matching_listener(_cb)
        except Exception as exc:  # noqa: BLE001
            raise TransportError(self._t.node, "Publisher.declare_matching_listener", self.key, exc) from exc
        self._t._entities.append(lst)
        return lst


def write_auth_dictionary(path: str, user: str, password: str) -> str:
    """A Zenoh user/password dictionary (``user:password``, mode 0600) at ``path``; returns ``path``."""
    with open(os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600), "w") as f:
        f.write(f"{user}:{password}\n")
    return path


def network_options_from(
    *,
    mode: str,
    listen: Iterable[str] | None = None,
    connect: Iterable[str] | None = None,
    user: str | None = None,
    password: str | None = None,
    auth_dictionary: str | None = None,
    tls_root_ca: str | None = None,
    tls_certificate: str | None = None,
    tls_private_key: str | None = None,
    lease_ms: int | None = None,
    connect_timeout_s: float | None = None,
) -> NetworkOptions:
    return NetworkOptions(
        mode=mode,
        listen=tuple(listen or ()),
        connect=tuple(connect or ()),
        user=user,
        password=password,
        auth_dictionary=auth_dictionary,
        tls_root_ca=tls_root_ca,
        tls_certificate=tls_certificate,
        tls_private_key=tls_private_key,
        lease_ms=int(lease_ms) if lease_ms else DEFAULT_LEASE_MS,
        connect_timeout_ms=int(connect_timeout_s * 1000) if connect_timeout_s else DEFAULT_CONNECT_TIMEOUT_MS,
    )


__all__ = [
    "DEFAULT_CONNECT_TIMEOUT_MS",
    "DEFAULT_LEASE_MS",
    "DEFAULT_ZENOH_RUNTIME",
    "NetworkOptions",
    "Publisher",
    "Transport",
    "TransportError",
    "free_tcp_port",
    "free_tcp_ports",
    "network_options_from",
    "session_config",
    "wait_accepting",
]
