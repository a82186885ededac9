"""The live view: a run served over the Foxglove WebSocket protocol while it runs (foxglove-sdk).

:class:`LiveView` is a :class:`~cosim.log.writer.LogTap` of the run's log writer, so it serves the
log's own channels (same topics, schemas and payload bytes, so a layout made for logs works live)
in both modes: the in-process runner's writer, and in a distributed run the recorder's writer in
the scheduler process, which sees every record. It adds the containment metrics of
:mod:`cosim.analysis.metrics` (``/metrics/<follower>/hull_distance``, ``/xi_norm``,
``/metrics/hull_distance_max``), computed for each step it serves.

Display rate: the writer asks :meth:`LiveView.due` once per recorded step; it answers yes at most
``rate_hz`` times per wall-clock second, and the writer then forwards that one step (every channel)
and its timing. Events are always forwarded. The run never waits for a viewer: foxglove-sdk queues
at most ``backlog`` messages per client and drops the oldest for a slow one, and a client that
connects, lags or disconnects changes nothing the run does or writes. If the server itself fails,
the live view turns itself off with one warning on stderr and the run goes on.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from cosim.analysis.metrics import HULL_DISTANCE, HULL_DISTANCE_MAX, XI_NORM, containment_metrics
from cosim.errors import CosimError
from cosim.log.schema import SAMPLE_SCHEMA_NAME, decode_sample, encode_sample, file_descriptor_set
from cosim.log.writer import ChannelInfo, metric_topic

if TYPE_CHECKING:
    import foxglove

    from cosim.scenario import Scenario

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8765
DEFAULT_RATE_HZ = 50.0
DEFAULT_BACKLOG = 256

__all__ = ["DEFAULT_HOST", "DEFAULT_PORT", "DEFAULT_RATE_HZ", "LiveView", "LiveViewError", "parse_address"]


class LiveViewError(CosimError, RuntimeError):
    """The live view's server could not start (address in use, bad address)."""


def parse_address(text: str | None) -> tuple[str, int]:
    """``HOST:PORT``, ``HOST`` or ``:PORT`` -> (host, port); defaults ``127.0.0.1:8765``."""
    if not text:
        return DEFAULT_HOST, DEFAULT_PORT
    host, sep, port = text.rpartition(":")
    if not sep:
        host, port = text, str(DEFAULT_PORT)
    host = host.strip("[]") or DEFAULT_HOST
    try:
        p = int(port)
    except ValueError:
        raise LiveViewError(f"live view address {text!r}: the port {port!r} is not a number (give HOST:PORT, "
                            "or put --live after the scenario)") from None
    if not 0 <= p <= 65535:
        raise LiveViewError(f"live view address {text!r}: port {p} is out of range")
    return host, p


class LiveView:
    """Serve a run (or a played-back log) to Foxglove on ``ws://host:port``.

    ``followers``, ``leaders`` (agent names) and ``hull_weights`` (``W``, followers x leaders) let it
    compute the containment metrics; without followers and leaders it serves the channels only.
    """

    def __init__(self, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT, *, rate_hz: float = DEFAULT_RATE_HZ,
                 followers: Sequence[str] = (), leaders: Sequence[str] = (),
                 hull_weights: np.ndarray | None = None, name: str = "cosim",
                 backlog: int = DEFAULT_BACKLOG, listener=None) -> None:
        import foxglove

        self._foxglove = foxglove
        self._ctx = foxglove.Context()
        try:
            server = foxglove.start_server(name=name, host=host, port=int(port), context=self._ctx,
                                           message_backlog_size=int(backlog), server_listener=listener)
        except Exception as exc:  # the SDK raises its own error types; re-raised, named, here
            raise LiveViewError(f"cannot serve the live view on {host}:{port}: {exc}") from exc
        self.server: foxglove.WebSocketServer | None = server  # None once stopped
        self.host = host
        self.port = int(server.port)
        self.period = 1.0 / float(rate_hz) if rate_hz > 0 else 0.0
        self._next_due = 0.0
        self._channels: dict[int, foxglove.Channel] = {}
        self._on = True
        self.forwarded = 0  # messages handed to the server (for tests and the benchmark)
        # containment metrics: the state channel of each agent, the latest state of the served step
        self.followers, self.leaders = list(followers), list(leaders)
        self.W = None if hull_weights is None else np.asarray(hull_weights, dtype=float)
        self._agent_signals: dict[int, tuple[str, str]] = {}
        self._has: set[tuple[str, str]] = set()
        self._state_signal: str | None = None
        self._state_cids: dict[int, str] = {}
        self._latest: dict[str, tuple[int, np.ndarray]] = {}
        self._metric_ch: dict[tuple[str | None, str], object] = {}
        if self.followers and self.leaders:  # advertised from the start, like the log's channels
            names = [HULL_DISTANCE] + ([XI_NORM] if self._weights() is not None else [])
            for f in self.followers:
                for n in names:
                    self._metric(f, n)
            self._metric(None, HULL_DISTANCE_MAX)

    @classmethod
    def for_scenario(cls, s: Scenario, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT,
                     **kw) -> LiveView:
        """A live view that knows the scenario's followers, leaders and hull weights (Lemma 1)."""
        from cosim.build import build_graph

        return cls(host, port, followers=s.followers, leaders=s.leaders,
                   hull_weights=np.asarray(build_graph(s).hull_weights), name=f"cosim {s.name}", **kw)

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    @property
    def app_url(self) -> str:
        """The Foxglove app link that opens this connection."""
        return f"https://app.foxglove.dev/~/view?ds=foxglove-websocket&ds.url={self.url}"

    # ------------------------------------------------------------------ LogTap
    def on_channel(self, info: ChannelInfo) -> None:
        fg = self._foxglove
        schema = fg.Schema(name=info.schema_name, encoding=info.schema_encoding, data=info.schema_data)
        self._channels[info.id] = fg.Channel(info.topic, schema=schema, message_encoding=info.message_encoding,
                                             context=self._ctx, metadata=dict(info.metadata) or None)
        agent, signal = info.metadata.get("agent"), info.metadata.get("signal")
        if agent is not None and signal is not None:
            self._agent_signals[info.id] = (agent, signal)
            self._has.add((agent, signal))
            self._state_signal = None  # decided again once every channel is known

    def due(self) -> bool:
        if not self._on:
            return False
        now = time.monotonic()
        if now < self._next_due:
            return False
        self._next_due = now + self.period
        return True

    def on_message(self, channel_id: int, t_ns: int, data: bytes) -> None:
        if not self._on:
            return
        try:
            ch = self._channels.get(channel_id)
            if ch is not None:
                ch.log(data, log_time=int(t_ns))
                self.forwarded += 1
            if self.followers and self.leaders:
                self._track(channel_id, t_ns, data)
        except Exception as exc:  # noqa: BLE001 - a viewer must never stop the run: say so and go on
            self._disable(exc)

    def on_close(self) -> None:
        """The run's log is finished: stop serving new data (the server stays up until :meth:`stop`)."""
        self._on = False

    def stop(self) -> None:
        """Stop the server (idempotent)."""
        self._on = False
        server, self.server = self.server, None
        if server is not None:
            server.stop()

    def __enter__(self) -> LiveView:
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    # ------------------------------------------------------------------ containment metrics
    def _track(self, channel_id: int, t_ns: int, data: bytes) -> None:
        if self._state_signal is None:
            agents = self.followers + self.leaders
            self._state_signal = "x" if all((a, "x") in self._has for a in agents) else "y"
            self._state_cids = {cid: a for cid, (a, sig) in self._agent_signals.items()
                                if sig == self._state_signal}
        agent = self._state_cids.get(channel_id)
        if agent is None:
            return
        latest = self._latest
        latest[agent] = (t_ns, decode_sample(data)[1])
        # a step is complete when every agent's state of the same time has been served
        if len(latest) == len(self.followers) + len(self.leaders) and all(t == t_ns for t, _ in latest.values()):
            self._publish_metrics(t_ns)

    def _weights(self) -> np.ndarray | None:
        W = self.W
        return W if W is not None and W.shape == (len(self.followers), len(self.leaders)) else None

    def _publish_metrics(self, t_ns: int) -> None:
        latest = self._latest
        Xf = np.stack([latest[a][1] for a in self.followers])
        Xl = np.stack([latest[a][1] for a in self.leaders])
        dist, xi = containment_metrics(Xf, Xl, self._weights())
        t = t_ns / 1e9
        for i, f in enumerate(self.followers):
            self._metric(f, HULL_DISTANCE).log(encode_sample(t, dist[i:i + 1]), log_time=t_ns)
            if xi is not None:
                self._metric(f, XI_NORM).log(encode_sample(t, xi[i:i + 1]), log_time=t_ns)
        self._metric(None, HULL_DISTANCE_MAX).log(encode_sample(t, dist.max(keepdims=True)), log_time=t_ns)
        latest.clear()

    def _metric(self, agent: str | None, name: str):
        ch = self._metric_ch.get((agent, name))
        if ch is None:
            fg = self._foxglove
            schema = fg.Schema(name=SAMPLE_SCHEMA_NAME, encoding="protobuf", data=file_descriptor_set())
            meta = {"metric": name} | ({"agent": agent} if agent is not None else {})
            ch = fg.Channel(metric_topic(agent, name), schema=schema, message_encoding="protobuf",
                            context=self._ctx, metadata=meta)
            self._metric_ch[(agent, name)] = ch
        return ch

    def _disable(self, exc: BaseException) -> None:
        self._on = False
        print(f"cosim: warning: live view turned off ({type(exc).__name__}: {exc}); the run goes on",
              file=sys.stderr)

