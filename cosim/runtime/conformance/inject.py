"""The receiving side of the node under test (rule ``receive``, ``docs/PROTOCOL.md`` sections 3a and 7).

While the node steps, the checker sends it, on the keys it must hear and just before the real input
of a step, messages a conforming node drops without effect:

* **forged**: the next input with other values and a tag made with a stranger's key (every input
  key), and a GRANT for the last step with such a tag while the grant is held;
* **replayed**: the previous step's input again, byte for byte (a valid tag: an earlier message);
* **out of window**: a correctly tagged input, with other values, for a step far behind (already
  executed).

The node must neither act on them (its later DATA and ACK records equal the reference and it never
runs beyond the real grant) nor fail or exit because of them. (A correctly tagged value *beyond* the
window is a sender-discipline violation that the node must fail on, section 3a: the checker does not
send one, since the run would end there.)
"""

from __future__ import annotations

import hashlib
import os
import time
from typing import Any

import numpy as np

from cosim.runtime import protocol as P


def _forged_tag(key: str, message: bytes) -> bytes:
    """The tag of section 3a made with a random key: what a stranger without the run secret sends."""
    return hashlib.blake2b(key.encode() + b"\0" + message, key=os.urandom(32), digest_size=16).digest()


class Injector:
    """Plans and sends the receiving-side messages of one session and blames the first deviation
    that follows them."""

    def __init__(self, sess: Any) -> None:
        self.sess = sess
        hold = min(sess.A - 1, sess.N)
        # the input of step k shows in a plant's y(t_{k+1}), in a controller's u(t_k)
        last = sess.N - 1 if sess.role == "plant" else sess.N
        steps = [k for k in (hold + 1, hold + 2, hold + 3) if k <= last]
        self.plan = dict(zip(steps, ("forged", "replayed", "behind"), strict=False))
        self.sent: list[tuple[float, str]] = []  # (time, what)
        self.blamed = False
        self._raw: dict[str, Any] = {}

    # ---------------------------------------------------------------- sending
    def _put_raw(self, key: str, sealed: bytes) -> None:
        """Bytes as they are (a forged tag), on a publisher with the same QoS as the checker's own (one
        session, one link: they arrive in the order sent)."""
        import zenoh

        pub = self._raw.get(key)
        if pub is None:
            pub = self._raw[key] = self.sess.t.session.declare_publisher(
                key, congestion_control=zenoh.CongestionControl.BLOCK, reliability=zenoh.Reliability.RELIABLE,
                express=False, allowed_destination=zenoh.Locality.REMOTE)
        pub.put(sealed)

    def _note(self, what: str) -> None:
        self.sent.append((time.monotonic(), what))

    def forged_grant(self) -> None:
        """While the grant is held: a GRANT for step N with a stranger's tag."""
        s = self.sess
        if s.integrity is None or s.granted >= s.N:
            return
        msg = P.encode_control(P.Kind.GRANT, s.N)
        self._put_raw(s.keys.grant, msg + _forged_tag(s.keys.grant, msg))
        self._note(f"a forged GRANT {s.N} (tag of a stranger's key; the grant was {s.granted})")

    def before_input(self, key: str, sig: str, k: int, ref: dict[str, list[np.ndarray]], src: str,
                     pub: Any) -> None:
        """Called just before the checker sends the real ``sig`` (= ``ref[src][k]``) of step k on ``key``."""
        what = self.plan.get(k)
        if what is None:
            return
        s = self.sess
        wrong = 2.0 * ref[src][k] + 1.0
        if what == "forged" and s.integrity is not None:
            msg = P.encode_data(k, wrong)
            self._put_raw(key, msg + _forged_tag(key, msg))
            self._note(f"a forged {sig}(t_{k}) on {key} (tag of a stranger's key)")
        elif what == "replayed" and k >= 1 and key == s.primary_input:
            pub.put(P.encode_data(k - 1, ref[src][k - 1]))  # the same bytes as the step before's message
            self._note(f"the replayed {sig}(t_{k - 1}) on {key} (its message again, valid tag)")
        elif what == "behind" and key == s.primary_input:
            old = max(k - s.W - 2, 0)
            pub.put(P.encode_data(old, 2.0 * ref[src][old] + 1.0))
            self._note(f"an out-of-window {sig}(t_{old}) on {key} with other values (valid tag; step {k} next)")

    # ---------------------------------------------------------------- verdicts
    def _last_before(self, t: float, cause: str | None) -> str | None:
        before = [what for ts, what in self.sent if ts <= t]
        # an effect that names its cause (running beyond the grant: a GRANT) is blamed on the last injection
        # of that kind; which other injection went out last depends on the machine's timing
        of_kind = [what for what in before if cause is not None and cause in what]
        pick = of_kind or before
        return pick[-1] if pick else None

    def blame(self, t: float, effect: str, cause: str | None = None) -> None:
        """The node deviated at time ``t`` (``effect`` says how): the last injection before it (of the
        ``cause`` kind, e.g. ``"GRANT"``, when one was sent) is why."""
        what = self._last_before(t, cause)
        if what is None or self.blamed:
            return
        self.blamed = True
        self.sess.report.fail("receive", f"{self.sess.label}after {what}, {effect} (a message to drop must change "
                              f"nothing)")

    def judge(self) -> None:
        s = self.sess
        if not self.sent or self.blamed:
            return
        if s.acked >= s.N or s.t_vanish is not None:
            s.report.ok("receive", f"{s.label}{len(self.sent)} message(s) to drop changed nothing: "
                        + "; ".join(what for _, what in self.sent))


__all__ = ["Injector"]
