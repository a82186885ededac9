"""``cosim serve LOG``: play a finished (or truncated) log to Foxglove at a chosen speed.

The log's channels are served as they are (same topics, schemas and bytes), through the same
:class:`~cosim.live.server.LiveView` as a live run: one recorded step per display period, events
always. A log without ``/metrics/...`` channels gets them computed for each served step.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from pathlib import Path

from foxglove.websocket import ServerListener

from cosim.live.server import DEFAULT_HOST, DEFAULT_PORT, DEFAULT_RATE_HZ, LiveView
from cosim.log.writer import EVENTS_TOPIC, LOG_TOPIC, METRICS_PREFIX, ChannelInfo

__all__ = ["serve_log"]


class _FirstSubscriber(ServerListener):
    """foxglove ServerListener: sets an event when a client subscribes to a channel."""

    def __init__(self) -> None:
        self.event = threading.Event()

    def on_subscribe(self, client, channel) -> None:
        self.event.set()


def serve_log(path: str | Path, *, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT, speed: float = 1.0,
              rate_hz: float = DEFAULT_RATE_HZ, wait_s: float = 0.0,
              on_ready: Callable[[LiveView], None] | None = None) -> dict:
    """Serve the log at ``path`` on ``ws://host:port``; simulation time runs ``speed`` times real
    time (0: as fast as possible). Waits up to ``wait_s`` seconds for a client to subscribe before
    playing. Returns ``{"steps", "messages", "wall_s"}``."""
    from mcap.reader import make_reader

    from cosim.analysis.containment import _hull_weights, roles
    from cosim.log import read_log

    path = Path(path)
    rl = read_log(path)
    followers, leaders, _ = roles(rl)
    has_metrics = any(t.startswith(METRICS_PREFIX + "/") for t in rl.topics)
    W = None if has_metrics else _hull_weights(rl, followers, leaders)[0]
    listener = _FirstSubscriber()
    view = LiveView(host, port, rate_hz=rate_hz, followers=() if has_metrics else followers,
                    leaders=() if has_metrics else leaders, hull_weights=W, name=f"cosim {path.name}",
                    listener=listener)
    try:
        always = set()
        with open(path, "rb") as f:
            reader = make_reader(f)
            summary = reader.get_summary()
            if summary is not None:  # advertise every channel before a viewer connects
                for cid, ch in sorted(summary.channels.items()):
                    sc = summary.schemas.get(ch.schema_id)
                    view.on_channel(ChannelInfo(cid, ch.topic, ch.message_encoding, sc.name if sc else "",
                                                sc.encoding if sc else "", sc.data if sc else b"",
                                                dict(ch.metadata)))
                    if ch.topic in (EVENTS_TOPIC, LOG_TOPIC):
                        always.add(cid)
            if on_ready is not None:
                on_ready(view)
            if wait_s > 0:
                listener.event.wait(wait_s)
            wall0 = time.monotonic()
            t_first = None
            current, forward, steps, sent = None, False, 0, 0
            for _schema, ch, msg in reader.iter_messages(log_time_order=True):
                if ch.id not in view._channels:  # truncated file without a summary: declare on first use
                    sc = _schema
                    view.on_channel(ChannelInfo(ch.id, ch.topic, ch.message_encoding, sc.name if sc else "",
                                                sc.encoding if sc else "", sc.data if sc else b"",
                                                dict(ch.metadata)))
                    if ch.topic in (EVENTS_TOPIC, LOG_TOPIC):
                        always.add(ch.id)
                t = msg.log_time
                if t != current:
                    current = t
                    t_first = t if t_first is None else t_first
                    if speed > 0:
                        delay = wall0 + (t - t_first) * 1e-9 / speed - time.monotonic()
                        if delay > 0:
                            time.sleep(delay)
                    forward = view.due()
                    steps += forward
                if forward or ch.id in always:
                    view.on_message(ch.id, t, msg.data)
                    sent += 1
        return {"steps": int(steps), "messages": int(sent), "wall_s": time.monotonic() - wall0}
    finally:
        view.stop()
