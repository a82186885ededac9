"""The hand-written codecs agree with the real protobuf runtime (so Foxglove decodes the log)."""

from __future__ import annotations

import numpy as np
import pytest
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

from cosim.log import schema


@pytest.fixture(scope="module")
def classes():
    fds = descriptor_pb2.FileDescriptorSet.FromString(schema.file_descriptor_set())
    pool = descriptor_pool.DescriptorPool()
    for f in fds.file:
        pool.Add(f)
    get = lambda name: message_factory.GetMessageClass(pool.FindMessageTypeByName(name))  # noqa: E731
    return get(schema.SAMPLE_SCHEMA_NAME), get(schema.TIMING_SCHEMA_NAME)


@pytest.mark.parametrize("dim", [0, 1, 2, 3, 15, 16, 17, 300])
def test_sample_encoding_matches_protobuf(classes, dim):
    Sample, _ = classes
    rng = np.random.default_rng(dim)
    values = rng.normal(size=dim) * 10.0 ** rng.integers(-300, 300, size=dim)
    if dim >= 3:
        values[:3] = [np.inf, -0.0, np.nan]
    t = 12.345678901234
    b = schema.encode_sample(t, values)
    assert len(b) == schema.sample_size(dim)
    m = Sample.FromString(b)
    assert m.t == t
    np.testing.assert_array_equal(np.array(m.value, dtype=float), values)
    # the canonical layout is what protobuf itself writes (when t != 0 and there are values)
    if dim:
        assert Sample(t=t, value=values.tolist()).SerializeToString() == b
    # fast and generic decoders agree with protobuf
    tt, vv = schema.decode_samples_fixed(np.frombuffer(b, np.uint8)[None, :])
    assert tt[0] == t
    np.testing.assert_array_equal(vv[0], values)
    t2, v2 = schema.decode_sample(b)
    assert t2 == t
    np.testing.assert_array_equal(v2, values)


def test_generic_decoder_reads_protobuf_defaults(classes):
    Sample, Timing = classes
    b = Sample(t=0.0, value=[]).SerializeToString()  # all fields omitted
    t, v = schema.decode_sample(b)
    assert t == 0.0 and v.size == 0
    b = Timing(step=2**40 + 3, t=0.5, lateness=-1.0).SerializeToString()
    d = schema.decode_timing(b)
    assert d["step"] == 2**40 + 3 and d["t"] == 0.5 and d["wall"] == 0.0 and d["lateness"] == -1.0


def test_timing_encoding_matches_protobuf(classes):
    _, Timing = classes
    b = schema.encode_timing(2**63 + 5, 1.25, 3.5, 1e-6, -2e-3)
    assert len(b) == schema.TIMING_SIZE
    m = Timing.FromString(b)
    assert (m.step, m.t, m.wall, m.compute, m.lateness) == (2**63 + 5, 1.25, 3.5, 1e-6, -2e-3)
    assert m.SerializeToString() == b
    d = schema.decode_timing_fixed(np.frombuffer(b * 3, np.uint8).reshape(3, -1))
    assert d["t"].tolist() == [1.25] * 3 and d["lateness"][0] == -2e-3


def test_fixed_decoder_rejects_other_layouts():
    rows = np.frombuffer(schema.encode_sample(1.0, np.ones(2)), np.uint8).copy()[None, :]
    rows[0, 0] = 0x11
    with pytest.raises(schema.SchemaDecodeError):
        schema.decode_samples_fixed(rows)


def test_event_schema_is_an_object_jsonschema():
    import json

    s = json.loads(schema.event_schema_bytes())
    assert s["type"] == "object" and {"t", "kind", "message"} <= set(s["properties"])
