"""A minimal Foxglove WebSocket client: connect, subscribe to every advertised channel, decode
``messageData`` with the advertised schema.

It offers the subprotocols ``foxglove.sdk.v1`` (what foxglove-sdk's server accepts) and
``foxglove.websocket.v1`` (the original name of the same protocol, spoken by older servers).

Used by the tests and ``bench/bench_live.py`` to be the viewer, and handy to check a live view
from a script. Needs the ``websockets`` package (``pip install -e ".[test]"``). Protocol summary:
the server sends JSON text frames (``serverInfo``, ``advertise`` with ``channels: [{id, topic,
encoding, schemaName, schema, schemaEncoding}]``, ``unadvertise``); the client sends
``{"op": "subscribe", "subscriptions": [{"id", "channelId"}]}``; data arrives in binary frames
``0x01 | uint32 subscription id | uint64 log time (ns) | payload`` (little-endian).
"""

from __future__ import annotations

import base64
import json
import re
import struct
import time
from dataclasses import dataclass, field
from typing import Any

SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
_MESSAGE_DATA = 0x01

__all__ = ["FoxgloveClient", "Received", "SUBPROTOCOLS"]


@dataclass
class Received:
    topic: str
    log_time: int
    message: Any  # a protobuf message, or a dict for JSON channels


@dataclass
class FoxgloveClient:
    url: str
    open_timeout: float = 30.0
    subprotocols: list[str] = field(default_factory=lambda: list(SUBPROTOCOLS))  # offered, in order
    channels: dict[int, dict] = field(default_factory=dict)
    _subs: dict[int, int] = field(default_factory=dict)  # subscription id -> channel id
    _classes: dict[int, Any] = field(default_factory=dict)
    _retries: dict[int, int] = field(default_factory=dict)

    def __post_init__(self) -> None:
        from websockets.sync.client import connect
        from websockets.typing import Subprotocol

        self._connection = connect(self.url, subprotocols=[Subprotocol(p) for p in self.subprotocols],
                                   open_timeout=self.open_timeout, max_size=None)
        self.ws = self._connection.__enter__()
        self.server_info: dict | None = None

    def close(self) -> None:
        self._connection.__exit__(None, None, None)

    def __enter__(self) -> FoxgloveClient:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _decoder(self, ch: dict):
        if ch["encoding"] == "json":
            return lambda b: json.loads(b)
        if ch["encoding"] != "protobuf":
            raise ValueError(f"{ch['topic']}: cannot decode encoding {ch['encoding']!r}")
        from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

        fds = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(ch["schema"]))
        pool = descriptor_pool.DescriptorPool()
        for fd in fds.file:
            pool.Add(fd)
        cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(ch["schemaName"]))
        return cls.FromString

    def _handle_text(self, text: str) -> None:
        msg = json.loads(text)
        op = msg.get("op")
        if op == "serverInfo":
            self.server_info = msg
        elif op == "advertise":
            new = []
            for ch in msg["channels"]:
                self.channels[ch["id"]] = ch
                self._classes[ch["id"]] = self._decoder(ch)
                sub = len(self._subs) + 1
                self._subs[sub] = ch["id"]
                new.append({"id": sub, "channelId": ch["id"]})
            if new:
                self.ws.send(json.dumps({"op": "subscribe", "subscriptions": new}))
        elif op == "status" and "unknown channel" in str(msg.get("message", "")).lower():
            # the server advertised a channel it had not finished registering when our subscribe came
            # (seen with channels created while a client is connected): subscribe again, a few times
            m = re.search(r"unknown channel(?: id)?:?\s*(\d+)", msg["message"], re.IGNORECASE)
            cid = int(m.group(1)) if m else None
            if cid in self.channels and self._retries.get(cid, 0) < 3:
                self._retries[cid] = self._retries.get(cid, 0) + 1
                time.sleep(0.05)
                sub = len(self._subs) + 1
                self._subs[sub] = cid
                self.ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": sub, "channelId": cid}]}))
        elif op == "unadvertise":
            for cid in msg.get("channelIds", []):
                self.channels.pop(cid, None)

    def receive(self, timeout: float) -> Received | None:
        """The next decoded message (subscribing to channels as they are advertised), or None when
        nothing arrives within ``timeout`` seconds or the server closed the connection."""
        from websockets.exceptions import ConnectionClosed

        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            try:
                frame = self.ws.recv(timeout=left)
            except (TimeoutError, ConnectionClosed):
                return None
            if isinstance(frame, str):
                self._handle_text(frame)
                continue
            if frame[0] != _MESSAGE_DATA:
                continue
            sub, log_time = struct.unpack_from("<IQ", frame, 1)
            cid = self._subs.get(sub)
            if cid is None or cid not in self.channels:
                continue
            return Received(self.channels[cid]["topic"], log_time, self._classes[cid](frame[13:]))
