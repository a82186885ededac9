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
count, step; then the payload (``count`` float64 for DATA, ``count`` bytes of UTF-8 for text kinds;
FAIL's is a JSON object, :class:`FailReport`). Every decoder checks the length against the header and
the kind, and raises :class:`ProtocolError` naming the kind and both lengths.
On the wire every message is followed by its 16-byte integrity tag (:mod:`cosim.runtime.integrity`,
added and checked by the transport; bound to the run's session nonce).
"""

from __future__ import annotations

import json
import re
import struct
from dataclasses import dataclass
from enum import IntEnum, StrEnum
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


_KINDS = frozenset(int(k) for k in Kind)


class ProtocolError(CosimError, RuntimeError):
    """A message that does not follow ``docs/PROTOCOL.md`` or a lifecycle step out of order."""


def _length_error(kind: str, got: int, want: int | str) -> ProtocolError:
    """A message whose length does not match its header (or its kind's fixed size)."""
    return ProtocolError(f"{kind} message of {got} bytes, expected {want}")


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
    raise _length_error("DATA", len(buf), f"{HEADER_SIZE + 8 * count} for {count} values")


def encode_control(kind: Kind, step: int, text: str = "") -> bytes:
    """GRANT / STOP / READY / FAIL: ``step`` and an optional UTF-8 text (JSON for READY)."""
    raw = text.encode()
    return _pack(MAGIC, VERSION, int(kind), len(raw), step) + raw


def _kind_name(kind: int) -> str:
    return Kind(kind).name if kind in _KINDS else f"kind {kind}"


def decode_text(buf: bytes) -> tuple[int, int, str]:
    """``(kind, step, text)`` of a text-carrying message (``count`` payload bytes, exactly)."""
    kind, count, step = decode_header(buf)
    if len(buf) != HEADER_SIZE + count:
        raise _length_error(_kind_name(kind), len(buf), HEADER_SIZE + count)
    return kind, step, bytes(buf[HEADER_SIZE:]).decode(errors="replace")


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
    if kind != Kind.HEARTBEAT:
        raise ProtocolError(f"expected a HEARTBEAT message, got {_kind_name(kind)}")
    if count != HEARTBEAT_COUNT:
        raise ProtocolError(f"HEARTBEAT message with count {count}, expected {HEARTBEAT_COUNT}")
    if len(buf) != HEADER_SIZE + _HB.size:
        raise _length_error("HEARTBEAT", len(buf), HEADER_SIZE + _HB.size)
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


_ACK_MIN = HEADER_SIZE + _ACK_SUB.size  # an ACK without timing pairs or records


def _ack_sub_header(buf: bytes) -> tuple[int, int, int, int]:
    """``(step, n_timing, n_rec, rec_len)`` of an ACK whose length matches its count and its
    sub-header (``count`` = 16 + 16 n_timing + 8 n_rec + 8 n_rec rec_len)."""
    kind, count, step = decode_header(buf)
    if kind != Kind.ACK:
        raise ProtocolError(f"expected an ACK message, got {_kind_name(kind)}")
    if len(buf) < _ACK_MIN:
        raise _length_error("ACK", len(buf), f"at least {_ACK_MIN} (header and sub-header)")
    nt, nr, rl, _ = _ACK_SUB.unpack_from(buf, HEADER_SIZE)
    need = _ACK_MIN + 16 * nt + 8 * nr + 8 * nr * rl
    if len(buf) != need or count != need - HEADER_SIZE:
        raise _length_error("ACK", len(buf), f"{need} (count {count}; {nt} timing pairs, {nr} records of {rl})")
    return step, nt, nr, rl


def ack_timing_count(buf: bytes) -> int:
    """n_timing of an ACK (the number of steps it covers: ``step - n_timing + 1 .. step``)."""
    return _ack_sub_header(buf)[1]


def decode_ack(buf: bytes) -> tuple[int, np.ndarray, np.ndarray, np.ndarray]:
    """``(last_step, timing (nt, 2), rec_steps (nr,), records (nr, rec_len))``."""
    step, nt, nr, rl = _ack_sub_header(buf)
    off = _ACK_MIN
    timing = np.frombuffer(buf, "<f8", 2 * nt, off).reshape(nt, 2)
    off += 16 * nt
    steps = np.frombuffer(buf, "<i8", nr, off)
    off += 8 * nr
    recs = np.frombuffer(buf, "<f8", nr * rl, off).reshape(nr, rl)
    return step, timing, steps, recs


def encode_json(kind: Kind, step: int, obj: Any) -> bytes:
    return encode_control(kind, step, json.dumps(obj, separators=(",", ":")))


# ------------------------------------------------------------------------------------ FAIL


class FailKind(StrEnum):
    """Why a node or host process sent FAIL (``docs/PROTOCOL.md`` section 6a): the ``kind`` field."""

    TERMINATED = "terminated"  # not an error: the plant's model ended the simulation at time ``t``
    DIVERGENCE = "divergence"  # a signal became non-finite (cosim's DivergenceError)
    PLANT_ERROR = "plant_error"  # the plant node's model or step failed
    LAW_ERROR = "law_error"  # the controller node's law failed
    PROTOCOL = "protocol"  # a received message broke the protocol (ProtocolError, SenderError)
    INTERRUPTED = "interrupted"  # Ctrl-C, SIGTERM
    PROCESS_ERROR = "process_error"  # the host process failed outside any node (its session, ...)
    ERROR = "error"  # anything else; also a kind this receiver does not know and a text payload


_FAIL_KINDS = {k.value: k for k in FailKind}


@dataclass(frozen=True)
class FailReport:
    """A FAIL message: ``kind``, ``step`` (the header's: the step being executed, -1 if unknown), the
    node or process at fault (``"controller 3"``, ``"worker-0"``; None for a text payload), the
    ``message`` (``"<ExceptionType>: <text>"``; the model's own message for ``terminated``) and, for
    ``terminated``, the simulated time ``t`` [s]."""

    kind: FailKind
    step: int
    node: str | None
    message: str
    t: float | None = None

    def text(self) -> str:
        """What the scheduler and the node say to the user: ``plant 3 failed at step 7: PlantError:
        ...``, ``terminated at t = 0.5: ...``, or a text payload as it came."""
        if self.kind is FailKind.TERMINATED:
            return f"terminated at t = {self.t!r}: {self.message}"
        if self.node is None:
            return self.message
        return f"{self.node} failed at step {self.step}: {self.message}"


def _type_names(exc: BaseException) -> set[str]:
    return {c.__name__ for c in type(exc).__mro__}


def failure_of(exc: BaseException, node: str, role: str | None, step: int) -> FailReport:
    """The FAIL of ``node`` (``role`` plant / controller, or None for the host process) failing with
    ``exc`` at ``step``. Exception types are told by name: a node process need not import the plant
    or lockstep packages to tell (``cosim.errors.PlantTerminated``, ``cosim.lockstep.DivergenceError``)."""
    names = _type_names(exc)
    message = f"{type(exc).__name__}: {exc}"
    if "PlantTerminated" in names and hasattr(exc, "t"):
        return FailReport(FailKind.TERMINATED, step, node, str(exc), float(exc.t))
    if "DivergenceError" in names:
        kind = FailKind.DIVERGENCE
    elif isinstance(exc, ProtocolError):
        kind = FailKind.PROTOCOL
    elif isinstance(exc, KeyboardInterrupt):
        kind = FailKind.INTERRUPTED
    elif role is None:
        kind = FailKind.PROCESS_ERROR
    else:
        kind = FailKind.PLANT_ERROR if role == "plant" else FailKind.LAW_ERROR
    return FailReport(kind, step, node, message)


def encode_fail(fail: FailReport) -> bytes:
    """FAIL: header step = ``fail.step``; payload the UTF-8 JSON object ``{"kind", "node", "message",
    "t"}`` (``t`` a number for ``terminated``, else null)."""
    t = fail.t if fail.kind is FailKind.TERMINATED else None
    obj = {"kind": fail.kind.value, "node": fail.node, "message": fail.message, "t": t}
    return encode_json(Kind.FAIL, fail.step, obj)


def decode_fail(buf: bytes) -> FailReport:
    """The :class:`FailReport` of a FAIL message. A payload that is not a JSON object (the text of
    earlier protocol-2 nodes, ``docs/PROTOCOL.md`` section 6a) is kind ``error`` with that text as
    its message; an unknown ``kind`` is ``error`` too (kinds may be added)."""
    kind, step, text = decode_text(buf)
    if kind != Kind.FAIL:
        raise ProtocolError(f"expected a FAIL message, got {_kind_name(kind)}")
    if not text.startswith("{"):
        return FailReport(FailKind.ERROR, step, None, text)
    try:
        obj = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ProtocolError(f"FAIL payload is not JSON: {exc}") from None
    fields = [obj.get(f) for f in ("kind", "node", "message")] if isinstance(obj, dict) else []
    if len(fields) != 3 or not all(isinstance(f, str) for f in fields):
        raise ProtocolError(f"FAIL payload {text[:120]!r}: expected an object with strings kind, node, message")
    fk, node, message = _FAIL_KINDS.get(str(fields[0]), FailKind.ERROR), str(fields[1]), str(fields[2])
    if fk is FailKind.TERMINATED:
        t = obj.get("t")
        if isinstance(t, bool) or not isinstance(t, int | float):
            raise ProtocolError(f"FAIL of kind terminated with t = {t!r}: expected the simulated time [s]")
        return FailReport(fk, step, node, message, float(t))
    return FailReport(fk, step, node, message)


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
    "FailKind",
    "FailReport",
    "ProtocolError",
    "VERSION",
    "ack_timing_count",
    "check_name",
    "decode_ack",
    "decode_data",
    "decode_fail",
    "decode_header",
    "decode_heartbeat",
    "decode_text",
    "encode_ack",
    "encode_control",
    "encode_data",
    "encode_fail",
    "encode_heartbeat",
    "encode_json",
    "failure_of",
    "node_name",
]
