"""The checker's rules (``docs/PROTOCOL.md`` section 8) and its rule-by-rule report."""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from typing import Any

from cosim.lockstep.rules import HEARTBEAT_S as HEARTBEAT_PERIOD_S

#: rule name -> what it checks (the order of the report)
RULES: dict[str, str] = {
    "connect": "the node opens its session and fetches CONFIG",
    "tokens": "liveliness tokens alive/<role>/<agent> and alive/process/<name>, before READY",
    "header": "every message: magic 'cz', version byte 2, a known kind, count matching the payload",
    "keys": "messages only on the node's own keys, each key with its kinds",
    "integrity": "every message carries the right integrity tag",
    "ready": "READY once, header step -1, role, agent, records layout, process, pid, subscriptions",
    "subscriptions": "the DATA keys the node subscribes to in Zenoh (matching status) are those READY lists",
    "grant": "no DATA before the first GRANT, never a step beyond the granted one",
    "data": "one DATA per key and step, steps in order, vectors of the right size",
    "values": "values equal the reference computation",
    "ack": "ACK at (k + 1) % ack_every == 0 and at k = N; timing pairs and records",
    "heartbeat": f"HEARTBEAT every {HEARTBEAT_PERIOD_S:g} s from READY on (late only beyond the machine's own "
                 "delay), on node/process/<name>, its step field tracking the node",
    "receive": "forged, replayed and out-of-window messages on the node's input keys change nothing",
    "stop": "leaves after STOP (tokens gone, exit status 0)",
    "vanish": "leaves when the scheduler's token disappears (tokens gone, exit status not 0)",
    "fail": "FAIL: a JSON object (kind, node, message; header step) naming the node, on the node's key",
}


@dataclass
class RuleResult:
    name: str
    checked: bool = False
    failures: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    @property
    def status(self) -> str:
        if self.failures:
            return "FAIL"
        return "pass" if self.checked else "not checked"


class Report:
    """Rule by rule: what the node did right and wrong."""

    MAX_PER_RULE = 8

    def __init__(self, role: str, agent: str) -> None:
        self.role, self.agent = role, agent
        self.rules = {name: RuleResult(name) for name in RULES}
        self._lock = threading.Lock()

    def ok(self, rule: str, note: str | None = None) -> None:
        with self._lock:
            r = self.rules[rule]
            r.checked = True
            if note and note not in r.notes:
                r.notes.append(note)

    def fail(self, rule: str, message: str) -> None:
        with self._lock:
            r = self.rules[rule]
            r.checked = True
            if len(r.failures) < self.MAX_PER_RULE:
                r.failures.append(message)
            elif len(r.failures) == self.MAX_PER_RULE:
                r.failures.append("... (more)")

    @property
    def passed(self) -> bool:
        return not any(r.failures for r in self.rules.values())

    def text(self) -> str:
        lines = [f"protocol check of {self.role} {self.agent}:"]
        for name, r in self.rules.items():
            lines.append(f"  {r.status:<11} {name:<10} {RULES[name]}")
            for m in r.failures:
                lines.append(f"      - {m}")
            for m in r.notes:
                lines.append(f"      . {m}")
        nfail = sum(1 for r in self.rules.values() if r.failures)
        nskip = sum(1 for r in self.rules.values() if not r.checked)
        if self.passed:
            lines.append(f"PASS: {self.role} {self.agent} follows the protocol "
                         f"({len(self.rules) - nskip} rules checked, {nskip} not checked)")
        else:
            bad = ", ".join(n for n, r in self.rules.items() if r.failures)
            lines.append(f"FAIL: {self.role} {self.agent} breaks {nfail} rule(s): {bad}")
        return "\n".join(lines)

    def to_dict(self) -> dict[str, Any]:
        return {"node": f"{self.role} {self.agent}", "passed": self.passed,
                "rules": {n: {"status": r.status, "failures": r.failures, "notes": r.notes}
                          for n, r in self.rules.items()}}



__all__ = ["HEARTBEAT_PERIOD_S", "RULES", "Report", "RuleResult"]
