"""Unit tests of cosim.runtime.integrity: key derivation, tags, sender mapping, secret files, redaction."""

from __future__ import annotations

import hashlib
import os

import numpy as np
import pytest

from cosim.runtime import protocol as P
from cosim.runtime.integrity import (
    TAG_BYTES, Integrity, IntegrityError, decode_secret, encode_secret, new_secret, node_key, read_secret_file,
    redact_toml, sender_of, write_secret_file,
)

ROOT = "cosim/run-1"


def test_sender_of_every_key():
    k = P.Keys("run-1")
    assert sender_of(ROOT, k.y("3")) == "plant 3"
    assert sender_of(ROOT, k.x("3")) == "plant 3"
    assert sender_of(ROOT, k.u("3")) == "controller 3"
    assert sender_of(ROOT, k.v("3")) == "controller 3"
    assert sender_of(ROOT, k.grant) == sender_of(ROOT, k.stop) == sender_of(ROOT, k.config) == "scheduler"
    assert sender_of(ROOT, k.node("controller", "3")) == "controller 3"
    assert sender_of(ROOT, k.node("process", "worker-0")) == "process worker-0"
    assert sender_of(ROOT, "cosim/other-run/agent/3/y") is None
    assert sender_of(ROOT, ROOT + "/agent/3/w") is None


def test_tag_is_the_documented_blake2b():
    """A third party implementing docs/PROTOCOL.md computes the same bytes."""
    secret = bytes(range(32))
    key = ROOT + "/agent/1/y"
    msg = P.encode_data(5, np.array([1.0, 2.0]))
    k = hashlib.blake2b(b"plant 1", key=secret, digest_size=32, person=b"cosim-node-key1").digest()
    want = hashlib.blake2b(key.encode() + b"\x00" + msg, key=k, digest_size=16).digest()
    assert node_key(secret, "plant 1") == k
    integ = Integrity(secret, ROOT)
    sealed = integ.seal(key, msg)
    assert sealed == msg + want and len(want) == TAG_BYTES
    # the hot-path closures compute the same
    assert integ.tagger(key)(msg) == want and integ.opener(key)(sealed) == msg
    assert integ.opener(key)(msg + bytes(16)) is None and integ.rejected.total == 1


def test_open_accepts_own_and_rejects_forged_replayed_and_foreign():
    secret = new_secret()
    a, b = Integrity(secret, ROOT), Integrity(secret, ROOT)
    key_y, key_u = ROOT + "/agent/1/y", ROOT + "/agent/1/u"
    msg = P.encode_data(0, np.array([3.0]))
    assert b.open(key_y, a.seal(key_y, msg)) == msg
    # no secret: a bare message, or a message sealed with another run's secret
    assert b.open(key_y, msg) is None
    assert b.open(key_y, Integrity(new_secret(), ROOT).seal(key_y, msg)) is None
    # a valid message replayed on another key (u of the same agent) fails
    assert b.open(key_u, a.seal(key_y, msg)) is None
    # one flipped bit anywhere fails
    sealed = bytearray(a.seal(key_y, msg))
    for i in range(len(sealed)):
        sealed[i] ^= 1
        assert b.open(key_y, bytes(sealed)) is None
        sealed[i] ^= 1
    assert b.open(key_y, b"") is None and b.open(ROOT + "/nobody", a.seal(key_y, msg)) is None
    rej = {r.reason: r.count for r in b.rejected.items()}
    assert b.rejected.total == 3 + len(sealed) + 2
    assert rej["bad MAC: not from plant 1"] >= 3 and "shorter than a tag" in rej


def test_documented_test_vector():
    """docs/PROTOCOL.md, section Integrity."""
    secret = bytes(range(32))
    msg = P.encode_data(5, np.array([1.0, 2.0]))
    assert msg.hex() == "637a0101020000000500000000000000000000000000f03f0000000000000040"
    assert node_key(secret, "plant 1").hex() == "28f31aa0ba3653eebca407cd0d64d542fd030dcc1cb1c7e30917ee9e853aaef2"
    tag = Integrity(secret, "cosim/demo1").tag("cosim/demo1/agent/1/y", msg)
    assert tag.hex() == "67fb6a1f7880cbfc36ad111e93ea9ea9"


def test_per_sender_keys_differ():
    s = new_secret()
    names = ["plant 1", "controller 1", "plant 2", "scheduler", "process worker-0"]
    assert len({node_key(s, n) for n in names}) == len(names)


def test_secret_file_round_trip_and_permissions(tmp_path):
    s = new_secret()
    p = write_secret_file(tmp_path / "secret", s)
    assert (os.stat(p).st_mode & 0o777) == 0o600
    assert read_secret_file(p) == s
    os.chmod(p, 0o644)
    with pytest.raises(IntegrityError, match="accessible to other users"):
        read_secret_file(p)
    with pytest.raises(IntegrityError, match="cannot read"):
        read_secret_file(tmp_path / "missing")
    assert decode_secret(" " + encode_secret(s) + "\n", "x") == s
    with pytest.raises(IntegrityError, match="64 hexadecimal digits"):
        decode_secret("abc", "env X")


def test_redact_toml_keeps_everything_but_the_password():
    text = ('[network]\nusername = "alice"\npassword = "s3cr\\"et"   # the password\n'
            "  password='x'\n[run]\nname = \"password\"\n")
    out = redact_toml(text)
    assert 's3cr' not in out and "'x'" not in out
    assert 'username = "alice"' in out and "# the password" in out and 'name = "password"' in out
    assert out.count('"<redacted>"') == 2
