"""Message integrity of a distributed run: who may say what, checked on every message.

Each run has a fresh 32-byte **run secret** (:func:`new_secret`). The scheduler hands it to the nodes
it launches in the environment variable ``COSIM_RUN_SECRET`` (never on a command line, which ``ps``
shows); a hand-started node reads it from a file (``--secret-file``, mode 0600) or an environment
variable (``--secret-env``) named on its command line.

Every key has exactly one sender (:func:`sender_of`): ``agent/i/y`` and ``analysis/i/x`` plant i,
``agent/i/u`` and ``agent/i/v`` controller i, ``ctl/*`` and ``config`` the scheduler,
``node/<role>/<name>`` the node it names. Each sender has its own key, derived from the run secret::

    node_key(sender) = BLAKE2b(data = sender (UTF-8), key = run secret, digest_size = 32,
                               person = b"cosim-node-key2", salt = session nonce)

and every message carries, appended after the protocol message, a 16-byte tag::

    tag = BLAKE2b(data = key expression (UTF-8) || 0x00 || message, key = node_key(sender of the key
                  expression), digest_size = 16)

The **session nonce** (16 random bytes, :func:`new_session`) is drawn by the scheduler at every start
of a run, even when the run id and the secret are reused, and told to the nodes in CONFIG: a message
recorded in another run (same id, same secret) fails the check in this one. CONFIG itself is sealed
before a node knows the nonce: the node's ``get`` carries a 16-byte challenge and the reply's tag
covers it, under ``node_key("scheduler")`` with a salt of 16 zero bytes (:func:`config_tag`).

A receiver recomputes the tag with the key of the *expected* sender of the key expression the message
arrived on, so a message from anyone else (no run secret, or another node's key) fails the check, and
so does a message replayed on another key or from another run. A message that fails is dropped and
counted (:class:`Rejections`, bounded in the number of distinct keys); it never reaches the node's logic.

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
from cosim.redaction import REDACTED, redact_toml  # re-exported: the runtime's users import them here

SECRET_ENV = "COSIM_RUN_SECRET"
#: ``COSIM_INTEGRITY=off`` (measurements only: ``bench/bench_integrity.py``) runs without tags; the
#: log's ``integrity`` metadata then says ``off``
SWITCH_ENV = "COSIM_INTEGRITY"
SECRET_BYTES = 32
TAG_BYTES = 16
#: protocol 2 (docs/PROTOCOL.md, Changelog): the personalization of node keys; protocol 1 used "cosim-node-key1"
PERSON = b"cosim-node-key2"
SCHEDULER = "scheduler"
NONCE_BYTES = 16  # the session nonce, drawn at every start of a run (salt of every node key)
CHALLENGE_BYTES = 16  # a node's CONFIG request payload
ZERO_SALT = bytes(NONCE_BYTES)  # the salt of the CONFIG reply's key (the node does not know the nonce yet)
#: the protocol version the tags belong to (cosim.runtime.protocol.VERSION; not imported: no numpy here)
PROTOCOL_VERSION = 2
#: distinct (key, reason) pairs counted one by one; beyond, one entry per reason (a flood of distinct
#: junk keys must not grow memory, REJECT reports, stderr or the log)
MAX_REJECTION_KEYS = 64
OTHER_KEYS = "(other keys)"



class IntegrityError(CosimError, ValueError):
    """A run secret that cannot be read or used (names the file or variable and why)."""


def enabled() -> bool:
    """False only when ``COSIM_INTEGRITY=off`` (benchmark comparison); on by default in every mode."""
    return os.environ.get(SWITCH_ENV, "on").strip().lower() != "off"


def new_secret() -> bytes:
    """A fresh run secret (32 random bytes from the OS)."""
    return secrets.token_bytes(SECRET_BYTES)


def new_session() -> bytes:
    """A fresh session nonce (16 random bytes): bound into every tag of one start of a run."""
    return secrets.token_bytes(NONCE_BYTES)


def decode_session(text: str, where: str) -> bytes:
    """The session nonce of CONFIG's ``"session"`` (32 hex digits)."""
    try:
        raw = bytes.fromhex(str(text))
    except ValueError:
        raw = b""
    if len(raw) != NONCE_BYTES:
        raise IntegrityError(f"{where}: CONFIG's session nonce must be {2 * NONCE_BYTES} hexadecimal digits, "
                             f"got {text!r}")
    return raw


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


def node_key(secret: bytes, sender: str, session: bytes) -> bytes:
    """The MAC key of one sender (``"plant 3"``, ``"controller 3"``, ``"scheduler"``, ``"process worker-0"``)
    in one session (``session``: the 16-byte nonce of CONFIG; :data:`ZERO_SALT` for the CONFIG reply)."""
    return hashlib.blake2b(sender.encode(), key=secret, digest_size=32, person=PERSON, salt=session).digest()


#: the Zenoh user name of runs whose user/password authentication is derived from the run secret
ZENOH_USER = "cosim"


def zenoh_credentials(secret: bytes) -> tuple[str, str]:
    """Zenoh ``(user, password)`` derived from the run secret (``docs/DISTRIBUTED.md``, Access control):
    password = hex(BLAKE2b(data = "zenoh usrpwd", key = S, digest_size = 16, person = "cosim-zenoh-pw2")).
    A process without the secret cannot open a session to the run's hub or peers."""
    pw = hashlib.blake2b(b"zenoh usrpwd", key=secret, digest_size=16, person=b"cosim-zenoh-pw2").hexdigest()
    return ZENOH_USER, pw


def config_tag(secret: bytes, key: str, challenge: bytes, message: bytes) -> bytes:
    """The tag of the CONFIG reply to a request with payload ``challenge`` on ``key`` (``cosim/R/config``)."""
    k = node_key(secret, SCHEDULER, ZERO_SALT)
    return hashlib.blake2b(key.encode() + b"\x00" + challenge + message, key=k, digest_size=TAG_BYTES).digest()


def new_challenge() -> bytes:
    """The 16 random bytes a node sends with its CONFIG request."""
    return secrets.token_bytes(CHALLENGE_BYTES)


def version_reason(message: bytes) -> str | None:
    """``"speaks protocol N, this run protocol 2"`` for a message whose header says magic ``cz`` with
    another version (it cannot carry a valid tag of this protocol); else None."""
    if len(message) >= 3 and message[:2] == b"cz" and message[2] != PROTOCOL_VERSION:
        return f"speaks protocol {message[2]}, this run protocol {PROTOCOL_VERSION}"
    return None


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
    if len(parts) == 3 and parts[0] == "node" and parts[1] in ("plant", "controller", "process"):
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
        """Count one; True for the first of its (key, reason). Past :data:`MAX_REJECTION_KEYS` distinct
        pairs, new keys are counted together per reason (key :data:`OTHER_KEYS`, sender None)."""
        with self._lock:
            r = self.by.get((key, reason))
            if r is None and len(self.by) >= MAX_REJECTION_KEYS:
                # "bad MAC: not from plant 7" -> "bad MAC": a bounded set of overflow entries
                key, sender, reason = OTHER_KEYS, None, reason.split(":")[0]
                r = self.by.get((key, reason))
            first = r is None
            if r is None:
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

    #: keyed states kept per key expression (the run's own keys); a flood of other keys is not cached
    MAX_CACHED = 4096

    def __init__(self, secret: bytes, root: str, session: bytes | None = None) -> None:
        if len(secret) != SECRET_BYTES:
            raise IntegrityError(f"a run secret has {SECRET_BYTES} bytes, got {len(secret)}")
        self._secret = secret
        self.root = root
        self._proto: dict[str, object] = {}  # key expression -> BLAKE2b state after key || 0x00
        self._lock = threading.Lock()
        self.rejected = Rejections()
        self.session: bytes | None = None
        self._keys: dict[str, bytes] = {}  # sender -> node key of this session
        if session is not None:
            self.start_session(session)

    def start_session(self, session: bytes) -> None:
        """Bind every later tag to ``session`` (the nonce of CONFIG); a node learns it from CONFIG."""
        if len(session) != NONCE_BYTES:
            raise IntegrityError(f"a session nonce has {NONCE_BYTES} bytes, got {len(session)}")
        with self._lock:
            self.session = bytes(session)
            self._proto = {}
            self._keys = {}

    def _state(self, key: str):
        h = self._proto.get(key)
        if h is None:
            sender = sender_of(self.root, key)
            if sender is None:
                return None
            if self.session is None:
                raise IntegrityError(f"no session nonce yet (CONFIG not received): cannot seal or check {key!r}")
            k = self._keys.get(sender) or node_key(self._secret, sender, self.session)
            h = hashlib.blake2b(key.encode() + b"\x00", key=k, digest_size=TAG_BYTES)
            with self._lock:
                if len(self._proto) < self.MAX_CACHED:
                    self._proto[key] = h
                    self._keys[sender] = k
        return h

    # ---- CONFIG (docs/PROTOCOL.md, section 3a: the reply is bound to the request's challenge)
    def seal_config(self, key: str, challenge: bytes, message: bytes) -> bytes:
        """The CONFIG reply ``message`` followed by its tag for the request's ``challenge``."""
        return message + config_tag(self._secret, key, challenge, message)

    def open_config(self, key: str, challenge: bytes, sealed: bytes) -> bytes | None:
        """The CONFIG message of a reply to our request with ``challenge``; None (counted) if its tag is
        wrong: a reply to another request (a replay), another run secret, or another protocol."""
        msg = sealed[:-TAG_BYTES]
        if len(sealed) >= TAG_BYTES and hmac.compare_digest(config_tag(self._secret, key, challenge, msg),
                                                           sealed[-TAG_BYTES:]):
            return msg
        self.rejected.add(key, SCHEDULER, version_reason(sealed)
                          or "bad MAC: not from the scheduler (another run secret, or a reply to another request)")
        return None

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
            self.rejected.add(key, sender_of(self.root, key), version_reason(sealed) or "shorter than a tag")
            return None
        msg = sealed[:-TAG_BYTES]
        h = h.copy()
        h.update(msg)
        if not hmac.compare_digest(h.digest(), sealed[-TAG_BYTES:]):
            sender = sender_of(self.root, key)
            # protocol 2: a header of another version names the versions (an older node, tagged or not)
            self.rejected.add(key, sender, version_reason(sealed)
                              or f"bad MAC: not from {sender}")
            return None
        return msg


__all__ = [
    "CHALLENGE_BYTES", "Integrity", "IntegrityError", "NONCE_BYTES", "REDACTED", "Rejection", "Rejections",
    "SECRET_ENV", "TAG_BYTES", "config_tag", "decode_secret", "decode_session", "encode_secret", "new_challenge",
    "new_secret", "new_session", "node_key", "read_secret_file", "redact_toml", "secret_from_env", "sender_of",
    "version_reason", "write_secret_file", "zenoh_credentials",
]
