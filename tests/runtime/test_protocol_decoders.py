"""Every decoder of cosim.runtime.protocol checks lengths: a truncated or oversized message is a
ProtocolError naming the message kind, the length expected and the length received (never a
struct.error or a numpy error escaping), and FAIL's structured payload round-trips
(docs/PROTOCOL.md, sections 3 and 6a)."""

from __future__ import annotations

import json
import re
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cosim.runtime import protocol as P

FAIL_MSG = P.FailReport(P.FailKind.LAW_ERROR, 7, "controller 3", "LawError: gain is NaN")


def _messages() -> dict[str, tuple[bytes, object]]:
    """name -> (a valid message, its decoder)."""
    return {
        "DATA": (P.encode_data(3, np.arange(4.0)), P.decode_data),
        "STOP": (P.encode_control(P.Kind.STOP, 9, "completed"), P.decode_text),
        "READY": (P.encode_json(P.Kind.READY, -1, {"role": "plant"}), P.decode_text),
        "HEARTBEAT": (P.encode_heartbeat(4, 0.25, 7), P.decode_heartbeat),
        "ACK": (P.encode_ack(7, np.ones((4, 2)), np.array([4, 6]), np.ones((2, 3))), P.decode_ack),
        "ACK ": (P.encode_ack(7, np.ones((4, 2)), np.array([4, 6]), np.ones((2, 3))), P.ack_timing_count),
        "FAIL": (P.encode_fail(FAIL_MSG), P.decode_fail),
    }


MESSAGES = _messages()


@pytest.mark.parametrize("name", list(MESSAGES))
def test_every_truncation_and_extension_is_a_protocol_error_naming_kind_and_lengths(name):
    buf, decode = MESSAGES[name]
    decode(buf)  # the whole message decodes
    kind = name.strip()
    for n in range(len(buf)):
        with pytest.raises(P.ProtocolError) as info:
            decode(buf[:n])
        msg = str(info.value)
        assert f"of {n} bytes" in msg, msg
        if n >= P.HEADER_SIZE:
            assert msg.startswith(f"{kind} message of {n} bytes, expected "), msg
    for extra in (1, 7, 8, 64):
        with pytest.raises(P.ProtocolError, match=rf"^{kind} message of {len(buf) + extra} bytes, expected \d+"):
            decode(buf + bytes(extra))


@pytest.mark.parametrize("size", range(16, 32))
def test_a_16_to_31_byte_ack_is_a_protocol_error(size):
    """The ACK sub-header is 16 bytes: shorter ACKs used to let struct.error escape."""
    buf = struct.pack("<2sBBIq", b"cz", P.VERSION, int(P.Kind.ACK), 16, 5) + bytes(size - 16)
    for decode in (P.decode_ack, P.ack_timing_count):
        with pytest.raises(P.ProtocolError, match=rf"^ACK message of {size} bytes, expected at least 32"):
            decode(buf)


def test_an_ack_whose_count_disagrees_with_its_sub_header_is_refused():
    buf = bytearray(P.encode_ack(7, np.ones((4, 2)), np.zeros(0, np.int64), np.zeros((0, 0))))
    struct.pack_into("<I", buf, 4, 8)  # count says 8 payload bytes, the sub-header 16 + 64
    with pytest.raises(P.ProtocolError, match=r"ACK message of 96 bytes, expected 96 \(count 8;"):
        P.decode_ack(bytes(buf))


@settings(max_examples=300, deadline=None)
@given(name=st.sampled_from(list(MESSAGES)), data=st.data())
def test_random_damage_never_escapes_as_another_error(name, data):
    """Any cut, extension or byte flip of a valid message decodes or raises ProtocolError only."""
    buf, decode = MESSAGES[name]
    raw = bytearray(buf)
    cut = data.draw(st.integers(0, len(raw) + 40))
    raw = raw[:cut] if cut <= len(raw) else raw + bytes(cut - len(raw))
    for _ in range(data.draw(st.integers(0, 4))):
        if raw:
            raw[data.draw(st.integers(0, len(raw) - 1))] = data.draw(st.integers(0, 255))
    try:
        decode(bytes(raw))
    except P.ProtocolError:
        pass


@settings(max_examples=200, deadline=None)
@given(kind=st.sampled_from(list(P.FailKind)), step=st.integers(-1, 2**40), node=st.text(min_size=1),
       message=st.text(), t=st.floats(allow_nan=False, allow_infinity=False))
def test_fail_round_trips(kind, step, node, message, t):
    fail = P.FailReport(kind, step, node, message, t if kind is P.FailKind.TERMINATED else None)
    assert P.decode_fail(P.encode_fail(fail)) == fail


def test_fail_wire_format_and_user_text():
    """docs/PROTOCOL.md section 6a: header step, payload the JSON object {kind, node, message, t}; the
    text the run ends with is what it was before the payload had fields."""
    buf = P.encode_fail(FAIL_MSG)
    kind, step, text = P.decode_text(buf)
    assert (kind, step) == (P.Kind.FAIL, 7)
    assert json.loads(text) == {"kind": "law_error", "node": "controller 3", "message": "LawError: gain is NaN",
                                "t": None}
    assert FAIL_MSG.text() == "controller 3 failed at step 7: LawError: gain is NaN"
    term = P.decode_fail(P.encode_fail(P.FailReport(P.FailKind.TERMINATED, 2000, "plant 3", "the FMU stopped", 2.0)))
    assert term.text() == "terminated at t = 2.0: the FMU stopped" and term.t == 2.0


def test_fail_text_payload_of_earlier_nodes_and_unknown_kinds_are_errors():
    old = P.decode_fail(P.encode_control(P.Kind.FAIL, 4, "plant 3 failed at step 4: interrupted (SIGTERM)"))
    assert (old.kind, old.step, old.node) == (P.FailKind.ERROR, 4, None)
    assert old.text() == "plant 3 failed at step 4: interrupted (SIGTERM)"
    new = P.decode_fail(P.encode_json(P.Kind.FAIL, 4, {"kind": "meteor", "node": "plant 3", "message": "boom"}))
    assert new.kind is P.FailKind.ERROR and new.text() == "plant 3 failed at step 4: boom"


@pytest.mark.parametrize("payload, why", [
    ("{not json", "not JSON"),
    ('{"kind": "error", "message": "x"}', "strings kind, node, message"),
    ('{"kind": 3, "node": "plant 1", "message": "x"}', "strings kind, node, message"),
    ('{"kind": "error", "node": null, "message": "x"}', "strings kind, node, message"),
    ('{"kind": "terminated", "node": "plant 1", "message": "x", "t": "soon"}', "expected the simulated time"),
    ('{"kind": "terminated", "node": "plant 1", "message": "x", "t": true}', "expected the simulated time"),
])
def test_malformed_fail_payloads_are_protocol_errors(payload, why):
    with pytest.raises(P.ProtocolError, match=re.escape(why)):
        P.decode_fail(P.encode_control(P.Kind.FAIL, 1, payload))


def test_a_decoder_given_another_kind_names_both():
    with pytest.raises(P.ProtocolError, match="expected a FAIL message, got STOP"):
        P.decode_fail(P.encode_control(P.Kind.STOP, 1, "completed"))
    with pytest.raises(P.ProtocolError, match="expected an ACK message, got HEARTBEAT"):
        P.decode_ack(P.encode_heartbeat(1, 0.0, 1))
    with pytest.raises(P.ProtocolError, match="expected a HEARTBEAT message, got ACK"):
        P.decode_heartbeat(MESSAGES["ACK"][0])


class _Divergence(RuntimeError):
    pass


_Divergence.__name__ = "DivergenceError"


class PlantTerminated(RuntimeError):
    def __init__(self, message: str, t: float) -> None:
        super().__init__(message)
        self.t = t


@pytest.mark.parametrize("exc, role, kind", [
    (_Divergence("y is not finite"), "plant", P.FailKind.DIVERGENCE),
    (RuntimeError("FMU said no"), "plant", P.FailKind.PLANT_ERROR),
    (ValueError("bad gain"), "controller", P.FailKind.LAW_ERROR),
    (P.ProtocolError("a second value"), "controller", P.FailKind.PROTOCOL),
    (KeyboardInterrupt(), "plant", P.FailKind.INTERRUPTED),
    (OSError("session closed"), None, P.FailKind.PROCESS_ERROR),
])
def test_failure_of_tells_the_kind_and_keeps_the_text(exc, role, kind):
    fail = P.failure_of(exc, "plant 2", role, 300)
    assert fail.kind is kind
    assert fail.text() == f"plant 2 failed at step 300: {type(exc).__name__}: {exc}"


def test_failure_of_a_termination():
    fail = P.failure_of(PlantTerminated("the FMU requested termination", 2.0), "plant 3", "plant", 2000)
    assert (fail.kind, fail.t, fail.message) == (P.FailKind.TERMINATED, 2.0, "the FMU requested termination")
