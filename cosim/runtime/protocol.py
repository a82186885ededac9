"""The cosim wire protocol: key space, message encoding and the node lifecycle.

Normative description: ``docs/PROTOCOL.md`` (a non-Python plant or a piece of hardware can join a
run by following it). This module is the reference implementation; it imports no zenoh.

Key space (``R`` = the run id, unique per run)::

    cosim/R/config                      queryable (scheduler): the run configuration, JSON
    cosim/R/alive/<role>/<agent>        liveliness tokens (role: plant | controller | worker | scheduler)
    cosim/R/agent/<i>/y                 DATA  plant i -> controller i        (measured output y_i(t_k))
    cosim/R/agent/<i>/u                 DATA  controller i -> plant i        (command u_i(t_k))
    cosim/R/agent/<i>/v                 DATA  controller i -> out-neighbours (exchanged value v_i(t_k))
    cosim/R/analysis/<i>/x              DATA  plant i -> analysis only       (true state, optional)
    cosim/R/ctl/grant                   GRANT scheduler -> nodes
    cosim/R/ctl/stop                    STOP  scheduler -> nodes
    cosim/R/node/<role>/<agent>         READY | ACK | FAIL               node -> scheduler
    cosim/R/node/process/<name>         HEARTBEAT | FAIL                 host process -> scheduler
    cosim/R/alive/process/<name>        liveliness token of a host process

Every message: a 16-byte little-endian header ``<2sBBIq`` = magic ``b"cz"``, version (2), kind,
count, step; then the payload (``count`` float64 for DATA, ``count`` bytes of UTF-8 for text kinds).
On the wire every message is followed by its 16-byte integrity tag (:mod:`cosim.runtime.integrity`,
added and checked by the transport; bound to the run's session nonce).
"""

from __future__ import annotations

import json
import re
import struct
from enum import IntEnum
from typing import Any

import numpy as np

from cosim.errors import CosimError

VERSION = 2  # protocol 2: mandatory tags bound to a session nonce, CONFIG challenge, heartbeat seq
MAGIC = b"cz"
HEADER = struct.Struct("<2sBBIq")
HEADER_SIZE = HEADER.size  # 16
_SAFE = re.compile(r"^[A-Za-z0-9_.\-]+$")


class Kind(IntEnum):
    DATA = 1
    GRANT = 2
    STOP = 3
    READY = 4
    ACK = 5
    HEARTBEAT = 6
    FAIL = 7
    CONFIG = 8
    REJECT = 9  # issue 9: messages a node dropped (integrity check), JSON [{key, sender, reason, count}]


#: FAIL text of a plant whose model asked to end the simulation (an FMU's terminateSimulation):
#: ``"terminated at t = " + repr(t) + ": " + message``; the scheduler ends the run cleanly at that step.
TERMINATED_PREFIX = "terminated at t ="


class ProtocolError(CosimError, RuntimeError):
    """A message that does not follow ``docs/PROTOCOL.md`` or a lifecycle step out of order."""


# ------------------------------------------------------------------------------------ key space


def check_name(what: str, name: str) -> str:
    name = str(name)
    if not _SAFE.match(name):
        raise ProtocolError(f"{what} {name!r}: only letters, digits, '_', '.', '-' may appear in a key")
    return name


class Keys:
    """The key expressions of one run (``cosim/<run_id>/...``)."""

    def __init__(self, run_id: str) -> None:
        self.run_id = check_name("run id", run_id)
        self.root = f"cosim/{self.run_id}"
        self.config = f"{self.root}/config"
        self.grant = f"{self.root}/ctl/grant"
        self.stop = f"{self.root}/ctl/stop"
        self.ctl = f"{self.root}/ctl/*"
        self.alive_all = f"{self.root}/alive/**"
        self.node_all = f"{self.root}/node/**"
        self.all = f"{self.root}/**"

    def y(self, agent: str) -> str:
        return f"{self.root}/agent/{agent}/y"

    def u(self, agent: str) -> str:
        return f"{self.root}/agent/{agent}/u"

    def v(self, agent: str) -> str:
        return f"{self.root}/agent/{agent}/v"

    def x(self, agent: str) -> str:
        return f"{self.root}/analysis/{agent}/x"

    def alive(self, role: str, agent: str) -> str:
        return f"{self.root}/alive/{role}/{agent}"

    def node(self, role: str, agent: str) -> str:
        return f"{self.root}/node/{role}/{agent}"

    def parse_node(self, key: str) -> tuple[str, str]:
        """``(role, agent)`` of a ``.../alive/<role>/<agent>`` or ``.../node/<role>/<agent>`` key."""
        parts = key.split("/")
        if len(parts) < 5 or parts[0] != "cosim" or parts[1] != self.run_id:
            raise ProtocolError(f"key {key!r} is not a node key of run {self.run_id}")
        return parts[3], parts[4]


def node_name(role: str, agent: str) -> str:
    """How messages and errors name a node: ``"controller 3"``."""
    return f"{role} {agent}"


# ------------------------------------------------------------------------------------ encoding

_pack = HEADER.pack
_unpack_from = HEADER.unpack_from


def encode_data(step: int, values: np.ndarray) -> bytes:
    """DATA: the float64 vector ``values`` valid at t_k = k * h (``step`` = k)."""
    return _pack(MAGIC, VERSION, 1, values.shape[0], step) + values.tobytes()


def decode_header(buf: bytes) -> tuple[int, int, int]:
    """``(kind, count, step)``; raises :class:`ProtocolError` on a foreign or newer message."""
    if len(buf) < HEADER_SIZE:
        raise ProtocolError(f"message of {len(buf)} bytes is shorter than the {HEADER_SIZE}-byte header")
    magic, version, kind, count, step = _unpack_from(buf)
    if magic != MAGIC:
        raise ProtocolError(f"message with magic {magic!r}, expected {MAGIC!r}")
    if version != VERSION:
        raise ProtocolError(f"speaks protocol {version}, this run protocol {VERSION}")
    return kind, count, step


_DATA = int(Kind.DATA)


def decode_data(buf: bytes) -> tuple[int, np.ndarray]:
    """``(step, values)`` of a DATA message."""
    n = len(buf)
    if n >= HEADER_SIZE:  # the hot path: one unpack, plain int comparisons
        magic, version, kind, count, step = _unpack_from(buf)
        if kind == _DATA and magic == MAGIC and version == VERSION and n == HEADER_SIZE + 8 * count:
            return step, np.frombuffer(buf, "<f8", count, HEADER_SIZE)
    kind, count, step = decode_header(buf)  # raises for a short, foreign or newer message
    if kind != Kind.DATA:
        raise ProtocolError(f"expected a DATA message, got kind {kind}")
    raise ProtocolError(f"DATA message of {len(buf)} bytes for {count} values")


def encode_control(kind: Kind, step: int, text: str = "") -> bytes:
    """GRANT / STOP / READY / FAIL: ``step`` and an optional UTF-8 text (JSON for READY)."""
    raw = text.encode()
    return _pack(MAGIC, VERSION, int(kind), len(raw), step) + raw


def decode_text(buf: bytes) -> tuple[int, int, str]:
    """``(kind, step, text)`` of a text-carrying message."""
    kind, count, step = decode_header(buf)
    return kind, step, bytes(buf[HEADER_SIZE : HEADER_SIZE + count]).decode(errors="replace")


_HB = struct.Struct("<dQ")
HEARTBEAT_COUNT = 2  # count of a HEARTBEAT: two 8-byte fields


def encode_heartbeat(step: int, busy_s: float, seq: int) -> bytes:
    """HEARTBEAT: ``step`` = the sender's last completed step (-1 before its first); payload ``<dQ``:
    seconds it has been computing without finishing (0 while it waits for input), then ``seq``, from 1
    and strictly increasing per sender within a session (a replayed heartbeat is told by it)."""
    return _pack(MAGIC, VERSION, int(Kind.HEARTBEAT), HEARTBEAT_COUNT, step) + _HB.pack(busy_s, seq)


def decode_heartbeat(buf: bytes) -> tuple[int, float, int]:
    """``(last completed step, busy seconds, seq)`` of a HEARTBEAT message."""
    kind, count, step = decode_header(buf)
    if kind != Kind.HEARTBEAT or count != HEARTBEAT_COUNT or len(buf) != HEADER_SIZE + _HB.size:
        raise ProtocolError("malformed HEARTBEAT message")
    busy, seq = _HB.unpack_from(buf, HEADER_SIZE)
    return step, busy, seq


_ACK_SUB = struct.Struct("<IIII")


def encode_ack(last_step: int, timing: np.ndarray, rec_steps: np.ndarray, records: np.ndarray) -> bytes:
    """ACK: the node completed every step up to ``last_step`` (inclusive).

    Payload: ``<IIII`` = n_timing, n_rec, rec_len, 0; then ``timing`` as n_timing x 2 float64
    (for steps last_step - n_timing + 1 .. last_step: wall-clock end [Unix s], compute [s]); then
    n_rec int64 step numbers and n_rec x rec_len float64 records (the node's recorded signals at
    those steps, in the layout announced by its READY message). ``count`` = payload bytes.
    """
    nt = timing.shape[0]
    nr = rec_steps.shape[0]
    rl = records.shape[1] if records.ndim == 2 and nr else 0
    body = (
        _ACK_SUB.pack(nt, nr, rl, 0)
        + np.ascontiguousarray(timing, "<f8").tobytes()
        + np.ascontiguousarray(rec_steps, "<i8").tobytes()
        + (np.ascontiguousarray(records, "<f8").tobytes() if rl else b"")
    )
    return _pack(MAGIC, VERSION, int(Kind.ACK), len(body), last_step) + body


def ack_timing_count(buf: bytes) -> int:
    """n_timing of an ACK (the number of steps it covers: ``step - n_timing + 1 .. step``)."""
    kind, count, step = decode_header(buf)
    if kind != Kind.ACK or len(buf) < HEADER_SIZE + _ACK_SUB.size:
        raise ProtocolError("malformed ACK message")
    return _ACK_SUB.unpack_from(buf, HEADER_SIZE)[0]


def decode_ack(buf: bytes) -> tuple[int, np.ndarray, np.ndarray, np.ndarray]:
    """``(last_step, timing (nt, 2), rec_steps (nr,), records (nr, rec_len))``."""
    kind, count, step = decode_header(buf)
    if kind != Kind.ACK:
        raise ProtocolError(f"expected an ACK message, got kind {kind}")
    off = HEADER_SIZE
    nt, nr, rl, _ = _ACK_SUB.unpack_from(buf, off)
    off += _ACK_SUB.size
    need = off + 16 * nt + 8 * nr + 8 * nr * rl
    if len(buf) != need:
        raise ProtocolError(f"ACK message of {len(buf)} bytes, expected {need}")
    timing = np.frombuffer(buf, "<f8", 2 * nt, off).reshape(nt, 2)
    off += 16 * nt
    steps = np.frombuffer(buf, "<i8", nr, off)
    off += 8 * nr
    recs = np.frombuffer(buf, "<f8", nr * rl, off).reshape(nr, rl)
    return step, timing, steps, recs


def encode_json(kind: Kind, step: int, obj: Any) -> bytes:
    return encode_control(kind, step, json.dumps(obj, separators=(",", ":")))


# ------------------------------------------------------------------------------------ lifecycle


class Phase(IntEnum):
    """The node lifecycle, in order (``docs/PROTOCOL.md``, section Lifecycle)."""

    LAUNCHED = 0  # process up, Zenoh session open
    CONFIGURED = 1  # configuration fetched, plant / law built, subscriptions declared
    ALIVE = 2  # liveliness token declared
    READY = 3  # READY sent; waiting for the first GRANT
    STEPPING = 4  # executing granted steps k = 0, 1, ...
    DONE = 5  # every step of the run executed, final ACK sent
    STOPPED = 6  # STOP received; resources released
    FAILED = 7  # an error: FAIL sent (if possible), resources released


_ALLOWED = {
    Phase.LAUNCHED: {Phase.CONFIGURED},
    Phase.CONFIGURED: {Phase.ALIVE},
    Phase.ALIVE: {Phase.READY},
    Phase.READY: {Phase.STEPPING},
    Phase.STEPPING: {Phase.DONE},
    Phase.DONE: set(),
}


class Lifecycle:
    """Enforces the order of :class:`Phase`. STOP and FAIL may follow any phase; nothing follows
    them (a failed or stopped node is broken: only releasing resources is left)."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.phase = Phase.LAUNCHED

    def to(self, phase: Phase) -> None:
        cur = self.phase
        if cur in (Phase.STOPPED, Phase.FAILED):
            if phase in (Phase.STOPPED, Phase.FAILED):
                return
            raise ProtocolError(f"node {self.name}: {phase.name} after {cur.name}")
        if phase in (Phase.STOPPED, Phase.FAILED) or phase in _ALLOWED[cur]:
            self.phase = phase
            return
        raise ProtocolError(f"node {self.name}: lifecycle step {phase.name} not allowed in {cur.name}")


__all__ = [
    "HEADER",
    "HEADER_SIZE",
    "HEARTBEAT_COUNT",
    "Keys",
    "Kind",
    "Lifecycle",
    "MAGIC",
    "Phase",
    "ProtocolError",
    "VERSION",
    "ack_timing_count",
    "check_name",
    "decode_ack",
    "decode_data",
    "decode_header",
    "decode_heartbeat",
    "decode_text",
    "encode_ack",
    "encode_control",
    "encode_data",
    "encode_heartbeat",
    "encode_json",
    "node_name",
]
