"""Options of one check (``cosim protocol check``'s command line)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any


@dataclass
class CheckOptions:
    listen: str | None = None  # the checker's hub endpoint (default tcp/127.0.0.1:<free port>)
    connect: tuple[str, ...] = ()  # endpoints the checker's session connects to (a device's router)
    window: int = 16
    ack_every: int = 4
    every: int | None = None  # log decimation (default: the scenario's)
    startup_timeout_s: float = 60.0  # for the node to fetch CONFIG and send READY
    progress_timeout_s: float = 30.0  # longest wait for the node's next ACK (a hang guard)
    leave_timeout_s: float = 10.0  # for the node to leave after STOP or the scheduler's disappearance
    hold_s: float = 0.3  # quiet periods: before the first GRANT, and with the grant held
    heartbeat_late_s: float = 1.0  # how much longer than the machine's own measured silence a heartbeat gap may be
    rtol: float = 1e-9
    atol: float = 1e-12
    node_cmd: str | None = None  # a command that starts the node under test ({run_id} {endpoint} ...)
    ends: tuple[str, ...] = ("stop",)  # one session per entry: "stop" or "vanish"
    announce: Any = None  # callable(text): how to tell the user to start the node (None: silent)


__all__ = ["CheckOptions"]
