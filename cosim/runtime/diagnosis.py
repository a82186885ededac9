"""What the scheduler says about rejected messages (issue 21): the first one at once, and the node whose
messages are rejected as the cause of a start-up that cannot complete or a run that stalls.

Messages are dropped where they arrive (:mod:`cosim.runtime.integrity`): at the scheduler (its hub
transport counts them) and at the nodes (they report counts with REJECT). Dropping alone never ends a
run: a stranger without the run secret could otherwise end any run by sending junk. What ends a run
is what would end it anyway (a start-up that cannot complete, a stall); the rejections then name the
cause instead of "the slowest node". One exception, at start-up: a node whose messages are rejected while it is not
ready (or, with no token, while CONFIG requests of protocol 1 arrive), with no other node becoming
ready for :data:`STARTUP_GRACE_S`, is named -- it can never become ready (``docs/DISTRIBUTED.md``, Access control).
"""

from __future__ import annotations

import time
from typing import Any

from cosim.runtime.integrity import PROTOCOL_VERSION

#: the reason counted for a CONFIG request without the 16-byte challenge of protocol 2
UNCHALLENGED = (f"a CONFIG request without the challenge of protocol 2: speaks protocol 1, this run protocol "
                f"{PROTOCOL_VERSION}")
#: how long the messages of a node that is not ready must keep being rejected before start-up names it [s]
STARTUP_GRACE_S = 3.0


class RejectionWatch:
    """The rejections of one run, seen from the scheduler: its own (``integrity.rejected``) and the
    nodes' REJECT reports (``node_rows``: ``(process, key, reason) -> {key, sender, reason, count, at}``)."""

    def __init__(self, integrity: Any, node_rows: dict[tuple[str, str, str], dict[str, Any]]) -> None:
        self.integrity = integrity
        self.node_rows = node_rows
        self.warned = False
        self.first_seen: dict[str, float] = {}  # claimed sender -> when its first rejection was seen
        self.last_unchallenged = 0.0
        self._missing: tuple[frozenset, float] = (frozenset(), 0.0)  # the missing nodes, and since when

    def rows(self) -> list[dict[str, Any]]:
        out: list[dict[str, Any]] = []
        if self.integrity is not None:
            out += [{"key": r.key, "sender": r.sender, "reason": r.reason, "count": r.count, "at": "scheduler"}
                    for r in self.integrity.rejected.items()]
        out += list(self.node_rows.values())
        now = time.monotonic()
        for r in out:
            self.first_seen.setdefault(str(r.get("sender")), now)
        return out

    def first_warning(self) -> str | None:
        """The one warning of a run: its first rejected message (key, claimed sender, reason); then None."""
        if self.warned:
            return None
        rows = self.rows()
        if not rows:
            return None
        self.warned = True
        r = min(rows, key=lambda r: (r["at"] != "scheduler", r["key"]))
        if r["reason"] == UNCHALLENGED:
            return (f"{r['at']} got a CONFIG request on {r['key']} without the challenge of protocol 2: a node that "
                    f"speaks protocol 1, this run protocol {PROTOCOL_VERSION} (it was answered with an error)")
        who = r.get("sender") or "no cosim node (a key nobody publishes on)"
        return (f"{r['at']} dropped a message on {r['key']} claiming to be from {who}: {r['reason']} (counts: the "
                "log's 'rejected' events at the end)")

    def claims(self, names: set[str]) -> list[dict[str, Any]]:
        """Rejected messages whose claimed sender is one of ``names`` (``plant 3``, ``process plant-3``)."""
        return [r for r in self.rows() if r.get("sender") in names]

    @staticmethod
    def describe(node: str, rows: list[dict[str, Any]]) -> str:
        """``plant 3 speaks protocol 1, this run protocol 2 (...)`` or ``plant 3's messages fail ...``."""
        total = sum(int(r["count"]) for r in rows)
        r = max(rows, key=lambda r: int(r["count"]))
        where = f"{total} message(s) rejected, e.g. on {r['key']} at {r['at']}"
        if r["reason"].startswith("speaks protocol"):
            return f"{node} {r['reason']} ({where}; docs/PROTOCOL.md, Changelog)"
        return (f"{node}'s messages fail the integrity check ({r['reason']}; {where}): a wrong run secret or a "
                f"bug in its tag key (docs/PROTOCOL.md, section 3a)")

    def cause(self, senders: dict[str, str]) -> tuple[str, str] | None:
        """``(node name, text)`` of the run's node with the most rejected messages claiming to be from it
        (``senders``: claimed sender -> node name, e.g. ``process plant-3`` -> ``plant 3``)."""
        by: dict[str, list[dict[str, Any]]] = {}
        for r in self.claims(set(senders)):
            by.setdefault(senders[r["sender"]], []).append(r)
        if not by:
            return None
        node = max(by, key=lambda n: sum(int(r["count"]) for r in by[n]))
        return node, self.describe(node, by[node])

    def unchallenged(self) -> int:
        """How many CONFIG requests without a challenge arrived (protocol-1 nodes)."""
        return sum(int(r["count"]) for r in self.rows() if r["reason"] == UNCHALLENGED)

    def startup_verdict(self, missing: list[str], alive: set[str], senders: dict[str, str],
                        now: float) -> str | None:
        """At start-up, with ``missing`` (node names not alive or not READY) and every other node ready:
        the one-line reason none of them can become ready, once it has held for :data:`STARTUP_GRACE_S`;
        else None (keep waiting)."""
        if not missing:
            return None
        key = frozenset(missing)
        if self._missing[0] != key:  # readiness still progressing: nodes may just be starting
            self._missing = (key, now)
        if now - self._missing[1] < STARTUP_GRACE_S:
            return None
        texts = []
        for node in missing:
            mine = {s for s, n in senders.items() if n == node}
            rows = self.claims(mine)
            if rows and now - min(self.first_seen.get(s, now) for s in mine) >= STARTUP_GRACE_S:
                texts.append(self.describe(node, rows))
        if texts:  # the other missing nodes wait for these (a node is READY once its partners' tokens are seen)
            return "; ".join(texts)
        # protocol-1 nodes cannot read CONFIG, so they never declare a token: the nodes without one are named
        n = self.unchallenged()
        gone = [m for m in missing if m not in alive]
        recent = now - self.last_unchallenged < STARTUP_GRACE_S
        others_up = bool(alive)  # some nodes connected and none since: the rest are not merely starting late
        if n and recent and gone and others_up and now - self.first_seen.get("None", now) >= STARTUP_GRACE_S:
            if len(gone) == 1:
                return (f"{gone[0]} speaks protocol 1, this run protocol {PROTOCOL_VERSION} (the one node that "
                        f"never connected, while {n} CONFIG request(s) without the challenge of protocol 2 arrived; "
                        "docs/PROTOCOL.md, Changelog)")
            return (f"{', '.join(gone)} never connected while {n} CONFIG request(s) without the challenge of "
                    f"protocol 2 arrived: a node that speaks protocol 1, this run protocol {PROTOCOL_VERSION}")
        return None


__all__ = ["RejectionWatch", "STARTUP_GRACE_S", "UNCHALLENGED"]
