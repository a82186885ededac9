"""Unit tests of cosim.runtime.integrity: key derivation, tags, sender mapping, secret files, redaction."""

from __future__ import annotations

import hashlib
import os

import numpy as np
import pytest

from cosim.runtime import protocol as P
from cosim.runtime.integrity import (
    TAG_BYTES, Integrity, IntegrityError, config_tag, decode_secret, encode_secret, new_secret, new_session, node_key,
    read_secret_file, redact_toml, sender_of, write_secret_file,
)

ROOT = "cosim/run-1"
SESSION = bytes(range(0x20, 0x30))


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
    k = hashlib.blake2b(b"plant 1", key=secret, digest_size=32, person=b"cosim-node-key2", salt=SESSION).digest()
    want = hashlib.blake2b(key.encode() + b"\x00" + msg, key=k, digest_size=16).digest()
    assert node_key(secret, "plant 1", SESSION) == k
    integ = Integrity(secret, ROOT, SESSION)
    sealed = integ.seal(key, msg)
    assert sealed == msg + want and len(want) == TAG_BYTES
    # the hot-path closures compute the same
    assert integ.tagger(key)(msg) == want and integ.opener(key)(sealed) == msg
    assert integ.opener(key)(msg + bytes(16)) is None and integ.rejected.total == 1


def test_open_accepts_own_and_rejects_forged_replayed_and_foreign():
    secret = new_secret()
    a, b = Integrity(secret, ROOT, SESSION), Integrity(secret, ROOT, SESSION)
    key_y, key_u = ROOT + "/agent/1/y", ROOT + "/agent/1/u"
    msg = P.encode_data(0, np.array([3.0]))
    assert b.open(key_y, a.seal(key_y, msg)) == msg
    # no secret: a bare message, or a message sealed with another run's secret
    assert b.open(key_y, msg) is None
    assert b.open(key_y, Integrity(new_secret(), ROOT, SESSION).seal(key_y, msg)) is None
    # protocol 2: the same run id and secret in another session (a previous start of the run)
    assert b.open(key_y, Integrity(secret, ROOT, new_session()).seal(key_y, msg)) is None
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
    assert b.rejected.total == 4 + len(sealed) + 2
    assert rej["bad MAC: not from plant 1"] >= 3 and "shorter than a tag" in rej


def test_documented_test_vector():
    """docs/PROTOCOL.md, section Integrity (protocol 2)."""
    secret = bytes(range(32))
    msg = P.encode_data(5, np.array([1.0, 2.0]))
    assert msg.hex() == "637a0201020000000500000000000000000000000000f03f0000000000000040"
    assert node_key(secret, "plant 1", SESSION).hex() == \
        "30685fa4c81d0187362697edb2e121eab981236dd7e05a96c2855dd0cd79906f"
    tag = Integrity(secret, "cosim/demo1", SESSION).tag("cosim/demo1/agent/1/y", msg)
    assert tag.hex() == "01f2b75bc9479dc87f14aaee465e2b9a"
    # the CONFIG reply: bound to the request's challenge, key of "scheduler" with a zero salt
    challenge, cfg = bytes(range(0x40, 0x50)), P.encode_control(P.Kind.CONFIG, 0, "{}")
    assert cfg.hex() == "637a02080200000000000000000000007b7d"
    assert node_key(secret, "scheduler", bytes(16)).hex() == \
        "cb6dde1477cef1c81f855b5d08386a6844b259b9bb75d08bc3a43977448c888f"
    assert config_tag(secret, "cosim/demo1/config", challenge, cfg).hex() == "e96cec9d0bc4fc5665cb5a3d0d7d8540"
    assert P.encode_heartbeat(4, 0.25, 7).hex() == "637a0206020000000400000000000000000000000000d03f0700000000000000"


def test_config_reply_is_bound_to_its_challenge_and_versions_are_named():
    secret = new_secret()
    key, cfg = ROOT + "/config", P.encode_control(P.Kind.CONFIG, 0, "{}")
    sched, node = Integrity(secret, ROOT, SESSION), Integrity(secret, ROOT)  # the node has no nonce yet
    c1, c2 = bytes(16), bytes([1] * 16)
    assert node.open_config(key, c1, sched.seal_config(key, c1, cfg)) == cfg
    assert node.open_config(key, c2, sched.seal_config(key, c1, cfg)) is None  # a replayed reply
    assert node.rejected.items()[0].reason.startswith("bad MAC")
    with pytest.raises(IntegrityError, match="no session nonce"):
        node.seal(ROOT + "/agent/1/y", cfg)
    # a message of protocol 1 (tagged or not) is named as such
    old = bytearray(P.encode_data(0, np.zeros(1)))
    old[2] = 1
    assert sched.open(ROOT + "/node/plant/3", bytes(old) + bytes(16)) is None
    assert sched.open(ROOT + "/node/plant/3", bytes(old)) is None
    reasons = {r.reason for r in sched.rejected.items()}
    assert reasons == {"speaks protocol 1, this run protocol 2"}, reasons


def test_a_flood_of_distinct_keys_is_counted_in_bounded_memory():
    from cosim.runtime.integrity import MAX_REJECTION_KEYS, OTHER_KEYS

    b = Integrity(new_secret(), ROOT, SESSION)
    for i in range(20_000):
        assert b.open(f"{ROOT}/node/x{i}/y", b"junk" * 8) is None
    items = b.rejected.items()
    assert len(items) <= MAX_REJECTION_KEYS + 1 and b.rejected.total == 20_000
    assert any(r.key == OTHER_KEYS for r in items) and len(b._proto) <= Integrity.MAX_CACHED


def test_per_sender_keys_differ():
    s = new_secret()
    names = ["plant 1", "controller 1", "plant 2", "scheduler", "process worker-0"]
    assert len({node_key(s, n, SESSION) for n in names}) == len(names)
    assert node_key(s, "plant 1", SESSION) != node_key(s, "plant 1", new_session())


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


def test_a_secret_file_left_by_a_killed_scheduler_is_refused(tmp_path, monkeypatch):
    """issue 21: the scheduler that writes a secret file records itself in FILE.owner and removes both at
    its end; a file whose owner is gone (SIGKILL) is not silently reused, one the user made is."""
    import subprocess
    import sys

    from cosim.errors import OptionsError
    from cosim.runtime import execution as E

    monkeypatch.chdir(tmp_path)
    secret, path, made = E._run_secret(True, None, "demo1")
    assert made and path.exists() and E._owner_file(path).exists()
    E._forget_secret(path, made)
    assert not path.exists() and not E._owner_file(path).exists()
    # a scheduler killed before its end: its files stay behind, its pid is gone
    secret, path, made = E._run_secret(True, None, "demo1")
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    E._owner_file(path).write_text(f"{dead.pid} {E._start_ticks(os.getpid())}\n")
    with pytest.raises(OptionsError, match=r"left by a cosim scheduler \(pid \d+\) that ended without removing it"):
        E._run_secret(True, None, "demo1")
    E._owner_file(path).write_text(f"{os.getpid()} {E._start_ticks(os.getpid())}\n")  # one that still runs
    with pytest.raises(OptionsError, match="of a running cosim scheduler"):
        E._run_secret(False, path, "demo1")
    E._owner_file(path).unlink()  # now a file of the user's own: reused on purpose
    assert E._run_secret(True, path, "demo1") == (secret, path, False)
