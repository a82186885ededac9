"""RunLogWriter / read_log: round trip, truncation, errors, crash safety."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from cosim.log import LogError, RunLogWriter, read_log

H_NS = 1_000_000
SCENARIO = '[run]\nname = "t"\n'
DESIGN = {"K": np.array([[-1.6, -4.7]]), "alpha": 0.5, "hull_weights": [[0.5, 0.5]]}


def write_log(path: Path, steps: int = 200, agents=("1", "2", "3"), chunk_size: int = 1 << 20, **kw):
    rng = np.random.default_rng(0)
    data = {a: rng.normal(size=(steps, 2)) for a in agents}
    with RunLogWriter(
        path,
        run_meta={"run_id": "r1", "h_ns": H_NS, "steps": steps, "log_every": 1},
        scenario_text=SCENARIO,
        design=DESIGN,
        chunk_size=chunk_size,
        **kw,
    ) as w:
        chs = {a: (w.channel(a, "x"), w.channel(a, "u"), w.channel(a, "d")) for a in agents}
        for k in range(steps):
            t = k * H_NS
            for a in agents:
                cx, cu, cd = chs[a]
                w.write_sample(cx, t, data[a][k])
                w.write_sample(cu, t, float(data[a][k, 0]))
                w.write_sample(cd, t, np.float64(k))
            w.write_timing(t, k, wall=k * 1e-4, compute=1e-5, lateness=0.0)
        w.event(steps * H_NS, "stop", "horizon reached", reason="t_end", count=np.int64(3))
        w.set_summary({"steps": steps, "status": "ok", "final": np.array([1.0, 2.0])})
    return data


def test_round_trip(tmp_path):
    p = tmp_path / "run.mcap"
    data = write_log(p)
    log = read_log(p)
    assert log.complete and log.warnings == []
    assert log.agents == ["1", "2", "3"]
    assert log.signal_names == ["u", "x", "d"]
    assert log.meta["run_id"] == "r1" and log.meta["h_ns"] == str(H_NS) and log.h_ns == H_NS
    assert log.log_every == 1
    assert log.summary == {"steps": 200, "status": "ok", "final": [1.0, 2.0]}
    assert log.scenario_text == SCENARIO
    assert log.design["K"] == [[-1.6, -4.7]] and log.design["alpha"] == 0.5
    for a, x in data.items():
        t, v = log.signals(a, "x")
        assert t.dtype == np.int64 and v.dtype == np.float64
        np.testing.assert_array_equal(t, np.arange(200) * H_NS)
        np.testing.assert_array_equal(v, x)
        t, u = log.signals(a, "u")
        np.testing.assert_array_equal(u[:, 0], x[:, 0])
        assert log.signals(a, "d")[1].shape == (200, 1)
    np.testing.assert_array_equal(log.timing["step"], np.arange(200))
    np.testing.assert_allclose(log.timing["t"], np.arange(200) * 1e-3)
    assert log.timing["t_ns"][-1] == 199 * H_NS
    assert log.events == [
        {"t": 0.2, "t_ns": 200 * H_NS, "kind": "stop", "message": "horizon reached", "reason": "t_end", "count": 3}
    ]
    with pytest.raises(KeyError, match="/agent/9/x"):
        log.signals("9", "x")


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_small_chunks_and_compressions(tmp_path, compression):
    p = tmp_path / "run.mcap"
    data = write_log(p, steps=300, chunk_size=2000, compression=compression)
    log = read_log(p)
    assert log.complete and not log.warnings
    np.testing.assert_array_equal(log.signals("2", "x")[1], data["2"])


def test_official_mcap_reader_and_protobuf_agree(tmp_path):
    """The file is standard MCAP: mcap's own reader and the protobuf runtime decode it."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    p = tmp_path / "run.mcap"
    data = write_log(p, steps=50)
    with open(p, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        # 9 signals x 50 steps, 50 timings, the stop event on /run/events and again on /run/log
        assert summary.statistics.message_count == 50 * 9 + 50 + 1 + 1
        classes = {}
        seen = 0
        for schema, channel, message in reader.iter_messages(topics=["/agent/2/x", "/run/events"]):
            if channel.message_encoding == "json":
                assert schema.encoding == "jsonschema"
                assert json.loads(message.data)["kind"] == "stop"
                continue
            assert schema.encoding == "protobuf"
            if schema.name not in classes:
                fds = descriptor_pb2.FileDescriptorSet.FromString(schema.data)
                pool = descriptor_pool.DescriptorPool()
                for fd in fds.file:
                    pool.Add(fd)
                classes[schema.name] = message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))
            m = classes[schema.name].FromString(message.data)
            k = message.log_time // H_NS
            assert message.publish_time == message.log_time
            assert m.t == pytest.approx(k * 1e-3)
            assert list(m.value) == data["2"][k].tolist()
            seen += 1
        assert seen == 50
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        assert meta["cosim.run"]["run_id"] == "r1"
        att = {a.name: a for a in reader.iter_attachments()}
        assert att["scenario.toml"].media_type == "application/toml"
        assert json.loads(att["design.json"].data)["alpha"] == 0.5


def test_truncated_file_reads_up_to_last_complete_chunk(tmp_path):
    p = tmp_path / "run.mcap"
    data = write_log(p, steps=400, chunk_size=4000)
    full = p.read_bytes()
    n = len(full)
    last = None
    for cut in [n - 1, n - 30, int(n * 0.9), int(n * 0.5), int(n * 0.2), 2000, 300, 9]:
        q = tmp_path / f"cut{cut}.mcap"
        q.write_bytes(full[:cut])
        log = read_log(q)
        assert not log.complete
        assert log.warnings and str(q) in log.warnings[0]
        assert log.meta.get("run_id") == "r1" or cut < 400
        if "1" in log.agents:
            t, x = log.signals("1", "x")
            k = len(t)
            np.testing.assert_array_equal(t, np.arange(k) * H_NS)  # a prefix, no holes
            np.testing.assert_array_equal(x, data["1"][:k])
            if last is not None:
                assert k <= last
            last = k
    # a cut in the summary section keeps every message
    q = tmp_path / "tail.mcap"
    q.write_bytes(full[: n - 30])
    assert len(read_log(q).signals("3", "x")[0]) == 400


def test_writer_killed_without_finish(tmp_path):
    """No footer at all (process killed after a flush): everything flushed is there."""
    p = tmp_path / "killed.mcap"
    w = RunLogWriter(p, run_meta={"run_id": "k"}, scenario_text=None, design=None)
    c = w.channel("1", "y")
    for k in range(100):
        w.write_sample(c, k * H_NS, np.array([k, -k], float))
    w.flush()
    w.write_sample(c, 100 * H_NS, np.array([0.0, 0.0]))  # lost: chunk not closed
    w._stream.flush()
    log = read_log(p)
    assert not log.complete and log.warnings
    assert log.signals("1", "y")[1].shape == (100, 2)
    assert log.scenario_text is None and log.design is None and log.summary is None
    w._stream.close()


def test_exception_inside_context_manager_finishes_the_file(tmp_path):
    p = tmp_path / "err.mcap"
    with pytest.raises(RuntimeError, match="plant exploded"):
        with RunLogWriter(p, run_meta={"run_id": "e"}, scenario_text=SCENARIO, design=None) as w:
            c = w.channel("1", "y")
            for k in range(10):
                w.write_sample(c, k * H_NS, np.ones(2))
            raise RuntimeError("plant exploded")
    assert w.closed
    log = read_log(p)
    assert log.complete and not log.warnings
    assert len(log.signals("1", "y")[0]) == 10
    (ev,) = log.events
    assert ev["kind"] == "error" and "plant exploded" in ev["message"] and ev["t_ns"] == 9 * H_NS
    assert ev["exception"] == "RuntimeError" and "Traceback" in ev["traceback"]


def test_closed_writer_refuses(tmp_path):
    p = tmp_path / "c.mcap"
    w = RunLogWriter(p, run_meta={})
    w.close()
    w.close()  # idempotent
    with pytest.raises(ValueError, match="closed"):
        w.event(0, "info", "x")


def test_not_an_mcap_file(tmp_path):
    p = tmp_path / "notes.mcap"
    p.write_text("hello, I am not a log\n")
    with pytest.raises(LogError, match=r"notes\.mcap is not an MCAP file \(bad magic\)"):
        read_log(p)
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    with pytest.raises(LogError, match="empty.mcap is not an MCAP file"):
        read_log(empty)
    with pytest.raises(LogError, match="missing.mcap: no such file"):
        read_log(tmp_path / "missing.mcap")
    assert issubclass(LogError, ValueError)


def test_varying_vector_length_falls_back(tmp_path):
    p = tmp_path / "v.mcap"
    with RunLogWriter(p, run_meta={}) as w:
        c = w.channel("1", "y")
        for k in range(10):
            w.write_sample(c, k, np.arange(3.0) if k != 4 else np.arange(2.0))
    log = read_log(p)
    t, v = log.signals("1", "y")
    assert v.shape == (9, 3) and 4 not in t
    assert any("differs" in m for m in log.warnings)


def test_size_is_small(tmp_path):
    """5000 steps x 4 channels of 2 doubles: a few bytes per message after zstd."""
    p = tmp_path / "s.mcap"
    with RunLogWriter(p, run_meta={}) as w:
        chs = [w.channel(str(i), "x") for i in range(4)]
        for k in range(5000):
            s = np.array([np.sin(k * 1e-3), np.cos(k * 1e-3)])
            for c in chs:
                w.write_sample(c, k * H_NS, s)
    size = p.stat().st_size
    assert size < 20000 * 30, size  # raw payload+record is 58 bytes/message


def test_fast_chunk_builder_writes_the_same_bytes_as_mcap(tmp_path):
    """cosim.log._fast_chunk only speeds up serialization: the file is byte-identical."""
    outs = []
    for fast in (False, True):
        p = tmp_path / f"f{fast}.mcap"
        with RunLogWriter(p, run_meta={"run_id": "same"}, chunk_size=3000, fast_chunks=fast) as w:
            assert w.fast_chunks is fast
            chs = [w.channel(a, s) for a in "123" for s in ("x", "d")]
            for k in range(500):
                for i, c in enumerate(chs):
                    w.write_sample(c, k * H_NS, np.array([k, i, -k * 0.5])[: 1 + i % 3])
                w.write_timing(k * H_NS, k, k * 1e-3, 1e-4, 0.0)
                if k == 250:
                    w.channel("4", "y")  # a channel registered mid-run lands inside a chunk
                    w.event(k * H_NS, "fault", "late channel")
        outs.append(p.read_bytes())
    assert outs[0] == outs[1]
