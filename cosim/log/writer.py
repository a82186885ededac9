"""The run log writer: one MCAP file per run (see ``docs/ARCHITECTURE.md``, section Log).

Only observers (the recorder, the in-process runner's logging step) use this module.
"""

from __future__ import annotations

import json
import time
import traceback
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np
from mcap.writer import CompressionType, Writer

from .schema import (
    EVENT_SCHEMA_NAME,
    SAMPLE_SCHEMA_NAME,
    TIMING_SCHEMA_NAME,
    encode_timing,
    event_schema_bytes,
    file_descriptor_set,
    sample_value_prefix,
)
from ._fast_chunk import install as install_fast_chunks
from ._fast_chunk import sample_writer
from .schema import _T_PACK  # noqa: PLC2701 - the hot path packs (tag, t) itself

LOG_FORMAT = "1"
TIMING_TOPIC = "/run/timing"
EVENTS_TOPIC = "/run/events"
RUN_METADATA = "cosim.run"
SUMMARY_METADATA = "cosim.summary"
SCENARIO_ATTACHMENT = "scenario.toml"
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
        Uncompressed bytes per chunk (default 1 MiB). A crash of the writing process loses at most
        the chunk in progress; :meth:`flush` closes it early.
    compression
        ``"zstd"`` (default), ``"lz4"`` or ``"none"``.
    fast_chunks
        Serialize chunk records with :mod:`cosim.log._fast_chunk` (same bytes, ~2x faster);
        False uses mcap's stock chunk builder.
    flush_every_s
        If set, :meth:`write_timing` closes the chunk in progress when this much wall-clock time
        passed since the last flush (bounds the loss on a crash in real-time runs).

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
        chunk_size: int = 1024 * 1024,
        compression: str = "zstd",
        flush_every_s: float | None = None,
        fast_chunks: bool = True,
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
        try:
            self._w = Writer(self._stream, chunk_size=int(chunk_size), compression=comp)
            self.fast_chunks = fast_chunks and install_fast_chunks(self._w)
            self._w.start(
                profile="", library=f"cosim/{_pkg_version('cosim')} mcap-python/{_pkg_version('mcap')}"
            )
            meta = {str(k): str(v) for k, v in run_meta.items()}
            meta.setdefault("log_format", LOG_FORMAT)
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
            self._sample_schema = self._w.register_schema(SAMPLE_SCHEMA_NAME, "protobuf", fds)
            self._timing_schema = self._w.register_schema(TIMING_SCHEMA_NAME, "protobuf", fds)
            self._event_schema = self._w.register_schema(
                EVENT_SCHEMA_NAME, "jsonschema", event_schema_bytes()
            )
            self._timing_ch = self._w.register_channel(TIMING_TOPIC, "protobuf", self._timing_schema)
            self._events_ch = self._w.register_channel(EVENTS_TOPIC, "json", self._event_schema)
            # make the header, metadata and attachments durable before the run starts
            self._w.flush()
        except BaseException:
            self._stream.close()
            raise

    # ------------------------------------------------------------------ context manager
    def __enter__(self) -> "RunLogWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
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
    def channel(self, agent: str, signal: str) -> int:
        """The channel id of ``/agent/<agent>/<signal>`` (registered on first use)."""
        key = (str(agent), str(signal))
        cid = self._channels.get(key)
        if cid is None:
            self._check_open()
            cid = self._w.register_channel(
                agent_topic(*key),
                "protobuf",
                self._sample_schema,
                {"agent": key[0], "signal": key[1]},
            )
            self._channels[key] = cid
        return cid

    def write_sample(self, channel_id: int, t_ns: int, values: np.ndarray | float) -> None:
        """One ``cosim.Sample`` (``t = t_ns / 1e9``, ``value = values`` flattened, float64)."""
        if type(values) is not np.ndarray or values.dtype is not _F8:
            values = np.asarray(values, dtype=np.float64)
        if values.ndim != 1:
            values = values.reshape(-1)
        data = _T_PACK(9, t_ns / 1e9) + sample_value_prefix(values.shape[0]) + values.tobytes()
        self._w.add_message(channel_id, t_ns, data, t_ns)
        self._last_t_ns = t_ns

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
            fast(t_ns, values)
            self._last_t_ns = t_ns

        return write

    def write_timing(self, t_ns: int, step: int, wall: float, compute: float, lateness: float) -> None:
        """One ``cosim.Timing`` on ``/run/timing``.

        ``wall``: wall-clock seconds since the run started, when step ``step`` finished;
        ``compute``: wall-clock seconds the step took; ``lateness``: seconds behind the real-time
        schedule (> 0 is an overrun; 0 in as-fast-as-possible runs).
        """
        self._w.add_message(
            self._timing_ch, t_ns, encode_timing(step, t_ns / 1e9, wall, compute, lateness), t_ns
        )
        self._last_t_ns = t_ns
        if self._flush_every_s is not None:
            now = time.monotonic()
            if now - self._last_flush >= self._flush_every_s:
                self.flush()

    def event(self, t_ns: int, kind: str, message: str, **fields: Any) -> None:
        """A JSON event on ``/run/events``: ``{"t", "t_ns", "kind", "message", **fields}``.

        Kinds used by cosim: ``fault``, ``warning``, ``error``, ``stop`` (field ``reason``), ``info``.
        """
        self._check_open()
        payload = {"t": t_ns / 1e9, "t_ns": int(t_ns), "kind": str(kind), "message": str(message)}
        payload.update(fields)
        self._w.add_message(self._events_ch, int(t_ns), to_json(payload).encode(), int(t_ns))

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


__all__ = ["RunLogWriter", "agent_topic", "to_json"]
