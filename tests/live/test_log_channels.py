"""Foxglove-ready logs: events also as ``foxglove.Log`` on ``/run/log``; the containment metrics as
``/metrics/...`` channels (at the end of a run, or ``cosim analyze --write-back``); ``cosim serve``."""

from __future__ import annotations

import json
import threading
from pathlib import Path

import numpy as np
import pytest
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from live_helpers import EXAMPLES, cli
from mcap.reader import make_reader

from cosim.log import RunLogWriter, read_log


def decoder(schema):
    fds = descriptor_pb2.FileDescriptorSet.FromString(schema.data)
    pool = descriptor_pool.DescriptorPool()
    for fd in fds.file:
        pool.Add(fd)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name)).FromString


def messages(path: Path, topic_prefix: str = "") -> list:
    with open(path, "rb") as f:
        return [(s, ch, m) for s, ch, m in make_reader(f).iter_messages(log_time_order=False)
                if ch.topic.startswith(topic_prefix)]


def test_events_are_also_foxglove_log_messages(tmp_path: Path) -> None:
    p = tmp_path / "run.mcap"
    with RunLogWriter(p, run_meta={"run_id": "r", "h_ns": 1000000, "steps": 3}) as w:
        w.event(0, "warning", "macro step close to the limit")
        w.event(2_500_000_000, "fault", "run stopped at step 2500: no heartbeat", node="controller 3")
        w.event(3_000_000_000, "stop", "horizon reached", reason="t_end")
    logs = messages(p, "/run/log")
    assert [ch.message_encoding for _, ch, _ in logs] == ["protobuf"] * 3
    assert {s.name for s, _, _ in logs} == {"foxglove.Log"} and logs[0][0].encoding == "protobuf"
    decoded = [decoder(s)(m.data) for s, _, m in logs]
    # foxglove.Log levels: INFO 2, WARNING 3, ERROR 4; name = the node (else "cosim")
    assert [(d.level, d.name, d.message) for d in decoded] == [
        (3, "cosim", "macro step close to the limit"),
        (4, "controller 3", "run stopped at step 2500: no heartbeat"),
        (2, "cosim", "horizon reached")]
    assert (decoded[1].timestamp.seconds, decoded[1].timestamp.nanos) == (2, 500_000_000)
    assert [m.log_time for _, _, m in logs] == [0, 2_500_000_000, 3_000_000_000]
    # the JSON events channel is unchanged
    events = read_log(p).events
    assert [e["kind"] for e in events] == ["warning", "fault", "stop"] and events[1]["node"] == "controller 3"


def test_metrics_written_at_the_end_of_a_run(adaptive_log: Path) -> None:
    rl = read_log(adaptive_log)
    followers = [str(i) for i in range(1, 7)]
    design = rl.design
    W = np.asarray(design["hull_weights"])
    t_ns, _ = rl.signals("1", "x")
    X = {a: rl.signals(a, "x")[1] for a in followers + ["7", "8"]}
    by_topic: dict[str, list] = {}
    for s, ch, m in messages(adaptive_log, "/metrics/"):
        assert s.name == "cosim.Sample"
        by_topic.setdefault(ch.topic, []).append((m.log_time, decoder(s)(m.data)))
    assert set(by_topic) == ({f"/metrics/{f}/hull_distance" for f in followers}
                             | {f"/metrics/{f}/xi_norm" for f in followers} | {"/metrics/hull_distance_max"})
    summary_final = json.loads(rl.summary["hull_distance_final"].replace("'", '"'))
    for i, f in enumerate(followers):
        hd = by_topic[f"/metrics/{f}/hull_distance"]
        assert [t for t, _ in hd] == t_ns.tolist()  # one sample per recorded step
        # the last sample equals the runner's own end-of-run distance (controllers.hull)
        assert hd[-1][1].value[0] == pytest.approx(summary_final[f], rel=1e-9, abs=1e-12)
        # ||xi_i|| = ||x_i - sum_j W_ij x_j|| (eq. (change)), recomputed here from the states
        xi = np.linalg.norm(X[f] - W[i, 0] * X["7"] - W[i, 1] * X["8"], axis=1)
        got = np.array([m.value[0] for _, m in by_topic[f"/metrics/{f}/xi_norm"]])
        np.testing.assert_allclose(got, xi, rtol=1e-12, atol=1e-12)
    hmax = np.array([m.value[0] for _, m in by_topic["/metrics/hull_distance_max"]])
    per = np.array([[m.value[0] for _, m in by_topic[f"/metrics/{f}/hull_distance"]] for f in followers])
    np.testing.assert_array_equal(hmax, per.max(axis=0))


def test_analyze_write_back_adds_metrics_and_keeps_everything_else(tmp_path: Path) -> None:
    from cosim.inprocess import run_inprocess
    from cosim.scenario import load_scenario

    s = load_scenario(EXAMPLES / "paper_static.toml").with_overrides(t_end=0.2)
    p = tmp_path / "plain.mcap"
    run_inprocess(s, out=p)  # the library call: no metrics unless asked
    before = [(ch.topic, m.log_time, m.sequence, bytes(m.data)) for _, ch, m in messages(p)]
    assert not any(t.startswith("/metrics/") for t, *_ in before)
    for _ in range(2):  # idempotent: the second write-back replaces the metrics, adds no channel
        r = cli("analyze", str(p), "--write-back")
        assert r.returncode == 0, r.stderr
    after = [(ch.topic, m.log_time, m.sequence, bytes(m.data)) for _, ch, m in messages(p)]
    assert [x for x in after if not x[0].startswith("/metrics/")] == before
    rl = read_log(p)
    assert rl.complete
    assert sorted(t for t in rl.topics if t.startswith("/metrics/")) == sorted(
        {f"/metrics/{f}/{k}" for f in s.followers for k in ("hull_distance", "xi_norm")} | {"/metrics/hull_distance_max"})
    assert len([m for _, ch, m in messages(p, "/metrics/1/hull_distance")]) == len(rl.signals("1", "x")[0])
    assert rl.meta == read_log(p).meta and rl.scenario_text and rl.design


def test_serve_plays_a_log_to_a_client(tmp_path: Path) -> None:
    pytest.importorskip("websockets")
    from cosim.live import serve_log
    from cosim.live.client import FoxgloveClient

    s_log = tmp_path / "static.mcap"
    assert cli("run", str(EXAMPLES / "paper_static.toml"), "--mode", "inprocess", "--t-end", "2",
               "--out", str(s_log)).returncode == 0
    ready = threading.Event()
    box: dict = {}

    def on_ready(view):
        box["url"] = view.url
        ready.set()

    th = threading.Thread(target=lambda: box.update(stats=serve_log(s_log, host="127.0.0.1", port=0, speed=4.0,
                                                                   wait_s=120, on_ready=on_ready)))
    th.start()
    try:
        assert ready.wait(120)
        got: dict[str, list] = {}
        with FoxgloveClient(box["url"]) as c:
            for _ in range(100_000):
                r = c.receive(timeout=5.0)
                if r is None:
                    break
                got.setdefault(r.topic, []).append(r)
    finally:
        th.join(600)
    assert not th.is_alive()
    assert box["stats"]["steps"] >= 2
    x = got["/agent/1/x"]
    assert len(x) >= 2 and all(len(r.message.value) == 2 for r in x)
    assert [r.log_time for r in x] == sorted(r.log_time for r in x)  # played in time order
    assert "/metrics/1/hull_distance" in got  # the log's own metric channels, served as they are
