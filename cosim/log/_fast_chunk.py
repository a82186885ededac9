"""A drop-in for ``mcap``'s in-memory ``ChunkBuilder`` that serializes a message record with one
``struct.pack`` instead of seven stream writes (the pure-Python writer's hot spot).

The mcap ``Writer`` still does everything else (chunk compression, chunk and message indexes,
statistics, summary, footer); the bytes written are the same MCAP records. Installed by
:func:`install` on a ``Writer`` instance; if the mcap version at hand keeps its chunk builder
elsewhere, nothing is changed and the stock builder is used.
"""

from __future__ import annotations

import struct
from array import array
from collections.abc import Callable, Sequence

from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode

from cosim.log.schema import sample_value_prefix

_MSG = struct.Struct("<BQHIQQ")  # opcode, record length, channel id, sequence, log time, publish time
_IDX = struct.Struct("<BQHI")


class _FastMessageIndex:
    """Message index of one channel in one chunk: ``(log_time, offset)`` pairs in a flat array."""

    __slots__ = ("channel_id", "entries")

    def __init__(self, channel_id: int) -> None:
        self.channel_id = channel_id
        self.entries = array("Q")

    @property
    def records(self) -> list[tuple[int, int]]:
        e = self.entries
        return list(zip(e[0::2], e[1::2], strict=True))  # (time, offset) pairs

    def write(self, stream: RecordBuilder) -> None:
        n = len(self.entries) * 8
        stream.write(_IDX.pack(Opcode.MESSAGE_INDEX, 6 + n, self.channel_id, n))
        stream.write(self.entries.tobytes())


class FastChunkBuilder:
    """Same interface as ``mcap._chunk_builder.ChunkBuilder``."""

    def __init__(self) -> None:
        self._buf = bytearray()
        self.message_indices: dict[int, _FastMessageIndex] = {}
        self.message_start_time = 0
        self.message_end_time = 0
        self.num_messages = 0

    @property
    def count(self) -> int:
        return len(self._buf)

    def end(self) -> bytes:
        data = bytes(self._buf)
        self._buf.clear()
        return data

    def _record(self, rec) -> None:
        rb = RecordBuilder()
        rec.write(rb)
        self._buf += rb.end()

    add_channel = _record
    add_schema = _record

    def add_message(self, message) -> None:
        t, cid, data = message.log_time, message.channel_id, message.data
        self.add_record(cid, t, _MSG.pack(Opcode.MESSAGE, 22 + len(data), cid, message.sequence, t,
                                          message.publish_time) + data)

    def add_record(self, cid: int, t: int, record: bytes) -> None:
        """A whole MESSAGE record packed by the caller (:func:`sample_writer`): index and times only."""
        if self.num_messages == 0:
            self.message_start_time = t
            self.message_end_time = t
        elif t < self.message_start_time:
            self.message_start_time = t
        elif t > self.message_end_time:
            self.message_end_time = t
        idx = self.message_indices.get(cid)
        if idx is None:
            idx = self.message_indices[cid] = _FastMessageIndex(cid)
        buf = self._buf
        idx.entries.append(t)
        idx.entries.append(len(buf))
        buf += record
        self.num_messages += 1

    def reset(self) -> None:
        self._buf.clear()
        self.message_indices = {}
        self.message_start_time = 0
        self.message_end_time = 0
        self.num_messages = 0


def sample_writer(writer, channel_id: int, dim: int) -> Callable[[int, Sequence[float]], None] | None:
    """A function ``write(t_ns, values)`` adding one ``cosim.Sample`` of ``dim`` float64 values on
    ``channel_id`` to ``writer`` (an mcap ``Writer`` with a :class:`FastChunkBuilder` installed).

    Same record bytes, statistics and chunking as ``Writer.add_message`` with the payload of
    :func:`cosim.log.schema.encode_sample`, packed by one precompiled ``struct`` (MESSAGE header, the
    ``t`` field and the packed doubles) from any float sequence (tuple or array). ``None`` when the
    writer's internals are not the expected ones (the caller then uses ``add_message``).
    """
    cb = getattr(writer, "_Writer__chunk_builder", None)
    stats = getattr(writer, "_Writer__statistics", None)
    finalize = getattr(writer, "_Writer__maybe_finalize_chunk", None)
    chunk_size = getattr(writer, "_Writer__chunk_size", None)
    if not isinstance(cb, FastChunkBuilder) or stats is None or finalize is None or chunk_size is None:
        return None
    prefix = sample_value_prefix(dim)  # field 2 (value), packed, length-delimited
    data_len = 9 + len(prefix) + 8 * dim
    pack = struct.Struct(f"<BQHIQQBd{len(prefix)}s{dim}d").pack
    op, rec_len = Opcode.MESSAGE, 22 + data_len
    add = cb.add_record
    buf = cb._buf  # the builder clears it in place, never replaces it
    counts = stats.channel_message_counts

    def write(t_ns: int, values: Sequence[float]) -> None:
        if len(values) != dim:
            raise ValueError(f"channel {channel_id}: {len(values)} values, the channel has {dim}")
        add(channel_id, t_ns, pack(op, rec_len, channel_id, 0, t_ns, t_ns, 9, t_ns / 1e9, prefix, *values))
        if stats.message_count == 0 or t_ns < stats.message_start_time:
            stats.message_start_time = t_ns
        if t_ns > stats.message_end_time:
            stats.message_end_time = t_ns
        counts[channel_id] += 1
        stats.message_count += 1
        if len(buf) > chunk_size:  # what Writer.add_message's chunk check does, without two calls
            finalize()

    return write


def install(writer) -> bool:
    """Swap the writer's chunk builder for :class:`FastChunkBuilder` (before anything is written
    into a chunk). Returns False (and changes nothing) if the writer has no such attribute."""
    name = "_Writer__chunk_builder"
    cb = getattr(writer, name, None)
    if cb is None or getattr(cb, "num_messages", 1) != 0 or getattr(cb, "count", 1) != 0:
        return False
    setattr(writer, name, FastChunkBuilder())
    return True
