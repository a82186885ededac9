"""The wire format and the node lifecycle of docs/PROTOCOL.md (no processes)."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from cosim.runtime import protocol as P


def test_data_roundtrip_and_layout():
    v = np.array([1.5, -2.25, 3.0])
    buf = P.encode_data(42, v)
    # documented layout: <2sBBIq header, then count float64
    assert buf[:16] == struct.pack("<2sBBIq", b"cz", 2, 1, 3, 42)
    assert buf[16:] == struct.pack("<3d", 1.5, -2.25, 3.0)
    k, out = P.decode_data(buf)
    assert k == 42 and np.array_equal(out, v)


def test_version_and_magic_are_checked():
    buf = bytearray(P.encode_data(0, np.zeros(1)))
    buf[2] = 1
    with pytest.raises(P.ProtocolError, match="speaks protocol 1, this run protocol 2"):
        P.decode_data(bytes(buf))
    with pytest.raises(P.ProtocolError, match="magic"):
        P.decode_data(b"xx" + bytes(buf[2:]))
    with pytest.raises(P.ProtocolError, match="shorter"):
        P.decode_header(b"cz")


def test_ack_roundtrip():
    timing = np.array([[1.0, 0.1], [2.0, 0.2]])
    steps = np.array([10, 20], dtype=np.int64)
    recs = np.arange(6.0).reshape(2, 3)
    last, t, s, r = P.decode_ack(P.encode_ack(21, timing, steps, recs))
    assert last == 21 and np.array_equal(t, timing) and np.array_equal(s, steps) and np.array_equal(r, recs)
    last, t, s, r = P.decode_ack(P.encode_ack(5, np.zeros((0, 2)), np.zeros(0, np.int64), np.zeros((0, 0))))
    assert last == 5 and t.shape == (0, 2) and s.shape == (0,)


def test_text_and_heartbeat():
    kind, step, text = P.decode_text(P.encode_control(P.Kind.FAIL, 7, "plant 3 failed"))
    assert (kind, step, text) == (P.Kind.FAIL, 7, "plant 3 failed")
    assert P.decode_heartbeat(P.encode_heartbeat(9, 0.5, 3)) == (9, 0.5, 3)
    assert P.encode_heartbeat(-1, 0.0, 1)[16:] == struct.pack("<dQ", 0.0, 1)  # protocol 2: busy s, seq


def test_keys_are_per_run():
    a, b = P.Keys("run-a"), P.Keys("run-b")
    assert a.y("3") == "cosim/run-a/agent/3/y" and b.y("3") == "cosim/run-b/agent/3/y"
    assert a.parse_node("cosim/run-a/node/controller/3") == ("controller", "3")
    with pytest.raises(P.ProtocolError):
        P.Keys("bad/id")
    with pytest.raises(P.ProtocolError):
        a.parse_node("cosim/run-b/node/plant/1")


def test_lifecycle_order_is_enforced():
    life = P.Lifecycle("plant 1")
    with pytest.raises(P.ProtocolError, match="not allowed"):
        life.to(P.Phase.READY)
    for ph in (P.Phase.CONFIGURED, P.Phase.ALIVE, P.Phase.READY, P.Phase.STEPPING, P.Phase.DONE):
        life.to(ph)
    life.to(P.Phase.STOPPED)
    with pytest.raises(P.ProtocolError):
        life.to(P.Phase.STEPPING)
    broken = P.Lifecycle("controller 2")
    broken.to(P.Phase.FAILED)  # FAIL may follow any phase
    with pytest.raises(P.ProtocolError):
        broken.to(P.Phase.CONFIGURED)


def test_process_plan_and_node_command_lines():
    from cosim.runtime.execution import node_args, plan_processes
    from cosim.runtime.transport import NetworkOptions

    plan = plan_processes(["1", "2", "3"], 1)
    assert [p[0] for p in plan] == ["plant 1", "controller 1", "plant 2", "controller 2", "plant 3", "controller 3"]
    grouped = plan_processes([str(i) for i in range(10)], 8)
    assert [p[0] for p in grouped] == ["worker 0", "worker 1", "worker 2"]
    assert grouped[0][1] == grouped[0][2] == ["0", "1", "2", "3"]
    args = node_args("controller 3", [], ["3"], "r1", NetworkOptions(connect=("tcp/127.0.0.1:7000",)))
    assert args[:3] == ["controller", "--agent", "3"] and "--run-id" in args and "tcp/127.0.0.1:7000" in args


def test_session_config_is_locked_down():
    from cosim.runtime.transport import NetworkOptions, session_config

    cfg = session_config(NetworkOptions(mode="client", connect=("tcp/127.0.0.1:7000",)))
    assert cfg["scouting/multicast/enabled"] is False
    # Zenoh's batching transport (its defaults), unless COSIM_ZENOH_LOWLATENCY=1 asks for the low-latency one
    assert cfg["transport/unicast/lowlatency"] is False and cfg["transport/unicast/qos/enabled"] is True
    low = session_config(NetworkOptions(mode="client", connect=("tcp/127.0.0.1:7000",), lowlatency=True))
    assert low["transport/unicast/lowlatency"] is True and low["transport/unicast/qos/enabled"] is False
    assert cfg["connect/endpoints"] == ["tcp/127.0.0.1:7000"] and cfg["listen/endpoints"] == []
