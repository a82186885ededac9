"""Read a cosim run log (MCAP) into numpy arrays, also when the file is truncated.

The reader walks the top-level records itself (the file is read into memory) and parses the few
non-message records with ``mcap.records``. Chunks are decompressed and their message records located
from the chunk's message index records (numpy, no per-message Python work), falling back to a record
by record scan when the index is missing or inconsistent (truncated file, foreign writer). The
payloads of one channel are gathered into one ``(k, size)`` byte array and decoded at once
(:func:`cosim.log.schema.decode_samples_fixed`).

A file cut anywhere (writer killed: no summary section, no footer, a partial last chunk) is read up
to its last complete chunk/record; ``RunLog.complete`` is then False and ``RunLog.warnings`` says
what was lost. A finished file with a damaged chunk (skipped: bad CRC, undecompressable, a record
overrunning it) is read without that chunk and is not ``complete`` either. The stored scenario is
checked against the SHA-256 digest the writer puts in the run metadata (``scenario_sha256``): a
changed byte is a warning.
"""

from __future__ import annotations

import hashlib
import json
import struct
import zlib
from collections import Counter
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path
from typing import Any

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Attachment, Channel, Chunk, Metadata, Schema

from .errors import LogError
from .periods import AGENT_PERIODS_KEY, parse_agent_periods
from .schema import (
    SAMPLE_SCHEMA_NAME,
    TIMING_FIELDS,
    TIMING_SCHEMA_NAME,
    SchemaDecodeError,
    decode_sample,
    decode_samples_fixed,
    decode_timing,
    decode_timing_fixed,
)
from .writer import (
    DESIGN_ATTACHMENT,
    EVENTS_TOPIC,
    RUN_METADATA,
    SCENARIO_ATTACHMENT,
    SCENARIO_DIGEST_KEY,
    SUMMARY_METADATA,
    TIMING_TOPIC,
)

MAGIC = b"\x89MCAP0\r\n"
SIGNAL_ORDER = ("y", "u", "v", "x", "d")
_MSG_HEADER = 9 + 2 + 4 + 8 + 8  # opcode, length, channel, sequence, log_time, publish_time


@dataclass
class _ChannelInfo:
    id: int
    topic: str
    encoding: str
    schema_name: str
    metadata: dict[str, str]
    # gathered payload pieces: (log_time (k,), rows (k, size) uint8) or (log_time (1,), bytes)
    pieces: list = field(default_factory=list)


@dataclass
class RunLog:
    """A run log in memory. Times are int64 nanoseconds (``t_ns``); values float64."""

    path: Path
    meta: dict[str, str]
    summary: dict[str, Any] | None
    scenario_text: str | None
    design: dict[str, Any] | None
    complete: bool
    warnings: list[str]
    events: list[dict[str, Any]]
    timing: dict[str, np.ndarray]
    attachments: dict[str, bytes]
    _signals: dict[tuple[str, str], tuple[np.ndarray, np.ndarray]]
    topics: list[str] = field(default_factory=list)
    #: the containment metrics (``/metrics/<follower>/<name>``, ``/metrics/<name>``): (follower or None,
    #: name) -> (t_ns, values (k, 1))
    metrics: dict[tuple[str | None, str], tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)

    @property
    def agents(self) -> list[str]:
        """Agent names in the order their first channel was registered."""
        out: list[str] = []
        for a, _ in self._signals:
            if a not in out:
                out.append(a)
        return out

    @property
    def signal_names(self) -> list[str]:
        """All signal names present (``y, u, v, x, d`` first, then others sorted)."""
        names = {s for _, s in self._signals}
        return [s for s in SIGNAL_ORDER if s in names] + sorted(names - set(SIGNAL_ORDER))

    def agent_signals(self, agent: str) -> list[str]:
        names = {s for a, s in self._signals if a == agent}
        return [s for s in SIGNAL_ORDER if s in names] + sorted(names - set(SIGNAL_ORDER))

    def has(self, agent: str, signal: str) -> bool:
        return (str(agent), signal) in self._signals

    def signals(self, agent: str, signal: str) -> tuple[np.ndarray, np.ndarray]:
        """``(t_ns (k,) int64, values (k, dim) float64)`` of ``/agent/<agent>/<signal>``."""
        try:
            return self._signals[(str(agent), signal)]
        except KeyError:
            raise KeyError(
                f"{self.path}: no channel /agent/{agent}/{signal} "
                f"(agents {self.agents}, signals {self.signal_names})"
            ) from None

    @property
    def h_ns(self) -> int | None:
        v = self.meta.get("h_ns")
        return int(v) if v not in (None, "") else None

    @property
    def agent_periods(self) -> dict[str, tuple[int, int]]:
        """Each agent's controller ``(period, phase)`` in base steps (run metadata ``agent_periods``,
        issue 27; :mod:`cosim.log.periods`): ``(1, 0)`` for agents it does not name and in single-rate logs."""
        return parse_agent_periods(self.meta.get(AGENT_PERIODS_KEY), self.agents, str(self.path))

    @property
    def multirate(self) -> bool:
        """True when some agent's period is not 1 (the log has ``agent_periods``)."""
        return any(q != 1 for q, _ in self.agent_periods.values())

    @property
    def log_every(self) -> int | None:
        v = self.meta.get("log_every")
        try:
            return int(v) if v not in (None, "") else None
        except ValueError:
            return None


# ------------------------------------------------------------------------------------------------
# record parsing helpers


def _stream(buf: memoryview) -> ReadDataStream:
    return ReadDataStream(BytesIO(buf))


def _decompress(chunk: Chunk) -> bytes:
    if chunk.compression == "zstd":
        import zstandard

        return zstandard.ZstdDecompressor().decompress(chunk.data, max_output_size=chunk.uncompressed_size)
    if chunk.compression == "lz4":
        import lz4.frame

        return lz4.frame.decompress(chunk.data)
    if chunk.compression == "":
        return chunk.data
    raise LogError(f"unsupported chunk compression {chunk.compression!r}")


def _u64_at(u8: np.ndarray, pos: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(u8[pos[:, None] + np.arange(8)]).view("<u8").reshape(-1)


class _Reader:
    def __init__(self, path: Path) -> None:
        self.path = path
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, _ChannelInfo] = {}
        self.metadata: dict[str, dict[str, str]] = {}
        self.attachments: dict[str, bytes] = {}
        self.warnings: list[str] = []
        self.complete = False
        self.damaged = False  # a chunk (or part of one) was skipped: the file is not complete
        self.n_chunks = 0

    # -------------------------------------------------------------- registration records
    def _schema(self, s: Schema) -> None:
        self.schemas[s.id] = s

    def _channel(self, c: Channel) -> None:
        if c.id in self.channels:
            return
        schema = self.schemas.get(c.schema_id)
        self.channels[c.id] = _ChannelInfo(
            c.id, c.topic, c.message_encoding, schema.name if schema else "", dict(c.metadata)
        )

    def _loose_message(self, content: memoryview) -> None:
        cid, _seq, log_time, _pub = struct.unpack_from("<HIQQ", content, 0)
        self._add_bytes(cid, log_time, bytes(content[22:]))

    def _add_bytes(self, cid: int, log_time: int, payload: bytes) -> None:
        ch = self.channels.get(cid)
        if ch is None:
            self.warnings.append(f"{self.path}: message on unknown channel {cid} skipped")
            return
        ch.pieces.append((np.array([log_time], np.int64), payload))

    # -------------------------------------------------------------- chunks
    def _chunk(self, chunk: Chunk, index: dict[int, np.ndarray]) -> None:
        try:
            raw = _decompress(chunk)
        except Exception as e:  # noqa: BLE001
            self.warnings.append(f"{self.path}: chunk {self.n_chunks} could not be decompressed ({e}); skipped")
            self.damaged = True
            return
        if len(raw) != chunk.uncompressed_size or (
            chunk.uncompressed_crc and zlib.crc32(raw) != chunk.uncompressed_crc
        ):
            self.warnings.append(f"{self.path}: chunk {self.n_chunks} fails its size/CRC check; skipped")
            self.damaged = True
            return
        self.n_chunks += 1
        u8 = np.frombuffer(raw, np.uint8)
        located = self._locate_indexed(raw, u8, index) if index else None
        if located is None:
            located = self._locate_scan(raw)
        for cid, starts, ends in located:
            self._gather(cid, u8, starts, ends)

    def _registration_records(self, raw: bytes, a: int, b: int) -> bool:
        """Parse the non-message records in raw[a:b]; False if a message is found there."""
        mv = memoryview(raw)
        pos = a
        while pos < b:
            if pos + 9 > b:
                return False
            op = raw[pos]
            (ln,) = struct.unpack_from("<Q", raw, pos + 1)
            end = pos + 9 + ln
            if end > b:
                return False
            if op == Opcode.MESSAGE:
                return False
            if op == Opcode.SCHEMA:
                self._schema(Schema.read(_stream(mv[pos + 9 : end])))
            elif op == Opcode.CHANNEL:
                self._channel(Channel.read(_stream(mv[pos + 9 : end])))
            pos = end
        return True

    def _locate_indexed(self, raw: bytes, u8: np.ndarray, index: dict[int, np.ndarray]):
        cids = []
        offs = []
        for cid, entries in index.items():
            if entries.size:
                cids.append(np.full(entries.shape[0], cid, np.int64))
                offs.append(entries[:, 1].astype(np.int64))
        if not offs:
            return None
        cid_all = np.concatenate(cids)
        starts = np.concatenate(offs)
        order = np.argsort(starts, kind="stable")
        starts, cid_all = starts[order], cid_all[order]
        n = len(raw)
        if starts[0] < 0 or starts[-1] + _MSG_HEADER > n:
            return None
        if np.any(u8[starts] != Opcode.MESSAGE):
            return None
        ends = starts + 9 + _u64_at(u8, starts + 1).astype(np.int64)
        if ends[-1] > n or np.any(ends[:-1] > starts[1:]):
            return None
        rec_cid = u8[starts + 9].astype(np.int64) | (u8[starts + 10].astype(np.int64) << 8)
        if np.any(rec_cid != cid_all):
            return None
        # everything between the messages must be schema/channel records
        gaps = np.flatnonzero(ends[:-1] != starts[1:])
        spans = [(0, int(starts[0]))] + [(int(ends[i]), int(starts[i + 1])) for i in gaps]
        spans.append((int(ends[-1]), n))
        for a, b in spans:
            if a < b and not self._registration_records(raw, a, b):
                return None
        out = []
        for cid in np.unique(cid_all):
            sel = cid_all == cid
            out.append((int(cid), starts[sel], ends[sel]))
        return out

    def _locate_scan(self, raw: bytes):
        mv = memoryview(raw)
        n = len(raw)
        pos = 0
        per: dict[int, tuple[list[int], list[int]]] = {}
        unpack = struct.unpack_from
        while pos + 9 <= n:
            op = raw[pos]
            (ln,) = unpack("<Q", raw, pos + 1)
            end = pos + 9 + ln
            if end > n:
                self.warnings.append(f"{self.path}: a record overruns its chunk; rest of the chunk skipped")
                self.damaged = True
                break
            if op == Opcode.MESSAGE:
                (cid,) = unpack("<H", raw, pos + 9)
                lst = per.get(cid)
                if lst is None:
                    lst = per[cid] = ([], [])
                lst[0].append(pos)
                lst[1].append(end)
            elif op == Opcode.SCHEMA:
                self._schema(Schema.read(_stream(mv[pos + 9 : end])))
            elif op == Opcode.CHANNEL:
                self._channel(Channel.read(_stream(mv[pos + 9 : end])))
            pos = end
        return [(cid, np.array(s, np.int64), np.array(e, np.int64)) for cid, (s, e) in per.items()]

    def _gather(self, cid: int, u8: np.ndarray, starts: np.ndarray, ends: np.ndarray) -> None:
        ch = self.channels.get(cid)
        if ch is None:
            self.warnings.append(f"{self.path}: {starts.size} messages on unknown channel {cid} skipped")
            return
        log_time = _u64_at(u8, starts + 15).astype(np.int64)
        pstart = starts + _MSG_HEADER
        sizes = ends - pstart
        for size in np.unique(sizes):
            sel = sizes == size if sizes.size and np.any(sizes != size) else slice(None)
            rows = u8[pstart[sel][:, None] + np.arange(int(size))]
            ch.pieces.append((log_time[sel], rows))

    # -------------------------------------------------------------- top level
    def read(self, data: bytes) -> None:
        n = len(data)
        if n < 8 or data[:8] != MAGIC:
            raise LogError(f"{self.path} is not an MCAP file (bad magic)")
        mv = memoryview(data)
        pos = 8
        pending: tuple[Chunk, dict[int, np.ndarray]] | None = None
        unpack = struct.unpack_from
        while True:
            if pos + 9 > n:
                what = "the end of the file" if pos == n else "a partial record header"
                self.warnings.append(
                    f"{self.path}: truncated (no footer; {what} at byte {pos} of {n}); "
                    "read up to the last complete record"
                )
                break
            op = data[pos]
            (ln,) = unpack("<Q", data, pos + 1)
            end = pos + 9 + ln
            if end > n:
                try:
                    name = Opcode(op).name
                except ValueError:
                    name = f"opcode {op}"
                self.warnings.append(
                    f"{self.path}: truncated inside a {name} record at byte {pos} of {n} "
                    f"({end - n} bytes missing); read up to the last complete record"
                )
                break
            content = mv[pos + 9 : end]
            if op == Opcode.MESSAGE_INDEX:
                if pending is not None:
                    (cid, rlen) = unpack("<HI", content, 0)
                    # whole (time, offset) pairs only: a damaged index is checked against the chunk later
                    entries = np.frombuffer(content, "<u8", count=(min(rlen, ln - 6) // 16) * 2, offset=6)
                    pending[1][cid] = entries.reshape(-1, 2)
                pos = end
                continue
            if pending is not None:
                self._chunk(*pending)
                pending = None
            if op == Opcode.CHUNK:
                pending = (Chunk.read(_stream(content)), {})
            elif op == Opcode.SCHEMA:
                self._schema(Schema.read(_stream(content)))
            elif op == Opcode.CHANNEL:
                self._channel(Channel.read(_stream(content)))
            elif op == Opcode.MESSAGE:
                self._loose_message(content)
            elif op == Opcode.METADATA:
                m = Metadata.read(_stream(content))
                self.metadata[m.name] = dict(m.metadata)
            elif op == Opcode.ATTACHMENT:
                a = Attachment.read(_stream(content))
                self.attachments[a.name] = bytes(a.data)
            elif op == Opcode.FOOTER:
                if data[end : end + 8] == MAGIC:
                    self.complete = True
                else:
                    self.warnings.append(f"{self.path}: footer without the closing magic")
                break
            pos = end
        if pending is not None:
            self._chunk(*pending)

    # -------------------------------------------------------------- decoding
    def decode_channel(self, ch: _ChannelInfo):
        if not ch.pieces:
            return np.zeros(0, np.int64), [] if ch.encoding == "json" else None
        times = np.concatenate([p[0] for p in ch.pieces])
        arrays = [p[1] for p in ch.pieces if not isinstance(p[1], (bytes, bytearray))]
        sizes = {a.shape[1] for a in arrays}
        loose = any(isinstance(p[1], (bytes, bytearray)) for p in ch.pieces)
        order = np.argsort(times, kind="stable")
        if ch.encoding == "json":
            rows = [r for p in ch.pieces for r in self._payloads(p[1])]
            return times[order], [rows[i] for i in order]
        if not loose and len(sizes) == 1:
            fixed = np.concatenate(arrays) if len(arrays) > 1 else arrays[0]
            try:
                if ch.schema_name == TIMING_SCHEMA_NAME:
                    d = decode_timing_fixed(fixed)
                    return times[order], {k: v[order] for k, v in d.items()}
                _, values = decode_samples_fixed(fixed)
                return times[order], values[order]
            except SchemaDecodeError:
                pass
        payloads = [r for p in ch.pieces for r in self._payloads(p[1])]
        if ch.schema_name == TIMING_SCHEMA_NAME:
            dec = [decode_timing(b) for b in payloads]
            d = {k: np.array([x[k] for x in dec], np.int64 if k == "step" else np.float64) for k in TIMING_FIELDS}
            return times[order], {k: v[order] for k, v in d.items()}
        vals = [decode_sample(b)[1] for b in payloads]
        dims = Counter(v.size for v in vals)
        dim = dims.most_common(1)[0][0]
        keep = np.array([v.size == dim for v in vals])
        if not keep.all():
            self.warnings.append(
                f"{self.path}: {ch.topic}: {int((~keep).sum())} samples whose length differs from {dim} dropped"
            )
        values = np.array([v for v, k in zip(vals, keep, strict=True) if k], np.float64).reshape(-1, dim)
        times = times[keep]
        order = np.argsort(times, kind="stable")
        return times[order], values[order]

    @staticmethod
    def _payloads(p) -> list[bytes]:
        if isinstance(p, (bytes, bytearray)):
            return [bytes(p)]
        return [r.tobytes() for r in p]


def _decode_summary(meta: dict[str, str] | None) -> dict[str, Any] | None:
    if meta is None:
        return None
    json_keys = set(filter(None, meta.get("_json", "").split(",")))
    out: dict[str, Any] = {}
    for k, v in meta.items():
        if k == "_json":
            continue
        if k in json_keys:
            try:
                out[k] = json.loads(v)
                continue
            except ValueError:
                pass
        out[k] = v
    return out


def read_log(path: str | Path) -> RunLog:
    """Read a cosim MCAP run log; see :class:`RunLog`.

    Raises :class:`LogError` if the file does not exist or is not an MCAP file. A truncated or
    damaged file is read up to its last complete chunk, with ``complete = False`` and warnings.
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise LogError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise LogError(f"{path} is a directory, not an MCAP file") from None
    r = _Reader(path)
    r.read(data)
    del data

    signals: dict[tuple[str, str], tuple[np.ndarray, np.ndarray]] = {}
    timing: dict[str, np.ndarray] = {"t_ns": np.zeros(0, np.int64)}
    timing.update({k: np.zeros(0, np.int64 if k == "step" else np.float64) for k in TIMING_FIELDS})
    events: list[dict[str, Any]] = []
    metrics: dict[tuple[str | None, str], tuple[np.ndarray, np.ndarray]] = {}
    topics = []
    for ch in r.channels.values():
        topics.append(ch.topic)
        if ch.topic == TIMING_TOPIC and ch.schema_name == TIMING_SCHEMA_NAME:
            t, d = r.decode_channel(ch)
            if d is not None:
                timing = {"t_ns": t, **d}
        elif ch.topic == EVENTS_TOPIC and ch.encoding == "json":
            _, rows = r.decode_channel(ch)
            for b in rows:
                try:
                    events.append(json.loads(b))
                except ValueError:
                    r.warnings.append(f"{path}: an event that is not valid JSON skipped")
        elif ch.topic.startswith("/agent/") and ch.schema_name == SAMPLE_SCHEMA_NAME:
            agent, _, signal = ch.topic[len("/agent/") :].rpartition("/")
            agent = ch.metadata.get("agent", agent)
            signal = ch.metadata.get("signal", signal)
            t, v = r.decode_channel(ch)
            if v is None:
                v = np.zeros((0, 0))
            signals[(agent, signal)] = (t, v)
        elif ch.topic.startswith("/metrics/") and ch.schema_name == SAMPLE_SCHEMA_NAME:
            agent_m, _, name = ch.topic[len("/metrics/") :].rpartition("/")
            t, v = r.decode_channel(ch)
            metrics[(ch.metadata.get("agent", agent_m) or None, ch.metadata.get("metric", name))] = (
                t, v if v is not None else np.zeros((0, 1)))
    if not r.complete and not r.warnings:
        r.warnings.append(f"{path}: no footer; the writer did not finish the file")

    design = None
    if DESIGN_ATTACHMENT in r.attachments:
        try:
            design = json.loads(r.attachments[DESIGN_ATTACHMENT])
        except ValueError:
            r.warnings.append(f"{path}: the design.json attachment is not valid JSON")
    scen = r.attachments.get(SCENARIO_ATTACHMENT)
    meta = r.metadata.get(RUN_METADATA, {})
    digest = meta.get(SCENARIO_DIGEST_KEY)
    if scen is not None and digest is not None and hashlib.sha256(scen).hexdigest() != digest:
        r.warnings.append(f"{path}: the stored scenario ({SCENARIO_ATTACHMENT}) does not match its SHA-256 digest "
                          f"(run metadata {SCENARIO_DIGEST_KEY}): it was changed after the run")
    return RunLog(
        path=path,
        meta=meta,
        summary=_decode_summary(r.metadata.get(SUMMARY_METADATA)),
        scenario_text=scen.decode("utf-8", "replace") if scen is not None else None,
        design=design,
        complete=r.complete and not r.damaged,
        warnings=r.warnings,
        events=events,
        timing=timing,
        attachments=r.attachments,
        _signals=signals,
        topics=topics,
        metrics=metrics,
    )


__all__ = ["LogError", "RunLog", "read_log"]
