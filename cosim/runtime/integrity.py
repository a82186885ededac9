"""Message integrity of a distributed run: who may say what, checked on every message.

Each run has a fresh 32-byte **run secret** (:func:`new_secret`). The scheduler hands it to the nodes
it launches in the environment variable ``COSIM_RUN_SECRET`` (never on a command line, which ``ps``
shows); a hand-started node reads it from a file (``--secret-file``, mode 0600) or an environment
variable (``--secret-env``) named on its command line.

Every key has exactly one sender (:func:`sender_of`): ``agent/i/y`` and ``analysis/i/x`` plant i,
``agent/i/u`` and ``agent/i/v`` controller i, ``ctl/*`` and ``config`` the scheduler,
``node/<role>/<name>`` the node it names. Each sender has its own key, derived from the run secret::

    node_key(sender) = BLAKE2b(data = sender (UTF-8), key = run secret, digest_size = 32,
                               person = b"cosim-node-key1")

and every message carries, appended after the protocol message, a 16-byte tag::

    tag = BLAKE2b(data = key expression (UTF-8) || 0x00 || message, key = node_key(sender of the key
                  expression), digest_size = 16)

A receiver recomputes the tag with the key of the *expected* sender of the key expression the message
arrived on, so a message from anyone else (no run secret, or another node's key) fails the check, and
so does a message replayed on another key or from another run. A message that fails is dropped and
counted (:class:`Rejections`); it never reaches the node's logic.

The tag proves that a holder of the run secret produced the message for that key: the run's own
processes are trusted alike (a worker hosts several nodes and derives each node's key).
``docs/PROTOCOL.md`` (section Integrity) is the normative description.
"""

from __future__ import annotations

import hashlib
import hmac
import os
import secrets
import stat
import threading
from dataclasses import dataclass, field
from pathlib import Path

from cosim.errors import CosimError

SECRET_ENV = "COSIM_RUN_SECRET"
#: ``COSIM_INTEGRITY=off`` (measurements only: ``bench/bench_integrity.py``) runs without tags; the
#: log's ``integrity`` metadata then says ``off``
SWITCH_ENV = "COSIM_INTEGRITY"
SECRET_BYTES = 32
TAG_BYTES = 16
PERSON = b"cosim-node-key1"
SCHEDULER = "scheduler"

#: redacted values in logs and CONFIG
REDACTED = "<redacted>"


class IntegrityError(CosimError, ValueError):
    """A run secret that cannot be read or used (names the file or variable and why)."""


def enabled() -> bool:
    """False only when ``COSIM_INTEGRITY=off`` (benchmark comparison); on by default in every mode."""
    return os.environ.get(SWITCH_ENV, "on").strip().lower() != "off"


def new_secret() -> bytes:
    """A fresh run secret (32 random bytes from the OS)."""
    return secrets.token_bytes(SECRET_BYTES)


def encode_secret(secret: bytes) -> str:
    return secret.hex()


def decode_secret(text: str, where: str) -> bytes:
    """The secret in ``text`` (64 hex digits, surrounding white space ignored)."""
    t = text.strip()
    try:
        raw = bytes.fromhex(t)
    except ValueError:
        raise IntegrityError(f"{where}: the run secret must be {2 * SECRET_BYTES} hexadecimal digits") from None
    if len(raw) != SECRET_BYTES:
        raise IntegrityError(f"{where}: the run secret must be {2 * SECRET_BYTES} hexadecimal digits, "
                             f"got {len(t)}")
    return raw


def write_secret_file(path: str | Path, secret: bytes) -> Path:
    """Write ``secret`` (hex) to a new file readable only by its owner (mode 0600)."""
    p = Path(path)
    fd = os.open(p, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        os.fchmod(f.fileno(), 0o600)
        f.write(encode_secret(secret) + "\n")
    return p


def read_secret_file(path: str | Path) -> bytes:
    """The run secret in ``path``; refuses a file that others may read (it would not be secret)."""
    p = Path(path)
    try:
        st = p.stat()
        text = p.read_text()
    except OSError as exc:
        raise IntegrityError(f"{p}: cannot read the run secret: {exc.strerror}") from None
    if st.st_mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise IntegrityError(f"{p}: the run secret file is accessible to other users "
                             f"(mode {stat.S_IMODE(st.st_mode):04o}); chmod 600 it")
    return decode_secret(text, str(p))


def secret_from_env(var: str = SECRET_ENV) -> bytes | None:
    text = os.environ.get(var)
    return None if text is None else decode_secret(text, f"environment variable {var}")


def node_key(secret: bytes, sender: str) -> bytes:
    """The MAC key of one sender (``"plant 3"``, ``"controller 3"``, ``"scheduler"``, ``"process worker-0"``)."""
    return hashlib.blake2b(sender.encode(), key=secret, digest_size=32, person=PERSON).digest()


def sender_of(root: str, key: str) -> str | None:
    """The one node allowed to publish on ``key`` (None: no cosim node does; such messages are dropped).

    ``root`` is ``cosim/<run id>``."""
    if not key.startswith(root + "/"):
        return None
    parts = key[len(root) + 1:].split("/")
    if len(parts) == 3 and parts[0] == "agent":
        return {"y": f"plant {parts[1]}", "u": f"controller {parts[1]}", "v": f"controller {parts[1]}"}.get(parts[2])
    if len(parts) == 3 and parts[0] == "analysis" and parts[2] == "x":
        return f"plant {parts[1]}"
    if parts in (["ctl", "grant"], ["ctl", "stop"], ["config"]):
        return SCHEDULER
    if len(parts) == 3 and parts[0] == "node":
        return f"{parts[1]} {parts[2]}"
    return None


@dataclass
class Rejection:
    key: str
    sender: str | None  # the node the key belongs to (who the message claims to be)
    reason: str
    count: int = 0


@dataclass
class Rejections:
    """Counts of dropped messages per (key, reason); thread-safe (Zenoh callbacks)."""

    by: dict[tuple[str, str], Rejection] = field(default_factory=dict)
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    def add(self, key: str, sender: str | None, reason: str) -> bool:
        """Count one; True for the first of its (key, reason)."""
        with self._lock:
            r = self.by.get((key, reason))
            first = r is None
            if first:
                r = self.by[(key, reason)] = Rejection(key, sender, reason)
            r.count += 1
        return first

    @property
    def total(self) -> int:
        return sum(r.count for r in self.by.values())

    def items(self) -> list[Rejection]:
        with self._lock:
            return [Rejection(r.key, r.sender, r.reason, r.count) for r in self.by.values()]

    def summary(self) -> str:
        return "; ".join(f"{r.count} on {r.key} ({r.reason})" for r in self.items())


class Integrity:
    """Seals outgoing and checks incoming messages of one run (``root`` = ``cosim/<run id>``)."""

    def __init__(self, secret: bytes, root: str) -> None:
        if len(secret) != SECRET_BYTES:
            raise IntegrityError(f"a run secret has {SECRET_BYTES} bytes, got {len(secret)}")
        self._secret = secret
        self.root = root
        self._proto: dict[str, object] = {}  # key expression -> BLAKE2b state after key || 0x00
        self._lock = threading.Lock()
        self.rejected = Rejections()

    def _state(self, key: str):
        h = self._proto.get(key)
        if h is None:
            sender = sender_of(self.root, key)
            if sender is None:
                return None
            h = hashlib.blake2b(key.encode() + b"\x00", key=node_key(self._secret, sender), digest_size=TAG_BYTES)
            with self._lock:
                self._proto[key] = h
        return h

    def tag(self, key: str, message: bytes) -> bytes:
        h = self._state(key)
        if h is None:
            raise IntegrityError(f"no cosim node publishes on {key!r}")
        h = h.copy()
        h.update(message)
        return h.digest()

    def template(self, key: str):
        """The keyed BLAKE2b state of ``key`` after ``key || 0x00`` (None: no cosim node publishes on
        ``key``). The hot paths copy it per message (``.copy()``: no key set-up, no look-up)."""
        return self._state(key)

    def tagger(self, key: str):
        """``tag(message)`` for one key expression (the hot path of a publisher: no look-up)."""
        h0 = self._state(key)
        if h0 is None:
            raise IntegrityError(f"no cosim node publishes on {key!r}")
        copy = h0.copy

        def tag(message: bytes) -> bytes:
            h = copy()
            h.update(message)
            return h.digest()

        return tag

    def opener(self, key: str):
        """``open(sealed)`` for one key expression (the hot path of a subscriber)."""
        h0 = self._state(key)
        if h0 is None:
            return lambda sealed: self.open(key, sealed)
        copy, eq, n, slow = h0.copy, hmac.compare_digest, TAG_BYTES, self.open

        def open_(sealed: bytes) -> bytes | None:
            msg = sealed[:-n]
            h = copy()
            h.update(msg)
            # a sealed message shorter than a tag leaves a shorter "tag": compare_digest is False
            if eq(h.digest(), sealed[-n:]):
                return msg
            return slow(key, sealed)  # counts it with its reason

        return open_

    def seal(self, key: str, message: bytes) -> bytes:
        """``message`` followed by its 16-byte tag for ``key``."""
        return message + self.tag(key, message)

    def open(self, key: str, sealed: bytes) -> bytes | None:
        """The message inside ``sealed`` if its tag is right for ``key``; else None (counted)."""
        h = self._state(key)
        if h is None:
            self.rejected.add(key, None, "no cosim node publishes on this key")
            return None
        if len(sealed) < TAG_BYTES:
            self.rejected.add(key, sender_of(self.root, key), "shorter than a tag")
            return None
        msg = sealed[:-TAG_BYTES]
        h = h.copy()
        h.update(msg)
        if not hmac.compare_digest(h.digest(), sealed[-TAG_BYTES:]):
            self.rejected.add(key, sender_of(self.root, key), f"bad MAC: not from {sender_of(self.root, key)}")
            return None
        return msg


def redact_toml(text: str, keys: tuple[str, ...] = ("password",)) -> str:
    """``text`` with the value of every ``key = ...`` line of ``keys`` replaced by ``"<redacted>"``
    (comments kept; a scenario's passwords never reach a log)."""
    import re

    out = []
    pat = re.compile(r'^(\s*(?:%s)\s*=\s*)("(?:[^"\\]|\\.)*"|\'[^\']*\'|[^#\s]+)(.*)$' % "|".join(map(re.escape, keys)))
    for line in text.splitlines(keepends=True):
        m = pat.match(line.rstrip("\r\n"))
        if m:
            end = line[len(line.rstrip("\r\n")):]
            line = f'{m.group(1)}"{REDACTED}"{m.group(3)}{end}'
        out.append(line)
    return "".join(out)


__all__ = ["Integrity", "IntegrityError", "REDACTED", "Rejection", "Rejections", "SECRET_ENV", "TAG_BYTES",
           "decode_secret", "encode_secret", "new_secret", "node_key", "read_secret_file", "redact_toml",
           "secret_from_env", "sender_of", "write_secret_file"]
