"""What the node under test really subscribes to (``docs/PROTOCOL.md`` sections 2 and 8).

READY lists the node's DATA subscriptions; Zenoh tells the truth. The checker declares a publisher
(delivering to other sessions only) on every DATA key of the run -- every agent's ``y``, ``u``, ``v``
and ``analysis/x`` -- and on ``ctl/grant`` and ``ctl/stop``, and listens to each one's matching
status: it turns true when a subscriber of another session matches the key. The only other session
on the checker's hub is the node under test, so the keys that match are the keys it hears, wildcards
included (a subscriber of ``cosim/R/**`` matches them all).
"""

from __future__ import annotations

import threading
import time
from typing import Any


class SubscriptionProbe:
    """Matching-status listeners on every DATA key of the run and on the control keys."""

    def __init__(self, transport: Any, keys: Any, agents: list[str], pubs: dict[str, Any]) -> None:
        """``pubs``: the checker's publishers already declared (key -> Publisher), reused as probes."""
        self.keys = keys
        self.heard: dict[str, float] = {}  # key -> first time a remote subscriber matched it
        self._lock = threading.Lock()
        self.probed: list[str] = []
        for a in agents:
            for key in (keys.y(a), keys.u(a), keys.v(a), keys.x(a)):
                self._probe(transport, key, pubs)
        for key in (keys.grant, keys.stop):
            self._probe(transport, key, pubs)

    def _probe(self, transport: Any, key: str, pubs: dict[str, Any]) -> None:
        pub = pubs.get(key)
        if pub is None:
            pub = pubs[key] = transport.publisher(key, remote_only=True)
        self.probed.append(key)
        pub.on_matching(lambda matching, _key=key: self._note(_key, matching))

    def _note(self, key: str, matching: bool) -> None:
        if matching:
            with self._lock:
                self.heard.setdefault(key, time.monotonic())

    def judge(self, report: Any, label: str, role: str, ready_subs: list[str], need: list[str]) -> None:
        """Rule ``subscriptions``: the DATA keys the node hears are those its READY lists, and it hears
        its inputs and the control keys (``need``: the DATA keys the information discipline gives it)."""
        k = self.keys
        with self._lock:
            heard = dict(self.heard)
        data_keys = [key for key in self.probed if key not in (k.grant, k.stop)]
        listed = set(ready_subs)
        bad = False
        for key in data_keys:
            if key in heard and key not in listed:
                why = "" if key in need else f" (information discipline: a {role} hears only {', '.join(need)})"
                report.fail("subscriptions", f"{label}the node subscribes to {key} (a subscriber of it matches the "
                            f"checker's publisher), which its READY does not list{why}")
                bad = True
            elif key in listed and key not in heard:
                report.fail("subscriptions", f"{label}READY lists {key}, but no subscriber of the node matches it")
                bad = True
        for key in (k.grant, k.stop):
            if key not in heard:
                report.fail("subscriptions", f"{label}the node does not subscribe to {key}")
                bad = True
        if not bad:
            mine = sorted(key for key in heard if key in set(data_keys))
            report.ok("subscriptions", f"{label}Zenoh matching: the node hears {', '.join(mine) or 'no DATA key'} "
                      f"and the control keys, as its READY says")


__all__ = ["SubscriptionProbe"]
