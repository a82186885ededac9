"""The run log writer: one MCAP file per run (see ``docs/ARCHITECTURE.md``, section Log).

Only observers (the recorder, the in-process runner's logging step) use this module.
"""

from __future__ import annotations

import hashlib
import json
import time
import traceback
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any, Literal, Protocol

import numpy as np
from mcap.writer import CompressionType, Writer

from ._fast_chunk import install as install_fast_chunks
from ._fast_chunk import sample_writer
from .schema import (
    _T_PACK,  # private to schema: the hot path packs (tag, t) itself
    EVENT_SCHEMA_NAME,
    SAMPLE_SCHEMA_NAME,
    TIMING_SCHEMA_NAME,
    encode_timing,
    event_schema_bytes,
    file_descriptor_set,
    sample_value_prefix,
)

LOG_FORMAT = "1"
TIMING_TOPIC = "/run/timing"
EVENTS_TOPIC = "/run/events"
LOG_TOPIC = "/run/log"  # the events again, as foxglove.Log (Foxglove's Log panel)
METRICS_PREFIX = "/metrics"
RUN_METADATA = "cosim.run"
SUMMARY_METADATA = "cosim.summary"
SCENARIO_ATTACHMENT = "scenario.toml"
DEFAULT_CHUNK_SIZE = 128 * 1024  # uncompressed bytes per chunk
SCENARIO_DIGEST_KEY = "scenario_sha256"  # run metadata: the attached scenario's digest (checked on read)
DESIGN_ATTACHMENT = "design.json"

_F8 = np.dtype(np.float64)


def _pkg_version(name: str) -> str:
    try:
        return version(name)
    except PackageNotFoundError:
        return "unknown"


def _json_default(o: Any) -> Any:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, (set, tuple)):
        return list(o)
    if isinstance(o, Path):
        return str(o)
    return repr(o)


def to_json(obj: Any, **kw: Any) -> str:
    """``json.dumps`` that also takes numpy arrays/scalars (as lists/numbers)."""
    return json.dumps(obj, default=_json_default, **kw)


def agent_topic(agent: str, signal: str) -> str:
    return f"/agent/{agent}/{signal}"


def metric_topic(agent: str | None, name: str) -> str:
    """``/metrics/<agent>/<name>`` (per follower) or ``/metrics/<name>`` (run-wide)."""
    return f"{METRICS_PREFIX}/{agent}/{name}" if agent is not None else f"{METRICS_PREFIX}/{name}"


# event kind -> foxglove.LogLevel member (values: Unknown 0, Debug 1, Info 2, Warning 3, Error 4, Fatal 5)
_LOG_LEVELS = {"debug": "Debug", "info": "Info", "stop": "Info", "warning": "Warning", "fault": "Error",
               "error": "Error", "manipulator": "Info"}


@dataclass(frozen=True)
class ChannelInfo:
    """What a tap needs to advertise a channel exactly as the log declares it."""

    id: int
    topic: str
    message_encoding: str
    schema_name: str
    schema_encoding: str
    schema_data: bytes
    metadata: dict[str, str]


class LogTap(Protocol):
    """An observer of the writer (the live view): sees every channel, and the messages of the steps
    it asks for. It must never block or raise into the run."""

    def on_channel(self, info: ChannelInfo) -> None: ...
    def on_message(self, channel_id: int, t_ns: int, data: bytes) -> None: ...
    def due(self) -> bool: ...  # forward the next recorded step? (its own display rate)
    def on_close(self) -> None: ...


class RunLogWriter:
    """Write one run to an MCAP file; use as a context manager.

    Parameters
    ----------
    path
        The ``.mcap`` file to create (parent directories are created).
    run_meta
        Written at once as metadata ``cosim.run`` (values are converted with ``str``). Recommended
        keys: ``run_id``, ``mode`` (``inprocess`` | ``distributed``), ``h_ns``, ``steps``,
        ``log_every`` (record every n-th macro step; 1 = every step), ``t_end_ns``, ``law``.
        ``log_format``, ``writer`` and package versions are added.
    scenario_text, design
        Attached as ``scenario.toml`` (application/toml) and ``design.json`` (application/json).
    chunk_size
        Uncompressed bytes per chunk (default 128 KiB: as fast as 1 MiB, and a full disk or a crash of
        the writing process loses at most the chunk in progress); :meth:`flush` closes it early.
    compression
        ``"zstd"`` (default), ``"lz4"`` or ``"none"``.
    fast_chunks
        Serialize chunk records with :mod:`cosim.log._fast_chunk` (same bytes, ~2x faster);
        False uses mcap's stock chunk builder.
    flush_every_s
        If set, :meth:`write_timing` closes the chunk in progress when this much wall-clock time
        passed since the last flush (bounds the loss on a crash in real-time runs); 0 flushes at every
        :meth:`write_timing` (every recorded step is on disk before the next step runs).
    tap
        A :class:`LogTap` (the live view, :mod:`cosim.live`): told every channel, and fed the
        messages of one recorded step whenever its ``due()`` says so (asked once per step, at
        :meth:`write_timing`), the timing of that step, and every event. The log is the same with
        or without a tap.
    on_finish
        Callables ``f(writer)`` run when the file is finished, before its summary: they may add
        channels and messages (the containment metrics, :mod:`cosim.analysis.metrics`). One that
        raises is reported as a ``warning`` event; the file is finished either way.

    Timestamps: ``log_time = publish_time = t_ns`` (integer simulation nanoseconds).

    The file is always finished (summary section, footer) on leaving the ``with`` block; when the
    block raises, an ``error`` event with the exception is written first and the exception
    propagates.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        run_meta: Mapping[str, Any],
        scenario_text: str | None = None,
        design: Mapping[str, Any] | None = None,
        chunk_size: int = DEFAULT_CHUNK_SIZE,
        compression: str = "zstd",
        flush_every_s: float | None = None,
        fast_chunks: bool = True,
        tap: LogTap | None = None,
        on_finish: Sequence[Callable[[RunLogWriter], None]] = (),
    ) -> None:
        comp = {
            "zstd": CompressionType.ZSTD,
            "lz4": CompressionType.LZ4,
            "none": CompressionType.NONE,
            "": CompressionType.NONE,
        }.get(str(compression).lower())
        if comp is None:
            raise ValueError(f"compression {compression!r}: use 'zstd', 'lz4' or 'none'")
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._stream = open(self.path, "wb")
        self._closed = False
        self._summary: dict[str, Any] | None = None
        self._channels: dict[tuple[str, str], int] = {}
        self._last_t_ns = 0
        self._flush_every_s = flush_every_s
        self._last_flush = time.monotonic()
        self._tap = tap
        self._on_finish = list(on_finish)
        self._live_on = False  # forward the samples of the step being written to the tap
        self._live_t: int | None = None  # time of the step being forwarded (None: the next one)
        self._live_last: int | None = None  # time of the step forwarded last
        self._schemas: dict[int, tuple[str, str, bytes]] = {}
        self._metric_channels: dict[tuple[str | None, str], int] = {}
        try:
            self._w = Writer(self._stream, chunk_size=int(chunk_size), compression=comp)
            self.fast_chunks = fast_chunks and install_fast_chunks(self._w)
            self._w.start(
                profile="", library=f"cosim/{_pkg_version('cosim')} mcap-python/{_pkg_version('mcap')}"
            )
            meta = {str(k): str(v) for k, v in run_meta.items()}
            meta.setdefault("log_format", LOG_FORMAT)
            if scenario_text is not None:
                meta.setdefault(SCENARIO_DIGEST_KEY, hashlib.sha256(scenario_text.encode()).hexdigest())
            meta.setdefault("writer", "cosim.log.RunLogWriter")
            for pkg in ("cosim", "mcap", "numpy"):
                meta.setdefault(f"version.{pkg}", _pkg_version(pkg))
            self._w.add_metadata(RUN_METADATA, meta)
            created = time.time_ns()
            if scenario_text is not None:
                self._w.add_attachment(
                    created, 0, SCENARIO_ATTACHMENT, "application/toml", scenario_text.encode()
                )
            if design is not None:
                self._w.add_attachment(
                    created, 0, DESIGN_ATTACHMENT, "application/json", to_json(design, indent=1).encode()
                )
            fds = file_descriptor_set()
            self._sample_schema = self._schema(SAMPLE_SCHEMA_NAME, "protobuf", fds)
            self._timing_schema = self._schema(TIMING_SCHEMA_NAME, "protobuf", fds)
            self._event_schema = self._schema(EVENT_SCHEMA_NAME, "jsonschema", event_schema_bytes())
            from foxglove.messages import Log as _FoxgloveLog

            fox = _FoxgloveLog.get_schema()
            self._log_schema = self._schema(fox.name, fox.encoding, bytes(fox.data))
            self._timing_ch = self._register(TIMING_TOPIC, "protobuf", self._timing_schema)
            self._events_ch = self._register(EVENTS_TOPIC, "json", self._event_schema)
            self._log_ch = self._register(LOG_TOPIC, "protobuf", self._log_schema)
            # make the header, metadata and attachments durable before the run starts
            self._w.flush()
        except BaseException:
            self._stream.close()
            raise

    # ------------------------------------------------------------------ context manager
    def __enter__(self) -> RunLogWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> Literal[False]:
        if exc is not None and not self._closed:
            try:
                kind = "stop" if isinstance(exc, KeyboardInterrupt) else "error"
                self.event(
                    self._last_t_ns,
                    kind,
                    f"{exc_type.__name__}: {exc}",
                    exception=exc_type.__name__,
                    traceback="".join(traceback.format_exception(exc_type, exc, tb))[-4000:],
                )
            except Exception:  # noqa: BLE001 - finishing the file matters more
                pass
        self.close()
        return False

    # ------------------------------------------------------------------ channels and messages
    def _schema(self, name: str, encoding: str, data: bytes) -> int:
        sid = self._w.register_schema(name, encoding, data)
        self._schemas[sid] = (name, encoding, data)
        return sid

    def _register(self, topic: str, message_encoding: str, schema_id: int,
                  metadata: dict[str, str] | None = None) -> int:
        cid = self._w.register_channel(topic, message_encoding, schema_id, metadata or {})
        if self._tap is not None:
            name, enc, data = self._schemas[schema_id]
            self._tap.on_channel(ChannelInfo(cid, topic, message_encoding, name, enc, data, dict(metadata or {})))
        return cid

    def channel(self, agent: str, signal: str) -> int:
        """The channel id of ``/agent/<agent>/<signal>`` (registered on first use)."""
        key = (str(agent), str(signal))
        cid = self._channels.get(key)
        if cid is None:
            self._check_open()
            cid = self._register(agent_topic(*key), "protobuf", self._sample_schema,
                                 {"agent": key[0], "signal": key[1]})
            self._channels[key] = cid
        return cid

    def write_sample(self, channel_id: int, t_ns: int, values: np.ndarray | Sequence[float] | float) -> None:
        """One ``cosim.Sample`` (``t = t_ns / 1e9``, ``value = values`` flattened, float64)."""
        if type(values) is not np.ndarray or values.dtype is not _F8:
            values = np.asarray(values, dtype=np.float64)
        if values.ndim != 1:
            values = values.reshape(-1)
        data = _T_PACK(9, t_ns / 1e9) + sample_value_prefix(values.shape[0]) + values.tobytes()
        self._w.add_message(channel_id, t_ns, data, t_ns)
        self._last_t_ns = t_ns
        if self._live_on:
            self._live_sample(channel_id, t_ns, data)

    def _live_sample(self, channel_id: int, t_ns: int, data: bytes) -> None:
        # one step per due(): the first sample after arming fixes the step, a later one disarms
        if self._live_t is None:
            self._live_t = self._live_last = t_ns
        elif t_ns != self._live_t:
            self._live_on = False
            return
        self._tap.on_message(channel_id, t_ns, data)  # type: ignore[union-attr]

    def _live_step_end(self, t_ns: int, timing: bytes) -> None:
        tap = self._tap
        if t_ns == self._live_last:  # the timing of the step whose samples were forwarded
            tap.on_message(self._timing_ch, t_ns, timing)  # type: ignore[union-attr]
        if tap.due():  # type: ignore[union-attr]
            self._live_on, self._live_t = True, None

    def metric_channel(self, agent: str | None, name: str) -> int:
        """The channel id of ``/metrics/<agent>/<name>`` (``cosim.Sample``; registered on first use)."""
        key = (None if agent is None else str(agent), str(name))
        cid = self._metric_channels.get(key)
        if cid is None:
            self._check_open()
            meta = {"metric": key[1]} | ({"agent": key[0]} if key[0] is not None else {})
            cid = self._register(metric_topic(*key), "protobuf", self._sample_schema, meta)
            self._metric_channels[key] = cid
        return cid

    def sample_writer(self, channel_id: int, dim: int) -> Callable[[int, Sequence[float]], None]:
        """``write(t_ns, values)`` for one channel of ``dim`` values: the recorders' hot path.

        Writes the same message as :meth:`write_sample` from a tuple or array of floats, with the record
        packed by one precompiled ``struct`` when the fast chunk builder is installed.
        """
        self._check_open()
        fast = sample_writer(self._w, channel_id, int(dim)) if self.fast_chunks else None
        if fast is None:
            return lambda t_ns, values: self.write_sample(channel_id, t_ns, values)

        def write(t_ns: int, values: Sequence[float]) -> None:
            if self._live_on:  # a step the live view forwards: the general path hands it the message bytes
                self.write_sample(channel_id, t_ns, values)
                return
            fast(t_ns, values)
            self._last_t_ns = t_ns

        return write

    def write_timing(self, t_ns: int, step: int, wall: float, compute: float, lateness: float) -> None:
        """One ``cosim.Timing`` on ``/run/timing``.

        ``wall``: wall-clock seconds since the run started, when step ``step`` finished;
        ``compute``: wall-clock seconds the step took; ``lateness``: seconds behind the real-time
        schedule (> 0 is an overrun; 0 in as-fast-as-possible runs).
        """
        timing = encode_timing(step, t_ns / 1e9, wall, compute, lateness)
        self._w.add_message(self._timing_ch, t_ns, timing, t_ns)
        self._last_t_ns = t_ns
        if self._tap is not None:
            self._live_step_end(t_ns, timing)
        if self._flush_every_s is not None:
            now = time.monotonic()
            if now - self._last_flush >= self._flush_every_s:
                self.flush()

    def event(self, t_ns: int, kind: str, message: str, **fields: Any) -> None:
        """A JSON event on ``/run/events``: ``{"t", "t_ns", "kind", "message", **fields}``, and the
        same event as a ``foxglove.Log`` on ``/run/log`` (level from the kind: info/stop INFO,
        warning WARNING, fault/error ERROR; name = the node, the agent, else ``cosim``).

        Kinds used by cosim: ``fault``, ``warning``, ``error``, ``stop`` (field ``reason``), ``info``,
        ``manipulator`` (a manipulator's window starts or ends: fields ``index``, ``phase``, ...).
        """
        self._check_open()
        payload = {"t": t_ns / 1e9, "t_ns": int(t_ns), "kind": str(kind), "message": str(message)}
        payload.update(fields)
        t_ns = int(t_ns)
        data = to_json(payload).encode()
        self._w.add_message(self._events_ch, t_ns, data, t_ns)
        log_data = encode_foxglove_log(t_ns, str(kind), str(message),
                                       str(fields.get("node") or fields.get("agent") or "cosim"))
        self._w.add_message(self._log_ch, t_ns, log_data, t_ns)
        if self._tap is not None:
            self._tap.on_message(self._events_ch, t_ns, data)
            self._tap.on_message(self._log_ch, t_ns, log_data)

    def set_summary(self, summary: Mapping[str, Any]) -> None:
        """Written as metadata ``cosim.summary`` when the file is finished. String values are
        stored as they are, others as JSON (their keys listed under ``_json``)."""
        self._summary = dict(summary)

    def flush(self) -> None:
        """Close the chunk in progress and flush the file (not fsync)."""
        self._check_open()
        self._w.flush()
        self._last_flush = time.monotonic()

    # ------------------------------------------------------------------ finishing
    @property
    def closed(self) -> bool:
        return self._closed

    def close(self) -> None:
        """Finish the file (summary metadata, indexes, footer) and close it. Idempotent."""
        if self._closed:
            return
        self._live_on = False  # the metrics written at the end are not live data
        for finish in self._on_finish:
            try:
                finish(self)
            except Exception as exc:  # noqa: BLE001 - reported in the log; the file must be finished
                self.event(self._last_t_ns, "warning", f"{getattr(finish, '__name__', finish)!s} failed at the "
                           f"end of the run: {type(exc).__name__}: {exc}")
        self._on_finish = []
        if self._tap is not None:
            self._tap.on_close()
        self._closed = True
        try:
            if self._summary is not None:
                meta: dict[str, str] = {}
                json_keys = []
                for k, v in self._summary.items():
                    if isinstance(v, str):
                        meta[str(k)] = v
                    else:
                        meta[str(k)] = to_json(v)
                        json_keys.append(str(k))
                meta["_json"] = ",".join(json_keys)
                self._w.add_metadata(SUMMARY_METADATA, meta)
            self._w.finish()
        finally:
            self._stream.close()

    def _check_open(self) -> None:
        if self._closed:
            raise ValueError(f"{self.path}: the log writer is closed")


def encode_foxglove_log(t_ns: int, kind: str, message: str, name: str) -> bytes:
    """One ``foxglove.Log`` (timestamp = simulation time, level from the event kind)."""
    from foxglove.messages import Log, LogLevel, Timestamp

    sec, nsec = divmod(int(t_ns), 1_000_000_000)
    return Log(timestamp=Timestamp(sec=sec, nsec=nsec), level=getattr(LogLevel, _LOG_LEVELS.get(kind, "Unknown")),
               message=message, name=name).encode()


__all__ = ["ChannelInfo", "LogTap", "RunLogWriter", "agent_topic", "encode_foxglove_log", "metric_topic",
           "to_json"]
