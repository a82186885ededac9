"""Message schemas of the cosim MCAP log and their hand-written wire codecs.

Two protobuf messages (proto3, package ``cosim``) that Foxglove decodes and plots::

    message Sample { double t = 1; repeated double value = 2; }        // packed
    message Timing { fixed64 step = 1; double t = 2; double wall = 3;
                     double compute = 4; double lateness = 5; }

``Timing.step`` is ``fixed64`` rather than ``uint64`` so that every Timing payload has the same
45-byte layout and a whole channel decodes with one ``np.frombuffer``.

The FileDescriptorSet (what MCAP stores as the schema) is built once with
``google.protobuf.descriptor_pb2``; messages are *encoded and decoded by hand* (``struct`` /
numpy), which is an order of magnitude faster than the protobuf runtime. The layout written is
canonical protobuf: every field is always emitted, in field order, ``value`` packed::

    Sample(n values): 0x09 <t:f64> 0x12 <varint 8n> <n x f64>      (1 + 8 + 1 + len(varint) + 8n bytes)
    Timing:           0x09 <step:u64> 0x11 <t> 0x19 <wall> 0x21 <compute> 0x29 <lateness>   (45 bytes)

``tests/log/test_schema.py`` checks that the real protobuf decoder agrees. Decoding also accepts any
other valid protobuf encoding of these messages (field order, unpacked repeats, omitted defaults)
through a slower generic path, so a log written by another tool still reads.

``/run/events`` carries JSON objects (schema: :data:`EVENT_JSON_SCHEMA`).
"""

from __future__ import annotations

import json
import struct
from functools import cache

import numpy as np

from cosim.errors import CosimError

SAMPLE_SCHEMA_NAME = "cosim.Sample"
TIMING_SCHEMA_NAME = "cosim.Timing"
EVENT_SCHEMA_NAME = "cosim.Event"

TIMING_FIELDS = ("step", "t", "wall", "compute", "lateness")
TIMING_SIZE = 45

EVENT_JSON_SCHEMA: dict = {
    "title": EVENT_SCHEMA_NAME,
    "type": "object",
    "properties": {
        "t": {"type": "number", "description": "simulation time [s]"},
        "kind": {"type": "string", "description": "fault | warning | error | stop | info | ..."},
        "message": {"type": "string"},
    },
    "required": ["t", "kind", "message"],
    "additionalProperties": True,
}


class SchemaDecodeError(CosimError, ValueError):
    """A payload that is not a valid encoding of the expected cosim message."""


# --------------------------------------------------------------------------------------------
# schema bytes


@cache
def file_descriptor_set() -> bytes:
    """Serialized ``FileDescriptorSet`` holding ``cosim/log.proto`` (both messages)."""
    from google.protobuf import descriptor_pb2

    fdp = descriptor_pb2.FileDescriptorProto()
    fdp.name = "cosim/log.proto"
    fdp.package = "cosim"
    fdp.syntax = "proto3"
    F = descriptor_pb2.FieldDescriptorProto

    sample = fdp.message_type.add()
    sample.name = "Sample"
    f = sample.field.add(name="t", number=1, type=F.TYPE_DOUBLE, label=F.LABEL_OPTIONAL, json_name="t")
    f = sample.field.add(
        name="value", number=2, type=F.TYPE_DOUBLE, label=F.LABEL_REPEATED, json_name="value"
    )
    f.options.packed = True

    timing = fdp.message_type.add()
    timing.name = "Timing"
    timing.field.add(name="step", number=1, type=F.TYPE_FIXED64, label=F.LABEL_OPTIONAL, json_name="step")
    for number, name in enumerate(TIMING_FIELDS[1:], start=2):
        timing.field.add(name=name, number=number, type=F.TYPE_DOUBLE, label=F.LABEL_OPTIONAL, json_name=name)

    fds = descriptor_pb2.FileDescriptorSet()
    fds.file.append(fdp)
    return fds.SerializeToString()


def event_schema_bytes() -> bytes:
    return json.dumps(EVENT_JSON_SCHEMA).encode()


# --------------------------------------------------------------------------------------------
# encoding


def _varint(n: int) -> bytes:
    out = bytearray()
    while True:
        b = n & 0x7F
        n >>= 7
        if n:
            out.append(b | 0x80)
        else:
            out.append(b)
            return bytes(out)


@cache
def sample_value_prefix(dim: int) -> bytes:
    """Bytes between ``t`` and the packed doubles of a Sample with ``dim`` values."""
    return b"\x12" + _varint(8 * dim)


def sample_size(dim: int) -> int:
    return 9 + len(sample_value_prefix(dim)) + 8 * dim


_T_PACK = struct.Struct("<Bd").pack
_TIMING = struct.Struct("<BQBdBdBdBd")


def encode_sample(t: float, values: np.ndarray) -> bytes:
    """Encode ``cosim.Sample(t, value)``; ``values`` a 1-D float64 array."""
    return _T_PACK(9, t) + sample_value_prefix(values.shape[0]) + values.tobytes()


def encode_timing(step: int, t: float, wall: float, compute: float, lateness: float) -> bytes:
    return _TIMING.pack(0x09, step, 0x11, t, 0x19, wall, 0x21, compute, 0x29, lateness)


# --------------------------------------------------------------------------------------------
# decoding: fast (fixed layout, vectorised) and generic (any valid protobuf)


def decode_samples_fixed(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Decode ``(k, L)`` uint8 rows, each one Sample in the canonical layout, into
    ``(t: (k,), values: (k, dim))``. Raises :class:`SchemaDecodeError` if a row does not fit."""
    k, size = rows.shape
    dim = (size - 10) // 8
    # the varint of 8*dim has 1 byte for dim < 16, 2 bytes up to 2047, ...
    while dim > 0 and sample_size(dim) > size:
        dim -= 1
    if sample_size(dim) != size:
        raise SchemaDecodeError(f"a Sample payload of {size} bytes has no canonical layout")
    prefix = np.frombuffer(sample_value_prefix(dim), np.uint8)
    off = 9 + prefix.size
    if k and (
        np.any(rows[:, 0] != 0x09) or np.any(rows[:, 9:off] != prefix[None, :])
    ):
        raise SchemaDecodeError("Sample payloads not in the canonical layout")
    t = np.ascontiguousarray(rows[:, 1:9]).view("<f8").reshape(k)
    values = np.ascontiguousarray(rows[:, off:]).view("<f8").reshape(k, dim)
    return t.astype(np.float64, copy=False), values.astype(np.float64, copy=False)


def decode_timing_fixed(rows: np.ndarray) -> dict[str, np.ndarray]:
    k, size = rows.shape
    if size != TIMING_SIZE:
        raise SchemaDecodeError(f"a Timing payload of {size} bytes has no canonical layout")
    tags = np.array([0x09, 0x11, 0x19, 0x21, 0x29], np.uint8)
    if k and np.any(rows[:, ::9] != tags[None, :]):
        raise SchemaDecodeError("Timing payloads not in the canonical layout")
    out: dict[str, np.ndarray] = {}
    for i, name in enumerate(TIMING_FIELDS):
        col = np.ascontiguousarray(rows[:, 9 * i + 1 : 9 * i + 9])
        out[name] = col.view("<u8" if name == "step" else "<f8").reshape(k).copy()
    out["step"] = out["step"].astype(np.int64)
    return out


def _read_varint(buf: bytes, pos: int) -> tuple[int, int]:
    result = 0
    shift = 0
    while True:
        if pos >= len(buf):
            raise SchemaDecodeError("truncated varint")
        b = buf[pos]
        pos += 1
        result |= (b & 0x7F) << shift
        if not b & 0x80:
            return result, pos
        shift += 7
        if shift > 63:
            raise SchemaDecodeError("varint too long")


def _fields(buf: bytes):
    """Yield (field number, wire type, value) of a protobuf message; value is int or bytes."""
    pos = 0
    n = len(buf)
    while pos < n:
        key, pos = _read_varint(buf, pos)
        number, wt = key >> 3, key & 7
        v: int | bytes
        if wt == 0:
            v, pos = _read_varint(buf, pos)
        elif wt == 1:
            v = buf[pos : pos + 8]
            pos += 8
        elif wt == 2:
            ln, pos = _read_varint(buf, pos)
            v = buf[pos : pos + ln]
            pos += ln
        elif wt == 5:
            v = buf[pos : pos + 4]
            pos += 4
        else:
            raise SchemaDecodeError(f"unsupported wire type {wt}")
        if pos > n:
            raise SchemaDecodeError("truncated field")
        yield number, wt, v


def decode_sample(buf: bytes) -> tuple[float, np.ndarray]:
    """Generic decoder for one ``cosim.Sample`` (any valid encoding)."""
    t = 0.0
    values: list[float] = []
    for number, wt, v in _fields(bytes(buf)):
        if number == 1 and wt == 1:
            t = struct.unpack("<d", v)[0]
        elif number == 2 and wt == 2:
            if len(v) % 8:
                raise SchemaDecodeError("packed double field with a length not a multiple of 8")
            values.extend(np.frombuffer(v, "<f8").tolist())
        elif number == 2 and wt == 1:
            values.append(struct.unpack("<d", v)[0])
    return t, np.asarray(values, dtype=np.float64)


def decode_timing(buf: bytes) -> dict[str, float | int]:
    """Generic decoder for one ``cosim.Timing`` (``step`` as fixed64 or varint)."""
    out: dict[str, float | int] = {"step": 0, "t": 0.0, "wall": 0.0, "compute": 0.0, "lateness": 0.0}
    for number, wt, v in _fields(bytes(buf)):
        if not 1 <= number <= 5:
            continue
        name = TIMING_FIELDS[number - 1]
        if name == "step":
            out[name] = struct.unpack("<Q", v)[0] if wt == 1 else int(v)
        elif wt == 1:
            out[name] = struct.unpack("<d", v)[0]
    return out


__all__ = [
    "EVENT_JSON_SCHEMA",
    "EVENT_SCHEMA_NAME",
    "SAMPLE_SCHEMA_NAME",
    "TIMING_FIELDS",
    "TIMING_SCHEMA_NAME",
    "SchemaDecodeError",
    "decode_sample",
    "decode_samples_fixed",
    "decode_timing",
    "decode_timing_fixed",
    "encode_sample",
    "encode_timing",
    "event_schema_bytes",
    "file_descriptor_set",
    "sample_size",
]
